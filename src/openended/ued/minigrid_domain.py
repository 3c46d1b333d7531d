"""UED on MiniGrid: FourRooms and MultiRoom-N4-S5 as :class:`~openended.ued.domain.Domain`\\ s.

The environment is :class:`openended.envs.minigrid.MiniGrid`, our exact JAX port of the official
``MiniGrid-FourRooms-v0`` and ``MiniGrid-MultiRoom-N4-S5-v1`` (checked against ``minigrid``
3.3.0 in ``tests/test_minigrid.py``), at the official episode lengths (100 and 80 steps; the
run's ``max_episode_steps`` is not used). The generator (DR) draws the official layouts'
distribution (``sample_fourrooms`` / ``sample_multiroom``), or with ``ued.generator="empty"``
(ACCEL's preset) the same grids with every inner wall and door removed; ACCEL's editor flips
inner wall cells and moves the goal; the held-out suite is :data:`HELDOUT_LEVELS` official
layouts drawn with the fixed seed of :func:`openended.envs.minigrid.heldout_levels`, the same on
every machine.

Registered as ``minigrid-fourrooms`` and ``minigrid-multiroom``: ``openended train --env
minigrid-fourrooms --algo accel``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from openended.envs import minigrid as mg
from openended.ued.domain import SHORTEST_PATH, Domain, HeldOutEntry, HeldOutSuite

HELDOUT_LEVELS = 8
"""Held-out official layouts per domain (``<Name>-0`` ... ``<Name>-7``)."""
GOAL_MOVE_PROB = 0.2
"""The share of ACCEL's edits that move the goal (the others flip one inner wall cell)."""

MINIGRID_ENV = mg.MiniGrid()


def edit_level(key: jax.Array, level: mg.MiniGridLevel, num_edits: int) -> mg.MiniGridLevel:
    """One level after ``num_edits`` random edits: each flips an inner cell between wall and
    floor, or (with probability :data:`GOAL_MOVE_PROB`) moves the goal there. Cells holding the
    agent, the goal or a door are never made walls; the goal only moves onto floor."""
    h, w = level.wall_map.shape

    def one(lvl: mg.MiniGridLevel, k: jax.Array) -> tuple[mg.MiniGridLevel, None]:
        k_kind, k_row, k_col = jax.random.split(k, 3)
        cell = jnp.stack(
            [jax.random.randint(k_row, (), 1, h - 1), jax.random.randint(k_col, (), 1, w - 1)]
        )
        at_agent = jnp.all(cell == lvl.agent_pos)
        at_goal = jnp.all(cell == lvl.goal_pos)
        at_door = jnp.any(jnp.all(lvl.door_pos == cell, -1) & lvl.door_mask)
        wall = lvl.wall_map[cell[0], cell[1]]
        move_goal = jax.random.uniform(k_kind) < GOAL_MOVE_PROB
        flip = ~move_goal & ~at_agent & ~at_goal & ~at_door
        goal_ok = move_goal & ~wall & ~at_agent & ~at_door
        lvl = lvl.replace(
            wall_map=lvl.wall_map.at[cell[0], cell[1]].set(jnp.where(flip, ~wall, wall)),
            goal_pos=jnp.where(goal_ok, cell, lvl.goal_pos).astype(lvl.goal_pos.dtype),
        )
        return lvl, None

    if not isinstance(num_edits, int) or num_edits < 0:
        raise ValueError(f"num_edits={num_edits!r} is invalid: allowed an integer >= 0")
    out, _ = jax.lax.scan(one, level, jax.random.split(key, num_edits))
    return out


def empty_rooms(levels: mg.MiniGridLevel) -> mg.MiniGridLevel:
    """``levels`` with every inner wall and door removed (ACCEL's "empty" start): the official
    grid size, agent and goal, inside the outer wall only."""
    inner = jnp.zeros(levels.wall_map.shape, bool).at[..., 1:-1, 1:-1].set(True)
    return levels.replace(
        wall_map=levels.wall_map & ~inner,
        door_pos=jnp.full_like(levels.door_pos, -1),
        door_mask=jnp.zeros_like(levels.door_mask),
        door_open=jnp.zeros_like(levels.door_open),
    )


def num_walls(levels: mg.MiniGridLevel) -> jax.Array:
    """Wall cells inside the outer wall, per level."""
    return levels.wall_map[..., 1:-1, 1:-1].sum((-1, -2))


def _suite(env: str, title: str) -> HeldOutSuite:
    horizon = mg.DOMAINS[env].max_steps
    levels = mg.heldout_levels(env, HELDOUT_LEVELS)
    return HeldOutSuite(
        env=MINIGRID_ENV,
        params_for=lambda t: mg.check_params(max_steps=t),
        levels={
            f"{title}-{i}": HeldOutEntry.fixed(mg.index_level(levels, i), horizon)
            for i in range(HELDOUT_LEVELS)
        },
    )


class _MiniGridDomain(Domain):
    encoder = "maze"  # the egocentric 7x7 view and the direction, as in the maze
    num_actions = mg.NUM_ACTIONS
    measure_names = ("walls", SHORTEST_PATH)
    generators = ("dr", "empty")
    minigrid: ClassVar[str] = ""
    title: ClassVar[str] = ""

    def __init__(self, cfg: Any):
        super().__init__(cfg)
        self.env = MINIGRID_ENV
        self.env_params = mg.check_params(max_steps=mg.DOMAINS[self.minigrid].max_steps)

    def sample(self, key: jax.Array, n: int) -> mg.MiniGridLevel:
        levels = jax.vmap(mg.DOMAINS[self.minigrid].sample)(jax.random.split(key, n))
        return empty_rooms(levels) if self.cfg.ued.generator == "empty" else levels

    def mutate(self, key: jax.Array, levels: mg.MiniGridLevel, num_edits: int) -> mg.MiniGridLevel:
        n = levels.agent_dir.shape[0]
        return jax.vmap(edit_level, (0, 0, None))(jax.random.split(key, n), levels, num_edits)

    def measures(self, levels: mg.MiniGridLevel) -> dict[str, jax.Array]:
        return {
            "walls": num_walls(levels).astype(jnp.float32),
            SHORTEST_PATH: jax.vmap(mg.shortest_path_length)(levels).astype(jnp.float32),
        }

    def render(self, level: mg.MiniGridLevel, tile: int = 16) -> np.ndarray:
        from openended.envs.minigrid_render import render_level

        return render_level(level, tile)


class _LazySuite:
    """The held-out suite built on first use (drawing it compiles the generator)."""

    def __init__(self, env: str, title: str):
        self.args, self.suite = (env, title), None

    def __get__(self, obj: Any, owner: Any) -> HeldOutSuite:
        if self.suite is None:
            self.suite = _suite(*self.args)
        return self.suite


class FourRoomsDomain(_MiniGridDomain):
    """``MiniGrid-FourRooms-v0``: 19x19, four rooms joined by gaps, 100 steps."""

    name = "minigrid-fourrooms"
    minigrid, title = "fourrooms", "FourRooms"
    heldout = _LazySuite("fourrooms", "FourRooms")  # type: ignore[assignment]


class MultiRoomDomain(_MiniGridDomain):
    """``MiniGrid-MultiRoom-N4-S5-v1``: four rooms of side at most 5 joined by doors, 80 steps."""

    name = "minigrid-multiroom"
    minigrid, title = "multiroom", "MultiRoom"
    heldout = _LazySuite("multiroom", "MultiRoom")  # type: ignore[assignment]
