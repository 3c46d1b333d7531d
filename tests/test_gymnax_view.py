"""The gymnax view of our jittable domains (envs/gymnax_view.py): gymnax's own ``LogWrapper`` and
``FlattenObservationWrapper`` run over maze, lava and MiniGrid FourRooms, and the view's episodes
are exactly ``reset_to_level`` + ``step`` on the same levels and keys."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnax.environments import environment, spaces
from gymnax.wrappers.purerl import FlattenObservationWrapper, LogWrapper

from openended.envs.gymnax_view import GymnaxView, gymnax_view
from openended.ued.config import TrainConfig, UEDConfig

STEPS = 96
# Small levels and short horizons, so random actions finish several episodes in STEPS steps.
SMALL = TrainConfig(maze_size=7, max_episode_steps=24, ued=UEDConfig(max_walls=12))
DOMAINS = ["maze", "lava", "minigrid-fourrooms"]  # FourRooms: the official 19x19, 100 steps


def _rollout(env, params, key):
    """Random actions through ``env`` (a wrapped view); per step the key, action and outputs."""
    n = env.action_space(params).n
    k_reset, k_run = jax.random.split(key)
    obs0, state = env.reset(k_reset, params)

    def body(state, k):
        k_act, k_step = jax.random.split(k)
        action = jax.random.randint(k_act, (), 0, n)
        obs, state, reward, done, _ = env.step(k_step, state, action, params)
        return state, (k_step, action, obs, reward, done, state.returned_episode_returns)

    _, out = jax.lax.scan(body, state, jax.random.split(k_run, STEPS))
    return k_reset, obs0, out


@pytest.mark.parametrize("name", DOMAINS)
def test_log_and_flatten_wrappers_replay_reset_to_level_and_step(name):
    view = gymnax_view(name, cfg=SMALL)
    assert isinstance(view, environment.Environment)
    env = FlattenObservationWrapper(LogWrapper(view))
    params = env.default_params
    if name.startswith("minigrid"):  # 30 steps instead of 100, so random play ends episodes
        params = params.replace(max_steps=30)
    space = env.observation_space(params)
    assert isinstance(space, spaces.Box) and len(space.shape) == 1
    k_reset, obs0, (keys, actions, obs, rewards, dones, logged) = jax.jit(
        lambda k: _rollout(env, params, k)
    )(jax.random.PRNGKey(7))
    assert obs0.shape == space.shape and obs.shape == (STEPS, *space.shape)
    dones = np.asarray(dones)
    assert dones.sum() >= 2, f"{name}: too few episodes ended to test the auto-reset"

    # The same episodes, independently: levels from domain.sample with the documented keys,
    # reset_to_level and step of the domain's own environment, and Python's episode bookkeeping.
    dom, p = view.domain, params

    def reset(key):
        k_level, k_env = jax.random.split(key)
        level = jax.tree.map(lambda x: x[0], dom.sample(k_level, 1))
        return dom.env.reset_to_level(k_env, level, p)

    reset, step = jax.jit(reset), jax.jit(lambda k, s, a: dom.env.step(k, s, a, p))
    flat = jax.jit(
        lambda o: jnp.concatenate([jnp.ravel(x).astype(jnp.float32) for x in jax.tree.leaves(o)])
    )
    o, s = reset(k_reset)
    np.testing.assert_array_equal(np.asarray(flat(o)), np.asarray(obs0))
    ret, returns = 0.0, []
    for t in range(STEPS):
        k_step, k_next = jax.random.split(keys[t])
        o, s, r, d, info = step(k_step, s, actions[t])
        assert float(r) == float(rewards[t]) and bool(d) == dones[t], (name, t)
        ret += float(r)
        if bool(d):
            returns.append(ret)
            ret = 0.0
            o, s = reset(k_next)
        np.testing.assert_array_equal(np.asarray(flat(o)), np.asarray(obs[t]), err_msg=f"{t}")
    # LogWrapper's returned_episode_returns at each episode end equal the independent sums.
    np.testing.assert_allclose(np.asarray(logged)[dones], returns, rtol=1e-6)


def test_structured_observations_and_refusals():
    view = gymnax_view("maze", flat=False, cfg=SMALL)
    space = view.observation_space(view.default_params)
    assert isinstance(space, spaces.Dict) and space.spaces["image"].shape == (5, 5, 3)
    obs, state = LogWrapper(view).reset(jax.random.PRNGKey(0), view.default_params)
    assert obs.image.shape == (5, 5, 3) and view.action_space().n == view.domain.num_actions
    with pytest.raises(ValueError, match="env='nowhere' is invalid"):
        gymnax_view("nowhere")
    with pytest.raises(ValueError, match="flat=1 is invalid: allowed True | False"):
        GymnaxView(view.domain, flat=1)
    with pytest.raises(ValueError, match="cfg is only for a domain given by name"):
        gymnax_view(view.domain, cfg=SMALL)
    with pytest.raises(ValueError, match="cfg=3 is invalid: allowed None or a TrainConfig"):
        gymnax_view("maze", cfg=3)
