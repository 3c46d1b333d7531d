"""JAX Pendulum (against gymnasium), SAC on a bandit, offline datasets (format and collection)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.envs.pendulum import Pendulum, PendulumState, make_params, scaled_params
from openended.worldmodels.data import (
    FIELDS,
    CollectConfig,
    DatasetError,
    collect_all,
    load_dataset,
    save_dataset,
)


def test_pendulum_matches_gymnasium_at_zero_damping():
    gym = pytest.importorskip("gymnasium")
    genv = gym.make("Pendulum-v1").unwrapped
    genv.reset(seed=0)
    env = Pendulum()
    params = make_params(damping=0.0)
    step = jax.jit(lambda s, a: env.step(jax.random.key(0), s, a, params))
    rng = np.random.default_rng(0)
    th, thdot = 2.5, -0.3
    genv.state = np.array([th, thdot])
    state = PendulumState(jnp.float32(th), jnp.float32(thdot), jnp.int32(0))
    for _ in range(60):
        a = rng.uniform(-1, 1)
        g_obs, g_rew, *_ = genv.step(np.array([2.0 * a]))  # gym takes the torque itself
        obs, state, rew, done, _ = step(state, jnp.array([a]))
        np.testing.assert_allclose(np.asarray(obs), g_obs, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(float(rew), g_rew, rtol=1e-4, atol=1e-4)
    assert not bool(done)


def test_pendulum_physics_parameters_act_as_physics():
    env = Pendulum()
    state = PendulumState(jnp.float32(0.5), jnp.float32(2.0), jnp.int32(0))
    key = jax.random.key(0)
    base = make_params()
    # heavier rod: the same torque accelerates it less
    d_light = env.step(key, state, jnp.array([1.0]), base)[1].theta_dot - 2.0
    d_heavy = (
        env.step(key, state, jnp.array([1.0]), scaled_params(base, 2.0, 1.0))[1].theta_dot - 2.0
    )
    # hand: thdot' = thdot + (3g/2l sin th + 3/(m l^2) (u - b thdot)) dt
    hand = lambda m, b: (15 * np.sin(0.5) + 3 / m * (2.0 - b * 2.0)) * 0.05
    np.testing.assert_allclose(float(d_light), hand(1.0, 0.05), rtol=1e-5)
    np.testing.assert_allclose(float(d_heavy), hand(2.0, 0.05), rtol=1e-5)
    d_damped = env.step(key, state, jnp.array([0.0]), scaled_params(base, 1.0, 10.0))[1].theta_dot
    np.testing.assert_allclose(float(d_damped) - 2.0, hand(1.0, 0.5) - 3 * 2.0 * 0.05, rtol=1e-5)
    # time-out after max_steps
    p = make_params(max_steps=3)
    _, s = env.reset(key, p)
    for _ in range(3):
        _, s, _, done, info = env.step(key, s, jnp.array([0.0]), p)
    assert bool(done) and not bool(info["terminal"])


def test_pendulum_rejects_bad_parameters():
    with pytest.raises(ValueError, match=r"mass=-1.0 is invalid: must be finite and > 0"):
        make_params(mass=-1.0)
    with pytest.raises(ValueError, match=r"length=nan"):
        make_params(length=float("nan"))
    with pytest.raises(ValueError, match="'heavy' is not a number"):
        make_params(mass="heavy")
    with pytest.raises(ValueError, match="mass_scale=0"):
        scaled_params(make_params(), 0, 1.0)


def test_sac_learns_a_one_step_continuous_bandit():
    from openended.rl.sac import SACConfig, sac_act, sac_init, sac_update

    cfg = SACConfig(hidden=(32, 32), batch_size=128, init_alpha=0.05, auto_alpha=False)
    state = sac_init(jax.random.key(0), 2, 1, cfg)
    target = 0.5

    @jax.jit
    def train(state, key):
        def body(s, k):
            k_o, k_a, k_u = jax.random.split(k, 3)
            obs = jax.random.normal(k_o, (128, 2))
            act = jax.random.uniform(k_a, (128, 1), minval=-1, maxval=1)
            batch = {
                "obs": obs,
                "action": act,
                "reward": -jnp.square(act[:, 0] - target),
                "next_obs": obs,
                "done": jnp.ones(128, bool),  # one-step episodes: Q(s, a) = r
            }
            return sac_update(k_u, s, batch, cfg)

        return jax.lax.scan(body, state, jax.random.split(key, 4000))

    obs = jax.random.normal(jax.random.key(9), (64, 2))
    before = sac_act(state.actor.params, state.actor.apply_fn, obs, jax.random.key(1), True)
    state, metrics = train(state, jax.random.key(2))
    after = sac_act(state.actor.params, state.actor.apply_fn, obs, jax.random.key(1), True)
    err_before = float(jnp.abs(before - target).mean())
    err_after = float(jnp.abs(after - target).mean())
    assert err_after < 0.1 < err_before, (err_before, err_after)
    assert np.isfinite(np.asarray(metrics["sac/critic_loss"])).all()
    assert int(state.steps) == 4000


def _tiny(n=20, od=3, ad=1, seed=0):
    rng = np.random.default_rng(seed)
    f = lambda *s: rng.normal(size=s).astype(np.float32)
    data = {
        "obs": f(n, od),
        "action": f(n, ad),
        "reward": f(n),
        "next_obs": f(n, od),
        "terminal": np.zeros(n, bool),
        "timeout": rng.uniform(size=n) < 0.1,
    }
    meta = {
        "env": "pendulum",
        "kind": "random",
        "seed": seed,
        "dynamics": {"mass": 1.0},
        "policy": "uniform",
    }
    return data, meta


def test_dataset_round_trip(tmp_path):
    data, meta = _tiny()
    path = save_dataset(tmp_path / "d.npz", data, meta)
    back, m = load_dataset(path)
    for k in FIELDS:
        np.testing.assert_array_equal(back[k], data[k])
        assert back[k].dtype == data[k].dtype
    assert m["env"] == "pendulum" and m["dynamics"] == {"mass": 1.0}
    assert m["size"] == 20 and m["obs_dim"] == 3 and m["act_dim"] == 1


def test_bad_dataset_files_get_clear_errors(tmp_path):
    data, meta = _tiny()
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nope.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="not a readable .npz"):
        load_dataset(tmp_path / "junk.npz")

    def write(name, arrays, metadata):
        p = tmp_path / name
        np.savez(p, **arrays, metadata=np.asarray(json.dumps(metadata)))
        return p

    missing = {k: v for k, v in data.items() if k != "reward"}
    with pytest.raises(DatasetError, match=r"lacks the fields \['reward'\]"):
        load_dataset(write("m.npz", missing, meta))
    short = {**data, "next_obs": data["next_obs"][:-1]}
    with pytest.raises(DatasetError, match=r"next_obs has shape \(19, 3\), expected \(20, 3\)"):
        load_dataset(write("s.npz", short, {**meta, "obs_dim": 3, "act_dim": 1}))
    nan = {**data, "reward": data["reward"].copy()}
    nan["reward"][4] = np.nan
    with pytest.raises(DatasetError, match="reward holds 1 NaN"):
        load_dataset(write("n.npz", nan, {**meta, "obs_dim": 3, "act_dim": 1}))
    with pytest.raises(DatasetError, match="metadata lacks 'obs_dim'"):
        load_dataset(write("k.npz", data, meta))
    ints = {**data, "terminal": data["terminal"].astype(np.int64)}
    with pytest.raises(DatasetError, match="terminal has dtype int64, expected bool"):
        load_dataset(write("i.npz", ints, {**meta, "obs_dim": 3, "act_dim": 1}))
    with pytest.raises(DatasetError, match="action has shape"):
        save_dataset(tmp_path / "x.npz", {**data, "action": data["action"][:, 0]}, meta)


def test_collect_builds_every_kind_from_one_sac_run():
    from openended.rl.sac import SACConfig

    env = Pendulum()
    params = make_params(max_steps=50)
    cfg = CollectConfig(
        size=200,
        total_steps=800,
        num_envs=4,
        random_steps=200,
        snapshot_every=200,
        eval_episodes=2,
        sac=SACConfig(hidden=(16, 16), batch_size=32),
    )
    out, info = collect_all(jax.random.key(0), env, params, cfg, log=lambda s: None)
    assert set(out) == {"random", "medium", "mixed", "medium-expert"}
    for kind in ("random", "medium", "medium-expert"):
        d = out[kind]
        assert d["obs"].shape == (200, 3) and d["action"].shape == (200, 1)
        # consecutive steps of one episode chain: next_obs[t] == obs[t + 1] unless it timed out
        chained = ~d["timeout"][:-1]
        np.testing.assert_allclose(d["next_obs"][:-1][chained], d["obs"][1:][chained], atol=1e-6)
        assert np.abs(d["action"]).max() <= 1.0
    # four parallel episodes of 50 steps each end 4 times in 200 steps
    assert int(out["random"]["timeout"].sum()) == 4
    assert int(out["medium-expert"]["timeout"].sum()) == 8  # 4 truncated segments per half
    mixed = out["mixed"]
    assert len(mixed["obs"]) == info["medium_env_steps"]  # the replay buffer at that snapshot
    assert info["medium_return"] >= info["medium_threshold"]
