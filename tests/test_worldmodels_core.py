"""Ensemble dynamics, MOPO penalty, augmentations (eqs. 6.10-6.12), online context estimate."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.worldmodels.augment import augment, sample_z, with_context
from openended.worldmodels.context import context_init, context_update, estimate_context
from openended.worldmodels.ensemble import (
    EnsembleConfig,
    Prediction,
    disagreement,
    model_rmse,
    mopo_penalty,
    predict,
    train_ensemble,
)

NOISE = 0.05


def _known_system(n, rng, lo=-1.0, hi=1.0, noise=0.0):
    obs = rng.uniform(lo, hi, (n, 2)).astype(np.float32)
    act = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    delta = np.stack([0.3 * np.sin(2 * obs[:, 0]) + 0.2 * act[:, 0], -0.1 * obs[:, 1]], -1)
    reward = obs[:, 0] ** 2 - act[:, 0] + noise * rng.normal(size=n)
    delta = delta + noise * rng.normal(size=delta.shape)
    return obs, act, reward.astype(np.float32), (obs + delta).astype(np.float32)


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(0)
    data = _known_system(2000, rng, noise=NOISE)
    cfg = EnsembleConfig(num_members=5, num_elites=3, hidden=(64, 64), max_epochs=60, patience=8)
    model, info = train_ensemble(jax.random.key(0), *data, cfg)
    return model, info, cfg


def test_ensemble_fits_a_known_function(fitted):
    model, info, cfg = fitted
    test = _known_system(500, np.random.default_rng(1))
    # targets have std ~0.6 (reward) and ~0.2 (delta); a good fit is far below that
    assert model_rmse(model, *test) < 0.03  # noise-free truth; the fit averages the noise out
    assert len(info["elites"]) == cfg.num_elites == len(set(info["elites"]))
    # elites are the members with the lowest held-out error
    assert set(info["elites"]) == set(np.argsort(info["holdout_mse"])[: cfg.num_elites].tolist())
    assert info["num_holdout"] == 400 and info["num_train"] == 1600


def test_grad_step_cap_bounds_a_warm_started_fit(fitted):
    model, info, cfg = fitted
    # 1600 training rows / batch 256 = 6 minibatch steps per epoch (one compiled chunk)
    assert info["grad_steps"] == 6 * info["epochs"] and info["epochs"] > 5
    data = _known_system(2000, np.random.default_rng(3), noise=NOISE)
    test = _known_system(500, np.random.default_rng(1))
    capped = EnsembleConfig(**{**cfg.__dict__, "max_grad_steps": 10})
    warm, winfo = train_ensemble(jax.random.key(1), *data, capped, init=model)
    assert winfo["grad_steps"] == 12 and winfo["epochs"] == 2  # checked after whole chunks
    cold, cinfo = train_ensemble(jax.random.key(1), *data, capped)
    assert cinfo["grad_steps"] == 12
    # the warm start keeps the earlier fit; the same 12 steps from scratch are far from it
    assert model_rmse(warm, *test) < 0.03 < 3 * 0.03 < model_rmse(cold, *test)
    with pytest.raises(ValueError, match="max_grad_steps=0"):
        EnsembleConfig(max_grad_steps=0).validate()


def test_a_growing_dataset_refits_without_compiling_within_a_size_bucket(fitted, caplog):
    # RP1 refits on one more episode every round; if the fit compiled anew for each length
    # (it used to: some 70 small programs, most of a round's model fit), a run of hundreds of
    # rounds would spend most of its time in XLA
    import logging

    model, _, cfg = fitted
    rng = np.random.default_rng(4)
    data = _known_system(2100, rng, noise=NOISE)
    small = EnsembleConfig(**{**cfg.__dict__, "max_epochs": 2})
    # 2000 and 2040 rows: 1600 / 1632 train (bucket 2048, 6 batches), 400 / 408 held out (512)
    model, _ = train_ensemble(jax.random.key(5), *[d[:2000] for d in data], small, init=model)
    caplog.set_level(logging.DEBUG)
    with jax.log_compiles(True):
        model, info = train_ensemble(jax.random.key(6), *[d[:2040] for d in data], small, model)
    compiles = [r.getMessage() for r in caplog.records if "Compiling" in r.getMessage()]
    assert info["num_train"] == 1632 and compiles == []


def test_uncertainty_grows_away_from_the_data(fitted):
    model, _, _ = fitted
    rng = np.random.default_rng(2)
    near, a_near, _, _ = _known_system(200, rng)
    p_near = predict(model, jnp.asarray(near), jnp.asarray(a_near))
    u_near = float(disagreement(p_near, model.elites).mean())
    last = u_near
    for lo in (1.5, 2.0, 3.0):  # epistemic disagreement rises steadily with the distance
        far, a_far, _, _ = _known_system(200, rng, lo=lo, hi=lo + 1.0)
        u = float(
            disagreement(predict(model, jnp.asarray(far), jnp.asarray(a_far)), model.elites).mean()
        )
        assert u > last, (lo, u, last)
        last = u
    assert last > 5 * u_near
    # MOPO's penalty is aleatoric: inside the data it matches the noise, whose norm over the three
    # outputs is sqrt(3) * NOISE (it is a max over members, so a little above). Away from the data
    # it does *not* reliably grow (softly clamped log-variances extrapolate downwards); the
    # benchmarks doc discusses this.
    pen = float(mopo_penalty(p_near, model.elites).mean())
    assert np.sqrt(3) * NOISE * 0.8 < pen < np.sqrt(3) * NOISE * 2.5, pen


def test_mopo_penalty_and_disagreement_match_hand_computation():
    rng = np.random.default_rng(3)
    mean = rng.normal(size=(4, 6, 3)).astype(np.float32)
    std = rng.uniform(0.1, 2.0, size=(4, 6, 3)).astype(np.float32)
    pred = Prediction(mean=jnp.asarray(mean), std=jnp.asarray(std))
    members = jnp.asarray([0, 2, 3])
    hand = np.array(
        [
            max(np.sqrt(sum(std[i, b, d] ** 2 for d in range(3))) for i in (0, 2, 3))
            for b in range(6)
        ]
    )
    np.testing.assert_allclose(np.asarray(mopo_penalty(pred, members)), hand, rtol=1e-5)
    mu = mean[[0, 2, 3]]
    hand_dis = np.sqrt(((mu - mu.mean(0)) ** 2).mean(0).sum(-1))
    np.testing.assert_allclose(np.asarray(disagreement(pred, members)), hand_dis, rtol=1e-5)


def test_penalised_reward_in_imagination_is_reward_minus_lambda_u(fitted):
    from openended.rl.sac import SACConfig
    from openended.worldmodels.offline import OfflineConfig, imagine, offline_init

    model, _, _ = fitted
    obs, act, rew, nxt = _known_system(300, np.random.default_rng(4))
    data = {
        "obs": jnp.asarray(obs),
        "action": jnp.asarray(act),
        "reward": jnp.asarray(rew),
        "next_obs": jnp.asarray(nxt),
        "done": jnp.zeros(300, bool),
    }
    kw = dict(horizon=3, rollout_batch=16, sac=SACConfig(hidden=(8,)))
    state = offline_init(jax.random.key(0), 2, 1, OfflineConfig(**kw))
    key = jax.random.key(5)
    plain, _ = imagine(key, state.sac, model, data, OfflineConfig(penalty=0.0, **kw))
    pen, _ = imagine(key, state.sac, model, data, OfflineConfig(penalty=2.5, **kw))
    np.testing.assert_allclose(pen["obs"], plain["obs"])
    p = predict(model, plain["obs"], plain["action"])
    std = np.asarray(p.std)[np.asarray(model.elites)]  # [elites, B, 1 + obs_dim]
    u = np.sqrt((std**2).sum(-1)).max(0)
    np.testing.assert_allclose(plain["reward"] - pen["reward"], 2.5 * u, rtol=1e-4, atol=1e-5)


def test_each_augmentation_is_its_equation():
    rng = np.random.default_rng(6)
    f32 = lambda *shape: rng.normal(size=shape).astype(np.float32)
    s, s2, a, r = f32(5, 4), f32(5, 4), f32(5, 2), f32(5)
    z = np.asarray(sample_z(jax.random.key(0), 5, 4, 0.5, 1.5))
    assert z.shape == (5, 4) and z.min() >= 0.5 and z.max() <= 1.5
    assert len(np.unique(z[:, 0])) == 5  # one context per transition
    batch = {k: jnp.asarray(v) for k, v in dict(obs=s, action=a, reward=r, next_obs=s2).items()}
    expected = {
        "rad": (z * s, z * s2),  # eq. 6.10
        "rans": (s, z * s2),  # eq. 6.11
        "das": (s, s + z * (s2 - s)),  # eq. 6.12
        "none": (s, s2),
    }
    for name, (e_s, e_s2) in expected.items():
        out = augment(name, batch, jnp.asarray(z))
        np.testing.assert_allclose(out["obs"], e_s, rtol=1e-6)
        np.testing.assert_allclose(out["next_obs"], e_s2, rtol=1e-6)
        np.testing.assert_array_equal(out["action"], a)
        np.testing.assert_array_equal(out["reward"], r)
    ctx = with_context(batch, jnp.asarray(z))
    np.testing.assert_allclose(ctx["obs"], np.concatenate([s, z], -1))
    np.testing.assert_allclose(ctx["next_obs"], np.concatenate([s2, z], -1))


def test_online_estimate_recovers_a_known_z_on_a_linear_system():
    rng = np.random.default_rng(7)
    m = rng.normal(scale=0.1, size=(3, 3))
    b = rng.normal(size=(3, 1))
    z_true = np.array([0.8, 1.3, 1.1])
    model_delta = lambda s, a: s @ m.T + a @ b.T  # the world model: the unscaled dynamics

    ctx = context_init(3 + 1, 3)
    s = rng.normal(size=3)
    estimates = []
    for _ in range(60):
        a = rng.uniform(-1, 1, size=1)
        x = jnp.asarray(np.concatenate([s, a]))
        d_hat = jnp.asarray(model_delta(s[None], a[None])[0])
        estimates.append(np.asarray(estimate_context(ctx, x, d_hat, 0.1, 10.0, min_steps=10)))
        s_next = s + z_true * model_delta(s[None], a[None])[0]  # the true (DAS-scaled) system
        ctx = context_update(ctx, x, jnp.asarray(s_next - s))
        s = s_next
    np.testing.assert_array_equal(estimates[5], np.ones(3))  # before k steps: z = 1
    np.testing.assert_allclose(estimates[-1], z_true, rtol=1e-2)
    # clipping to the test range
    clipped = estimate_context(ctx, x, d_hat, 0.93, 1.07, min_steps=10)
    np.testing.assert_allclose(clipped, np.clip(z_true, 0.93, 1.07), rtol=1e-2)


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="num_elites=9"):
        EnsembleConfig(num_members=5, num_elites=9).validate()
    with pytest.raises(ValueError, match="activation='gelu2'"):
        EnsembleConfig(activation="gelu2").validate()
    obs, act, rew, nxt = _known_system(10, np.random.default_rng(0))
    obs[3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        train_ensemble(jax.random.key(0), obs, act, rew, nxt, EnsembleConfig(max_epochs=1))
    from openended.worldmodels.augment import check_augmentation

    with pytest.raises(ValueError, match="'flip' is unknown"):
        check_augmentation("flip", 0.5, 1.5)


def _pendulum_by_hand(theta, theta_dot, u, masses, damping, steps):
    """gymnasium's Pendulum-v1 (l = 1, g = 10, dt = 0.05, speed limit 8) plus pivot damping b,
    in float64; ``masses[t]`` is the mass in force at step t. Returns the per-step rewards."""
    rewards = []
    for t in range(steps):
        angle = (theta + np.pi) % (2 * np.pi) - np.pi
        rewards.append(-(angle**2 + 0.1 * theta_dot**2 + 0.001 * u**2))
        acc = 15.0 * np.sin(theta) + 3.0 / masses[t] * (u - damping[t] * theta_dot)
        theta_dot = np.clip(theta_dot + 0.05 * acc, -8.0, 8.0)
        theta = theta + 0.05 * theta_dot
    return np.array(rewards)


def test_grid_and_change_returns_are_the_pendulums_by_hand():
    # The policy has no network: its action is tanh(0.4) whatever it sees (torque 2 tanh(0.4)),
    # so each cell's return follows from the start states alone. The starts are the evaluator's:
    # one key per cell, one per episode, its first half for the reset.
    from openended.envs.pendulum import Pendulum, make_params
    from openended.worldmodels.evaluate import evaluate_change, evaluate_grid

    env, base = Pendulum(), make_params(max_steps=200)
    apply_fn = lambda p, obs: (jnp.full((obs.shape[0], 1), p), jnp.zeros((obs.shape[0], 1)))  # noqa: E731
    u, horizon, episodes = 2.0 * np.tanh(0.4), 12, 2
    key = jax.random.key(5)

    def starts(k, n):
        out = []
        for kk in jax.random.split(k, n):
            _, st = env.reset(jax.random.split(kk)[0], base)
            out.append((float(st.theta), float(st.theta_dot)))
        return out

    mass, damp = (0.5, 2.0), (0.0, 3.0)
    got = evaluate_grid(key, env, base, mass, damp, episodes, horizon, jnp.float32(0.4), apply_fn)
    cells = [(m, d) for m in mass for d in damp]  # row-major, mass outer
    want = np.zeros(len(cells))
    for i, (k, (m, d)) in enumerate(zip(jax.random.split(key, len(cells)), cells)):
        rets = [
            _pendulum_by_hand(th, thd, u, [m] * horizon, [0.05 * d] * horizon, horizon).sum()
            for th, thd in starts(k, episodes)
        ]
        want[i] = np.mean(rets)
    np.testing.assert_allclose(got, want.reshape(2, 2), rtol=1e-4)
    assert len(np.unique(np.round(want, 3))) == 4  # each scale changes the return

    # The change episodes: mass 1 for the first 5 steps, then 3 (damping 0.05 throughout).
    heavy = base.replace(mass=3.0)
    ep = evaluate_change(key, env, base, heavy, 5, horizon, episodes, jnp.float32(0.4), apply_fn)
    masses = [1.0] * 5 + [3.0] * (horizon - 5)
    for e, (th, thd) in enumerate(starts(key, episodes)):
        hand = _pendulum_by_hand(th, thd, u, masses, [0.05] * horizon, horizon)
        np.testing.assert_allclose(np.asarray(ep.rewards[e]), hand, rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(ep.contexts), 1.0)  # no context: MOPO's ones


def test_grid_and_change_evaluations_compile_once_across_calls():
    # A loop evaluates every round with new keys and new parameters of the same shapes; the
    # policy function runs in Python only while a program is traced, so its call count says
    # whether the second call compiled again.
    from openended.envs.pendulum import Pendulum, make_params
    from openended.worldmodels.evaluate import evaluate_change, evaluate_grid

    env, base = Pendulum(), make_params(max_steps=200)
    traced = []

    def apply_fn(p, obs):
        traced.append(1)
        return jnp.full((obs.shape[0], 1), p), jnp.zeros((obs.shape[0], 1))

    grids = []
    for i, u in enumerate((0.4, -0.7)):
        grids.append(
            evaluate_grid(
                jax.random.key(i), env, base, (0.5, 2.0), (1.0,), 2, 8, jnp.float32(u), apply_fn
            )
        )
        if i == 0:
            first = len(traced)
    assert first > 0 and len(traced) == first  # traced (and compiled) on the first call only
    assert not np.allclose(grids[0], grids[1])  # the second call did use its own arguments
    heavy = base.replace(mass=3.0)
    for i, at in enumerate((3, 5)):
        evaluate_change(jax.random.key(i), env, base, heavy, at, 8, 2, jnp.float32(0.4), apply_fn)
        if i == 0:
            first = len(traced)
    assert len(traced) == first


# -- learning checks: MOPO, AugWM and RP1's policy optimisation on the known system -------------
# Learning on the pendulum takes minutes (docs/benchmarks.md), so these run where beating a
# random policy is a few seconds' work yet can fail: the known system above, whose ensemble the
# module fixture has fitted. Its reward x0^2 - a pays for a = -1 (and, through the dynamics,
# for pushing x0 away from 0); a uniform random policy's return is the expected x0^2 alone.


def _true_return(act, seed: int = 1, n: int = 256, horizon: int = 5) -> float:
    """Mean real return of ``act(obs) -> action [n, 1]`` over ``horizon`` steps of the known
    system (float64, noise-free), from uniform start states."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(-1, 1, (n, 2))
    ret = np.zeros(n)
    for _ in range(horizon):
        a = np.clip(np.asarray(act(jnp.asarray(s, jnp.float32), rng), np.float64), -1, 1)[:, 0]
        ret += s[:, 0] ** 2 - a
        s = s + np.stack([0.3 * np.sin(2 * s[:, 0]) + 0.2 * a, -0.1 * s[:, 1]], -1)
    return float(ret.mean())


