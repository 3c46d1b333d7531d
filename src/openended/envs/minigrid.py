"""MiniGrid FourRooms and MultiRoom as functional JAX environments (chapter 6, "Exploring Worlds").

The two domains of figure 6.2, rebuilt so that levels and states are pytrees and reset, step and
the level generators jit and vmap, the way :mod:`openended.envs.maze` does it. Dynamics and
observations follow the official ``minigrid`` package (Chevalier-Boisvert et al.) exactly, and
``tests/test_minigrid.py`` steps both side by side to check it:

- the observation is MiniGrid's egocentric ``7 x 7`` partial view, each cell encoded as
  ``(object, colour, state)`` with MiniGrid's indices (:data:`OBJ_EMPTY` ..., :data:`COLOR_RED`
  ...), cells hidden behind walls and closed doors set to 0 as ``Grid.process_vis`` does, and the
  array laid out as MiniGrid lays it out: ``image[i, j]`` is view *column* ``i``, view *row*
  ``j``, the agent at ``(view_size // 2, view_size - 1)`` looking towards ``j = 0``;
- the seven actions left, right, forward, pickup, drop, toggle, done; only turning, moving and
  toggling a door do anything in these domains (nothing can be picked up, so pickup, drop and
  done are no-ops, as in MiniGrid);
- reaching the goal pays ``1 - 0.9 * step_count / max_steps`` (``step_count`` counts this step)
  and terminates; reaching ``max_steps`` steps truncates. ``step`` returns ``done = terminated |
  truncated`` so that :func:`openended.rl.ppo.rollout` and :class:`~openended.envs.wrappers.
  AutoReplay` run it as they run the maze, and keeps the two apart in ``info["terminated"]`` and
  ``info["truncated"]`` (and in the state): a world model's discount head must see a timeout as a
  non-terminal step.

Positions in this module are ``(row, col)`` like the maze's; MiniGrid's are ``(x, y) = (col,
row)``. Directions are MiniGrid's: 0 east, 1 south, 2 west, 3 north.

A level (:class:`MiniGridLevel`) holds the wall map, the doors as fixed slots (position, colour,
initial open state, whether the slot is used), the goal and the agent's start pose. Cells that are
neither wall, door nor goal are empty floor; everything outside the grid counts as wall. The
gaps of FourRooms are empty floor, not door objects, exactly as in MiniGrid, so a FourRooms level
has no door slots.

Generators (:func:`sample_fourrooms`, :func:`sample_multiroom`) reproduce ``FourRoomsEnv._gen_grid``
and ``MultiRoomEnv._gen_grid`` in distribution (not draw for draw). The one difference: MultiRoom's
outer "try again until the chain of rooms is complete" loop is bounded here (see
:func:`sample_multiroom`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from openended.checks import is_integer
from openended.envs.maze import _BIG, MazeLevel, _bfs

# (drow, dcol) for east, south, west, north: MiniGrid's DIR_TO_VEC with x and y swapped.
DIR_TO_VEC = np.array([[0, 1], [1, 0], [0, -1], [-1, 0]], dtype=np.int32)
ACTION_LEFT, ACTION_RIGHT, ACTION_FORWARD = 0, 1, 2
ACTION_PICKUP, ACTION_DROP, ACTION_TOGGLE, ACTION_DONE = 3, 4, 5, 6
NUM_ACTIONS = 7
ACTION_NAMES = ("left", "right", "forward", "pickup", "drop", "toggle", "done")

# MiniGrid's OBJECT_TO_IDX, COLOR_TO_IDX and STATE_TO_IDX (minigrid/core/constants.py), the
# entries these domains use.
OBJ_UNSEEN, OBJ_EMPTY, OBJ_WALL, OBJ_DOOR, OBJ_GOAL = 0, 1, 2, 4, 8
COLOR_RED, COLOR_GREEN, COLOR_BLUE, COLOR_PURPLE, COLOR_YELLOW, COLOR_GREY = range(6)
COLOR_NAMES = ("red", "green", "blue", "purple", "yellow", "grey")
NUM_COLORS = 6
STATE_OPEN, STATE_CLOSED = 0, 1
WALL_COLOR, GOAL_COLOR = COLOR_GREY, COLOR_GREEN

FOURROOMS_SIZE = 19
MULTIROOM_SIZE = 25


@struct.dataclass
class MiniGridLevel:
    wall_map: jax.Array  # bool[H, W]; outside the grid counts as wall
    goal_pos: jax.Array  # int32[2]: (row, col)
    agent_pos: jax.Array  # int32[2]: (row, col)
    agent_dir: jax.Array  # int32[]: 0 east, 1 south, 2 west, 3 north
    door_pos: jax.Array  # int32[D, 2]: (row, col); (-1, -1) in unused slots
    door_color: jax.Array  # int32[D]: MiniGrid colour index
    door_open: jax.Array  # bool[D]: the door's state when an episode starts
    door_mask: jax.Array  # bool[D]: which slots hold a door

    @property
    def height(self) -> int:
        return self.wall_map.shape[-2]

    @property
    def width(self) -> int:
        return self.wall_map.shape[-1]

    @property
    def max_doors(self) -> int:
        return self.door_mask.shape[-1]


@struct.dataclass
class MiniGridParams:
    max_steps: int = struct.field(pytree_node=False, default=100)
    view_size: int = struct.field(pytree_node=False, default=7)


@struct.dataclass
class MiniGridState:
    level: MiniGridLevel
    agent_pos: jax.Array  # int32[2]
    agent_dir: jax.Array  # int32[]
    door_open: jax.Array  # bool[D]: toggling changes it
    step_count: jax.Array  # int32[]: steps taken this episode
    terminated: jax.Array  # bool[]: the last step reached the goal
    truncated: jax.Array  # bool[]: the last step hit max_steps

    @property
    def done(self) -> jax.Array:
        return self.terminated | self.truncated


@struct.dataclass
class MiniGridObs:
    image: jax.Array  # uint8[V, V, 3]: MiniGrid's (object, colour, state), indexed [column, row]
    agent_dir: jax.Array  # int32[]: MiniGrid's "direction"


def check_params(max_steps: int, view_size: int = 7) -> MiniGridParams:
    """Validated :class:`MiniGridParams` (an error names the bad value)."""
    if not is_integer(max_steps):
        raise ValueError(f"max_steps must be an integer, got {max_steps!r}")
    if max_steps < 1:
        raise ValueError(f"max_steps must be at least 1, got {max_steps}")
    if not is_integer(view_size):
        raise ValueError(f"view_size must be an integer, got {view_size!r}")
    if view_size < 3 or view_size % 2 == 0:
        raise ValueError(f"view_size must be odd and at least 3 (MiniGrid's rule), got {view_size}")
    return MiniGridParams(max_steps=int(max_steps), view_size=int(view_size))


class MiniGrid:
    """Stateless MiniGrid environment; every method is jittable and vmappable over levels."""

    num_actions: int = NUM_ACTIONS

    def default_params(self, **overrides: Any) -> MiniGridParams:
        return check_params(**{"max_steps": 100, "view_size": 7, **overrides})

    def reset_to_level(
        self, key: jax.Array, level: MiniGridLevel, params: MiniGridParams
    ) -> tuple[MiniGridObs, MiniGridState]:
        del key  # deterministic given the level
        state = MiniGridState(
            level=level,
            agent_pos=jnp.asarray(level.agent_pos, jnp.int32),
            agent_dir=jnp.asarray(level.agent_dir, jnp.int32),
            door_open=jnp.asarray(level.door_open, bool),
            step_count=jnp.zeros((), jnp.int32),
            terminated=jnp.zeros((), bool),
            truncated=jnp.zeros((), bool),
        )
        return self.get_obs(state, params), state

    def step(
        self, key: jax.Array, state: MiniGridState, action: jax.Array, params: MiniGridParams
    ) -> tuple[MiniGridObs, MiniGridState, jax.Array, jax.Array, dict]:
        """MiniGridEnv.step for walls, doors and a goal; see the module docstring."""
        del key
        level = state.level
        action = jnp.asarray(action, jnp.int32)
        step_count = state.step_count + 1
        front = state.agent_pos + jnp.asarray(DIR_TO_VEC)[state.agent_dir]
        door_here = _doors_at(level, front)  # bool[D]
        closed_door = jnp.any(door_here & ~state.door_open)
        goal = jnp.all(front == level.goal_pos)

        new_dir = jnp.where(
            action == ACTION_LEFT,
            (state.agent_dir + 3) % 4,
            jnp.where(action == ACTION_RIGHT, (state.agent_dir + 1) % 4, state.agent_dir),
        )
        forward = action == ACTION_FORWARD
        # Empty floor, an open door and the goal can be walked onto; a wall or closed door not.
        moves = forward & ~_is_wall(level.wall_map, front) & ~closed_door
        new_pos = jnp.where(moves, front, state.agent_pos)
        # Toggle flips an unlocked door (MiniGrid's Door.toggle); walls and the goal ignore it.
        door_open = jnp.where(
            (action == ACTION_TOGGLE) & door_here, ~state.door_open, state.door_open
        )

        terminated = forward & goal
        truncated = step_count >= params.max_steps
        reward = jnp.where(terminated, 1.0 - 0.9 * step_count / params.max_steps, 0.0)
        state = state.replace(
            agent_pos=new_pos,
            agent_dir=new_dir,
            door_open=door_open,
            step_count=step_count,
            terminated=terminated,
            truncated=truncated,
        )
        info = {"solved": terminated, "terminated": terminated, "truncated": truncated}
        obs = self.get_obs(state, params)
        return obs, state, reward.astype(jnp.float32), terminated | truncated, info

    def get_obs(self, state: MiniGridState, params: MiniGridParams) -> MiniGridObs:
        """MiniGridEnv.gen_obs: the encoded egocentric view with occlusion."""
        v = params.view_size
        level = state.level
        fwd = jnp.asarray(DIR_TO_VEC)[state.agent_dir]
        right = jnp.asarray(DIR_TO_VEC)[(state.agent_dir + 1) % 4]
        # image[i, j]: view column i (i - v // 2 cells to the agent's right), view row j
        # (v - 1 - j cells ahead). This is MiniGrid's slice-then-rotate, written as one map.
        col = (jnp.arange(v) - v // 2)[:, None, None]
        ahead = (v - 1 - jnp.arange(v))[None, :, None]
        cells = state.agent_pos + ahead * fwd + col * right  # [v, v, 2]

        wall = _is_wall(level.wall_map, cells)
        doors = _doors_at(level, cells)  # [v, v, D]
        is_door = jnp.any(doors, -1) & ~wall
        closed = jnp.any(doors & ~state.door_open, -1) & is_door
        door_color = jnp.sum(jnp.where(doors, level.door_color, 0), -1)
        goal = jnp.all(cells == level.goal_pos, -1) & ~wall & ~is_door
        obj = jnp.where(
            wall, OBJ_WALL, jnp.where(is_door, OBJ_DOOR, jnp.where(goal, OBJ_GOAL, OBJ_EMPTY))
        )
        color = jnp.where(
            wall, WALL_COLOR, jnp.where(is_door, door_color, jnp.where(goal, GOAL_COLOR, 0))
        )
        door_state = jnp.where(closed, STATE_CLOSED, STATE_OPEN)
        visible = _process_vis(~wall & ~closed)
        image = jnp.stack([obj, color, door_state], -1)
        # The agent's own cell shows what it carries: nothing, so empty floor.
        image = image.at[v // 2, v - 1].set(jnp.array([OBJ_EMPTY, 0, 0]))
        image = jnp.where(visible[..., None], image, OBJ_UNSEEN).astype(jnp.uint8)
        return MiniGridObs(image=image, agent_dir=state.agent_dir)

    def observation_shape(self, params: MiniGridParams) -> tuple[int, int, int]:
        return (params.view_size, params.view_size, 3)


def _is_wall(wall_map: jax.Array, pos: jax.Array) -> jax.Array:
    """Wall lookup with everything outside the grid a wall (MiniGrid's ``Grid.slice``)."""
    h, w = wall_map.shape
    r, c = pos[..., 0], pos[..., 1]
    inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    return jnp.where(inside, wall_map[jnp.clip(r, 0, h - 1), jnp.clip(c, 0, w - 1)], True)


def _doors_at(level: MiniGridLevel, pos: jax.Array) -> jax.Array:
    """``bool[..., D]``: which door slots sit at ``pos[..., 2]`` (works for D = 0 too)."""
    hit = jnp.all(pos[..., None, :] == level.door_pos, -1)
    return hit & level.door_mask


def _reach(marked: jax.Array, see: jax.Array) -> jax.Array:
    """Cells reached by walking towards higher indices from a marked cell through see-through
    cells (the cell reached itself may be opaque): one left-to-right pass of ``process_vis``.

    A cell ``k`` is reached when the nearest marked cell at or before it lies after every opaque
    cell before ``k``; two cumulative maxima give that without a sequential loop.
    """
    n = marked.shape[-1]
    idx = jnp.arange(n)
    last_mark = jax.lax.cummax(jnp.where(marked, idx, -1), axis=marked.ndim - 1)
    last_block = jax.lax.cummax(jnp.where(see, -1, idx), axis=see.ndim - 1)
    block_before = jnp.concatenate(
        [jnp.full_like(last_block[..., :1], -1), last_block[..., :-1]], -1
    )
    return (last_mark >= 0) & (last_mark > block_before)


def _process_vis(see: jax.Array) -> jax.Array:
    """MiniGrid's ``Grid.process_vis`` on a ``[V, V]`` view indexed [column, row].

    Rows are processed from the agent's (the last) towards the far one. In each row, visibility
    spreads sideways through see-through cells, first left to right and then right to left; every
    visible see-through cell then marks the cell above it and, on the side its pass moves
    towards, the one diagonally above. Opaque cells (walls, closed doors) are visible but pass
    nothing on.
    """
    v = see.shape[0]
    idx = jnp.arange(v)

    def row(marked, s):
        after_fwd = _reach(marked, s)
        after_bwd = _reach(after_fwd[::-1], s[::-1])[::-1]
        # The forward pass visits i < v - 1 and marks (i, j-1), (i+1, j-1); the backward pass
        # visits i > 0 and marks (i-1, j-1), (i, j-1).
        src_fwd = after_fwd & s & (idx < v - 1)
        src_bwd = after_bwd & s & (idx > 0)
        above = (
            src_fwd
            | jnp.concatenate([jnp.zeros(1, bool), src_fwd[:-1]])
            | src_bwd
            | jnp.concatenate([src_bwd[1:], jnp.zeros(1, bool)])
        )
        return above, after_bwd

    # A scan over rows (one compiled body), from the agent's row v - 1 to row 0.
    _, rows = jax.lax.scan(row, idx == v // 2, see.T[::-1])
    return rows[::-1].T


# ---------------------------------------------------------------------------------------------
# Levels: search, validity, conversion from the official package.
# ---------------------------------------------------------------------------------------------


def _as_maze(level: MiniGridLevel) -> MazeLevel:
    # Doors are not walls in wall_map, so the maze's BFS walks through them: every door here is
    # unlocked and one toggle opens it.
    return MazeLevel(
        wall_map=level.wall_map,
        goal_pos=level.goal_pos,
        agent_pos=level.agent_pos,
        agent_dir=level.agent_dir,
    )


def distance_map(level: MiniGridLevel) -> jax.Array:
    """``int32[H, W]``: grid moves from the agent's start to each cell through doors (-1: none)."""
    d = _bfs(_as_maze(level), with_turns=False)
    return jnp.where(d >= _BIG, -1, d)


def reachable_cells(level: MiniGridLevel) -> jax.Array:
    """``bool[H, W]``: the cells the agent can stand on from its start (doors included)."""
    return distance_map(level) >= 0


def shortest_path_length(level: MiniGridLevel) -> jax.Array:
    """Grid moves from start to goal through doors, or -1 when the goal is unreachable."""
    return distance_map(level)[level.goal_pos[0], level.goal_pos[1]]


def is_valid(level: MiniGridLevel) -> jax.Array:
    """Agent and goal on empty (not wall, not door) cells inside the grid, apart; goal reachable."""
    h, w = level.wall_map.shape[-2:]

    def empty(p):
        inside = (p[0] >= 0) & (p[0] < h) & (p[1] >= 0) & (p[1] < w)
        return inside & ~_is_wall(level.wall_map, p) & ~jnp.any(_doors_at(level, p))

    return (
        empty(level.agent_pos)
        & empty(level.goal_pos)
        & jnp.any(level.agent_pos != level.goal_pos)
        & (level.agent_dir >= 0)
        & (level.agent_dir < 4)
        & (shortest_path_length(level) > 0)
    )


def from_minigrid(env: Any, max_doors: int) -> MiniGridLevel:
    """The current grid of an official ``minigrid`` environment (after ``reset``) as a level.

    ``env`` is a ``MiniGridEnv`` (pass ``gym_env.unwrapped``); it is read duck-typed, so this module
    does not import ``minigrid``. Walls, doors (unlocked) and one goal are supported; any other
    object is an error. Doors fill the first slots in row-major order.
    """
    width, height = env.grid.width, env.grid.height
    walls = np.zeros((height, width), bool)
    doors: list[tuple[int, int, int, bool]] = []
    goal = None
    for y in range(height):
        for x in range(width):
            cell = env.grid.get(x, y)
            if cell is None:
                continue
            if cell.type == "wall":
                walls[y, x] = True
            elif cell.type == "door":
                if cell.is_locked:
                    raise ValueError(f"locked door at x={x}, y={y}: locked doors are not supported")
                doors.append((y, x, COLOR_NAMES.index(cell.color), bool(cell.is_open)))
            elif cell.type == "goal":
                if goal is not None:
                    raise ValueError(f"second goal at x={x}, y={y} (first at row, col {goal})")
                goal = (y, x)
            else:
                raise ValueError(
                    f"unsupported MiniGrid object {cell.type!r} at x={x}, y={y}; "
                    "supported: wall, door, goal"
                )
    if goal is None:
        raise ValueError("the MiniGrid grid has no goal")
    if len(doors) > max_doors:
        raise ValueError(f"the grid has {len(doors)} doors but max_doors={max_doors}")
    pos = np.full((max_doors, 2), -1, np.int32)
    color = np.zeros(max_doors, np.int32)
    is_open = np.zeros(max_doors, bool)
    mask = np.zeros(max_doors, bool)
    for k, (r, c, col, op) in enumerate(doors):
        pos[k], color[k], is_open[k], mask[k] = (r, c), col, op, True
    x, y = (int(a) for a in env.agent_pos)
    return MiniGridLevel(
        wall_map=walls,
        goal_pos=np.array(goal, np.int32),
        agent_pos=np.array((y, x), np.int32),
        agent_dir=np.array(int(env.agent_dir), np.int32),
        door_pos=pos,
        door_color=color,
        door_open=is_open,
        door_mask=mask,
    )


def _no_doors() -> dict[str, jax.Array]:
    return {
        "door_pos": jnp.zeros((0, 2), jnp.int32),
        "door_color": jnp.zeros((0,), jnp.int32),
        "door_open": jnp.zeros((0,), bool),
        "door_mask": jnp.zeros((0,), bool),
    }


class _Draws:
    """Random integers handed out from one block of random bits.

    Every ``jax.random`` call compiles its own copy of the PRNG, which cost about 0.4 s each on
    this project's CPU; a MultiRoom level needs about 180 draws. So a generator makes one call and
    takes integers from it: ``lo + bits % (hi - lo)``, whose bias (span / 2^32 < 2e-7 here) is
    far below anything a level distribution could show.
    """

    def __init__(self, bits: jax.Array):
        self.bits, self.used = bits, 0

    def ints(self, lo: Any, hi: Any, shape: tuple[int, ...] = ()) -> jax.Array:
        size = int(np.prod(shape))
        if self.used + size > self.bits.shape[-1]:
            raise RuntimeError(f"{self.used + size} draws requested, {self.bits.shape[-1]} drawn")
        b = self.bits[..., self.used : self.used + size].reshape(self.bits.shape[:-1] + shape)
        self.used += size
        span = jnp.maximum(jnp.asarray(hi) - jnp.asarray(lo), 1).astype(jnp.uint32)
        return jnp.asarray(lo, jnp.int32) + (b % span).astype(jnp.int32)

    def cell(self, allowed: jax.Array) -> jax.Array:
        """A uniform ``(row, col)`` among the True cells of ``allowed``: the distribution of
        MiniGrid's ``place_obj``, which rejection-samples the grid until it hits one."""
        w = allowed.shape[1]
        flat = allowed.reshape(-1)
        r = self.ints(0, jnp.sum(flat))
        i = jnp.argmax(jnp.cumsum(flat) > r)  # the (r + 1)-th allowed cell
        return jnp.stack([i // w, i % w]).astype(jnp.int32)


def _bits(key: jax.Array, n: int) -> jax.Array:
    return jax.random.bits(key, (n,), jnp.uint32)


# ---------------------------------------------------------------------------------------------
# FourRooms.
# ---------------------------------------------------------------------------------------------


def sample_fourrooms(key: jax.Array) -> MiniGridLevel:
    """A MiniGrid-FourRooms-v0 level: ``FourRoomsEnv._gen_grid`` in distribution.

    19 x 19 with outer walls and a cross of inner walls at row and column 9. Each of the four inner
    wall segments has one gap (empty floor) at a uniform position strictly inside it. The agent
    starts on a uniform empty cell (gaps included) facing a uniform direction; the goal is on a
    uniform empty cell other than the agent's.
    """
    n = FOURROOMS_SIZE
    half = n // 2
    draw = _Draws(_bits(key, 7))
    walls = np.zeros((n, n), bool)
    walls[[0, -1], :] = walls[:, [0, -1]] = True
    walls[half, :] = walls[:, half] = True
    g = draw.ints(1, half, (4,))  # offsets 1..8 inside each segment
    walls = (
        jnp.asarray(walls)
        .at[g[0], half]  # upper vertical segment
        .set(False)
        .at[half, g[1]]  # left horizontal segment
        .set(False)
        .at[half, half + g[2]]  # right horizontal segment
        .set(False)
        .at[half + g[3], half]  # lower vertical segment
        .set(False)
    )
    agent = draw.cell(~walls)
    agent_dir = draw.ints(0, 4)
    not_agent = jnp.ones((n, n), bool).at[agent[0], agent[1]].set(False)
    goal = draw.cell(~walls & not_agent)
    return MiniGridLevel(
        wall_map=walls, goal_pos=goal, agent_pos=agent, agent_dir=agent_dir, **_no_doors()
    )


# ---------------------------------------------------------------------------------------------
# MultiRoom.
# ---------------------------------------------------------------------------------------------

# MultiRoomEnv's wall numbering for doors: 0 right (east), 1 bottom (south), 2 left, 3 top.
_TRIES_PER_ROOM = 8  # MultiRoomEnv._placeRoom tries 8 times to attach the next room
_DRAWS_PER_TRY = 7  # exit wall, door offset along x and along y, width, height, room offsets
# Full chains tried at once. MiniGrid retries until one reaches num_rooms; with N4-S5 one try
# succeeds with probability ~0.68 (3000 official resets needed 1.47 tries on average), so 32
# fail together with probability ~0.32^32 ~ 1e-16.
_CHAIN_ATTEMPTS = 32


def _place_next(
    draw: _Draws,
    parent: jax.Array,
    entry_wall: jax.Array,
    rooms: jax.Array,
    others: jax.Array,
    max_size: int,
    size: int,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """One ``_placeRoom`` step after the first room: up to 8 tries to attach a room to ``parent``.

    Rooms are ``(x, y, w, h)`` in MiniGrid's coordinates, walls included; the new room must keep
    clear of the rooms marked in ``others``. Returns whether a try succeeded, the new room, its
    entry door ``(x, y)`` and its entry wall. The tries are drawn together and the first valid
    one is taken, which is the distribution of trying them in sequence.
    """
    px, py, pw, ph = parent[0], parent[1], parent[2], parent[3]
    t = (_TRIES_PER_ROOM,)
    # The exit wall is uniform over the three walls other than the parent's entry wall.
    r = draw.ints(0, 3, t)
    exit_wall = r + (r >= entry_wall)
    along_x = px + draw.ints(1, pw - 1, t)  # a door on the top or bottom wall
    along_y = py + draw.ints(1, ph - 1, t)  # a door on the left or right wall
    door_x = jnp.select([exit_wall == 0, exit_wall == 2], [px + pw - 1, px], along_x)
    door_y = jnp.select([exit_wall == 1, exit_wall == 3], [py + ph - 1, py], along_y)
    w = draw.ints(4, max_size + 1, t)
    h = draw.ints(4, max_size + 1, t)
    entry = (exit_wall + 2) % 4
    # The door sits strictly inside the new room's entry wall: offset uniform in [d - s + 2, d - 1].
    off_x = draw.ints(door_x - w + 2, door_x, t)
    off_y = draw.ints(door_y - h + 2, door_y, t)
    x = jnp.select([entry == 0, entry == 2], [door_x - w + 1, door_x], off_x)
    y = jnp.select([entry == 1, entry == 3], [door_y - h + 1, door_y], off_y)
    ok = _room_fits(x, y, w, h, rooms, others, size)
    first = jnp.argmax(ok)
    room = jnp.stack([x[first], y[first], w[first], h[first]])
    door = jnp.stack([door_x[first], door_y[first]])
    return jnp.any(ok), room, door, entry[first]


def _room_fits(x, y, w, h, rooms, others, size) -> jax.Array:
    """MultiRoomEnv's checks, kept exactly (including their asymmetries): inside the grid (with
    ``y + h < size`` but ``x + w <= size``) and clear of every room of ``rooms[K, 4]`` marked in
    ``others[K]`` (those placed before the parent), where a gap of one cell is needed on the new
    room's right and bottom sides and none on its left and top."""
    inside = (x >= 0) & (y >= 0) & (x + w <= size) & (y + h < size)
    rx, ry, rw, rh = (rooms[:, i][:, None] for i in range(4))
    apart = (x + w < rx) | (rx + rw <= x) | (y + h < ry) | (ry + rh <= y)
    return inside & jnp.all(apart | ~others[:, None], axis=0)


def _chain_draws(num_rooms: int) -> int:
    return 4 + (num_rooms - 1) * _TRIES_PER_ROOM * _DRAWS_PER_TRY


def _chain(bits: jax.Array, num_rooms: int, max_size: int, size: int):
    """One try at the random walk of rooms: rooms[N, 4], doors[N, 2] (entry of each), count."""
    draw = _Draws(bits[:4])
    # The first room's top-left corner is its "entry door", uniform in [0, size - 2).
    x0, y0 = draw.ints(0, size - 2), draw.ints(0, size - 2)
    w0, h0 = draw.ints(4, max_size + 1), draw.ints(4, max_size + 1)
    first = jnp.stack([x0, y0, w0, h0])
    rooms = jnp.zeros((num_rooms, 4), jnp.int32).at[0].set(first)
    alive = (x0 + w0 <= size) & (y0 + h0 < size)  # _room_fits with no other rooms
    # The first room is entered "from the left" (wall 2), so it never exits there.
    carry0 = (
        rooms,
        jnp.full((num_rooms, 2), -1, jnp.int32),
        alive,
        alive.astype(jnp.int32),
        jnp.int32(2),
    )
    per_room = _TRIES_PER_ROOM * _DRAWS_PER_TRY

    def attach(carry, xs):
        # A scan over rooms rather than a Python loop: one compiled body instead of N - 1.
        rooms, doors, alive, count, entry_wall = carry
        k, room_bits = xs
        # The parent (room k - 1) shares a wall with the new room, so it is left out.
        others = jnp.arange(num_rooms) < k - 1
        ok, room, door, entry_wall = _place_next(
            _Draws(room_bits), rooms[k - 1], entry_wall, rooms, others, max_size, size
        )
        alive = alive & ok
        rooms = rooms.at[k].set(jnp.where(alive, room, 0))
        doors = doors.at[k].set(jnp.where(alive, door, -1))
        return (rooms, doors, alive, count + alive, entry_wall), None

    xs = (jnp.arange(1, num_rooms), bits[4:].reshape(num_rooms - 1, per_room))
    (rooms, doors, _, count, _), _ = jax.lax.scan(attach, carry0, xs)
    return rooms, doors, count


def sample_multiroom(key: jax.Array, num_rooms: int = 4, max_room_size: int = 5) -> MiniGridLevel:
    """A MultiRoom level (MiniGrid-MultiRoom-N4-S5 by default): ``MultiRoomEnv._gen_grid`` in
    distribution, on its 25 x 25 grid.

    A chain of ``num_rooms`` rooms, each 4 to ``max_room_size`` cells a side walls included: the
    first has its top-left corner uniform in ``[0, 23)^2``; each next room is attached through a
    closed, unlocked door on a uniform wall of the previous one (not the wall it was entered by),
    up to 8 tries per room; a chain that stops short is thrown away and a new one drawn. Door
    colours are uniform, each different from the previous door's. The agent starts uniformly inside
    the first room facing a uniform direction; the goal is uniform inside the last. Cells outside
    the rooms are empty floor that cannot be reached, as in MiniGrid.

    Difference from MiniGrid: MiniGrid redraws chains until one is complete; here 32 chains are
    drawn at once and the first complete one is used. If all 32 stop short (probability about
    1e-16 for N4-S5) the longest is used, so the level has fewer rooms and the unused door slots
    are masked out. Everything else has MiniGrid's distribution.

    The official MiniGrid-MultiRoom-N4-S5-v0 id builds 6 rooms in minigrid 3.x (a legacy
    configuration, its source says); -v1 and this function build 4, the thesis' "N4".
    """
    if not is_integer(num_rooms) or num_rooms < 1:
        raise ValueError(f"num_rooms must be an integer of at least 1, got {num_rooms!r}")
    if not is_integer(max_room_size) or not 4 <= max_room_size <= MULTIROOM_SIZE - 2:
        raise ValueError(
            f"max_room_size must be an integer in [4, {MULTIROOM_SIZE - 2}] (MiniGrid requires "
            f"at least 4), got {max_room_size!r}"
        )
    n, size = int(num_rooms), MULTIROOM_SIZE
    per_chain = _chain_draws(n)
    bits = _bits(key, _CHAIN_ATTEMPTS * per_chain + n + 2)
    chains = bits[: _CHAIN_ATTEMPTS * per_chain].reshape(_CHAIN_ATTEMPTS, per_chain)
    draw = _Draws(bits[_CHAIN_ATTEMPTS * per_chain :])
    rooms, doors, count = jax.vmap(lambda b: _chain(b, n, int(max_room_size), size))(chains)
    best = jnp.argmax(count)  # the first complete chain, else the first longest
    rooms, doors, count = rooms[best], doors[best], count[best]
    used = jnp.arange(n) < count

    # Walls: every room's border; then the doors replace the walls they sit in.
    cols, rows = jnp.arange(size)[None, None, :], jnp.arange(size)[None, :, None]
    x, y, w, h = (rooms[:, i][:, None, None] for i in range(4))
    in_box = (cols >= x) & (cols < x + w) & (rows >= y) & (rows < y + h)
    border = in_box & ((cols == x) | (cols == x + w - 1) | (rows == y) | (rows == y + h - 1))
    walls = jnp.any(border & used[:, None, None], axis=0)
    door_rc = doors[1:, ::-1]  # (x, y) -> (row, col); slot k - 1 is room k's entry door
    door_mask = used[1:]
    r, c = door_rc[:, 0][:, None, None], door_rc[:, 1][:, None, None]
    walls = walls & ~jnp.any((rows == r) & (cols == c) & door_mask[:, None, None], axis=0)

    # Colours: the first uniform over 6, each next uniform over the 5 others than the previous.
    colors = []
    for k in range(n - 1):
        if k == 0:
            colors.append(draw.ints(0, NUM_COLORS))
        else:
            c = draw.ints(0, NUM_COLORS - 1)
            colors.append(c + (c >= colors[-1]))
    colors = jnp.stack(colors) if colors else jnp.zeros((0,), jnp.int32)

    interior = in_box & ~border
    agent = draw.cell(interior[0])
    agent_dir = draw.ints(0, 4)
    not_agent = jnp.ones((size, size), bool).at[agent[0], agent[1]].set(False)
    goal = draw.cell(interior[jnp.maximum(count - 1, 0)] & not_agent)
    return MiniGridLevel(
        wall_map=walls,
        goal_pos=goal,
        agent_pos=agent,
        agent_dir=agent_dir,
        door_pos=jnp.where(door_mask[:, None], door_rc, -1).astype(jnp.int32),
        door_color=colors.astype(jnp.int32),
        door_open=jnp.zeros(n - 1, bool),
        door_mask=door_mask,
    )


# ---------------------------------------------------------------------------------------------
# State coverage (figure 6.2) and the held-out levels it is measured on.
# ---------------------------------------------------------------------------------------------


@struct.dataclass
class Coverage:
    counts: jax.Array  # int32[H, W]: visits per cell
    visited: jax.Array  # bool[H, W]
    reachable: jax.Array  # bool[H, W]: cells the agent can stand on from its start
    fraction: jax.Array  # float32[]: visited reachable cells / reachable cells


def coverage(
    level: MiniGridLevel,
    positions: jax.Array,
    valid: jax.Array | None = None,
    cells: jax.Array | None = None,
) -> Coverage:
    """The agent cells visited over any number of episodes on one level.

    ``positions`` is ``int[..., 2]`` of ``(row, col)``, e.g. ``[episodes, steps, 2]`` of
    ``state.agent_pos`` with the start included; ``valid`` (``bool[...]``, default all True) masks
    out padding. Figure 6.2's state coverage is ``fraction``: the share of the cells the agent can
    stand on (the reachable free cells, open or closed doors included) that were visited. Jittable;
    vmap it over a batch of levels. ``cells`` (``bool[H, W]``) replaces the reachable cells as the
    cells counted (``Coverage.reachable``), for a level that is no MiniGrid level (a maze's free
    cells: then only ``level.wall_map``'s shape is read).
    """
    h, w = level.wall_map.shape
    pos = jnp.asarray(positions, jnp.int32).reshape(-1, 2)
    ok = jnp.ones(pos.shape[0], bool) if valid is None else jnp.asarray(valid, bool).reshape(-1)
    if ok.shape[0] != pos.shape[0]:
        raise ValueError(
            f"valid has {ok.shape[0]} entries but positions has {pos.shape[0]} (shapes must match "
            "up to the last axis of positions)"
        )
    inside = (pos[:, 0] >= 0) & (pos[:, 0] < h) & (pos[:, 1] >= 0) & (pos[:, 1] < w)
    flat = jnp.where(ok & inside, pos[:, 0] * w + pos[:, 1], h * w)  # h * w: dropped
    counts = jnp.zeros(h * w + 1, jnp.int32).at[flat].add(1)[:-1].reshape(h, w)
    reachable = reachable_cells(level) if cells is None else jnp.asarray(cells, bool)
    visited = counts > 0
    fraction = jnp.sum(visited & reachable) / jnp.maximum(jnp.sum(reachable), 1)
    return Coverage(
        counts=counts, visited=visited, reachable=reachable, fraction=fraction.astype(jnp.float32)
    )


# ---------------------------------------------------------------------------------------------
# The two domains by name.
# ---------------------------------------------------------------------------------------------


class _Domain(NamedTuple):
    sample: Callable[[jax.Array], MiniGridLevel]
    max_steps: int
    minigrid_id: str  # the official environment it reproduces


DOMAINS: dict[str, _Domain] = {
    # MiniGrid's defaults: FourRoomsEnv(max_steps=100); MultiRoomEnv's 20 * maxNumRooms.
    "fourrooms": _Domain(sample_fourrooms, 100, "MiniGrid-FourRooms-v0"),
    "multiroom": _Domain(sample_multiroom, 20 * 4, "MiniGrid-MultiRoom-N4-S5-v1"),
}
# Seed of the held-out level sets; training code draws its levels from its own run seed.
HELDOUT_SEED = 20_060_602


def _domain(name: str) -> _Domain:
    if name not in DOMAINS:
        raise ValueError(f"unknown MiniGrid environment {name!r}; choose one of {sorted(DOMAINS)}")
    return DOMAINS[name]


def make_minigrid(
    name: str,
) -> tuple[MiniGrid, MiniGridParams, Callable[[jax.Array], MiniGridLevel]]:
    """``(env, params, sample_fn)`` for ``"fourrooms"`` or ``"multiroom"`` (N4-S5), with
    MiniGrid's episode lengths (100 and 80 steps). ``sample_fn(key)`` draws one level; vmap it."""
    domain = _domain(name)
    env = MiniGrid()
    return env, env.default_params(max_steps=domain.max_steps), domain.sample


def heldout_levels(env: str, n: int) -> MiniGridLevel:
    """A fixed list of ``n`` levels of ``env`` (``"fourrooms"`` or ``"multiroom"``), batched.

    Level ``i`` is drawn from ``fold_in(key(HELDOUT_SEED + env index), i)``, so it is the same for
    every ``n`` (the first 10 of 100 are the 10), on every machine with JAX's default PRNG.
    """
    domain = _domain(env)
    if not is_integer(n) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    base = jax.random.key(HELDOUT_SEED + sorted(DOMAINS).index(env))
    keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(int(n)))
    return _batched(domain.sample)(keys)


@functools.cache
def _batched(sample: Callable[[jax.Array], MiniGridLevel]) -> Callable:
    # One jitted sampler per domain, so repeated calls do not trace and compile again.
    return jax.jit(jax.vmap(sample))


def stack_levels(levels: list[MiniGridLevel]) -> MiniGridLevel:
    """Stack levels of one shape (grid size and door slots) into a batched level."""
    shapes = {(np.shape(lv.wall_map), np.shape(lv.door_mask)) for lv in levels}
    if len(shapes) != 1:
        raise ValueError(f"cannot stack levels of different shapes (grid, doors): {sorted(shapes)}")
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *levels)


def index_level(levels: MiniGridLevel, i: int) -> MiniGridLevel:
    return jax.tree.map(lambda x: x[i], levels)
