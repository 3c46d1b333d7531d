"""Lava grids: the MiniHack lava environment of thesis fig. 4.1, as a functional JAX environment.

A level is a grid of walls and lava tiles with a goal and the agent's start. The agent moves in
the eight compass directions (diagonals included, as in NetHack, so a diagonal gap between two
lava tiles is a way through); moving into a wall or off the grid leaves it in place, stepping on
lava ends the episode with reward 0, reaching the goal at step ``t`` (0-based) pays
``1 - 0.9 (t + 1) / max_steps`` and ends the episode, and the episode times out after
``max_steps`` steps. The agent sees a ``view_size x view_size`` window centred on itself (walls,
lava, goal planes; outside the grid reads as wall), like MiniHack's cropped glyphs, so one policy
plays grids of any size.

Positions are ``(row, col)``. Text format: one line per row; ``#`` wall, ``L`` lava, ``.``
floor, ``G`` goal, ``@`` agent.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from openended.checks import check_integers, is_integer

# (drow, dcol): N, NE, E, SE, S, SW, W, NW.
MOVES = np.array([[-1, 0], [-1, 1], [0, 1], [1, 1], [1, 0], [1, -1], [0, -1], [-1, -1]], np.int32)
NUM_ACTIONS = 8
CH_WALL, CH_LAVA, CH_GOAL = 0, 1, 2
NUM_CHANNELS = 3


@struct.dataclass
class LavaLevel:
    wall_map: jax.Array  # bool[H, W]
    lava_map: jax.Array  # bool[H, W]
    goal_pos: jax.Array  # int32[2]
    agent_pos: jax.Array  # int32[2]


@struct.dataclass
class LavaParams:
    max_steps: int = struct.field(pytree_node=False, default=100)
    view_size: int = struct.field(pytree_node=False, default=5)


@struct.dataclass
class LavaState:
    level: LavaLevel
    agent_pos: jax.Array
    time: jax.Array
    done: jax.Array


@struct.dataclass
class LavaObs:
    image: jax.Array  # f32[V, V, 3]: wall (or outside), lava, goal
    aux: jax.Array  # f32[0]: nothing beyond the view (the "grid" encoder's convention)


def check_params(max_steps: int, view_size: int) -> LavaParams:
    check_integers((("max_steps", max_steps),), 1)
    if not is_integer(view_size) or view_size < 3 or view_size % 2 == 0:
        raise ValueError(f"view_size={view_size!r} is invalid: allowed an odd integer >= 3")
    return LavaParams(max_steps=max_steps, view_size=view_size)


def _lookup(grid: jax.Array, pos: jax.Array, outside: bool) -> jax.Array:
    h, w = grid.shape
    r, c = pos[..., 0], pos[..., 1]
    inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
    return jnp.where(inside, grid[jnp.clip(r, 0, h - 1), jnp.clip(c, 0, w - 1)], outside)


class Lava:
    """Stateless lava environment; every method is jittable and vmappable."""

    num_actions: int = NUM_ACTIONS

    def reset_to_level(
        self, key: jax.Array, level: LavaLevel, params: LavaParams
    ) -> tuple[LavaObs, LavaState]:
        del key
        state = LavaState(
            level=level,
            agent_pos=jnp.asarray(level.agent_pos, jnp.int32),
            time=jnp.zeros((), jnp.int32),
            done=jnp.zeros((), bool),
        )
        return self.get_obs(state, params), state

    def step(
        self, key: jax.Array, state: LavaState, action: jax.Array, params: LavaParams
    ) -> tuple[LavaObs, LavaState, jax.Array, jax.Array, dict]:
        del key
        target = state.agent_pos + jnp.asarray(MOVES)[jnp.asarray(action, jnp.int32)]
        blocked = _lookup(state.level.wall_map, target, True)
        pos = jnp.where(blocked, state.agent_pos, target)
        time = state.time + 1
        burnt = _lookup(state.level.lava_map, pos, False)
        at_goal = jnp.all(pos == state.level.goal_pos)
        reward = jnp.where(at_goal, 1.0 - 0.9 * time / params.max_steps, 0.0).astype(jnp.float32)
        done = at_goal | burnt | (time >= params.max_steps)
        state = state.replace(agent_pos=pos, time=time, done=done)
        return self.get_obs(state, params), state, reward, done, {"solved": at_goal}

    def get_obs(self, state: LavaState, params: LavaParams) -> LavaObs:
        v = params.view_size
        off = jnp.arange(v) - v // 2
        cells = state.agent_pos + jnp.stack(jnp.meshgrid(off, off, indexing="ij"), -1)
        wall = _lookup(state.level.wall_map, cells, True)
        lava = _lookup(state.level.lava_map, cells, False) & ~wall
        goal = jnp.all(cells == state.level.goal_pos, -1) & ~wall
        image = jnp.stack([wall, lava, goal], -1).astype(jnp.float32)
        return LavaObs(image=image, aux=jnp.zeros((0,), jnp.float32))


# ---------------------------------------------------------------------------------------------
# Shortest paths (8-connected, through floor only), validity and complexity; all jittable.
# ---------------------------------------------------------------------------------------------

_BIG = 1_000_000


def _shift(d: jax.Array, dr: int, dc: int) -> jax.Array:
    """out[p] = d[p - (dr, dc)], BIG outside."""
    h, w = d.shape
    p = jnp.pad(d, 1, constant_values=_BIG)
    return p[1 - dr : 1 - dr + h, 1 - dc : 1 - dc + w]


def shortest_path_length(level: LavaLevel) -> jax.Array:
    """Fewest moves from the start to the goal avoiding walls and lava, or -1 if there is none."""
    free = ~level.wall_map & ~level.lava_map
    h, w = free.shape
    d0 = jnp.full((h, w), _BIG, jnp.int32).at[level.agent_pos[0], level.agent_pos[1]].set(0)

    def body(carry):
        d, _ = carry
        nb = jnp.min(jnp.stack([_shift(d, int(r), int(c)) for r, c in MOVES]), 0) + 1
        nd = jnp.minimum(d, jnp.where(free, nb, _BIG))
        return nd, jnp.any(nd != d)

    d, _ = jax.lax.while_loop(lambda c: c[1], body, (d0, jnp.array(True)))
    g = jnp.minimum(d, _BIG)[level.goal_pos[0], level.goal_pos[1]]
    return jnp.where(g >= _BIG, -1, g)


def optimal_return(level: LavaLevel, max_steps: int = 100) -> jax.Array:
    n = shortest_path_length(level)
    ok = (n >= 1) & (n <= max_steps)
    return jnp.where(ok, 1.0 - 0.9 * n / max_steps, 0.0).astype(jnp.float32)


def num_lava(level: LavaLevel) -> jax.Array:
    return jnp.sum(level.lava_map, axis=(-2, -1))


def is_valid(level: LavaLevel) -> jax.Array:
    """Agent and goal inside, apart, and on floor (neither wall nor lava)."""
    h, w = level.wall_map.shape[-2:]

    def ok(p):
        inside = (p[0] >= 0) & (p[0] < h) & (p[1] >= 0) & (p[1] < w)
        return inside & ~_lookup(level.wall_map, p, True) & ~_lookup(level.lava_map, p, True)

    return ok(level.agent_pos) & ok(level.goal_pos) & jnp.any(level.agent_pos != level.goal_pos)


# ---------------------------------------------------------------------------------------------
# Generators and the ACCEL editor.
# ---------------------------------------------------------------------------------------------


def _pos(i: jax.Array, w: int) -> jax.Array:
    return jnp.stack([i // w, i % w]).astype(jnp.int32)


def sample_dr(key: jax.Array, height: int = 9, width: int = 9, max_lava: int = 20) -> LavaLevel:
    """Domain randomisation: n ~ U{0..max_lava} lava tiles, then goal and agent on floor."""
    if not 0 <= max_lava <= height * width - 2:
        raise ValueError(
            f"max_lava={max_lava} is out of range: allowed 0..{height * width - 2} "
            f"for a {height}x{width} grid"
        )
    k_n, k_perm, k_goal, k_agent = jax.random.split(key, 4)
    cells = height * width
    n = jax.random.randint(k_n, (), 0, max_lava + 1)
    order = jax.random.permutation(k_perm, cells)
    lava = jnp.zeros(cells, bool).at[order].set(jnp.arange(cells) < n)
    free = ~lava
    goal = jax.random.choice(k_goal, cells, p=free / free.sum())
    free_a = free.at[goal].set(False)
    agent = jax.random.choice(k_agent, cells, p=free_a / free_a.sum())
    return LavaLevel(
        wall_map=jnp.zeros((height, width), bool),
        lava_map=lava.reshape(height, width),
        goal_pos=_pos(goal, width),
        agent_pos=_pos(agent, width),
    )


def sample_empty(key: jax.Array, height: int = 9, width: int = 9) -> LavaLevel:
    """An empty room with a random goal and agent: ACCEL's simple start."""
    return sample_dr(key, height, width, max_lava=0)


