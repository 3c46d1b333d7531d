"""Gymnasium MuJoCo adapter with changeable mass and damping (skipped without mujoco)."""

import numpy as np
import pytest

pytest.importorskip("mujoco", reason="MuJoCo tasks need the optional extra openended[mujoco]")
pytest.importorskip("gymnasium")

from openended.envs.mujoco import MujocoDynamicsEnv, run_episodes, walker2d_termination  # noqa: E402


def test_dynamics_scale_relative_to_the_originals_and_persist_across_reset():
    env = MujocoDynamicsEnv("halfcheetah", seed=0)
    m0, d0 = env.original_mass.copy(), env.original_damping.copy()
    assert d0.max() > 0  # HalfCheetah's joints are damped, so a damping scale means something
    env.set_dynamics(1.5, 0.5)
    env.set_dynamics(2.0, 0.25)  # not cumulative
    np.testing.assert_allclose(env.model.body_mass, 2.0 * m0)
    np.testing.assert_allclose(env.model.dof_damping, 0.25 * d0)
    env.reset()
    np.testing.assert_allclose(env.model.body_mass, 2.0 * m0)
    env.set_dynamics(1.0, 1.0)
    np.testing.assert_array_equal(env.model.body_mass, m0)
    with pytest.raises(ValueError, match="mass_scale=0 is invalid"):
        env.set_dynamics(0, 1.0)
    with pytest.raises(ValueError, match="task 'ant' is unknown"):
        MujocoDynamicsEnv("ant")


def test_heavier_cheetah_moves_differently_and_change_mid_episode_is_restored():
    env = MujocoDynamicsEnv("halfcheetah", seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (50, env.act_dim))
    finals = []
    for m in (1.0, 1.0, 2.0):
        env.set_dynamics(m, 1.0)
        env.reset(seed=3)
        for a in actions:
            obs, *_ = env.step(a)
        finals.append(obs)
    np.testing.assert_allclose(finals[0], finals[1])  # deterministic given seed and actions
    assert np.abs(finals[0] - finals[2]).max() > 1e-2
    env.set_dynamics(1.0, 1.0)
    pol = lambda o: np.zeros(env.act_dim)
    r = run_episodes(env, pol, episodes=1, horizon=20, change=(10, 0.5, 0.5))
    assert r.shape == (1, 20)
    assert (env.mass_scale, env.damping_scale) == (1.0, 1.0)


def test_walker2d_model_termination_matches_the_env_rule():
    obs = np.zeros((4, 17), np.float32)
    nxt = obs.copy()
    nxt[:, 0] = [1.25, 0.5, 1.25, 2.5]  # height
    nxt[:, 1] = [0.0, 0.0, 1.5, 0.0]  # torso angle
    np.testing.assert_array_equal(np.asarray(walker2d_termination(obs, None, nxt)), [0, 1, 1, 1])
    env = MujocoDynamicsEnv("walker2d", seed=0)
    assert env.obs_dim == 17 and env.act_dim == 6


