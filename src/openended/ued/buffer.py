"""The level replay buffer of Prioritized Level Replay, Robust PLR and ACCEL, as a pure pytree.

The buffer holds up to ``capacity`` levels (any pytree; every leaf gets a leading axis of size
``capacity``) with a score, a staleness timestamp and free-form per-slot extras. Every function
here is jittable and vectorised over the slots, so a buffer of 4000 maze levels lives inside one
jitted training step.

Replay distribution (Jiang et al., "Prioritized Level Replay"), over filled slots only::

    P = (1 - staleness_coef) * P_S + staleness_coef * P_C
    rank:          P_S(i) ∝ h_i ** (1 / T),  h_i = 1 / rank(S_i), rank 1 = highest score
    proportional:  P_S(i) ∝ max(S_i, 0) ** (1 / T)   (uniform if every score is <= 0)
    staleness:     P_C(i) ∝ clock - last_sampled_i   (uniform if every term is 0)

The temperature is an exponent, never a divisor of the scores (a defect of early minimax), and no
term divides by zero: an empty buffer has all-zero weights.

Clock convention: ``clock`` counts levels sampled or inserted. Each such event first advances the
clock and then stamps the slot with it, so a slot that was just touched has staleness 0, as in
PLR where the sampled level's staleness is reset to 0.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax import lax

from openended.checks import is_integer

PRIORITIZATIONS = ("rank", "proportional")


@struct.dataclass
class LevelBuffer:
    levels: Any  # pytree, every leaf with leading axis `capacity`
    scores: jax.Array  # f32[K]
    last_sampled: jax.Array  # i32[K]: value of `clock` when the slot was last sampled or inserted
    filled: jax.Array  # bool[K]
    extras: dict[str, jax.Array]  # per-slot extras, each with leading axis K
    clock: jax.Array  # i32[]: number of levels sampled or inserted so far (PLR's count c)
    # Value an extra takes in a freshly inserted slot when `insert` is not given one, so a replaced
    # slot never inherits its previous level's statistics (e.g. a running max return). One entry
    # per key of `extras`, without the leading K axis; keys missing here reset to zero.
    extras_default: dict[str, jax.Array] = struct.field(default_factory=dict)

    @property
    def capacity(self) -> int:
        return int(self.scores.shape[0])

    @property
    def size(self) -> jax.Array:
        return self.filled.sum()


# ----------------------------------------------------------------------------------------------
# Argument checks. They run at trace time on Python values; traced values (e.g. a temperature
# that is a hyperparameter under vmap) cannot be checked and pass through.


def _concrete_float(x: Any) -> float | None:
    try:
        return float(x)
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError, TypeError):
        return None


def _check_weight_args(prioritization: str, temperature: Any, staleness_coef: Any) -> None:
    if prioritization not in PRIORITIZATIONS:
        raise ValueError(f"prioritization must be one of {PRIORITIZATIONS}, got {prioritization!r}")
    t = _concrete_float(temperature)
    if t is not None and not t > 0:
        raise ValueError(f"temperature must be > 0 (it is the exponent 1/T), got {temperature!r}")
    rho = _concrete_float(staleness_coef)
    if rho is not None and not 0 <= rho <= 1:
        raise ValueError(f"staleness_coef must be in [0, 1], got {staleness_coef!r}")


def _is_shape(x: Any) -> bool:
    if isinstance(x, (int, np.integer)):
        return True
    return isinstance(x, (tuple, list)) and all(isinstance(d, (int, np.integer)) for d in x)


def _is_dtype(x: Any) -> bool:
    try:
        np.dtype(x)
    except TypeError:
        return False
    return True


def _extra_default(name: str, spec: Any) -> jax.Array:
    """A ``(shape, dtype)`` pair gives zeros; anything else is an example whose value is kept."""
    if isinstance(spec, tuple) and len(spec) == 2 and _is_shape(spec[0]) and _is_dtype(spec[1]):
        shape = (spec[0],) if isinstance(spec[0], (int, np.integer)) else tuple(spec[0])
        return jnp.zeros(shape, spec[1])
    try:
        return jnp.asarray(spec)
    except TypeError as e:
        raise ValueError(
            f"extra {name!r}: expected a (shape, dtype) pair or an example array, got {spec!r}"
        ) from e


def _check_extras(buf: LevelBuffer, extras: Mapping[str, Any] | None) -> dict[str, Any]:
    extras = dict(extras or {})
    unknown = sorted(set(extras) - set(buf.extras))
    if unknown:
        raise ValueError(
            f"unknown extras {unknown}; this buffer has extras {sorted(buf.extras)} "
            "(declare them in buffer_init)"
        )
    return extras


def _batch_size(levels: Any, what: str) -> int:
    leaves = jax.tree.leaves(levels)
    if not leaves:
        raise ValueError(f"{what}: levels has no array leaves")
    sizes = {int(jnp.shape(x)[0]) if jnp.ndim(x) else -1 for x in leaves}
    if len(sizes) != 1 or -1 in sizes:
        raise ValueError(
            f"{what}: every leaf of levels needs the same leading batch axis, got leading sizes "
            f"{sorted(sizes)} (-1 = scalar leaf)"
        )
    return sizes.pop()


def _check_level_structure(buf: LevelBuffer, levels: Any, what: str) -> None:
    want, got = jax.tree.structure(buf.levels), jax.tree.structure(levels)
    if want != got:
        raise ValueError(f"{what}: levels have tree structure {got}, the buffer holds {want}")
    for b, x in zip(jax.tree.leaves(buf.levels), jax.tree.leaves(levels), strict=True):
        if tuple(jnp.shape(x)[1:]) != tuple(b.shape[1:]):
            raise ValueError(
                f"{what}: a level leaf has per-level shape {tuple(jnp.shape(x)[1:])}, "
                f"the buffer stores {tuple(b.shape[1:])}"
            )


# ----------------------------------------------------------------------------------------------


def buffer_init(
    example_level: Any,
    capacity: int,
    extras: Mapping[str, Any] | None = None,
) -> LevelBuffer:
    """An empty buffer for levels shaped like ``example_level`` (one level, no batch axis).

    Args:
        example_level: a single level pytree; only leaf shapes and dtypes are used.
        capacity: number of slots K (>= 1).
        extras: per-slot extras by name, each either a ``(shape, dtype)`` pair (fresh value 0)
            or an example array whose value is the fresh value, e.g.
            ``{"max_return": jnp.float32(-jnp.inf), "num_replays": ((), jnp.int32)}``.
    """
    if not is_integer(capacity) or capacity < 1:
        raise ValueError(f"capacity must be an integer >= 1, got {capacity!r}")
    capacity = int(capacity)
    levels = jax.tree.map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example_level
    )
    defaults = {name: _extra_default(name, spec) for name, spec in (extras or {}).items()}
    return LevelBuffer(
        levels=levels,
        scores=jnp.zeros(capacity, jnp.float32),
        last_sampled=jnp.zeros(capacity, jnp.int32),
        filled=jnp.zeros(capacity, bool),
        extras={k: jnp.broadcast_to(v, (capacity, *v.shape)) for k, v in defaults.items()},
        clock=jnp.zeros((), jnp.int32),
        extras_default=defaults,
    )


def _safe_normalise(w: jax.Array) -> jax.Array:
    total = w.sum()
    return jnp.where(total > 0, w / jnp.where(total > 0, total, 1.0), 0.0)


def _score_weights(
    buf: LevelBuffer, prioritization: str, temperature: float | jax.Array
) -> jax.Array:
    filled = buf.filled
    k = buf.capacity
    inv_t = 1.0 / jnp.asarray(temperature, jnp.float32)
    if prioritization == "rank":
        # Sort by (empty last, score descending, index ascending): ties get distinct ranks by
        # index, so the weights are deterministic.
        order = jnp.lexsort((jnp.arange(k), -buf.scores, ~filled))
        ranks = jnp.zeros(k, jnp.float32).at[order].set(jnp.arange(1, k + 1, dtype=jnp.float32))
        # h^(1/T) = rank^(-1/T): the best slot always weighs exactly 1, so the normaliser of a
        # non-empty buffer is >= 1 whatever the temperature or the scores.
        w = jnp.exp(-jnp.log(ranks) * inv_t)
    else:
        finite_max = jnp.finfo(jnp.float32).max
        s = jnp.clip(jnp.nan_to_num(buf.scores, nan=0.0, posinf=finite_max), 0.0, None)
        s = jnp.where(filled, s, 0.0)
        s_max = s.max()
        # Dividing by the max leaves the normalised weights unchanged but keeps S^(1/T) from
        # overflowing for large scores or small temperatures.
        w = jnp.power(s / jnp.where(s_max > 0, s_max, 1.0), inv_t)
        w = jnp.where(s_max > 0, w, 1.0)
    return _safe_normalise(jnp.where(filled, w, 0.0))


def _staleness_weights(buf: LevelBuffer) -> jax.Array:
    stale = jnp.maximum(buf.clock - buf.last_sampled, 0).astype(jnp.float32)
    stale = jnp.where(buf.filled, stale, 0.0)
    stale = jnp.where(stale.sum() > 0, stale, buf.filled.astype(jnp.float32))
    return _safe_normalise(stale)


def replay_weights(
    buf: LevelBuffer,
    prioritization: str = "rank",
    temperature: float | jax.Array = 0.3,
    staleness_coef: float | jax.Array = 0.3,
) -> jax.Array:
    """PLR's replay distribution, f32[K]: sums to 1 over filled slots, 0 on empty ones.

    An empty buffer gives all zeros (no NaN).
    """
    _check_weight_args(prioritization, temperature, staleness_coef)
    rho = jnp.asarray(staleness_coef, jnp.float32)
    p_s = _score_weights(buf, prioritization, temperature)
    p_c = _staleness_weights(buf)
    return (1.0 - rho) * p_s + rho * p_c


def sample(
    buf: LevelBuffer,
    key: jax.Array,
    n: int,
    prioritization: str = "rank",
    temperature: float | jax.Array = 0.3,
    staleness_coef: float | jax.Array = 0.3,
) -> tuple[LevelBuffer, jax.Array, Any]:
    """Draw ``n`` slots with replacement from :func:`replay_weights`.

    The clock advances by ``n`` and every sampled slot is stamped with the new clock (staleness
    0). Returns ``(buffer, idx i32[n], levels)`` with ``levels`` batched along a leading ``n``.

    The buffer must not be empty: with all-zero weights every draw is slot 0, which holds no level.
    Guarding that (e.g. filling the buffer before replaying) is the caller's job, because a
    jitted step cannot raise.
    """
    if not is_integer(n) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    w = replay_weights(buf, prioritization, temperature, staleness_coef)
    # Inverse-CDF sampling. u in [0, 1) makes r in (0, total], and the left search returns the
    # first slot whose cumulative weight reaches r, which is never a zero-weight slot (its
    # cumulative weight equals its predecessor's).
    cum = jnp.cumsum(w)
    r = cum[-1] * (1.0 - jax.random.uniform(key, (n,), jnp.float32))
    idx = jnp.clip(jnp.searchsorted(cum, r, side="left"), 0, buf.capacity - 1).astype(jnp.int32)
    clock = buf.clock + jnp.int32(n)
    buf = buf.replace(last_sampled=buf.last_sampled.at[idx].set(clock), clock=clock)
    levels = jax.tree.map(lambda x: x[idx], buf.levels)
    return buf, idx, levels


def _match(buf_levels: Any, level: Any) -> jax.Array:
    """bool[K]: which slots hold exactly ``level`` (filled or not)."""
    leaves_b = jax.tree.leaves(buf_levels)
    k = leaves_b[0].shape[0]
    eq = jnp.ones(k, bool)
    for b, x in zip(leaves_b, jax.tree.leaves(level), strict=True):
        if b[0].size == 0:
            continue
        eq = eq & jnp.all((b == x).reshape(k, -1), axis=1)
    return eq


def _pairwise_equal(levels: Any) -> jax.Array:
    """bool[n, n]: levels[i] == levels[j] on every leaf."""
    leaves = jax.tree.leaves(levels)
    n = leaves[0].shape[0]
    eq = jnp.ones((n, n), bool)
    for x in leaves:
        if x[0].size == 0:
            continue
        flat = x.reshape(n, -1)
        eq = eq & jnp.all(flat[:, None, :] == flat[None, :, :], axis=-1)
    return eq


def insert(
    buf: LevelBuffer,
    levels: Any,
    scores: jax.Array,
    extras: Mapping[str, jax.Array] | None = None,
    mask: jax.Array | None = None,
    refresh_duplicates: bool = False,
) -> tuple[LevelBuffer, jax.Array]:
    """Offer a batch of ``n`` levels to the buffer, one after the other in batch order.

    A level is skipped if its ``mask`` entry is false, its score is NaN, it is identical (on every
    leaf) to a level already in the buffer, or it is identical to an earlier entry of the batch
    that was eligible (mask true, score not NaN): the first eligible copy decides for all copies.
    Otherwise it goes into the first free slot, or, if the buffer is full, replaces the
    lowest-scoring slot (lowest index among ties) only if its score is strictly higher.

    Each inserted level advances the clock by one and its slot is stamped with the new clock.
    Extras not given reset to their fresh value (see :func:`buffer_init`).

    With ``refresh_duplicates`` an eligible level already in the buffer is not skipped: its
    slot takes the new score and is stamped with the advanced clock (as if just replayed; its
    extras are kept), as JaxUED's duplicate check and dcd's per-seed score updates do.

    Returns ``(buffer, idx i32[n])`` with the slot each level went to (or was refreshed in),
    or -1.
    """
    _check_level_structure(buf, levels, "insert")
    n = _batch_size(levels, "insert")
    scores = jnp.asarray(scores, jnp.float32)
    if scores.shape != (n,):
        raise ValueError(f"insert: scores must have shape ({n},), got {scores.shape}")
    mask = jnp.ones(n, bool) if mask is None else jnp.asarray(mask, bool)
    if mask.shape != (n,):
        raise ValueError(f"insert: mask must have shape ({n},), got {mask.shape}")
    extras = _check_extras(buf, extras)
    new_extras = {}
    for name, col in buf.extras.items():
        if name in extras:
            value = jnp.asarray(extras[name], col.dtype)
            if value.shape != (n, *col.shape[1:]):
                raise ValueError(
                    f"insert: extra {name!r} must have shape {(n, *col.shape[1:])}, "
                    f"got {value.shape}"
                )
        else:
            fresh = buf.extras_default.get(name, jnp.zeros(col.shape[1:], col.dtype))
            value = jnp.broadcast_to(jnp.asarray(fresh, col.dtype), (n, *col.shape[1:]))
        new_extras[name] = value

    eligible = mask & ~jnp.isnan(scores)
    earlier = jnp.tril(jnp.ones((n, n), bool), k=-1)  # [i, j]: j < i
    dup_in_batch = jnp.any(_pairwise_equal(levels) & earlier & eligible[None, :], axis=1)
    candidate = eligible & ~dup_in_batch
    k = buf.capacity

    def offer(b: LevelBuffer, x: tuple[Any, ...]) -> tuple[LevelBuffer, jax.Array]:
        level, score, ex, ok = x
        matches = _match(b.levels, level) & b.filled
        in_buffer = jnp.any(matches)
        if refresh_duplicates:
            b, refreshed = _refresh(b, jnp.argmax(matches), score, ok & in_buffer)
        has_free = ~jnp.all(b.filled)
        free_slot = jnp.argmax(~b.filled)
        lowest_slot = jnp.argmin(jnp.where(b.filled, b.scores, jnp.inf))
        slot = jnp.where(has_free, free_slot, lowest_slot)
        do = ok & ~in_buffer & (has_free | (score > b.scores[lowest_slot]))
        # An out-of-range index with mode="drop" skips the write without copying the buffer.
        target = jnp.where(do, slot, k)
        clock = b.clock + do.astype(jnp.int32)

        def put(col: jax.Array, v: jax.Array) -> jax.Array:
            return col.at[target].set(v, mode="drop")

        b = b.replace(
            levels=jax.tree.map(put, b.levels, level),
            scores=put(b.scores, score),
            last_sampled=put(b.last_sampled, clock),
            filled=put(b.filled, True),
            extras={name: put(b.extras[name], ex[name]) for name in b.extras},
            clock=clock,
        )
        out = jnp.where(do, slot, -1)
        if refresh_duplicates:
            out = jnp.where(refreshed >= 0, refreshed, out)
        return b, out.astype(jnp.int32)

    return lax.scan(offer, buf, (levels, scores, new_extras, candidate))


def _refresh(
    b: LevelBuffer, slot: jax.Array, score: jax.Array, do: jax.Array
) -> tuple[LevelBuffer, jax.Array]:
    """A duplicate's slot takes the new score and the next clock tick (when ``do``)."""
    clock = b.clock + do.astype(jnp.int32)
    target = jnp.where(do, slot, b.capacity)
    b = b.replace(
        scores=b.scores.at[target].set(score, mode="drop"),
        last_sampled=b.last_sampled.at[target].set(clock, mode="drop"),
        clock=clock,
    )
    return b, jnp.where(do, slot, -1)