def edit_level(key: jax.Array, level: LavaLevel, num_edits: int = 5) -> LavaLevel:
    """``num_edits`` random edits, each toggling lava on one cell (add or remove, thesis B.3.2).

    Lava is never put on the agent's or the goal's cell, nor on a wall, so levels stay valid.
    """
    h, w = level.wall_map.shape

    def one(lvl: LavaLevel, k: jax.Array) -> tuple[LavaLevel, None]:
        k_add, k_cell = jax.random.split(k)
        add = jax.random.bernoulli(k_add)
        cell = jax.random.randint(k_cell, (), 0, h * w)
        pos = _pos(cell, w)
        protected = (
            jnp.all(pos == lvl.agent_pos)
            | jnp.all(pos == lvl.goal_pos)
            | lvl.wall_map.reshape(-1)[cell]
        )
        flat = lvl.lava_map.reshape(-1)
        flat = flat.at[cell].set(jnp.where(add, ~protected, False))
        return lvl.replace(lava_map=flat.reshape(h, w)), None

    level, _ = jax.lax.scan(one, level, jax.random.split(key, num_edits))
    return level


# ---------------------------------------------------------------------------------------------
# Held-out levels: MiniGrid's LavaCrossing and LavaGap families, re-implemented from their
# description (Chevalier-Boisvert et al. 2018), at any size.
# ---------------------------------------------------------------------------------------------


