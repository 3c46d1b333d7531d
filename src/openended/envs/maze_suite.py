"""The held-out zero-shot suite for the maze: named human-designed layouts and procedural families.

Zero-shot transfer (thesis table B.1) is measured on levels the student never trains on, so the
suite must be the *same* levels the literature reports on, or numbers are not comparable. The
eight fixed 13x13 layouts are published benchmark data (Dennis et al. 2020, PAIRED; Jiang et al.
2021, Robust PLR; Parker-Holder et al. 2022, ACCEL), shipped as data in JaxUED
(``jaxued/environments/maze/level.py``) and minimax (``minimax/envs/maze/maze_ood.py``); ours are
transcribed cell for cell and a test compares them against an installed copy of either package.
The procedural families (corridors, FourRooms, SimpleCrossing, PerfectMaze) are re-implemented
here as jittable, vmappable generators following the published descriptions (MiniGrid,
Chevalier-Boisvert et al. 2018; the corridor and PerfectMaze levels of Jiang et al. 2021).

Evaluation horizons (``SuiteEntry.max_steps``): rewards are ``1 - 0.9 t / T``, so returns depend on
the horizon and peers disagree on it (minimax evaluates its fixed 13x13 mazes at
``2 (h+2)(w+2) = 450`` steps, JaxUED at the training horizon). We evaluate every level that fits
in the 13x13 training grid (the eight fixed layouts, SmallCorridor, PerfectMaze13 and the 9x9
SimpleCrossing, for which minimax would use MiniGrid's ``4 (h+2)(w+2) = 484``) at the training
horizon of 250 steps, so a zero-shot return means the same thing as a training return. Larger
levels need more steps just to be traversed, so they take minimax's horizons: FourRooms (17x17)
250, as minimax sets it; LargeCorridor and PerfectMaze19 ``2 (19+2)^2 = 882``; PerfectMaze51
``2 (51+2)^2 = 5618`` (the thesis' "over 5k steps", line 938). Report solved rates alongside
returns and state the horizon.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from openended.envs.maze import DIR_TO_VEC, MazeLevel, MazeParams, parse_level

TRAIN_HORIZON = 250

# ---------------------------------------------------------------------------------------------
# Fixed layouts. Published benchmark data (PAIRED / Robust PLR / ACCEL zero-shot mazes), as
# shipped by JaxUED (jaxued/environments/maze/level.py, Apache-2.0) and minimax
# (minimax/envs/maze/maze_ood.py, Apache-2.0). Interior only; the border is
# wall. "StandardMaze", "StandardMaze2", "StandardMaze3" are the thesis' "Maze", "Maze2", "Maze3".
# ---------------------------------------------------------------------------------------------

FIXED_LAYOUTS: dict[str, str] = {
    "SixteenRooms": """
...#..#..#...
.>.......#...
...#..#......
#.###.##.###.
...#.........
......#..#...
##.#.##.###.#
...#.....#...
...#..#......
.####.##.#.##
...#..#..#...
......#....G.
...#.....#...
""",
    "SixteenRooms2": """
...#.....#...
.>....#..#...
...#..#..#...
####.##.###.#
...#..#......
......#..#...
#.#####.#####
...#..#..#...
...#.........
##.##.##.####
...#..#..#...
......#....G.
...#..#..#...
""",
    "Labyrinth": """
.............
.###########.
.#.........#.
.#.#######.#.
.#.#.....#.#.
.#.#.###.#.#.
.#.#.#G#.#.#.
.#.#.#.#.#.#.
.#...#...#.#.
.#########.#.
.....#.....#.
####.#.#####.
>....#.......
""",
    "Labyrinth2": """
>#...........
.#.#########.
.#.#.......#.
.#.#.#####.#.
.#.#.#...#.#.
...#.#.#.#.#.
####.#G#.#.#.
...#.###.#.#.
.#.#.....#.#.
.#.#######.#.
.#.........#.
.###########.
.............
""",
    "LabyrinthFlipped": """
.............
.###########.
.#.........#.
.#.#######.#.
.#.#.....#.#.
.#.#.###.#.#.
.#.#.#G#.#.#.
.#.#.#.#.#.#.
.#.#...#...#.
.#.#########.
.#.....#.....
.#####.#.####
.......#....<
""",
    "StandardMaze": """
