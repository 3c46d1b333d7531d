"""What a curriculum needs to know about an environment family, behind one small interface.

A domain owns the environment and its parameters, the policy's encoder, the level generators,
the ACCEL editor, the per-level complexity measures the buffer stores (always
``shortest_path`` (-1 if unsolvable) and ``optimal_return``, plus the domain's obstacle
counts), and zero-shot evaluation on its held-out suite. ``UEDTrainer`` is written against this
interface, so DR, PLR, Robust PLR and ACCEL run unchanged on mazes and on lava grids.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp

from openended.envs import lava as lv
from openended.envs import maze as mz
from openended.envs.maze_gen import edit_level, sample_dr, sample_empty, sample_fixed
from openended.ued.config import TrainConfig


class MazeDomain:
    name = "maze"
    encoder = "maze"
    num_actions = mz.NUM_ACTIONS
    counts = ("walls",)

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.env = mz.Maze()
        self.env_params = mz.MazeParams(max_steps=cfg.max_episode_steps)

    def generate(self, key: jax.Array, n: int) -> mz.MazeLevel:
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

    def edit(self, key: jax.Array, levels: mz.MazeLevel, num_edits: int) -> mz.MazeLevel:
        n = levels.agent_dir.shape[0]
        return jax.vmap(edit_level, (0, 0, None))(jax.random.split(key, n), levels, num_edits)

    def complexity(self, levels: mz.MazeLevel) -> dict[str, jax.Array]:
        t = self.cfg.max_episode_steps
        return {
            "walls": mz.num_walls(levels).astype(jnp.float32),
            "shortest_path": jax.vmap(mz.shortest_path_length)(levels).astype(jnp.float32),
            "optimal_return": jax.vmap(partial(mz.optimal_return, max_steps=t))(levels),
        }

    def evaluate(self, net: Any, params: Any, key: jax.Array, names: Any, episodes: int):
        from openended.ued.zeroshot import evaluate_suite

        return evaluate_suite(net, params, key, names, episodes)

    def curve(self, net: Any, params: Any, key: jax.Array, names: Any, episodes: int):
        from openended.ued.zeroshot import suite_solved_rates

        return suite_solved_rates(net, params, key, names, episodes, "maze")


class LavaDomain:
    """Lava grids of side ``maze_size``; DR places up to ``ued.max_walls`` lava tiles."""

    name = "lava"
    encoder = "grid"
    num_actions = lv.NUM_ACTIONS
    counts = ("lava",)

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg
        self.env = lv.Lava()
        self.env_params = lv.check_params(cfg.max_episode_steps, 5)

    def generate(self, key: jax.Array, n: int) -> lv.LavaLevel:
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

    def edit(self, key: jax.Array, levels: lv.LavaLevel, num_edits: int) -> lv.LavaLevel:
        n = levels.goal_pos.shape[0]
        return jax.vmap(lv.edit_level, (0, 0, None))(jax.random.split(key, n), levels, num_edits)

    def complexity(self, levels: lv.LavaLevel) -> dict[str, jax.Array]:
        t = self.cfg.max_episode_steps
        return {
            "lava": lv.num_lava(levels).astype(jnp.float32),
            "shortest_path": jax.vmap(lv.shortest_path_length)(levels).astype(jnp.float32),
            "optimal_return": jax.vmap(partial(lv.optimal_return, max_steps=t))(levels),
        }

    def evaluate(self, net: Any, params: Any, key: jax.Array, names: Any, episodes: int):
        from openended.ued.zeroshot import evaluate_lava_suite

        return evaluate_lava_suite(net, params, key, names, episodes)

    def curve(self, net: Any, params: Any, key: jax.Array, names: Any, episodes: int):
        from openended.ued.zeroshot import suite_solved_rates

        return suite_solved_rates(net, params, key, names, episodes, "lava")


DOMAINS = {"maze": MazeDomain, "lava": LavaDomain}


def make_domain(cfg: TrainConfig) -> MazeDomain | LavaDomain:
    return DOMAINS[cfg.env](cfg)