def _crossing_once(key: jax.Array, size: int, num_rivers: int) -> LavaLevel:
    slots = (size - 1) // 2
    k_pick, k_gap = jax.random.split(key)
    # Candidate rivers: rows 1, 3, ... and columns 1, 3, ...; a mix of both crosses.
    pick = jax.random.permutation(k_pick, 2 * slots)[:num_rivers]
    horizontal = pick < slots
    offset = 2 * (pick % slots) + 1
    gaps = jax.random.randint(k_gap, (num_rivers,), 0, size)
    r, c = jnp.arange(size)[:, None], jnp.arange(size)[None, :]
    lava = jnp.zeros((size, size), bool)
    for i in range(num_rivers):
        on = jnp.broadcast_to(jnp.where(horizontal[i], r == offset[i], c == offset[i]), lava.shape)
        along = jnp.where(horizontal[i], c, r)
        lava = lava | (on & (along != gaps[i]))
    return LavaLevel(
        wall_map=jnp.zeros((size, size), bool),
        lava_map=lava,
        goal_pos=jnp.array([size - 1, size - 1], jnp.int32),
        agent_pos=jnp.array([0, 0], jnp.int32),
    )


def sample_lava_crossing(key: jax.Array, size: int = 7, num_rivers: int = 1) -> LavaLevel:
    """``num_rivers`` full-length lava rivers (rows or columns at odd offsets, so crossing ones
    mix) with one gap each; the agent starts top-left, the goal is bottom-right
    (MiniGrid's LavaCrossingS{size+2}N{n}). Layouts are redrawn until the goal is reachable."""
    if size < 5 or size % 2 == 0:
        raise ValueError(f"size={size} is invalid: allowed an odd integer >= 5")
    slots = (size - 1) // 2
    if not 1 <= num_rivers <= 2 * slots:
        raise ValueError(f"num_rivers={num_rivers} is invalid: allowed 1..{2 * slots}")

    def body(carry):
        k, _ = carry
        k, k_try = jax.random.split(k)
        return k, _crossing_once(k_try, size, num_rivers)

    first = _crossing_once(key, size, num_rivers)
    _, level = jax.lax.while_loop(
        lambda c: shortest_path_length(c[1]) < 0, body, (jax.random.fold_in(key, 1), first)
    )
    return level


