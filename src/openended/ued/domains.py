"""The built-in jittable domains of chapter 4: mazes and lava grids (:mod:`openended.ued.domain`
says what a domain is).

Both store ``shortest_path`` (-1 if unsolvable), ``optimal_return`` and their obstacle count
per level, and evaluate zero-shot on their held-out suites through the generic evaluator.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.envs import lava as lv
from openended.envs import maze as mz
from openended.envs.maze_gen import edit_level, sample_dr, sample_empty, sample_fixed
from openended.envs.maze_suite import ALIASES, DEFAULT_SUITE, SUITE
from openended.ued.domain import Domain, HeldOutSuite

# One environment object per family, so compiled evaluators are shared across trainers.
MAZE_ENV = mz.Maze()
LAVA_ENV = lv.Lava()

MAZE_SUITE = HeldOutSuite(
    env=MAZE_ENV,
    params_for=lambda horizon: mz.MazeParams(max_steps=horizon),
    levels=SUITE,
    default=DEFAULT_SUITE,
    aliases=ALIASES,
    optimal_return=mz.optimal_return,
)
LAVA_SUITE = HeldOutSuite(
    env=LAVA_ENV,
    params_for=lambda horizon: lv.LavaParams(max_steps=horizon),
    levels=lv.LAVA_SUITE,
    optimal_return=lv.optimal_return,
)


class MazeDomain(Domain):
    """The partially observable maze of side ``maze_size``; ``ued.generator`` picks DR (up to
    ``ued.max_walls`` walls), empty rooms, or exactly ``max_walls`` walls drawn with
    replacement."""

    name = "maze"
    encoder = "maze"
    num_actions = mz.NUM_ACTIONS
    measure_names = ("walls", "shortest_path", "optimal_return")
    generators = ("dr", "empty", "fixed")
    heldout = MAZE_SUITE

    def __init__(self, cfg: Any):
        super().__init__(cfg)
        self.env = MAZE_ENV
        self.env_params = mz.MazeParams(max_steps=cfg.max_episode_steps)
        # The environment moves on actions 0-2 only, so MiniGrid's other four are no-ops that
        # take a step; only the student's action space grows.
        self.num_actions = getattr(cfg, "maze_actions", mz.NUM_ACTIONS)

    def sample(self, key: jax.Array, n: int) -> mz.MazeLevel:
        s, u = self.cfg.maze_size, self.cfg.ued
        if u.generator == "empty":
            gen = partial(sample_empty, height=s, width=s)
        elif u.generator == "fixed":
            gen = partial(sample_fixed, height=s, width=s, n_walls=u.max_walls)
        else:
            gen = partial(sample_dr, height=s, width=s, max_walls=u.max_walls)
        return jax.vmap(gen)(jax.random.split(key, n))

    def empty_levels(self, n: int) -> mz.MazeLevel:
        s = self.cfg.maze_size
        return mz.MazeLevel(
            wall_map=jnp.zeros((n, s, s), bool),
            goal_pos=jnp.zeros((n, 2), jnp.int32),
            agent_pos=jnp.ones((n, 2), jnp.int32),
            agent_dir=jnp.zeros((n,), jnp.int32),
        )

    def mutate(self, key: jax.Array, levels: mz.MazeLevel, num_edits: int) -> mz.MazeLevel:
        n = levels.agent_dir.shape[0]
        return jax.vmap(edit_level, (0, 0, None))(jax.random.split(key, n), levels, num_edits)

    def measures(self, levels: mz.MazeLevel) -> dict[str, jax.Array]:
        return maze_measures(levels, self.cfg.max_episode_steps)

    def render(self, level: mz.MazeLevel, tile: int = 16) -> np.ndarray:
        from openended.envs.maze_render import render_level

        return render_level(level, tile)


def maze_measures(levels: mz.MazeLevel, max_steps: int) -> dict[str, jax.Array]:
    """Per-level walls, grid shortest path (-1 if unsolvable) and exact optimal return."""
    return {
        "walls": mz.num_walls(levels).astype(jnp.float32),
        "shortest_path": jax.vmap(mz.shortest_path_length)(levels).astype(jnp.float32),
        "optimal_return": jax.vmap(partial(mz.optimal_return, max_steps=max_steps))(levels),
    }


class LavaDomain(Domain):
    """Lava grids of side ``maze_size``; DR places up to ``ued.max_walls`` lava tiles."""

    name = "lava"
    encoder = "grid"
    num_actions = lv.NUM_ACTIONS
    measure_names = ("lava", "shortest_path", "optimal_return")
    heldout = LAVA_SUITE

    def __init__(self, cfg: Any):
        super().__init__(cfg)
        self.env = LAVA_ENV
        self.env_params = lv.check_params(cfg.max_episode_steps, 5)

    def sample(self, key: jax.Array, n: int) -> lv.LavaLevel:
        s, u = self.cfg.maze_size, self.cfg.ued
        max_lava = 0 if u.generator == "empty" else u.max_walls
        gen = partial(lv.sample_dr, height=s, width=s, max_lava=max_lava)
        return jax.vmap(gen)(jax.random.split(key, n))

    def empty_levels(self, n: int) -> lv.LavaLevel:
        s = self.cfg.maze_size
        return lv.LavaLevel(
            wall_map=jnp.zeros((n, s, s), bool),
            lava_map=jnp.zeros((n, s, s), bool),
            goal_pos=jnp.zeros((n, 2), jnp.int32),
            agent_pos=jnp.ones((n, 2), jnp.int32),
        )

    def mutate(self, key: jax.Array, levels: lv.LavaLevel, num_edits: int) -> lv.LavaLevel:
        n = levels.goal_pos.shape[0]
        return jax.vmap(lv.edit_level, (0, 0, None))(jax.random.split(key, n), levels, num_edits)

    def measures(self, levels: lv.LavaLevel) -> dict[str, jax.Array]:
        t = self.cfg.max_episode_steps
        return {
            "lava": lv.num_lava(levels).astype(jnp.float32),
            "shortest_path": jax.vmap(lv.shortest_path_length)(levels).astype(jnp.float32),
            "optimal_return": jax.vmap(partial(lv.optimal_return, max_steps=t))(levels),
        }

    def render(self, level: lv.LavaLevel, tile: int = 16) -> np.ndarray:
        return lv.render_level(level, tile)