.....#>...#..
.###.####.##.
.#...........
.########.###
........#....
######.#####.
....#..#.....
.##...##.####
..#.#..#...#.
#.#.##.###.#.
#.#..#...#...
#.##.###.###.
...#..G#.#...
""",
    "StandardMaze2": """
...#.#....#..
.#.#.####...#
.#........#..
.########.###
...#..#.#.#.G
##.#.##.#.#..
>#.#....#.##.
.#.##.###..#.
.#..#..###.#.
.##.##.#.#.#.
.#...#.#.#.#.
.#.#.#.#.#.#.
...#...#.....
""",
    "StandardMaze3": """
...>#.#......
.####.#.####.
.#....#.#....
...####.#.#.#
##.#....#.#..
...#.##.#.##.
.#.#.#..#..#G
.#.#.#.###.##
.#...#.#.#...
.###.#.#.###.
.#...#.#...#.
.#.###.#.#.#.
.#...#...#...
""",
}
FIXED_LAYOUTS = {name: text.strip("\n") for name, text in FIXED_LAYOUTS.items()}


def fixed_level(name: str) -> MazeLevel:
    """A named fixed layout as a host-side (numpy) level; use the suite entry to get JAX arrays."""
    if name not in FIXED_LAYOUTS:
        raise ValueError(f"unknown fixed layout {name!r}; allowed: {', '.join(FIXED_LAYOUTS)}")
    return parse_level(FIXED_LAYOUTS[name])


def _constant_sampler(name: str) -> Callable[[jax.Array], MazeLevel]:
    # Parsed lazily (and once) so importing the module never touches a JAX device.
    @functools.cache
    def host_level() -> MazeLevel:
        return fixed_level(name)

    def sample(key: jax.Array) -> MazeLevel:
        del key  # a fixed layout; accepting a key keeps every suite entry interchangeable
        return jax.tree.map(jnp.asarray, host_level())

    return sample


# ---------------------------------------------------------------------------------------------
# Shared helpers for the procedural families.
# ---------------------------------------------------------------------------------------------


def _pos(flat_index: jax.Array, width: int) -> jax.Array:
    return jnp.stack([flat_index // width, flat_index % width]).astype(jnp.int32)


def _random_goal_agent(
    key: jax.Array, wall_map: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Goal and agent on two distinct free cells, uniform, and a uniform direction.

    minimax's FourRooms builds an agent mask without the goal and then samples from the wrong
    mask, so its agent can start on the goal; drawing the agent from the free cells minus the
    goal rules that out.
    """
    h, w = wall_map.shape
    k_goal, k_agent, k_dir = jax.random.split(key, 3)
    free = ~wall_map.reshape(-1)
    goal = jax.random.categorical(k_goal, jnp.where(free, 0.0, -jnp.inf))
    free_for_agent = free & (jnp.arange(h * w) != goal)
    agent = jax.random.categorical(k_agent, jnp.where(free_for_agent, 0.0, -jnp.inf))
    agent_dir = jax.random.randint(k_dir, (), 0, 4, dtype=jnp.int32)
    return _pos(goal, w), _pos(agent, w), agent_dir


def _require_odd(name: str, **sizes: int) -> None:
    for dim, value in sizes.items():
        if value < 5 or value % 2 == 0:
            raise ValueError(f"{name} needs an odd {dim} >= 5, got {dim}={value}")


# ---------------------------------------------------------------------------------------------
# Corridors: vertical dead-end corridors above and below a central wall, the agent at the left
# end of that wall; the goal sits at the inner end of one corridor, chosen at random.
# ---------------------------------------------------------------------------------------------


class CorridorLayout(NamedTuple):
    wall_map: np.ndarray  # bool[n, n]
    goal_choices: np.ndarray  # int32[k, 2], (row, col)
    agent_pos: np.ndarray  # int32[2]


def corridor_layout(size: int) -> CorridorLayout:
    """The static part of a corridor level: its walls, candidate goals and start.

    For ``size`` 13 and 19 these are SmallCorridor and LargeCorridor of the Robust PLR zero-shot
    set: walls on the odd columns of every row but the first and last, a wall across the middle
    row (open at both ends), and a goal slot at the middle end of each inner corridor.
    """
    _require_odd("corridor_layout", size=size)
    walls = np.zeros((size, size), dtype=bool)
    walls[1:-1, 1::2] = True
    mid = size // 2
    walls[mid, 1:-1] = True
    cols = np.arange(2, size - 2, 2)
    goals = np.concatenate(
        [np.stack([np.full_like(cols, r), cols], axis=1) for r in (mid - 1, mid + 1)]
    ).astype(np.int32)
    return CorridorLayout(walls, goals, np.array([mid, 0], np.int32))


