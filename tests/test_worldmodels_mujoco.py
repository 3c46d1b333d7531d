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
