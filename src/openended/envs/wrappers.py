"""Environment wrappers shared by every curriculum."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ReplayState:
    env_state: Any
    level: Any


def _select(pred: jax.Array, on_true: Any, on_false: Any) -> Any:
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


class AutoReplay:
    """Restart an episode on the *same* level when it ends.

    A curriculum scores the level it sampled from every step of a rollout, so a rollout that
    auto-reset to a fresh random level would score the wrong level (minimax before 0.2.0 did).
    """

    def __init__(self, env: Any):
        self.env = env

    @property
    def num_actions(self) -> int:
        return self.env.num_actions

    def reset_to_level(self, key: jax.Array, level: Any, params: Any) -> tuple[Any, ReplayState]:
        obs, state = self.env.reset_to_level(key, level, params)
        return obs, ReplayState(env_state=state, level=level)

    def step(
        self, key: jax.Array, state: ReplayState, action: jax.Array, params: Any
    ) -> tuple[Any, ReplayState, jax.Array, jax.Array, dict]:
        k_step, k_reset = jax.random.split(key)
        obs, env_state, reward, done, info = self.env.step(k_step, state.env_state, action, params)
        obs_re, state_re = self.env.reset_to_level(k_reset, state.level, params)
        obs = _select(done, obs_re, obs)
        env_state = _select(done, state_re, env_state)
        return obs, state.replace(env_state=env_state), reward, done, info
