"""RP1 as thesis chapter 6 specifies it: the reward-embedding information term (eq. 6.3), the
same-unit feedback of eq. D.1, Algorithm 9's stopping rule, and bounded imagined rollouts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.worldmodels.ensemble import (
    EnsembleConfig,
    EnsembleModel,
    Normalizer,
    init_ensemble,
    model_rmse,
    train_ensemble,
)
from openended.worldmodels.rp1 import (
    Bounds,
    RP1Config,
    _collect_round,
    data_bounds,
    ew_update,
    make_imagine,
    make_policy,
    normalised_feedback,
)

OD, AD, M = 3, 2, 4


def _hand_ensemble(seed: int, out_shift: float = 0.0) -> EnsembleModel:
    """Four 1-hidden-layer ReLU members with random weights and non-trivial normalisers."""
    rng = np.random.default_rng(seed)
    cfg = EnsembleConfig(num_members=M, num_elites=M, hidden=(6,), activation="relu")
    _, params = init_ensemble(jax.random.key(seed), OD, AD, cfg)
    params = jax.tree.map(lambda p: jnp.asarray(rng.normal(size=p.shape), jnp.float32), params)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return EnsembleModel(
        params=params,
        in_norm=Normalizer(f32(rng.normal(size=OD + AD)), f32(rng.uniform(0.5, 2, OD + AD))),
        out_norm=Normalizer(
            f32(rng.normal(size=1 + OD) + out_shift), f32(rng.uniform(0.5, 2, 1 + OD))
        ),
        elites=jnp.arange(M, dtype=jnp.int32),
        holdout_mse=jnp.zeros(M),
        obs_dim=OD,
        act_dim=AD,
        hidden=(6,),
        activation="relu",
    )


def _sharp(model: EnsembleModel) -> EnsembleModel:
    """The same members with their log-variance bounds pinned at -40: noise-free samples."""
    p = model.params["params"]
    pinned = {**p, "max_logvar": jnp.full_like(p["max_logvar"], -40.0)}
    pinned["min_logvar"] = jnp.full_like(p["min_logvar"], -40.0)
    return model.replace(params={**model.params, "params": pinned})


def _numpy_reward_means(model: EnsembleModel, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
    """Every member's predicted mean reward, by hand: ``[members, batch]``."""
    p = jax.tree.map(np.asarray, model.params)["params"]
    x = (np.concatenate([obs, act], -1) - np.asarray(model.in_norm.mean)) / np.asarray(
        model.in_norm.std
    )
    out = []
    for i in range(M):
        h = np.maximum(x @ p["Dense_0"]["kernel"][i] + p["Dense_0"]["bias"][i], 0)
        y = h @ p["Dense_1"]["kernel"][i] + p["Dense_1"]["bias"][i]
        mean = y[:, : 1 + OD] * np.asarray(model.out_norm.std) + np.asarray(model.out_norm.mean)
        out.append(mean[:, 0])
    return np.stack(out)


CFG = RP1Config(model_horizon=6, model_envs=5, policy_hidden=(8,), state_margin=0.0)


NET = make_policy(AD, CFG)
IMAGINE = jax.jit(make_imagine(NET, CFG, None), static_argnums=6)  # one compile for the file


def _imagine(model, bounds, lam, seed=0):
    params = NET.init(jax.random.key(1), NET.initial_hidden(1), jnp.zeros((1, 1, OD)), None)
    starts = jnp.asarray(np.random.default_rng(seed).normal(size=(7, OD)), jnp.float32)
    return IMAGINE(jax.random.key(seed), params, model, starts, bounds, lam, CFG.model_envs)


WIDE = Bounds(jnp.full(OD, -1e9), jnp.full(OD, 1e9), jnp.asarray(-1e9), jnp.asarray(1e9))


