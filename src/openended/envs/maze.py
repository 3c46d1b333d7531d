"""The partially observable maze of the UED literature, as a functional JAX environment.

A level (the thesis' UPOMDP parameters) is a pytree: a wall map of the interior, the goal, and
the agent's start position and direction. Everything outside the interior is wall. The agent sees
a ``view_size x view_size`` window in front of it (agent at the bottom centre, looking up the
image) and its direction; it can turn left, turn right, or move forward. Reaching the goal at step
``t`` (0-based) pays ``1 - 0.9 * (t + 1) / max_steps`` and ends the episode; otherwise the episode
times out after ``max_steps`` steps with reward 0.

Positions are ``(row, col)``; directions are 0 east, 1 south, 2 west, 3 north (MiniGrid order),
written ``> v < ^`` in the level text format.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

# (drow, dcol) for east, south, west, north.
DIR_TO_VEC = np.array([[0, 1], [1, 0], [0, -1], [-1, 0]], dtype=np.int32)
DIR_CHARS = ">v<^"
ACTION_LEFT, ACTION_RIGHT, ACTION_FORWARD = 0, 1, 2
NUM_ACTIONS = 3
# Observation channels.
CH_WALL, CH_GOAL, CH_FREE = 0, 1, 2
NUM_CHANNELS = 3


@struct.dataclass
class MazeLevel:
    wall_map: jax.Array  # bool[H, W]: the interior; outside it is wall
    goal_pos: jax.Array  # int32[2]: (row, col)
    agent_pos: jax.Array  # int32[2]: (row, col)
    agent_dir: jax.Array  # int32[]: 0 east, 1 south, 2 west, 3 north

    @property
    def height(self) -> int:
        return self.wall_map.shape[-2]

    @property
    def width(self) -> int:
        return self.wall_map.shape[-1]


@struct.dataclass
class MazeParams:
    max_steps: int = struct.field(pytree_node=False, default=250)
    view_size: int = struct.field(pytree_node=False, default=5)


@struct.dataclass
class MazeState:
    level: MazeLevel
    agent_pos: jax.Array
    agent_dir: jax.Array
    time: jax.Array
    done: jax.Array


@struct.dataclass
class MazeObs:
    image: jax.Array  # float32[V, V, 3]: wall, goal, free
    agent_dir: jax.Array  # int32[]


class Maze:
    """Stateless maze environment; every method is jittable and vmappable.

    Actions 0-2 turn left, turn right and move forward; any other action only takes a step, so
    a student with MiniGrid's 7 actions (JaxUED's and minimax's maze) plays it unchanged."""

    num_actions: int = NUM_ACTIONS

    def default_params(self, **overrides: Any) -> MazeParams:
        return MazeParams(**overrides)

    def reset_to_level(
        self, key: jax.Array, level: MazeLevel, params: MazeParams
    ) -> tuple[MazeObs, MazeState]:
        del key  # the maze is deterministic given its level
        state = MazeState(
            level=level,
            agent_pos=jnp.asarray(level.agent_pos, jnp.int32),
            agent_dir=jnp.asarray(level.agent_dir, jnp.int32),
            time=jnp.zeros((), jnp.int32),
            done=jnp.zeros((), bool),
        )
        return self.get_obs(state, params), state

    def step(
        self, key: jax.Array, state: MazeState, action: jax.Array, params: MazeParams
    ) -> tuple[MazeObs, MazeState, jax.Array, jax.Array, dict]:
        del key
        action = jnp.asarray(action, jnp.int32)
        new_dir = jnp.where(
            action == ACTION_LEFT,
            (state.agent_dir + 3) % 4,
            jnp.where(action == ACTION_RIGHT, (state.agent_dir + 1) % 4, state.agent_dir),
        )
        target = state.agent_pos + jnp.asarray(DIR_TO_VEC)[state.agent_dir]
        forward = action == ACTION_FORWARD
        # Moving into the goal solves the level; the agent stays in front of it, as in the
        # published maze (JaxUED, minimax), so the last frame shows agent and goal.
        at_goal = forward & jnp.all(target == state.level.goal_pos)
        can_move = forward & ~_is_wall(state.level.wall_map, target) & ~at_goal
        new_pos = jnp.where(can_move, target, state.agent_pos)
        time = state.time + 1
        reward = jnp.where(at_goal, 1.0 - 0.9 * time / params.max_steps, 0.0).astype(jnp.float32)
        done = at_goal | (time >= params.max_steps)
        state = state.replace(agent_pos=new_pos, agent_dir=new_dir, time=time, done=done)
        return self.get_obs(state, params), state, reward, done, {"solved": at_goal}

    def get_obs(self, state: MazeState, params: MazeParams) -> MazeObs:
        v = params.view_size
        fwd = jnp.asarray(DIR_TO_VEC)[state.agent_dir]
        right = jnp.asarray(DIR_TO_VEC)[(state.agent_dir + 1) % 4]
        # View row i is (v - 1 - i) cells ahead; column j is (j - v // 2) cells to the right.
        ahead = (v - 1 - jnp.arange(v))[:, None, None]
        lateral = (jnp.arange(v) - v // 2)[None, :, None]
        cells = state.agent_pos + ahead * fwd + lateral * right  # [v, v, 2]
        wall = _is_wall(state.level.wall_map, cells)
        goal = jnp.all(cells == state.level.goal_pos, axis=-1) & ~wall
        free = ~wall & ~goal
        image = jnp.stack([wall, goal, free], axis=-1).astype(jnp.float32)
        return MazeObs(image=image, agent_dir=state.agent_dir)

    def observation_shape(self, params: MazeParams) -> tuple[int, int, int]:
        return (params.view_size, params.view_size, NUM_CHANNELS)


def _is_wall(wall_map: jax.Array, pos: jax.Array) -> jax.Array:
    """Wall lookup that treats everything outside the interior as wall. ``pos[..., 2]``."""
    h, w = wall_map.shape
    r, c = pos[..., 0], pos[..., 1]
    inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    return jnp.where(inside, wall_map[jnp.clip(r, 0, h - 1), jnp.clip(c, 0, w - 1)], True)


# ---------------------------------------------------------------------------------------------
# Shortest paths. Both run in JAX (jittable, vmappable) so the buffer can score true regret and
# log complexity inside the training step.
# ---------------------------------------------------------------------------------------------

_BIG = 1_000_000


def _shift(dist: jax.Array, vec: np.ndarray) -> jax.Array:
    """out[p] = dist[p - vec], with BIG where p - vec is outside the grid."""
    h, w = dist.shape
    padded = jnp.pad(dist, 1, constant_values=_BIG)
    dr, dc = int(vec[0]), int(vec[1])
    return padded[1 - dr : 1 - dr + h, 1 - dc : 1 - dc + w]


def _bfs(level: MazeLevel, with_turns: bool) -> jax.Array:
    """Distance from the agent's start to every cell (and direction, if ``with_turns``)."""
    free = ~level.wall_map
    h, w = level.wall_map.shape
    onehot = jnp.zeros((h, w), bool).at[level.agent_pos[0], level.agent_pos[1]].set(True)
    if with_turns:
        start = jnp.arange(4)[:, None, None] == level.agent_dir
        dist0 = jnp.where(start & onehot, 0, _BIG).astype(jnp.int32)

        def relax(d):
            turned = jnp.minimum(jnp.roll(d, 1, axis=0), jnp.roll(d, -1, axis=0)) + 1
            moved = jnp.stack([_shift(d[k], DIR_TO_VEC[k]) for k in range(4)]) + 1
            moved = jnp.where(free, moved, _BIG)
            return jnp.minimum(d, jnp.minimum(turned, moved))
    else:
        dist0 = jnp.where(onehot, 0, _BIG).astype(jnp.int32)

        def relax(d):
            moved = jnp.min(jnp.stack([_shift(d, DIR_TO_VEC[k]) for k in range(4)]), 0) + 1
            return jnp.minimum(d, jnp.where(free, moved, _BIG))

    def cond(carry):
        return carry[1]

    def body(carry):
        d, _ = carry
        nd = relax(d)
        return nd, jnp.any(nd != d)

    dist, _ = jax.lax.while_loop(cond, body, (dist0, jnp.array(True)))
    return jnp.minimum(dist, _BIG)


def shortest_path_length(level: MazeLevel) -> jax.Array:
    """Number of grid moves from start to goal (4-connected), or -1 if the goal is unreachable."""
    d = _bfs(level, with_turns=False)[level.goal_pos[0], level.goal_pos[1]]
    return jnp.where(d >= _BIG, -1, d)


def optimal_num_actions(level: MazeLevel) -> jax.Array:
    """Fewest actions (turns included) to reach the goal, or -1 if it is unreachable."""
    d = jnp.min(_bfs(level, with_turns=True)[:, level.goal_pos[0], level.goal_pos[1]])
    return jnp.where(d >= _BIG, -1, d)


def is_solvable(level: MazeLevel) -> jax.Array:
    return shortest_path_length(level) >= 0


def optimal_return(level: MazeLevel, max_steps: int = 250) -> jax.Array:
    """Undiscounted return of an optimal policy: 1 - 0.9 n/T if n <= T actions reach the goal."""
    n = optimal_num_actions(level)
    ok = (n >= 1) & (n <= max_steps)
    return jnp.where(ok, 1.0 - 0.9 * n / max_steps, 0.0).astype(jnp.float32)


def num_walls(level: MazeLevel) -> jax.Array:
    return jnp.sum(level.wall_map, axis=(-2, -1))


def is_valid(level: MazeLevel) -> jax.Array:
    """Agent and goal inside the grid, on free cells, and apart (solvability not required)."""
    h, w = level.wall_map.shape[-2:]

    def inside(p):
        return (p[0] >= 0) & (p[0] < h) & (p[1] >= 0) & (p[1] < w)

    return (
        inside(level.agent_pos)
        & inside(level.goal_pos)
        & ~_is_wall(level.wall_map, level.agent_pos)
        & ~_is_wall(level.wall_map, level.goal_pos)
        & jnp.any(level.agent_pos != level.goal_pos)
        & (level.agent_dir >= 0)
        & (level.agent_dir < 4)
    )


# ---------------------------------------------------------------------------------------------
# Level text format: one line per interior row; '#' wall, '.' free, 'G' goal, '>v<^' the agent.
# ---------------------------------------------------------------------------------------------


class LevelFormatError(ValueError):
    """A level string that is not a valid maze; the message names the row, column and char."""


def parse_level(text: str) -> MazeLevel:
    """Parse the text format into a :class:`MazeLevel` (numpy-backed, host side)."""
    if not isinstance(text, str):
        raise LevelFormatError(
            f"a level is a string of rows of '#', '.', 'G', '>v<^'; got {type(text).__name__} "
            f"{text!r}"
        )
    lines = [ln.strip() for ln in text.strip("\n").splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines:
        raise LevelFormatError("empty level string: expected rows of '#', '.', 'G', '>v<^'")
    width = len(lines[0])
    walls = np.zeros((len(lines), width), dtype=bool)
    goal = agent = None
    agent_dir = 0
    for r, line in enumerate(lines):
        if len(line) != width:
            raise LevelFormatError(
                f"row {r} has {len(line)} characters, expected {width} like row 0: {line!r}"
            )
        for c, ch in enumerate(line):
            if ch == "#":
                walls[r, c] = True
            elif ch == ".":
                pass
            elif ch == "G":
                if goal is not None:
                    raise LevelFormatError(
                        f"second goal 'G' at row {r}, column {c} (first at {goal}); "
                        "a level has exactly one"
                    )
                goal = (r, c)
            elif ch in DIR_CHARS:
                if agent is not None:
                    raise LevelFormatError(
                        f"second agent {ch!r} at row {r}, column {c} (first at {agent}); "
                        "a level has exactly one"
                    )
                agent, agent_dir = (r, c), DIR_CHARS.index(ch)
            else:
                raise LevelFormatError(
                    f"invalid character {ch!r} at row {r}, column {c}; "
                    "allowed: '#' wall, '.' free, 'G' goal, '>', 'v', '<', '^' agent"
                )
    if goal is None:
        raise LevelFormatError("no goal 'G' in the level; a level has exactly one")
    if agent is None:
        raise LevelFormatError("no agent ('>', 'v', '<' or '^') in the level; a level has one")
    return MazeLevel(
        wall_map=walls,
        goal_pos=np.array(goal, np.int32),
        agent_pos=np.array(agent, np.int32),
        agent_dir=np.array(agent_dir, np.int32),
    )


def format_level(level: MazeLevel) -> str:
    """Inverse of :func:`parse_level` for a single (unbatched) level."""
    walls = np.asarray(level.wall_map)
    if walls.ndim != 2:
        raise ValueError(f"format_level takes one level, got wall_map of shape {walls.shape}")
    grid = np.where(walls, "#", ".").astype("<U1")
    gr, gc = (int(x) for x in np.asarray(level.goal_pos))
    ar, ac = (int(x) for x in np.asarray(level.agent_pos))
    grid[gr, gc] = "G"
    grid[ar, ac] = DIR_CHARS[int(np.asarray(level.agent_dir))]
    return "\n".join("".join(row) for row in grid)


def stack_levels(levels: list[MazeLevel]) -> MazeLevel:
    """Stack levels of one size into a batched level (leading axis)."""
    shapes = {np.asarray(lv.wall_map).shape for lv in levels}
    if len(shapes) != 1:
        raise ValueError(f"cannot stack levels of different sizes: {sorted(shapes)}")
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *levels)


def index_level(levels: MazeLevel, i: int) -> MazeLevel:
    return jax.tree.map(lambda x: x[i], levels)