def _random_return() -> float:
    return _true_return(lambda s, rng: rng.uniform(-1, 1, (s.shape[0], 1)))


@pytest.mark.parametrize("augmentation", ["none", "das"])  # MOPO, AugWM
def test_offline_policies_beat_a_random_one(fitted, augmentation):
    from openended.rl.sac import SACConfig, sac_act
    from openended.worldmodels.offline import (
        OfflineConfig,
        make_epoch_fn,
        offline_init,
        policy_input,
    )

    model, _, _ = fitted
    obs, act, rew, nxt = _known_system(2000, np.random.default_rng(0), noise=NOISE)  # its data
    data = {
        "obs": jnp.asarray(obs),
        "action": jnp.asarray(act),
        "reward": jnp.asarray(rew),
        "next_obs": jnp.asarray(nxt),
        "done": jnp.zeros(len(obs), bool),
    }
    sac = SACConfig(hidden=(8,), batch_size=32, actor_lr=3e-3, critic_lr=3e-3)
    cfg = OfflineConfig(
        augmentation=augmentation, horizon=3, rollout_batch=16, updates_per_epoch=25, sac=sac
    )
    state = offline_init(jax.random.key(0), 2, 1, cfg)
    epoch = make_epoch_fn(cfg)
    for _ in range(30):
        state, _ = epoch(state, model, data)
    actor = state.sac.actor

    def policy(s, rng):  # the mean action; AugWM's at z = 1, its training context's centre
        return sac_act(
            actor.params, actor.apply_fn, policy_input(s, None, cfg), jax.random.key(0), True
        )

    random, learned = _random_return(), _true_return(policy)
    # measured: random 5.1; MOPO 8.8, AugWM 8.5
    assert learned > random + 2.0, (random, learned)