def test_rp1_host_collector_on_mujoco_is_seeded_bounded_and_stops_at_termination():
    import jax
    import jax.numpy as jnp

    from openended.envs.mujoco import termination_fn
    from openended.worldmodels.collect import make_host_collector
    from openended.worldmodels.rp1 import RP1Config, make_policy

    env = MujocoDynamicsEnv("walker2d", seed=0)
    net = make_policy(env.act_dim, RP1Config(policy_hidden=(8,)))
    params = net.init(
        jax.random.key(0), net.initial_hidden(1), jnp.zeros((1, 1, env.obs_dim)), None
    )
    collect, uniform = make_host_collector(env, net, env.act_dim, horizon=1000)
    data = uniform(jax.random.key(1), 400)
    assert data["obs"].shape == (400, 17) and data["action"].shape == (400, 6)
    a = data["action"]
    assert a.min() >= -1 and a.max() <= 1
    # uniform on [-1, 1]: mean 0, variance 1/3 (400 x 6 draws, loose bounds)
    assert abs(a.mean()) < 0.05 and abs(a.var() - 1 / 3) < 0.03
    # random actions topple the walker long before 1000 steps: several episodes, each ending
    # in exactly one terminal step, consistent with the model-side rule
    ends = np.flatnonzero(data["terminal"])
    assert len(ends) >= 2
    term = np.asarray(termination_fn("walker2d")(None, None, data["next_obs"]))
    np.testing.assert_array_equal(term, data["terminal"])
    ep1 = collect(jax.random.key(5), params)
    ep2 = collect(jax.random.key(5), params)
    np.testing.assert_array_equal(ep1["obs"], ep2["obs"])  # same key, same episode
    assert ep1["terminal"][-1] and not ep1["terminal"][:-1].any()
    noisy = collect(jax.random.key(5), params, noise=0.5)
    assert np.abs(noisy["action"][0] - ep1["action"][0]).max() > 1e-3
    det = collect(jax.random.key(5), params, deterministic=True)
    det2 = collect(jax.random.key(6), params, deterministic=True)
    # deterministic actions depend on the state only: same start seed differs, same first action
    # given the same observation
    mean0 = np.asarray(net.apply(params, net.initial_hidden(1), det["obs"][None, :1], None)[1][0])
    np.testing.assert_allclose(det["action"][0], np.clip(mean0[0, 0], -1, 1), atol=1e-6)
    assert det2["obs"].shape[1] == 17
    with pytest.raises(ValueError, match="task 'ant' is unknown"):
        termination_fn("ant")


@pytest.mark.slow  # ~45 s; RP1's loop and resume run by default on the pendulum
def test_rp1_runs_on_halfcheetah_and_resumes(tmp_path):
    from openended.rl.ppo import PPOConfig
    from openended.worldmodels.ensemble import EnsembleConfig
    from openended.worldmodels.rp1 import RP1Config, run_rp1

    cfg = RP1Config(
        method="rp1",
        total_steps=90,
        init_samples=30,
        max_samples=30,
        alpha=1.0 + 1e-9,  # stop after the first episode of every round
        model_horizon=5,
        model_envs=4,
        min_policy_updates=1,
        max_policy_updates=1,
        val_envs=2,
        policy_hidden=(8,),
        eval_episodes=1,
        ppo=PPOConfig(lr=3e-4, epochs=1, minibatches=1),
        ensemble=EnsembleConfig(num_members=2, num_elites=2, hidden=(8,), max_epochs=2),
    )
    env = MujocoDynamicsEnv("halfcheetah", seed=0)
    quiet = lambda s: None
    with pytest.raises(ValueError, match="needs episode_steps"):
        run_rp1(cfg, env, None, log=quiet)
    out = run_rp1(cfg, env, None, run_dir=tmp_path, log=quiet, episode_steps=15, max_seconds=0)
    assert not out["finished"] and len(out["rounds"]) == 1  # max_seconds stops after a round
    out = run_rp1(cfg, env, None, run_dir=tmp_path, log=quiet, episode_steps=15)
    assert out["finished"]
    assert [r["new_samples"] for r in out["rounds"]] == [15, 15, 15, 15]
    assert [r["real_steps"] for r in out["rounds"]] == [45, 60, 75, 90]
    secs = [r["seconds"] for r in out["rounds"]]
    assert secs == sorted(secs)  # compute time accumulates across the resume
    from openended import runs

    saved = runs.load_checkpoint(runs.latest_checkpoint(tmp_path))[2]["data"]
    assert saved["obs"].shape == (90, 17) and saved["action"].shape == (90, 6)
    assert np.abs(saved["action"]).max() <= 1


