"""The learned editor of ACCEL's ablation (thesis table B.4): a policy that edits a level.

An edit episode has ``num_edits`` steps. At each step the editor sees the whole level (obstacle,
goal and agent planes) and the time step, and picks one cell; the obstacle there (a wall in a
maze, lava in a lava grid) is toggled. The agent's and the goal's cells are never touched, so
every edited level is valid. The curriculum pays the editor the child's score (positive value
loss by default) on the last step and trains it with PPO, as PAIRED's teacher is trained.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from openended.checks import check_integers

OBSTACLE = {"maze": "wall_map", "lava": "lava_map"}


@struct.dataclass
class EditState:
    level: Any
    time: jax.Array


@struct.dataclass
class EditObs:
    image: jax.Array  # f32[H, W, 3]: obstacle, goal, agent
    aux: jax.Array  # f32[num_edits]: one-hot time step


class ToggleEditor:
    """Environment of the learned editor, with the rollout interface of :mod:`openended.rl.ppo`
    (``reset_to_level`` takes the parent level; the params argument is unused)."""

    def __init__(self, domain: str, height: int, width: int, num_edits: int):
        if domain not in OBSTACLE:
            raise ValueError(f"domain={domain!r} is invalid: allowed {' | '.join(OBSTACLE)}")
        check_integers((("num_edits", num_edits),), 1)
        self.field = OBSTACLE[domain]
        self.height, self.width, self.num_edits = height, width, num_edits
        self.num_actions = height * width

    def reset_to_level(self, key: jax.Array, level: Any, params: Any) -> tuple[EditObs, EditState]:
        del key
        state = EditState(level=level, time=jnp.zeros((), jnp.int32))
        return self.get_obs(state, params), state

    def step(
        self, key: jax.Array, state: EditState, action: jax.Array, params: Any
    ) -> tuple[EditObs, EditState, jax.Array, jax.Array, dict]:
        del key
        lvl, w = state.level, self.width
        cell = jnp.asarray(action, jnp.int32)
        pos = jnp.stack([cell // w, cell % w])
        protected = jnp.all(pos == lvl.agent_pos) | jnp.all(pos == lvl.goal_pos)
        if self.field == "lava_map":
            protected = protected | lvl.wall_map.reshape(-1)[cell]
        grid = getattr(lvl, self.field).reshape(-1)
        grid = grid.at[cell].set(jnp.where(protected, grid[cell], ~grid[cell]))
        lvl = lvl.replace(**{self.field: grid.reshape(self.height, self.width)})
        state = EditState(level=lvl, time=state.time + 1)
        done = state.time >= self.num_edits
        zero = jnp.zeros((), jnp.float32)
        return self.get_obs(state, params), state, zero, done, {"solved": jnp.zeros((), bool)}

    def get_obs(self, state: EditState, params: Any) -> EditObs:
        lvl = state.level
        rows = jnp.arange(self.height)[:, None]
        cols = jnp.arange(self.width)[None, :]

        def plane(p: jax.Array) -> jax.Array:
            return (rows == p[0]) & (cols == p[1])

        image = jnp.stack(
            [getattr(lvl, self.field), plane(lvl.goal_pos), plane(lvl.agent_pos)], -1
        ).astype(jnp.float32)
        t = jax.nn.one_hot(jnp.minimum(state.time, self.num_edits - 1), self.num_edits)
        return EditObs(image=image, aux=t)