def sample_corridor(key: jax.Array, size: int = 13) -> MazeLevel:
    """A corridor level with the goal in a uniformly chosen corridor; the agent faces east, as
    the published levels effectively do (minimax's ``None`` direction falls back to 0)."""
    layout = corridor_layout(size)
    idx = jax.random.randint(key, (), 0, len(layout.goal_choices))
    return MazeLevel(
        wall_map=jnp.asarray(layout.wall_map),
        goal_pos=jnp.asarray(layout.goal_choices)[idx],
        agent_pos=jnp.asarray(layout.agent_pos),
        agent_dir=jnp.zeros((), jnp.int32),
    )


# ---------------------------------------------------------------------------------------------
# FourRooms (MiniGrid-FourRooms-v0: 19x19 with border, so 17x17 interior).
# ---------------------------------------------------------------------------------------------


def sample_four_rooms(key: jax.Array, size: int = 17) -> MazeLevel:
    """Four rooms split by a cross of walls with one random door in each of the four wall arms;
    random goal, start and direction. The doors keep all four rooms on a cycle, so it is always
    solvable."""
    _require_odd("sample_four_rooms", size=size)
    mid = size // 2
    k_doors, k_rest = jax.random.split(key)
    # Door i in arm i: offsets in [0, mid) shifted into the first or second half of the line.
    doors = jax.random.randint(k_doors, (4,), 0, mid) + jnp.array([0, mid + 1, 0, mid + 1])
    walls = jnp.zeros((size, size), bool).at[mid, :].set(True).at[:, mid].set(True)
    walls = walls.at[mid, doors[:2]].set(False).at[doors[2:], mid].set(False)
    goal, agent, agent_dir = _random_goal_agent(k_rest, walls)
    return MazeLevel(wall_map=walls, goal_pos=goal, agent_pos=agent, agent_dir=agent_dir)


# ---------------------------------------------------------------------------------------------
# SimpleCrossing (MiniGrid-SimpleCrossingS11N5-v0: 9x9 interior, 5 wall lines).
# ---------------------------------------------------------------------------------------------


def sample_simple_crossing(key: jax.Array, size: int = 9, num_crossings: int = 5) -> MazeLevel:
    """Full-length wall lines on a random subset of the odd rows and columns, each with exactly
    one opening, placed so that a monotone (east/south) path leads from the top-left start to the
    bottom-right goal, as in MiniGrid's CrossingEnv with wall obstacles.

    The crossing order is the order in which the chosen lines appear in one random permutation,
    so each interleaving of east and south crossings is equally likely.
    """
    _require_odd("sample_simple_crossing", size=size)
    n_lines = (size - 1) // 2
    if not 0 <= num_crossings <= 2 * n_lines:
        raise ValueError(
            f"num_crossings={num_crossings} is out of range for size {size}: "
            f"allowed 0..{2 * n_lines} (one per odd row or column)"
        )
    k_lines, k_open = jax.random.split(key)
    positions = 1 + 2 * jnp.arange(n_lines)
    # Line ids 0..n_lines-1 are columns (crossed going east), the rest are rows (going south).
    chosen = jax.random.permutation(k_lines, 2 * n_lines)[:num_crossings]
    selected = jnp.zeros(2 * n_lines, bool).at[chosen].set(True)
    col_sel, row_sel = selected[:n_lines], selected[n_lines:]
    col_mask = jnp.zeros(size, bool).at[positions].set(col_sel)
    row_mask = jnp.zeros(size, bool).at[positions].set(row_sel)
    walls = row_mask[:, None] | col_mask[None, :]
    # Band boundaries: -1, the chosen lines in order, then the far border (unchosen -> size).
    col_limits = jnp.concatenate([jnp.array([-1]), jnp.sort(jnp.where(col_sel, positions, size))])
    row_limits = jnp.concatenate([jnp.array([-1]), jnp.sort(jnp.where(row_sel, positions, size))])
    r_band = c_band = jnp.zeros((), jnp.int32)
    for t in range(num_crossings):
        east = chosen[t] < n_lines
        k_r, k_c = jax.random.split(jax.random.fold_in(k_open, t))
        row_in_band = jax.random.randint(k_r, (), row_limits[r_band] + 1, row_limits[r_band + 1])
        col_in_band = jax.random.randint(k_c, (), col_limits[c_band] + 1, col_limits[c_band + 1])
        open_r = jnp.where(east, row_in_band, row_limits[r_band + 1])
        open_c = jnp.where(east, col_limits[c_band + 1], col_in_band)
        walls = walls.at[open_r, open_c].set(False)
        c_band = c_band + east
        r_band = r_band + ~east
    return MazeLevel(
        wall_map=walls,
        goal_pos=jnp.array([size - 1, size - 1], jnp.int32),
        agent_pos=jnp.zeros(2, jnp.int32),
        agent_dir=jnp.zeros((), jnp.int32),
    )