def sample_lava_gap(key: jax.Array, size: int = 5) -> LavaLevel:
    """A lava column across the room with a single gap (LavaGapS{size+2})."""
    check_integers((("size", size),), 3)
    k_col, k_gap = jax.random.split(key)
    col = jax.random.randint(k_col, (), 1, size - 1)
    gap = jax.random.randint(k_gap, (), 0, size)
    r, c = jnp.arange(size)[:, None], jnp.arange(size)[None, :]
    lava = (c == col) & (r != gap)
    return LavaLevel(
        wall_map=jnp.zeros((size, size), bool),
        lava_map=lava,
        goal_pos=jnp.array([size - 1, size - 1], jnp.int32),
        agent_pos=jnp.array([0, 0], jnp.int32),
    )


# ---------------------------------------------------------------------------------------------
# Text format.
# ---------------------------------------------------------------------------------------------


class LavaFormatError(ValueError):
    """A level string that is not a valid lava grid; the message names row, column and char."""


def parse_level(text: str) -> LavaLevel:
    if not isinstance(text, str):
        raise LavaFormatError(
            f"a level is a string of rows of '#', 'L', '.', 'G', '@'; got {type(text).__name__} "
            f"{text!r}"
        )
    lines = [ln.strip() for ln in text.strip("\n").splitlines() if ln.strip()]
    if not lines:
        raise LavaFormatError("empty level string: expected rows of '#', 'L', '.', 'G', '@'")
    width = len(lines[0])
    walls = np.zeros((len(lines), width), bool)
    lava = np.zeros_like(walls)
    found: dict[str, tuple[int, int]] = {}
    for r, line in enumerate(lines):
        if len(line) != width:
            raise LavaFormatError(
                f"row {r} has {len(line)} characters, expected {width} like row 0: {line!r}"
            )
        for c, ch in enumerate(line):
            if ch == "#":
                walls[r, c] = True
            elif ch == "L":
                lava[r, c] = True
            elif ch in "G@":
                if ch in found:
                    raise LavaFormatError(
                        f"second {ch!r} at row {r}, column {c} (first at {found[ch]}); "
                        "a level has exactly one"
                    )
                found[ch] = (r, c)
            elif ch != ".":
                raise LavaFormatError(
                    f"invalid character {ch!r} at row {r}, column {c}; allowed: '#' wall, "
                    "'L' lava, '.' floor, 'G' goal, '@' agent"
                )
    for ch, name in (("G", "goal"), ("@", "agent")):
        if ch not in found:
            raise LavaFormatError(f"no {name} {ch!r} in the level; a level has exactly one")
    return LavaLevel(
        wall_map=walls,
        lava_map=lava,
        goal_pos=np.array(found["G"], np.int32),
        agent_pos=np.array(found["@"], np.int32),
    )


def format_level(level: LavaLevel) -> str:
    walls, lava = np.asarray(level.wall_map), np.asarray(level.lava_map)
    if walls.ndim != 2:
        raise ValueError(f"format_level takes one level, got wall_map of shape {walls.shape}")
    grid = np.where(walls, "#", np.where(lava, "L", ".")).astype("<U1")
    grid[tuple(np.asarray(level.goal_pos))] = "G"
    grid[tuple(np.asarray(level.agent_pos))] = "@"
    return "\n".join("".join(row) for row in grid)


# ---------------------------------------------------------------------------------------------
# Rendering.
# ---------------------------------------------------------------------------------------------