def test_exploration_term_is_the_ensembles_variance_of_the_predicted_reward():
    model = _hand_ensemble(0)
    im = _imagine(model, WIDE, jnp.float32(1.0))
    obs = np.asarray(im.traj.obs).reshape(-1, OD)
    act = np.clip(np.asarray(im.traj.action).reshape(-1, AD), -1, 1)
    hand = _numpy_reward_means(model, obs, act).var(0)  # population variance over members
    assert hand.min() > 1e-3  # the members do disagree
    # lambda = 1: the per-step objective is that variance, and nothing else
    np.testing.assert_allclose(np.asarray(im.traj.reward).ravel(), hand, rtol=2e-4, atol=1e-6)
    # summed over each imagined trajectory (no episode ends in 6 steps with no bounds)
    assert not np.asarray(im.traj.done)[:-1].any()
    np.testing.assert_allclose(
        np.asarray(im.traj.reward).sum(0), hand.reshape(6, 5).sum(0), rtol=2e-4
    )
    # lambda = 0.25 mixes it with the task reward: (1 - lambda) r_hat + lambda Var. With the
    # members' log-variance pinned near -40 the sampled reward is, to ~1e-8, the mean of the
    # member each row drew (TS-1), so the task reward too can be checked by hand: it must be one
    # of the members' means, and the mix must use it and the hand variance.
    sharp = _sharp(model)
    mixed = _imagine(sharp, WIDE, jnp.float32(0.25))
    obs = np.asarray(mixed.traj.obs).reshape(-1, OD)
    act = np.clip(np.asarray(mixed.traj.action).reshape(-1, AD), -1, 1)
    means = _numpy_reward_means(sharp, obs, act)  # [members, steps]
    task = np.asarray(mixed.task_reward).ravel()
    gap = np.abs(means - task).min(0)
    assert gap.max() < 1e-4 * (1 + np.abs(task).max()), gap.max()
    which = np.abs(means - task).argmin(0)
    assert len(set(which.tolist())) > 1  # rows draw different members
    var = means.var(0)
    np.testing.assert_allclose(
        np.asarray(mixed.traj.reward).ravel(), 0.75 * task + 0.25 * var, rtol=2e-4, atol=1e-5
    )


def test_feedback_is_unchanged_when_every_model_error_is_ten_times_larger():
    # the same data with states and rewards in units ten times smaller: the fitted ensembles
    # are the same function up to the scale (inputs and targets are normalised), so every
    # model error, on new data and on the held-out split alike, is ten times larger
    rng = np.random.default_rng(0)
    n = 300
    obs = rng.normal(size=(n, OD)).astype(np.float32)
    act = rng.uniform(-1, 1, (n, AD)).astype(np.float32)
    nxt = obs + 0.3 * np.tanh(obs @ rng.normal(size=(OD, OD)) + act @ rng.normal(size=(AD, OD)))
    nxt = (nxt + 0.05 * rng.normal(size=nxt.shape)).astype(np.float32)
    rew = (np.sin(obs[:, 0]) + act[:, 0]).astype(np.float32)
    cfg = EnsembleConfig(num_members=2, num_elites=2, hidden=(16,), max_epochs=3)
    fits = []
    for c in (1.0, 10.0):
        model, info = train_ensemble(
            jax.random.key(0), c * obs[:200], act[:200], c * rew[:200], c * nxt[:200], cfg
        )
        gs = [
            model_rmse(model, c * obs[a:b], act[a:b], c * rew[a:b], c * nxt[a:b])
            for a, b in ((200, 225), (225, 250), (250, 275), (275, 300))
        ]
        fits.append((gs, info["holdout_rmse"], info["holdout_mse"]))
    (g1, l1, mse1), (g10, l10, mse10) = fits
    np.testing.assert_allclose(g10, 10 * np.asarray(g1), rtol=1e-3)
    assert l10 == pytest.approx(10 * l1, rel=1e-3)
    logits, p = np.array([0.1, -0.2, 0.3]), 0.3
    f1 = normalised_feedback(g1[:3], g1[3], l1)
    f10 = normalised_feedback(g10[:3], g10[3], l10)
    assert f10 == pytest.approx(f1, rel=1e-3)
    assert abs(f1) > 1e-3
    np.testing.assert_allclose(ew_update(logits, 1, f10, p, 0.1), ew_update(logits, 1, f1, p, 0.1))
    # the previous divisor, the held-out MSE of *normalised* targets, does not scale with the
    # errors, so that feedback was 10x larger in the larger units
    np.testing.assert_allclose(mse10, mse1, rtol=1e-3)
    with pytest.raises(ValueError, match="l_val=0.0 is invalid"):
        normalised_feedback([1.0], 1.0, 0.0)


def _gaussian_collect(basis: np.ndarray, steps: int, od: int, seed: int):
    """A fake collector: each episode is ``steps`` draws of ``z @ basis.T`` (z ~ N(0, I))."""

    def collect(key, policy_params, noise=0.0, deterministic=False):
        rng = np.random.default_rng([seed, int(jax.random.randint(key, (), 0, 2**30))])
        x = rng.normal(size=(steps, basis.shape[1])) @ basis.T
        o = x[:, :od].astype(np.float32)
        return {
            "obs": o,
            "action": x[:, od:].astype(np.float32),
            "reward": np.zeros(steps, np.float32),
            "next_obs": o,
            "terminal": np.zeros(steps, bool),
        }

    return collect