def _last_valid_occurrence(idx: jax.Array, valid: jax.Array) -> jax.Array:
    """bool[n]: valid entries with no later valid entry for the same slot (last write wins)."""
    n = idx.shape[0]
    later = jnp.triu(jnp.ones((n, n), bool), k=1)  # [i, j]: j > i
    same = (idx[:, None] == idx[None, :]) & valid[None, :]
    return valid & ~jnp.any(same & later, axis=1)


def update(
    buf: LevelBuffer,
    idx: jax.Array,
    scores: jax.Array,
    extras: Mapping[str, jax.Array] | None = None,
) -> LevelBuffer:
    """Overwrite the scores (and the given extras) of replayed slots ``idx`` (i32[n]).

    Entries with idx -1 (or out of range, or pointing at an empty slot) are ignored. When a slot
    appears several times the last entry wins. A NaN score leaves that slot's score unchanged
    (a NaN in the buffer would poison the replay weights); its extras are still written.
    Staleness is not touched: :func:`sample` already stamped the slot.
    """
    idx = jnp.asarray(idx, jnp.int32)
    scores = jnp.asarray(scores, jnp.float32)
    if idx.ndim != 1 or scores.shape != idx.shape:
        raise ValueError(
            f"update: idx and scores must both have shape (n,), got {idx.shape} and {scores.shape}"
        )
    extras = _check_extras(buf, extras)
    n, k = idx.shape[0], buf.capacity
    in_range = (idx >= 0) & (idx < k)
    valid = in_range & buf.filled[jnp.clip(idx, 0, k - 1)]

    def write(col: jax.Array, values: jax.Array, ok: jax.Array) -> jax.Array:
        target = jnp.where(_last_valid_occurrence(idx, ok), idx, k)
        return col.at[target].set(values, mode="drop")

    new_extras = dict(buf.extras)
    for name, value in extras.items():
        col = buf.extras[name]
        value = jnp.asarray(value, col.dtype)
        if value.shape != (n, *col.shape[1:]):
            raise ValueError(
                f"update: extra {name!r} must have shape {(n, *col.shape[1:])}, got {value.shape}"
            )
        new_extras[name] = write(col, value, valid)
    return buf.replace(
        scores=write(buf.scores, scores, valid & ~jnp.isnan(scores)), extras=new_extras
    )


def contains(buf: LevelBuffer, levels: Any) -> jax.Array:
    """bool[n]: whether each level equals (on every leaf, exactly) a level in a filled slot."""
    _check_level_structure(buf, levels, "contains")
    _batch_size(levels, "contains")
    return jax.vmap(lambda level: jnp.any(_match(buf.levels, level) & buf.filled))(levels)
