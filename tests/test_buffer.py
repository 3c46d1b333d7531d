"""Level buffer: replay weights against closed forms, sampling frequencies, insertion rules."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.envs.maze import MazeLevel
from openended.ued import buffer as lb

H = W = 3
K = 8


def make_level(i: int) -> MazeLevel:
    """A distinct tiny maze level per integer i (walls spell i in binary)."""
    bits = np.array([(i >> b) & 1 for b in range(H * W)], bool).reshape(H, W)
    return MazeLevel(
        wall_map=jnp.asarray(bits),
        goal_pos=jnp.array([0, 0], jnp.int32),
        agent_pos=jnp.array([H - 1, W - 1], jnp.int32),
        agent_dir=jnp.int32(i % 4),
    )


def batch(ids) -> MazeLevel:
    return jax.tree.map(lambda *xs: jnp.stack(xs), *[make_level(i) for i in ids])


EXTRAS = {"max_return": jnp.float32(-jnp.inf), "num_replays": ((), jnp.int32)}


def empty(capacity: int = K) -> lb.LevelBuffer:
    return lb.buffer_init(make_level(0), capacity, EXTRAS)


# One compile per prioritisation: temperature and staleness are traced.
weights_jit = jax.jit(lb.replay_weights, static_argnames="prioritization")
insert_jit = jax.jit(lb.insert)
update_jit = jax.jit(lb.update)
contains_jit = jax.jit(lb.contains)


@functools.partial(jax.jit, static_argnames=("n", "prioritization"))
def sample_jit(buf, key, n, prioritization, temperature, staleness_coef):
    return lb.sample(buf, key, n, prioritization, temperature, staleness_coef)


# Five filled slots out of eight; slots 1 and 3 tie on the top score.
SCORES = np.array([0.5, 2.0, -1.0, 2.0, 0.1, 0, 0, 0], np.float32)
FILLED = np.array([1, 1, 1, 1, 1, 0, 0, 0], bool)
LAST = np.array([3, 9, 0, 10, 7, 0, 0, 0], np.int32)
CLOCK = 10
# Hand-computed: slot 1 ranks 1, slot 3 ranks 2 (tie broken by index), then 0, 4, 2.
RANKS = np.array([3, 1, 5, 2, 4], np.float64)


def fixed_buffer() -> lb.LevelBuffer:
    buf = empty()
    return buf.replace(
        levels=batch(range(K)),
        scores=jnp.asarray(SCORES),
        filled=jnp.asarray(FILLED),
        last_sampled=jnp.asarray(LAST),
        clock=jnp.int32(CLOCK),
    )


def reference_weights(p_s_filled: np.ndarray, rho: float) -> np.ndarray:
    stale = (CLOCK - LAST[:5]).astype(np.float64)
    p_c = stale / stale.sum()
    p_s = p_s_filled / p_s_filled.sum()
    out = np.zeros(K)
    out[:5] = (1 - rho) * p_s + rho * p_c
    return out


@pytest.mark.parametrize("temperature", [0.3, 1.0])
@pytest.mark.parametrize("rho", [0.0, 0.3, 1.0])
def test_rank_weights_closed_form(temperature, rho):
    w = np.asarray(weights_jit(fixed_buffer(), "rank", temperature, rho))
    expected = reference_weights((1.0 / RANKS) ** (1.0 / temperature), rho)
    np.testing.assert_allclose(w, expected, rtol=1e-5, atol=1e-7)
    assert np.all(w[~FILLED] == 0)
    assert abs(w.sum() - 1) < 1e-6


@pytest.mark.parametrize("temperature", [0.3, 1.0])
@pytest.mark.parametrize("rho", [0.0, 0.3, 1.0])
def test_proportional_weights_closed_form(temperature, rho):
    w = np.asarray(weights_jit(fixed_buffer(), "proportional", temperature, rho))
    clipped = np.maximum(SCORES[:5].astype(np.float64), 0)
    expected = reference_weights(clipped ** (1.0 / temperature), rho)
    np.testing.assert_allclose(w, expected, rtol=1e-5, atol=1e-7)
    assert w[2] == pytest.approx(rho * (CLOCK - LAST[2]) / (CLOCK - LAST[:5]).sum())


def test_temperature_is_an_exponent_not_a_divisor():
    buf = fixed_buffer()
    for prio in lb.PRIORITIZATIONS:
        w = np.asarray(weights_jit(buf, prio, 0.5, 0.0))
        # Scaling the scores changes a softmax(S / T) but not S^(1/T) or ranks once normalised.
        w_scaled = np.asarray(weights_jit(buf.replace(scores=buf.scores * 7.0), prio, 0.5, 0.0))
        np.testing.assert_allclose(w, w_scaled, rtol=1e-5)
    w = np.asarray(weights_jit(buf, "rank", 0.5, 0.0))
    # T = 0.5: h^2, so rank 1 over rank 2 is 4 and rank 1 over rank 3 is 9.
    assert w[1] / w[3] == pytest.approx(4.0, rel=1e-5)
    assert w[1] / w[0] == pytest.approx(9.0, rel=1e-5)


def test_no_division_by_zero():
    buf = fixed_buffer()
    # Equal scores everywhere and staleness 0 everywhere.
    flat = buf.replace(scores=jnp.full(K, 1.5), last_sampled=jnp.full(K, CLOCK, jnp.int32))
    zero = buf.replace(scores=jnp.zeros(K), last_sampled=jnp.full(K, CLOCK, jnp.int32))
    for prio in lb.PRIORITIZATIONS:
        for b in (flat, zero):
            w = np.asarray(weights_jit(b, prio, 0.3, 0.3))
            assert np.all(np.isfinite(w)) and abs(w.sum() - 1) < 1e-6
            assert np.all(w[~FILLED] == 0)
    # Proportional with all-zero (or negative) scores and stale slots: uniform P_S.
    w = np.asarray(weights_jit(zero.replace(scores=-jnp.ones(K)), "proportional", 0.3, 0.0))
    np.testing.assert_allclose(w[:5], 0.2, rtol=1e-6)
    # Equal scores under rank: distinct ranks by index, never NaN.
    w = np.asarray(weights_jit(flat, "rank", 1.0, 0.0))
    np.testing.assert_allclose(w[:5], (1 / np.arange(1, 6)) / (1 / np.arange(1, 6)).sum(), 1e-6)
    # Uniform staleness when nothing is stale.
    w = np.asarray(weights_jit(flat, "rank", 1.0, 1.0))
    np.testing.assert_allclose(w[:5], 0.2, rtol=1e-6)
    # Empty buffer: all zeros, no NaN.
    for prio in lb.PRIORITIZATIONS:
        w = np.asarray(weights_jit(empty(), prio, 0.3, 0.3))
        assert np.all(w == 0)
    # Tiny temperature: rank weights underflow except the best, still normalised.
    w = np.asarray(weights_jit(buf, "rank", 0.005, 0.0))
    assert np.all(np.isfinite(w)) and w[1] == pytest.approx(1.0)


def test_huge_scores_do_not_overflow_proportional():
    buf = fixed_buffer().replace(scores=jnp.asarray(SCORES) * 1e30)
    w = np.asarray(weights_jit(buf, "proportional", 0.1, 0.0))
    assert np.all(np.isfinite(w)) and abs(w.sum() - 1) < 1e-6
    assert w[1] == pytest.approx(0.5, rel=1e-5) and w[3] == pytest.approx(0.5, rel=1e-5)


@pytest.mark.parametrize("prio", lb.PRIORITIZATIONS)
def test_sample_frequencies_match_weights(prio):
    buf = fixed_buffer()
    w = np.asarray(weights_jit(buf, prio, 1.0, 0.3))
    n = 20000
    _, idx, _ = sample_jit(buf, jax.random.key(0), n, prio, 1.0, 0.3)
    freq = np.bincount(np.asarray(idx), minlength=K) / n
    assert np.all(freq[~FILLED] == 0)
    tol = 4 * np.sqrt(w * (1 - w) / n) + 1e-3
    assert np.all(np.abs(freq - w) <= tol), (freq, w)


def test_sample_bookkeeping():
    buf = fixed_buffer()
    new, idx, levels = sample_jit(buf, jax.random.key(1), 4, "rank", 0.3, 0.3)
    idx = np.asarray(idx)
    assert idx.shape == (4,) and idx.dtype == np.int32
    assert int(new.clock) == CLOCK + 4
    last = np.asarray(new.last_sampled)
    assert np.all(last[idx] == CLOCK + 4)
    untouched = np.setdiff1d(np.arange(K), idx)
    np.testing.assert_array_equal(last[untouched], LAST[untouched])
    # Just-sampled slots have staleness 0.
    assert np.all(int(new.clock) - last[idx] == 0)
    for leaf_b, leaf_s in zip(jax.tree.leaves(buf.levels), jax.tree.leaves(levels), strict=True):
        np.testing.assert_array_equal(np.asarray(leaf_b)[idx], np.asarray(leaf_s))
    np.testing.assert_array_equal(new.scores, buf.scores)


def test_insert_fills_free_slots_first_then_replaces_lowest_only_if_better():
    buf = empty(4)
    buf, idx = insert_jit(buf, batch([1, 2, 3]), jnp.array([0.5, 0.2, 0.9]))
    np.testing.assert_array_equal(idx, [0, 1, 2])
    np.testing.assert_array_equal(buf.filled, [1, 1, 1, 0])
    assert int(buf.clock) == 3 and int(buf.size) == 3
    np.testing.assert_array_equal(buf.last_sampled[:3], [1, 2, 3])
    # One free slot left: the first gets it, then the buffer is full and slot 1 (0.2) is lowest.
    # 0.1 is not better than 0.2, and 0.2 (a tie) is not strictly better either.
    buf, idx = insert_jit(buf, batch([4, 5, 6]), jnp.array([0.3, 0.1, 0.2]))
    np.testing.assert_array_equal(idx, [3, -1, -1])
    assert int(buf.clock) == 4
    buf, idx = insert_jit(buf, batch([7, 8, 9]), jnp.array([0.25, 0.4, 1.0]))
    # Each offer sees the buffer left by the previous one: 0.25 replaces slot 1 (0.2), 0.4 then
    # replaces that same slot (now the lowest), and 1.0 replaces slot 3 (0.3).
    np.testing.assert_array_equal(idx, [1, 1, 3])
    np.testing.assert_allclose(buf.scores, [0.5, 0.4, 0.9, 1.0])
    assert bool(contains_jit(buf, batch([8]))[0]) and not bool(contains_jit(buf, batch([7]))[0])
    assert int(buf.clock) == 7
    np.testing.assert_array_equal(buf.last_sampled, [1, 6, 3, 7])


def test_insert_rejects_duplicates_nan_and_masked():
    buf = empty(6)
    buf, _ = insert_jit(buf, batch([1, 2, 3]), jnp.array([0.1, 0.2, 0.3]))
    # 2 is in the buffer; 5 appears twice (second copy skipped); NaN score; masked 6; the masked
    # first copy of 7 does not block its second copy.
    ids = [2, 5, 5, 4, 6, 7, 7]
    scores = jnp.array([9.0, 1.0, 2.0, jnp.nan, 1.0, 1.0, 3.0])
    mask = jnp.array([True, True, True, True, False, False, True])
    buf, idx = insert_jit(buf, batch(ids), scores, None, mask)
    np.testing.assert_array_equal(idx, [-1, 3, -1, -1, -1, -1, 4])
    np.testing.assert_allclose(buf.scores[:5], [0.1, 0.2, 0.3, 1.0, 3.0])
    assert int(buf.size) == 5 and int(buf.clock) == 5
    np.testing.assert_array_equal(
        contains_jit(buf, batch([1, 2, 3, 4, 5, 6, 7])), [1, 1, 1, 0, 1, 0, 1]
    )
    # A level differing from a stored one in a single leaf (direction) is not a duplicate.
    other = make_level(1).replace(agent_dir=jnp.int32(3))
    stacked = jax.tree.map(lambda x: x[None], other)
    assert not bool(contains_jit(buf, stacked)[0])


def reference_insert(store: dict, ids, scores, mask, capacity):
    """Plain-Python sequential insert over (ids -> score) with slot bookkeeping."""
    slots, filled, sc = store["slots"], store["filled"], store["scores"]
    out, seen = [], []
    for i, s, m in zip(ids, scores, mask, strict=True):
        eligible = bool(m) and not np.isnan(s)
        dup = eligible and i in seen
        if eligible:
            seen.append(i)
        if not eligible or dup or any(filled[j] and slots[j] == i for j in range(capacity)):
            out.append(-1)
            continue
        if not all(filled):
            j = filled.index(False)
        else:
            j = int(np.argmin(sc))
            if not s > sc[j]:
                out.append(-1)
                continue
        slots[j], filled[j], sc[j] = i, True, float(s)
        out.append(j)
    return out


def test_insert_matches_sequential_reference():
    rng = np.random.default_rng(0)
    capacity, n = 5, 6
    buf = empty(capacity)
    store = {"slots": [None] * capacity, "filled": [False] * capacity, "scores": [0.0] * capacity}
    for _ in range(8):
        ids = rng.integers(0, 10, n).tolist()
        scores = rng.normal(size=n).astype(np.float32)
        scores[rng.random(n) < 0.15] = np.nan
        mask = rng.random(n) < 0.85
        buf, idx = insert_jit(buf, batch(ids), jnp.asarray(scores), None, jnp.asarray(mask))
        expected = reference_insert(store, ids, scores, mask, capacity)
        np.testing.assert_array_equal(idx, expected)
        np.testing.assert_array_equal(buf.filled, store["filled"])
        np.testing.assert_allclose(
            np.asarray(buf.scores)[np.asarray(buf.filled)],
            np.array(store["scores"], np.float32)[np.asarray(store["filled"])],
        )


def test_insert_extras_and_reset_of_replaced_slot():
    buf = empty(2)
    buf, _ = insert_jit(
        buf,
        batch([1, 2]),
        jnp.array([0.1, 0.2]),
        {"max_return": jnp.array([0.7, 0.8]), "num_replays": jnp.array([3, 4])},
    )
    np.testing.assert_allclose(buf.extras["max_return"], [0.7, 0.8])
    # Replacing slot 0 without extras resets them to the declared fresh values.
    buf, idx = insert_jit(buf, batch([3]), jnp.array([0.5]))
    assert int(idx[0]) == 0
    assert np.asarray(buf.extras["max_return"])[0] == -np.inf
    np.testing.assert_array_equal(buf.extras["num_replays"], [0, 4])
    assert buf.extras["num_replays"].dtype == jnp.int32


def test_update_last_write_wins_and_ignores_invalid():
    buf = fixed_buffer()
    idx = jnp.array([1, -1, 4, 1, 6, 0, 0])
    scores = jnp.array([5.0, 7.0, 6.0, 8.0, 9.0, 1.0, jnp.nan])
    replays = jnp.array([1, 2, 3, 4, 5, 6, 7])
    new = update_jit(buf, idx, scores, {"num_replays": replays})
    # Slot 1: last of (5, 8); slot 4: 6; slot 6 is empty (ignored); slot 0: NaN keeps 1.0.
    np.testing.assert_allclose(new.scores, [1.0, 8.0, -1.0, 2.0, 6.0, 0, 0, 0])
    np.testing.assert_array_equal(new.extras["num_replays"], [7, 4, 0, 0, 3, 0, 0, 0])
    np.testing.assert_array_equal(new.last_sampled, buf.last_sampled)
    assert int(new.clock) == CLOCK


def test_validation_errors():
    buf = fixed_buffer()
    with pytest.raises(ValueError, match="rank.*proportional.*got 'softmax'"):
        lb.replay_weights(buf, "softmax")
    with pytest.raises(ValueError, match="temperature must be > 0.*0.0"):
        lb.replay_weights(buf, "rank", 0.0)
    with pytest.raises(ValueError, match=r"staleness_coef must be in \[0, 1\].*1.5"):
        lb.sample(buf, jax.random.key(0), 2, "rank", 0.3, 1.5)
    with pytest.raises(ValueError, match="capacity must be an integer >= 1, got 0"):
        lb.buffer_init(make_level(0), 0)
    with pytest.raises(ValueError, match="n must be an integer >= 1"):
        lb.sample(buf, jax.random.key(0), 0)
    with pytest.raises(ValueError, match="unknown extras.*'bogus'"):
        lb.update(buf, jnp.array([0]), jnp.array([1.0]), {"bogus": jnp.array([1.0])})
    with pytest.raises(ValueError, match="scores must have shape"):
        lb.insert(buf, batch([1, 2]), jnp.array([1.0]))


def test_capacity_4000_in_one_jitted_step():
    capacity = 4000
    buf = lb.buffer_init(make_level(0), capacity, EXTRAS)

    @jax.jit
    def step(buf, key, ids_offset):
        ids = jnp.arange(32) + ids_offset
        # Distinct levels from the integer: set the agent direction and goal from it.
        levels = jax.tree.map(lambda x: jnp.broadcast_to(x, (32, *x.shape)), make_level(0))
        levels = levels.replace(goal_pos=jnp.stack([ids // 13, ids % 13], axis=1))
        scores = jax.random.uniform(key, (32,))
        buf, idx = lb.insert(buf, levels, scores)
        buf, sidx, _ = lb.sample(buf, key, 32)
        buf = lb.update(buf, sidx, scores)
        return buf, idx, lb.replay_weights(buf)

    buf, idx, w = step(buf, jax.random.key(0), 0)
    np.testing.assert_array_equal(idx, np.arange(32))
    assert int(buf.size) == 32 and abs(float(w.sum()) - 1) < 1e-5
    assert np.all(np.asarray(w)[32:] == 0)
    buf, idx, w = step(buf, jax.random.key(1), 0)  # the same 32 levels: all duplicates
    assert np.all(np.asarray(idx) == -1) and int(buf.size) == 32


def test_insert_refreshes_a_duplicate_when_asked():
    """dcd / JaxUED: a level already buffered takes the new score and is stamped as fresh."""
    buf = empty(4)
    buf, _ = insert_jit(buf, batch([1, 2, 3]), jnp.array([0.1, 0.2, 0.3]))
    refresh = jax.jit(functools.partial(lb.insert, refresh_duplicates=True))
    buf, idx = refresh(buf, batch([2, 9]), jnp.array([0.7, 0.5]))
    np.testing.assert_array_equal(idx, [1, 3])  # 2 refreshed in its slot, 9 inserted
    np.testing.assert_allclose(buf.scores, [0.1, 0.7, 0.3, 0.5])
    np.testing.assert_array_equal(buf.last_sampled, [1, 4, 3, 5])
    assert int(buf.size) == 4 and int(buf.clock) == 5
    # a NaN score or a masked entry refreshes nothing
    buf2, idx = refresh(buf, batch([1, 3]), jnp.array([jnp.nan, 0.9]), None, jnp.array([1, 0]))
    np.testing.assert_array_equal(idx, [-1, -1])
    np.testing.assert_array_equal(buf2.scores, buf.scores)