@pytest.mark.parametrize("rank, expect_stop", [(3, True), (None, False)])
def test_early_stopping_fires_on_low_rank_data_and_not_on_full_rank_noise(rank, expect_stop):
    # (s, a) in R^120 (117 + 3); episodes of 10 steps, at most 8 episodes per round
    d, od, steps, budget = 120, 117, 10, 80
    rng = np.random.default_rng(0)
    if rank is None:
        basis = np.eye(d)  # isotropic, full rank: every episode lies mostly outside the span
    else:
        basis = np.linalg.qr(rng.normal(size=(d, rank)))[0] * [3.0, 2.0, 1.0]
    collect = _gaussian_collect(basis, steps, od, seed=rank or 0)
    data = collect(jax.random.key(99), None)
    cfg = RP1Config()  # the thesis' alpha = 0.0005 and our default delta
    new, residuals, stopped = _collect_round(
        jax.random.key(0), collect, None, 0.0, data, budget, cfg
    )
    if expect_stop:
        # the 3-D subspace is spanned by the first episode: the next one is explained by it
        assert stopped and len(residuals) <= 2 and len(new["obs"]) <= 2 * steps
        assert residuals[-1] < cfg.alpha
    else:
        # each new episode is new: the residual stays far above alpha, the full budget is used
        assert not stopped and len(new["obs"]) == budget
        assert min(residuals) > 100 * cfg.alpha


def test_imagined_states_stay_inside_the_datas_range():
    model = _hand_ensemble(1, out_shift=5.0)  # every member predicts a large state change
    rng = np.random.default_rng(2)
    obs = rng.normal(size=(50, OD)).astype(np.float32)
    data = {"obs": obs, "next_obs": obs + 0.1, "reward": rng.normal(size=50)}
    bounds = data_bounds(data, margin=0.1)
    lo = np.minimum(obs, obs + 0.1).min(0)
    hi = np.maximum(obs, obs + 0.1).max(0)
    np.testing.assert_allclose(bounds.obs_lo, lo - 0.1 * (hi - lo), rtol=1e-6)
    unbounded = _imagine(model, WIDE, jnp.float32(0.0))
    assert np.abs(np.asarray(unbounded.next_obs)).max() > 10 * np.abs(hi).max()  # diverges
    im = _imagine(model, bounds, jnp.float32(0.0))
    for states in (np.asarray(im.traj.obs), np.asarray(im.next_obs)):
        assert (states >= np.asarray(bounds.obs_lo) - 1e-6).all()
        assert (states <= np.asarray(bounds.obs_hi) + 1e-6).all()
    r = np.asarray(im.task_reward)
    assert r.min() >= float(bounds.reward_lo) - 1e-6 and r.max() <= float(bounds.reward_hi) + 1e-6
    # leaving the range ends the imagined episode; the next step starts from a real state
    left = np.asarray(im.left_bounds)
    assert left.any()
    np.testing.assert_array_equal(np.asarray(im.traj.done)[left], True)
    np.testing.assert_array_equal(np.asarray(im.traj.start)[1:][left[:-1]], True)


def test_figure_6_1_statistic_pools_one_step_improvements_per_lambda(tmp_path):
    from scipy import stats

    from openended.worldmodels.plots import plot_lambda_improvement
    from openended.worldmodels.rp1 import lambda_improvement

    run = lambda lams, rets: [
        {"lambda": x, "eval_return": r} for x, r in zip(lams, rets, strict=True)
    ]
    runs = [run([0, 1, 0, 1], [5, 9, 7, 8]), run([1, 1, 0.5], [0, 4, 1])]
    out = lambda_improvement(runs, (0.0, 0.5, 1.0))
    # after lambda 1: 9-5, 8-7, 4-0; after 0: 7-9; after 0.5: 1-4 (first rounds have no step)
    up = [4.0, 1.0, 4.0]
    assert out[1.0]["n"] == 3 and out[1.0]["mean"] == pytest.approx(3.0)
    assert out[1.0]["t"] == pytest.approx(stats.ttest_1samp(up, 0).statistic)
    assert out[0.0]["n"] == 1 and out[0.0]["mean"] == -2.0 and np.isnan(out[0.0]["t"])
    assert out[0.5]["mean"] == -3.0
    png = plot_lambda_improvement(tmp_path / "fig61.png", out)
    assert png.stat().st_size > 1000


def test_lambda_shares_count_each_runs_choices_and_reject_foreign_lambdas(tmp_path):
    from openended.worldmodels.plots import plot_lambda_shares
    from openended.worldmodels.rp1 import lambda_shares

    grid = (0.0, 0.5, 1.0)
    out = lambda_shares({"rp1_s0": [0, 1, 1, 1], "rp1_s1": [0.5, 0.5]}, grid)
    np.testing.assert_allclose(out["rp1_s0"], [0.25, 0.0, 0.75])
    np.testing.assert_allclose(out["rp1_s1"], [0.0, 1.0, 0.0])
    with pytest.raises(ValueError, match=r"lambda=0\.25.*grid"):
        lambda_shares({"rp1_s2": [0.0, 0.25]}, grid)
    with pytest.raises(ValueError, match="no rounds"):
        lambda_shares({"rp1_s3": []}, grid)
    png = plot_lambda_shares(tmp_path / "shares.png", out, grid)
    assert png.stat().st_size > 1000