COLORS = {
    "floor": (40, 40, 40),
    "wall": (130, 130, 130),
    "lava": (230, 90, 20),
    "goal": (40, 200, 60),
    "agent": (220, 30, 30),
}


def render_level(level: LavaLevel, tile: int = 16, agent_pos: Any = None) -> np.ndarray:
    """RGB ``uint8[H tile, W tile, 3]`` of one level; the agent (a disc) at ``agent_pos`` if
    given, else at its start."""
    check_integers((("tile", tile),), 4)
    walls, lava = np.asarray(level.wall_map), np.asarray(level.lava_map)
    h, w = walls.shape
    cell = np.empty((h, w, 3), np.uint8)
    cell[:] = COLORS["floor"]
    cell[lava] = COLORS["lava"]
    cell[walls] = COLORS["wall"]
    gr, gc = (int(x) for x in np.asarray(level.goal_pos))
    cell[gr, gc] = COLORS["goal"]
    img = np.repeat(np.repeat(cell, tile, 0), tile, 1)
    img[::tile, :] = img[:, ::tile] = 0  # grid lines
    ar, ac = (int(x) for x in np.asarray(level.agent_pos if agent_pos is None else agent_pos))
    yy, xx = np.mgrid[:tile, :tile] - (tile - 1) / 2
    disc = yy**2 + xx**2 <= (0.35 * tile) ** 2
    img[ar * tile : (ar + 1) * tile, ac * tile : (ac + 1) * tile][disc] = COLORS["agent"]
    return img


def stack_levels(levels: list[LavaLevel]) -> LavaLevel:
    shapes = {np.asarray(lv.wall_map).shape for lv in levels}
    if len(shapes) != 1:
        raise ValueError(f"cannot stack levels of different sizes: {sorted(shapes)}")
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *levels)


# ---------------------------------------------------------------------------------------------
# Held-out suite.
# ---------------------------------------------------------------------------------------------

# A hand-made level only diagonal moves solve (fig. 4.1's point): the lava wall has no gap, but
# its tiles touch corner to corner at the offset, so the agent slips through diagonally.
DIAGONAL_ESCAPE = """
@...L...
....L...
....L...
...L....
...L....
...L...G
"""


@dataclasses.dataclass(frozen=True)
class LavaSuiteEntry:
    sample: Callable[[jax.Array], LavaLevel]
    max_steps: int


def _fixed(text: str) -> Callable[[jax.Array], LavaLevel]:
    level = jax.device_put(parse_level(text))  # as HeldOutEntry.fixed: no compile per leaf
    return lambda key: level


def _minigrid_horizon(size: int) -> int:
    return 4 * (size + 2) ** 2  # MiniGrid's max_steps, its grid counting the border walls


LAVA_SUITE: dict[str, LavaSuiteEntry] = {
    "LavaGapS5": LavaSuiteEntry(partial(sample_lava_gap, size=3), _minigrid_horizon(3)),
    "LavaGapS7": LavaSuiteEntry(partial(sample_lava_gap, size=5), _minigrid_horizon(5)),
    "LavaCrossingS9N1": LavaSuiteEntry(
        partial(sample_lava_crossing, size=7, num_rivers=1), _minigrid_horizon(7)
    ),
    "LavaCrossingS9N2": LavaSuiteEntry(
        partial(sample_lava_crossing, size=7, num_rivers=2), _minigrid_horizon(7)
    ),
    "LavaCrossingS9N3": LavaSuiteEntry(
        partial(sample_lava_crossing, size=7, num_rivers=3), _minigrid_horizon(7)
    ),
    "LavaCrossingS11N5": LavaSuiteEntry(
        partial(sample_lava_crossing, size=9, num_rivers=5), _minigrid_horizon(9)
    ),
    "DiagonalEscape": LavaSuiteEntry(_fixed(DIAGONAL_ESCAPE), _minigrid_horizon(8)),
}


def get_lava_suite_entry(name: str) -> LavaSuiteEntry:
    if name not in LAVA_SUITE:
        raise ValueError(f"unknown lava suite level {name!r}; allowed: {sorted(LAVA_SUITE)}")
    return LAVA_SUITE[name]
