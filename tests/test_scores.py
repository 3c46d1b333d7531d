"""Level scores against plain-numpy references: GAE, positive value loss, MaxMC, true regret."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.ued import scores as sc

T, N = 9, 3
GAMMA, LAM = 0.9, 0.8


def rollout(seed: int = 0):
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(T, N)).astype(np.float32)
    values = rng.normal(size=(T, N)).astype(np.float32)
    last_value = rng.normal(size=N).astype(np.float32)
    dones = np.zeros((T, N), bool)
    dones[2, 0] = dones[6, 0] = True  # three episodes, the last one unfinished
    dones[T - 1, 1] = True  # one episode ending exactly at the rollout's end
    # column 2: no episode ends
    return rewards, values, dones, last_value


def gae_reference(rewards, values, dones, last_value, gamma, lam):
    adv = np.zeros_like(values, dtype=np.float64)
    next_adv = np.zeros(values.shape[1])
    for t in reversed(range(values.shape[0])):
        next_v = last_value if t == values.shape[0] - 1 else values[t + 1]
        nd = 1.0 - dones[t]
        delta = rewards[t] + gamma * next_v * nd - values[t]
        next_adv = delta + gamma * lam * nd * next_adv
        adv[t] = next_adv
    return adv, adv + values


gae_jit = jax.jit(sc.gae)


def test_gae_matches_numpy_loop_with_dones_mid_rollout():
    r, v, d, lv = rollout()
    adv, targets = gae_jit(r, v, d, lv, GAMMA, LAM)
    ref_adv, ref_targets = gae_reference(r, v, d, lv, GAMMA, LAM)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(targets, ref_targets, rtol=1e-5, atol=1e-5)
    # No bootstrapping across an episode end: A at a done step is just r - V.
    np.testing.assert_allclose(adv[2, 0], r[2, 0] - v[2, 0], rtol=1e-6)
    np.testing.assert_allclose(adv[T - 1, 1], r[T - 1, 1] - v[T - 1, 1], rtol=1e-6)
    # The unfinished last episode bootstraps from last_value.
    np.testing.assert_allclose(adv[T - 1, 2], r[T - 1, 2] + GAMMA * lv[2] - v[T - 1, 2], 1e-5)


def test_scores_module_uses_the_shared_gae():
    from openended.rl.gae import gae

    assert sc.gae is gae


def test_positive_value_loss_is_eq_4_1():
    r, v, d, lv = rollout(1)
    d = np.zeros_like(d)  # one episode per column, as eq. 4.1 is written
    adv, _ = gae_jit(r, v, d, lv, GAMMA, LAM)
    # Eq. 4.1 directly: (1/T) sum_t max(sum_{k>=t} (gamma lambda)^(k-t) delta_k, 0).
    next_v = np.concatenate([v[1:], lv[None]], axis=0)
    delta = r + GAMMA * next_v - v
    expected = np.zeros(N)
    for t in range(T):
        disc = (GAMMA * LAM) ** np.arange(T - t)
        expected += np.maximum((disc[:, None] * delta[t:]).sum(axis=0), 0)
    expected /= T
    np.testing.assert_allclose(sc.positive_value_loss(adv, d), expected, rtol=1e-5)


def episode_segments(dones_col):
    """Lists of time indices per episode, the trailing unfinished one included."""
    segs, cur = [], []
    for t, done in enumerate(dones_col):
        cur.append(t)
        if done:
            segs.append(cur)
            cur = []
    if cur:
        segs.append(cur)
    return segs


def test_positive_value_loss_and_max_mc_against_numpy():
    r, v, d, lv = rollout(2)
    adv = np.asarray(gae_jit(r, v, d, lv, GAMMA, LAM)[0])
    pos = np.maximum(adv, 0)
    np.testing.assert_allclose(sc.positive_value_loss(adv, d), pos.mean(0), rtol=1e-6)
    per_ep = [np.mean([pos[s, n].mean() for s in episode_segments(d[:, n])]) for n in range(N)]
    np.testing.assert_allclose(sc.positive_value_loss(adv, d, per_episode=True), per_ep, 1e-5)
    assert np.all(np.asarray(sc.positive_value_loss(adv, d)) >= 0)

    max_return = np.array([1.0, 0.5, -0.2], np.float32)
    gap = max_return[None] - v
    np.testing.assert_allclose(sc.max_mc(v, max_return), gap.mean(0), rtol=1e-5)
    per_ep = [np.mean([gap[s, n].mean() for s in episode_segments(d[:, n])]) for n in range(N)]
    np.testing.assert_allclose(sc.max_mc(v, max_return, d, per_episode=True), per_ep, rtol=1e-5)
    with pytest.raises(ValueError, match="needs dones"):
        sc.max_mc(v, max_return, per_episode=True)


def test_episode_returns_and_true_regret():
    r, _, d, _ = rollout(3)
    total, count, best = sc.episode_returns(r, d)
    # Column 0: episodes [0..2], [3..6] complete, [7..8] unfinished; column 1: all 9 steps;
    # column 2: none complete.
    ep = [r[0:3, 0].sum(), r[3:7, 0].sum()]
    np.testing.assert_allclose(total, [sum(ep), r[:, 1].sum(), 0.0], rtol=1e-5)
    np.testing.assert_array_equal(count, [2, 1, 0])
    assert count.dtype == jnp.int32
    np.testing.assert_allclose(best[:2], [max(ep), r[:, 1].sum()], rtol=1e-5)
    assert best[2] == -np.inf
    mean = sc.mean_episode_return(r, d)
    np.testing.assert_allclose(mean, [sum(ep) / 2, r[:, 1].sum(), 0.0], rtol=1e-5)
    optimal = np.array([0.9, 0.8, 0.7], np.float32)
    np.testing.assert_allclose(sc.true_regret(optimal, mean), optimal - np.asarray(mean), 1e-6)


def test_score_levels_dispatch():
    r, v, d, lv = rollout(4)
    adv, _ = gae_jit(r, v, d, lv, GAMMA, LAM)
    np.testing.assert_allclose(
        sc.score_levels("pvl", advantages=adv), sc.positive_value_loss(adv, d), rtol=1e-6
    )
    running = jnp.array([0.3, -5.0, 2.0])
    seen = sc.episode_returns(r, d)[2]
    np.testing.assert_allclose(
        sc.score_levels("maxmc", values=v, max_return=running, rewards=r, dones=d),
        sc.max_mc(v, jnp.maximum(running, seen)),
        rtol=1e-6,
    )
    optimal = jnp.array([1.0, 1.0, 1.0])
    np.testing.assert_allclose(
        sc.score_levels("regret", optimal_return=optimal, rewards=r, dones=d),
        optimal - sc.mean_episode_return(r, d),
        rtol=1e-6,
    )
    # Jittable with the method as a static argument.
    f = jax.jit(lambda a: sc.score_levels("pvl", advantages=a))
    np.testing.assert_allclose(f(adv), sc.positive_value_loss(adv), rtol=1e-6)
    with pytest.raises(ValueError, match="one of.*pvl.*got 'value_loss'"):
        sc.score_levels("value_loss", advantages=adv)
    with pytest.raises(ValueError, match="needs values"):
        sc.score_levels("maxmc", max_return=running)
    with pytest.raises(ValueError, match="needs mean_return, or rewards and dones"):
        sc.score_levels("regret", optimal_return=optimal)