def test_velocity_state_lets_the_reward_be_read_off_the_state():
    # HalfCheetah-v5: reward = x_velocity - 0.1 |a_raw|^2, with a_raw the action in the task's
    # bounds ([-1, 1] already); with the velocity state appended the reward is a function of
    # (next state, action) alone, the point of appendix D.1's augmentation
    env = MujocoDynamicsEnv("halfcheetah", seed=0, velocity_state=True)
    assert env.obs_dim == 18
    obs = env.reset(seed=1)
    assert obs.shape == (18,)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-1, 1, env.act_dim)
        obs, r, *_ = env.step(a)
        assert r == pytest.approx(obs[-1] - 0.1 * np.sum(a**2), abs=1e-5)
    # the root's instantaneous velocity (obs[8]) is not that quantity, so it adds information
    assert abs(obs[8] - obs[-1]) > 1e-4


def test_hopper_runs_without_termination_as_rp1_appendix_d1_says():
    from openended.envs.mujoco import termination_fn

    rng = np.random.default_rng(0)
    env = MujocoDynamicsEnv("hopper", seed=0, velocity_state=True)
    assert (env.obs_dim, env.act_dim) == (12, 3) and termination_fn("hopper") is None
    env.reset()
    heights, ended = [], False
    for _ in range(300):
        obs, _, term, _ = env.step(rng.uniform(-1, 1, 3))
        heights.append(obs[0])
        ended |= term
    # random torques topple it (gymnasium's healthy height is > 0.7), and the episode goes on
    assert min(heights) < 0.7 and not ended
    strict = MujocoDynamicsEnv("hopper", seed=0, terminate_when_unhealthy=True)
    strict.reset()
    steps, term = 0, False
    while not term and steps < 300:
        obs, _, term, _ = strict.step(rng.uniform(-1, 1, 3))
        steps += 1
    assert term and steps < 300
    assert obs[0] <= 0.7 or abs(obs[1]) >= 0.2 or np.abs(obs[1:]).max() >= 100


def test_batched_grid_evaluation_equals_the_cell_by_cell_one():
    """Every cell stepped together (one policy call per step for the grid, as the recipe's
    zero-shot test runs) gives the same episodes as one cell at a time: same seeds, same
    Algorithm 12 context (k = 2 here, so the estimate acts within the 6 steps), same returns;
    and a second call with new parameters reuses its compiled step. Short episodes and a large
    ridge: the batched and the single policy call round differently in the last bit, and over
    tens of steps HalfCheetah's contacts and an early, ill-conditioned context fit amplify that
    (at 40 steps, k = 5, ridge 1e-3: up to 30% of a return under the suite's XLA flags)."""
    import jax

    from openended.rl.sac import SACConfig, sac_init
    from openended.worldmodels import mujoco_eval as me
    from openended.worldmodels.ensemble import EnsembleConfig, ensemble_template
    from openended.worldmodels.evaluate import ContextConfig

    env = MujocoDynamicsEnv("halfcheetah")
    od, ad = env.obs_dim, env.act_dim
    model = ensemble_template(od, ad, EnsembleConfig(num_members=2, num_elites=2, hidden=(8,)))
    ctx = ContextConfig(min_steps=2, ridge=1.0)
    ms, ds = (0.5, 1.5), (0.75, 1.25)
    cells = [MujocoDynamicsEnv("halfcheetah") for _ in range(4)]
    apply_fn = None  # one policy function (a bound method compares its module by identity)
    for k in range(2):
        actor = sac_init(jax.random.key(k), 2 * od, ad, SACConfig(hidden=(16,))).actor
        apply_fn = apply_fn or actor.apply_fn
        actor = actor.replace(apply_fn=apply_fn)
        agent = me.make_agent(actor.params, actor.apply_fn, model, ctx)
        one = me.evaluate_mujoco_grid(env, agent, ms, ds, 2, 6, seed=3)
        together = me.evaluate_mujoco_grid_batched(
            cells, actor.params, actor.apply_fn, model, ctx, ms, ds, 2, 6, seed=3
        )
        np.testing.assert_allclose(together, one, rtol=1e-5)
        assert len(np.unique(np.round(one, 6))) == 4  # the cells differ
        if k == 0:
            compiled = me._act_cells._cache_size()
    assert me._act_cells._cache_size() == compiled
    assert all((c.mass_scale, c.damping_scale) == (1.0, 1.0) for c in cells)  # restored