def test_rp1_model_ppo_beats_a_random_policy(fitted):
    from flax.training.train_state import TrainState

    from openended.rl.ppo import make_optimizer
    from openended.worldmodels.rp1 import RP1Config, data_bounds, make_model_ppo, make_policy

    model, _, _ = fitted
    obs, _, rew, nxt = _known_system(2000, np.random.default_rng(0), noise=NOISE)
    ppo = dataclasses.replace(RP1Config().ppo, lr=3e-3, epochs=2, minibatches=1)
    cfg = RP1Config(
        model_horizon=5, model_envs=16, min_policy_updates=4, max_policy_updates=4,
        val_envs=8, policy_hidden=(8,), ppo=ppo,
    )  # fmt: skip
    net = make_policy(1, cfg)
    params = net.init(jax.random.key(0), net.initial_hidden(1), jnp.zeros((1, 1, 2)), None)
    state = TrainState.create(apply_fn=net.apply, params=params, tx=make_optimizer(ppo))
    train = make_model_ppo(net, cfg, None)
    bounds = data_bounds({"obs": obs, "next_obs": nxt, "reward": rew}, cfg.state_margin)
    for r in range(10):  # rounds of RP1's inner loop, on the task reward (lambda = 0)
        state, _ = train(jax.random.key(r), state, model, jnp.asarray(obs), bounds, 0.0)

    def policy(s, rng):
        _, (mean, _), _ = net.apply(state.params, net.initial_hidden(s.shape[0]), s[None], None)
        return mean[0]

    random, learned = _random_return(), _true_return(policy)
    assert learned > random + 2.0, (random, learned)  # measured: random 5.1, RP1 9.1
