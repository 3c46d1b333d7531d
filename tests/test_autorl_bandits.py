"""DepRound and TV.EXP3.M (thesis Algorithm 13)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _exp3_oracle import exp3_update_loop
from openended.autorl import bandits as bd

DRAWS = 20_000


def _marginals(p, seed=0):
    masks = jax.jit(jax.vmap(bd.depround, (0, None)))(
        jax.random.split(jax.random.key(seed), DRAWS), jnp.asarray(p)
    )
    return np.asarray(masks)


@pytest.mark.parametrize(
    "p",
    [
        [0.9, 0.5, 0.3, 0.2, 0.1],  # public versions give [0.65, 0.48, ...] (docs/peers.md)
        [0.25, 0.25, 0.25, 0.25],
        [1.0, 0.6, 0.4, 0.0, 0.5, 0.5],
        [0.999, 0.001, 0.7, 0.3],
    ],
)
def test_depround_exact_marginals_and_k_distinct(p):
    p = np.asarray(p)
    k = bd.check_marginals(p)
    masks = _marginals(p)
    assert np.all(masks.sum(1) == k)  # always exactly k distinct arms
    freq = masks.mean(0)
    tol = 4.5 * np.sqrt(p * (1 - p) / DRAWS) + 1e-9
    assert np.all(np.abs(freq - p) <= tol), (freq, p)
    assert np.all(masks[:, p == 0] == 0) and np.all(masks[:, p == 1] == 1)


def test_depround_rejects_bad_input():
    with pytest.raises(ValueError, match="integer"):
        bd.check_marginals([0.5, 0.2])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        bd.check_marginals([1.5, 0.5])


def _bandit_run(means_fn, rounds, plays=1, seed=0):
    cfg = bd.Exp3Config(num_arms=5, plays=plays, horizon=rounds).validate()
    st = bd.exp3_init(cfg)

    @jax.jit
    def step(st, key):
        k_sel, k_rew = jax.random.split(key)
        played, p, s0 = bd.exp3_select(k_sel, st, cfg)
        gains = jax.random.bernoulli(k_rew, means_fn(st.t)).astype(jnp.float32)
        return bd.exp3_update(st, cfg, played, gains, p, s0), played

    st, played = jax.lax.scan(step, st, jax.random.split(jax.random.key(seed), rounds))
    return st, np.asarray(played)


def test_exp3_concentrates_and_moves_after_a_change_point():
    good = jnp.asarray([0.1, 0.2, 0.1, 0.2, 0.9])
    moved = jnp.asarray([0.9, 0.2, 0.1, 0.2, 0.1])
    rounds = 1600

    def means(t):
        return jnp.where(t < rounds // 2, good, moved)

    _, played = _bandit_run(means, rounds)
    assert np.all(played.sum(1) == 1)
    before = played[rounds // 2 - 200 : rounds // 2].mean(0)
    after = played[-200:].mean(0)
    assert before.argmax() == 4 and before[4] > 0.6
    assert after.argmax() == 0 and after[0] > 0.6


def test_exp3_multiple_plays_picks_the_best_pair():
    means = jnp.asarray([0.1, 0.85, 0.2, 0.8, 0.15])
    _, played = _bandit_run(lambda t: means, 800, plays=2, seed=1)
    assert np.all(played.sum(1) == 2)
    late = played[-200:].mean(0)
    assert set(np.argsort(-late)[:2]) == {1, 3} and late[1] + late[3] > 1.4


def test_cap_is_temporary_and_probabilities_are_valid():
    cfg = bd.Exp3Config(num_arms=4, plays=2, horizon=50).validate()
    w = jnp.asarray([0.85, 0.1, 0.03, 0.02])
    st = bd.Exp3State(weights=w, t=jnp.asarray(0))
    p, s0 = bd.exp3_probabilities(st, cfg)
    assert np.asarray(s0).tolist() == [True, False, False, False]
    np.testing.assert_allclose(float(p.sum()), 2.0, rtol=1e-5)
    assert float(p[0]) == pytest.approx(1.0, abs=1e-5) and np.all(np.asarray(p) <= 1 + 1e-6)
    # The cap solves nu / eta = sum_{w >= nu} nu + sum_{w < nu} w.
    capped, _ = bd.capped_weights(w, cfg.eta)
    nu = float(capped[0])
    assert nu / cfg.eta == pytest.approx(nu + 0.15, rel=1e-5)
    # Update without gains: the stored weight of the capped arm is *not* nu (Algorithm 13
    # step 6 only adds the share term), so the arm keeps its lead.
    new = bd.exp3_update(st, cfg, jnp.zeros(4, bool), jnp.zeros(4), p, s0)
    share = np.e * cfg.alpha / 4 * 1.0
    expected = (np.asarray(w) + share) / (1.0 + 4 * share)
    np.testing.assert_allclose(np.asarray(new.weights), expected, rtol=1e-5)
    assert float(new.weights[0]) > nu


def test_exp3_gain_step_by_hand():
    # C = 4, k = 2, T = 50 from uniform weights: no cap, p_c = 1/2 for every arm. Arm 1 played
    # with gain 1 gives ghat = 2 and grows by exp(k gamma ghat / C) = exp(gamma); the share term
    # is e alpha / C * sum w = e / 200 for every arm; then the weights are normalised.
    cfg = bd.Exp3Config(num_arms=4, plays=2, horizon=50).validate()
    gamma = np.sqrt(4 * np.log(2) / ((np.e - 1) * 2 * 50))
    assert gamma == pytest.approx(0.127027, abs=1e-6) and cfg.gamma == pytest.approx(gamma)
    st = bd.exp3_init(cfg)
    p, s0 = bd.exp3_probabilities(st, cfg)
    np.testing.assert_allclose(np.asarray(p), 0.5, rtol=1e-6)
    assert not np.asarray(s0).any()
    played = jnp.asarray([False, True, False, False])
    new = bd.exp3_update(st, cfg, played, jnp.asarray([0.7, 1.0, 0.7, 0.7]), p, s0)
    num = np.array([0.25, 0.25 * np.exp(gamma), 0.25, 0.25]) + np.e / 200
    np.testing.assert_allclose(np.asarray(new.weights), num / num.sum(), rtol=1e-5)
    np.testing.assert_allclose(
        np.asarray(new.weights), [0.242221, 0.273337, 0.242221, 0.242221], atol=2e-6
    )
    assert int(new.t) == 1


def test_exp3_update_matches_a_loop_with_a_capped_arm_played():
    # The capped arm (S0) keeps its weight even when played with a gain; the others grow.
    cfg = bd.Exp3Config(num_arms=4, plays=2, horizon=50).validate()
    w = np.array([0.85, 0.1, 0.03, 0.02])
    st = bd.Exp3State(weights=jnp.asarray(w), t=jnp.asarray(3))
    p, s0 = bd.exp3_probabilities(st, cfg)
    assert np.asarray(s0).tolist() == [True, False, False, False]
    played = np.array([True, True, False, True])
    gains = np.array([1.0, 0.5, 0.9, 1.7])  # 0.9 unplayed: ignored; 1.7 clipped to 1
    new = bd.exp3_update(st, cfg, jnp.asarray(played), jnp.asarray(gains), p, s0)
    want = exp3_update_loop(w, 4, 2, 50, played, gains, np.asarray(p), np.asarray(s0))
    np.testing.assert_allclose(np.asarray(new.weights), want, rtol=1e-5)
    assert int(new.t) == 4


def test_exp3_config_validation():
    with pytest.raises(ValueError, match="plays"):
        bd.Exp3Config(num_arms=3, plays=3, horizon=10).validate()
    with pytest.raises(ValueError, match="2 arms"):
        bd.Exp3Config(num_arms=1, plays=1, horizon=10).validate()


def test_exp3_feedback_counts_only_the_arms_given_to_explorers():
    # k = 2 arms drawn, one explorer: only its arm is played, with probability p_c * 1/2.
    # (The unused arm used to be recorded as played with gain 0, and p_c used unscaled.)
    from openended.autorl.schedulers import Scheduler, SchedulerConfig
    from openended.autorl.space import SearchSpace

    sp = SearchSpace.from_dict({"lr": (0.0, 1.0), "opt": ["a", "b", "c"]})
    sch = Scheduler(sp, SchedulerConfig(method="pb2-mix", population=8, num_rounds=10))
    cfg = sch.exp3_cfg
    assert (cfg.num_arms, cfg.plays) == (3, 2)
    st = bd.exp3_init(cfg)
    p, s0 = bd.exp3_probabilities(st, cfg)
    drawn = np.array([True, False, True])
    y = np.linspace(0.0, 1.0, 8)
    pend = {"played": drawn, "p": np.asarray(p), "s0": np.asarray(s0), "assign": [(5, 2)]}
    got = sch._exp3_feedback(st, pend, y)
    gains = np.zeros(3, np.float32)
    gains[2] = (y[5] - y.min()) / (y.max() - y.min())
    w0, p, s0 = np.asarray(st.weights), np.asarray(p), np.asarray(s0)
    want = exp3_update_loop(w0, 3, 2, cfg.horizon, [False, False, True], gains, p / 2, s0)
    np.testing.assert_allclose(np.asarray(got.weights), want, rtol=1e-5)
    assert int(got.t) == 1
    # With both drawn arms given out, both are played with probability p_c.
    pend["assign"] = [(5, 2), (6, 0)]
    got = sch._exp3_feedback(st, pend, y)
    gains[0] = (y[6] - y.min()) / (y.max() - y.min())
    want = exp3_update_loop(w0, 3, 2, cfg.horizon, drawn, gains, p, s0)
    np.testing.assert_allclose(np.asarray(got.weights), want, rtol=1e-5)
