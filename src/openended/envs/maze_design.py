"""The teacher's environment of PAIRED and the minimax adversary: build a maze cell by cell.

An episode is one level design of ``num_walls + 2`` steps. At every step the teacher sees the
whole level so far (wall, goal and agent planes), the time step (one-hot) and a noise vector
drawn at the start of the design (so that one policy can propose many levels), and picks one
cell of the ``H x W`` interior:

- ``placement="first"`` (PAIRED's original procedure, dcd): the first step puts the goal on the
  cell, the second the agent, then every step adds a wall. A wall on the goal's or the agent's
  cell, or on a wall, is a no-op, so a design has *at most* ``num_walls`` walls.
- ``placement="last"`` (thesis appendix B.3.2): walls first, then the goal, then the agent, each
  clearing a wall on its cell.

The agent is never put on the goal: a choice of the goal's cell takes the next cell in row-major
order instead. The agent's direction is drawn at reset. The episode pays no reward itself; the
curriculum writes the teacher's return (regret, or minus the student's return) onto the last
step after the students have played the level.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp
from flax import struct

from openended.envs.maze import MazeLevel

PLACEMENTS = ("first", "last")


@struct.dataclass
class DesignParams:
    height: int = struct.field(pytree_node=False, default=13)
    width: int = struct.field(pytree_node=False, default=13)
    num_walls: int = struct.field(pytree_node=False, default=60)
    placement: str = struct.field(pytree_node=False, default="first")

    @property
    def num_steps(self) -> int:
        return self.num_walls + 2


@struct.dataclass
class DesignState:
    wall_map: jax.Array  # bool[H, W]
    goal_pos: jax.Array  # int32[2]
    agent_pos: jax.Array  # int32[2]
    agent_dir: jax.Array  # int32[]
    time: jax.Array  # int32[]: steps taken
    noise: jax.Array  # f32[Z]


@struct.dataclass
class DesignObs:
    image: jax.Array  # f32[H, W, 3]: wall, goal, agent (goal/agent planes empty until placed)
    aux: jax.Array  # f32[T + Z]: one-hot time step, then the noise


def check_design_params(
    height: int, width: int, num_walls: int, placement: Literal["first", "last"] | str
) -> DesignParams:
    if height < 2 or width < 2:
        raise ValueError(f"design grid {height}x{width} is invalid: need at least 2x2")
    if not 0 <= num_walls <= height * width - 2:
        raise ValueError(
            f"num_walls={num_walls} is invalid: allowed 0..{height * width - 2} "
            f"for a {height}x{width} maze"
        )
    if placement not in PLACEMENTS:
        raise ValueError(f"placement={placement!r} is invalid: allowed {' | '.join(PLACEMENTS)}")
    return DesignParams(height=height, width=width, num_walls=num_walls, placement=placement)


class MazeDesign:
    """Stateless design environment with the rollout interface of :mod:`openended.rl.ppo`.

    ``reset_to_level`` takes the design's noise vector in place of a level.
    """

    def __init__(self, params: DesignParams):
        self.params = params
        self.num_actions = params.height * params.width

    def reset_to_level(
        self, key: jax.Array, noise: jax.Array, params: DesignParams
    ) -> tuple[DesignObs, DesignState]:
        h, w = params.height, params.width
        state = DesignState(
            wall_map=jnp.zeros((h, w), bool),
            # Off-grid until placed, so the planes show nothing and no wall is blocked by them.
            goal_pos=jnp.full((2,), -1, jnp.int32),
            agent_pos=jnp.full((2,), -1, jnp.int32),
            agent_dir=jax.random.randint(key, (), 0, 4, dtype=jnp.int32),
            time=jnp.zeros((), jnp.int32),
            noise=jnp.asarray(noise, jnp.float32),
        )
        return self.get_obs(state, params), state

    def step(
        self, key: jax.Array, state: DesignState, action: jax.Array, params: DesignParams
    ) -> tuple[DesignObs, DesignState, jax.Array, jax.Array, dict]:
        del key
        h, w, n = params.height, params.width, params.num_walls
        cell = jnp.asarray(action, jnp.int32)
        pos = jnp.stack([cell // w, cell % w]).astype(jnp.int32)
        t = state.time
        if params.placement == "first":
            goal_step, agent_step = t == 0, t == 1
        else:
            goal_step, agent_step = t == n, t == n + 1
        wall_step = ~goal_step & ~agent_step
        on_goal = jnp.all(pos == state.goal_pos)
        on_agent = jnp.all(pos == state.agent_pos)
        # The agent never shares the goal's cell: take the next cell instead.
        agent_cell = jnp.where(on_goal, (cell + 1) % (h * w), cell)
        agent_pos = jnp.stack([agent_cell // w, agent_cell % w]).astype(jnp.int32)
        flat = state.wall_map.reshape(-1)
        add_wall = wall_step & ~on_goal & ~on_agent
        flat = jnp.where(add_wall, flat.at[cell].set(True), flat)
        flat = jnp.where(goal_step, flat.at[cell].set(False), flat)
        flat = jnp.where(agent_step, flat.at[agent_cell].set(False), flat)
        state = state.replace(
            wall_map=flat.reshape(h, w),
            goal_pos=jnp.where(goal_step, pos, state.goal_pos),
            agent_pos=jnp.where(agent_step, agent_pos, state.agent_pos),
            time=t + 1,
        )
        done = state.time >= params.num_steps
        reward = jnp.zeros((), jnp.float32)
        return self.get_obs(state, params), state, reward, done, {"solved": jnp.zeros((), bool)}

    def get_obs(self, state: DesignState, params: DesignParams) -> DesignObs:
        h, w = params.height, params.width
        rows, cols = jnp.arange(h)[:, None], jnp.arange(w)[None, :]

        def plane(p: jax.Array) -> jax.Array:
            return (rows == p[0]) & (cols == p[1])

        image = jnp.stack(
            [state.wall_map, plane(state.goal_pos), plane(state.agent_pos)], -1
        ).astype(jnp.float32)
        time = jax.nn.one_hot(jnp.minimum(state.time, params.num_steps - 1), params.num_steps)
        return DesignObs(image=image, aux=jnp.concatenate([time, state.noise]))


def design_to_level(state: DesignState) -> MazeLevel:
    """The finished level of a (batched) design state."""
    return MazeLevel(
        wall_map=state.wall_map,
        goal_pos=state.goal_pos,
        agent_pos=state.agent_pos,
        agent_dir=state.agent_dir,
    )