# ---------------------------------------------------------------------------------------------
# PerfectMaze: a spanning tree of the even-coordinate lattice, carved by a randomised DFS.
# ---------------------------------------------------------------------------------------------


def perfect_maze_walls(key: jax.Array, height: int, width: int) -> jax.Array:
    """Wall map of a perfect maze (exactly one path between any two free cells).

    Lattice nodes are the cells with both coordinates even; the cell between two adjacent nodes
    is an edge, carved when the recursive backtracker first walks it. The explicit stack runs in a
    ``lax.while_loop`` that stops once every node is visited (fewer than ``2 * nodes`` steps), so
    the generator jits and vmaps at any size.
    """
    _require_odd("perfect_maze_walls", height=height, width=width)
    nh, nw = (height + 1) // 2, (width + 1) // 2
    n_nodes = nh * nw
    dirs = jnp.asarray(DIR_TO_VEC)
    k_start, k_walk = jax.random.split(key)
    start_idx = jax.random.randint(k_start, (), 0, n_nodes)
    start = jnp.stack([start_idx // nw, start_idx % nw]).astype(jnp.int32)
    walls = jnp.ones((height, width), bool).at[2 * start[0], 2 * start[1]].set(False)
    visited = jnp.zeros((nh, nw), bool).at[start[0], start[1]].set(True)
    stack = jnp.zeros((n_nodes, 2), jnp.int32).at[0].set(start)

    def cond(carry):
        return carry[4] < n_nodes

    def body(carry):
        walls, visited, stack, sp, n_visited, step = carry
        top = stack[sp - 1]
        nbrs = top + dirs  # [4, 2]
        inside = (nbrs[:, 0] >= 0) & (nbrs[:, 0] < nh) & (nbrs[:, 1] >= 0) & (nbrs[:, 1] < nw)
        seen = visited[jnp.clip(nbrs[:, 0], 0, nh - 1), jnp.clip(nbrs[:, 1], 0, nw - 1)]
        open_ = inside & ~seen
        advance = jnp.any(open_)
        u = jax.random.uniform(jax.random.fold_in(k_walk, step), (4,))
        choice = jnp.argmax(jnp.where(open_, u, -1.0))
        nxt = nbrs[choice]
        edge = 2 * top + dirs[choice]
        # When backtracking, every write below rewrites the value already there.
        walls = walls.at[edge[0], edge[1]].set(walls[edge[0], edge[1]] & ~advance)
        walls = walls.at[2 * nxt[0], 2 * nxt[1]].set(walls[2 * nxt[0], 2 * nxt[1]] & ~advance)
        visited = visited.at[nxt[0], nxt[1]].set(visited[nxt[0], nxt[1]] | advance)
        stack = stack.at[sp].set(jnp.where(advance, nxt, stack[sp]))
        sp = jnp.where(advance, sp + 1, sp - 1)
        return walls, visited, stack, sp, n_visited + advance, step + 1

    init = (walls, visited, stack, jnp.int32(1), jnp.int32(1), jnp.int32(0))
    return jax.lax.while_loop(cond, body, init)[0]


def sample_perfect_maze(key: jax.Array, size: int = 13) -> MazeLevel:
    """A perfect maze with goal, start and direction uniform over its free cells."""
    k_walls, k_rest = jax.random.split(key)
    walls = perfect_maze_walls(k_walls, size, size)
    goal, agent, agent_dir = _random_goal_agent(k_rest, walls)
    return MazeLevel(wall_map=walls, goal_pos=goal, agent_pos=agent, agent_dir=agent_dir)


# ---------------------------------------------------------------------------------------------
# Registry.
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SuiteEntry:
    """One zero-shot level family. ``sample`` is jittable and vmappable for every entry (fixed
    layouts ignore the key), so evaluation code treats all entries alike."""

    name: str
    size: tuple[int, int]
    max_steps: int
    fixed: bool
    sampler: Callable[[jax.Array], MazeLevel] = field(repr=False, compare=False)
    source: str = ""

    def sample(self, key: jax.Array) -> MazeLevel:
        return self.sampler(key)

    def make_params(self, view_size: int = 5) -> MazeParams:
        """Environment parameters at this entry's evaluation horizon."""
        return MazeParams(max_steps=self.max_steps, view_size=view_size)


def _minimax_horizon(size: int) -> int:
    # minimax's rule for its larger singleton and PerfectMaze levels: 2 (h + 2) (w + 2).
    return 2 * (size + 2) ** 2


_FIXED_SOURCE = "PAIRED/Robust PLR/ACCEL zero-shot maze (JaxUED level.py, minimax maze_ood.py)"


def _build_suite() -> dict[str, SuiteEntry]:
    entries = [
        SuiteEntry(name, (13, 13), TRAIN_HORIZON, True, _constant_sampler(name), _FIXED_SOURCE)
        for name in FIXED_LAYOUTS
    ]
    entries += [
        SuiteEntry(
            "SmallCorridor",
            (13, 13),
            TRAIN_HORIZON,
            False,
            functools.partial(sample_corridor, size=13),
            "Robust PLR SmallCorridor: goal at the end of one of 10 corridors",
        ),
        SuiteEntry(
            "LargeCorridor",
            (19, 19),
            _minimax_horizon(19),
            False,
            functools.partial(sample_corridor, size=19),
            "Robust PLR LargeCorridor: goal at the end of one of 16 corridors",
        ),
        SuiteEntry(
            "FourRooms",
            (17, 17),
            250,  # minimax's FourRooms horizon
            False,
            functools.partial(sample_four_rooms, size=17),
            "MiniGrid-FourRooms-v0 (17x17 interior)",
        ),
        SuiteEntry(
            "SimpleCrossing",
            (9, 9),
            TRAIN_HORIZON,
            False,
            functools.partial(sample_simple_crossing, size=9, num_crossings=5),
            "MiniGrid-SimpleCrossingS11N5-v0 (9x9 interior, 5 wall lines)",
        ),
    ]
    for size, horizon in (
        (13, TRAIN_HORIZON),
        (19, _minimax_horizon(19)),
        (51, _minimax_horizon(51)),
    ):
        entries.append(
            SuiteEntry(
                f"PerfectMaze{size}",
                (size, size),
                horizon,
                False,
                functools.partial(sample_perfect_maze, size=size),
                f"Robust PLR / ACCEL PerfectMaze, {size}x{size}, randomised DFS",
            )
        )
    return {entry.name: entry for entry in entries}


SUITE: dict[str, SuiteEntry] = _build_suite()
# Names used by peers and the thesis for the same entries.
ALIASES: dict[str, str] = {
    "PerfectMazeMedium": "PerfectMaze19",
    "PerfectMazeLarge": "PerfectMaze51",
}
# Zero-shot evaluation set: the eight fixed layouts, the four procedural MiniGrid-style families
# of thesis table B.1, and PerfectMaze at the training size and at table B.1's medium size.
# PerfectMaze51 is the separate large-maze experiment (thesis line 938).
DEFAULT_SUITE: tuple[str, ...] = (
    *FIXED_LAYOUTS,
    "SmallCorridor",
    "LargeCorridor",
    "FourRooms",
    "SimpleCrossing",
    "PerfectMaze13",
    "PerfectMaze19",
)


def get_suite_entry(name: str) -> SuiteEntry:
    """Look up an entry by name or alias, failing with the list of what is allowed."""
    entry = SUITE.get(ALIASES.get(name, name))
    if entry is None:
        allowed = ", ".join([*SUITE, *ALIASES])
        raise ValueError(f"unknown suite level {name!r}; allowed: {allowed}")
    return entry


def get_suite_level(name: str, key: jax.Array) -> MazeLevel:
    """Sample one level of the named suite entry (the key is ignored for fixed layouts)."""
    return get_suite_entry(name).sample(key)
