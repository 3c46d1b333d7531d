"""Maze level generators and the ACCEL editor. All functions are jittable and vmappable."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from openended.envs.maze import MazeLevel


def _place_agent_and_goal(
    key: jax.Array, wall_map: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Pick two distinct free cells for goal and agent, clearing walls there if needed."""
    h, w = wall_map.shape
    k_goal, k_agent, k_dir = jax.random.split(key, 3)
    flat = jnp.arange(h * w)
    goal = jax.random.choice(k_goal, flat)
    agent = jax.random.choice(k_agent, flat, p=(flat != goal) / (h * w - 1))
    wall_map = wall_map.reshape(-1).at[goal].set(False).at[agent].set(False).reshape(h, w)
    to_pos = lambda i: jnp.stack([i // w, i % w]).astype(jnp.int32)
    agent_dir = jax.random.randint(k_dir, (), 0, 4, dtype=jnp.int32)
    return wall_map, to_pos(goal), to_pos(agent), agent_dir


def sample_dr(key: jax.Array, height: int = 13, width: int = 13, max_walls: int = 60) -> MazeLevel:
    """Domain randomisation: draw n ~ U{0..max_walls}, place n walls (without replacement), then
    goal and agent on free cells. The goal and agent never sit on a wall."""
    if max_walls < 0 or max_walls > height * width - 2:
        raise ValueError(
            f"max_walls={max_walls} is out of range: allowed 0..{height * width - 2} "
            f"for a {height}x{width} maze"
        )
    k_n, k_perm, k_rest = jax.random.split(key, 3)
    n = jax.random.randint(k_n, (), 0, max_walls + 1)
    order = jax.random.permutation(k_perm, height * width)
    walls = jnp.zeros(height * width, bool).at[order].set(jnp.arange(height * width) < n)
    # Sample goal/agent among cells that are free; fall back to clearing a wall if needed.
    walls = walls.reshape(height, width)
    k_goal, k_agent, k_dir = jax.random.split(k_rest, 3)
    free = ~walls.reshape(-1)
    goal = jax.random.choice(k_goal, height * width, p=free / free.sum())
    free_a = free.at[goal].set(False)
    agent = jax.random.choice(k_agent, height * width, p=free_a / free_a.sum())
    to_pos = lambda i: jnp.stack([i // width, i % width]).astype(jnp.int32)
    return MazeLevel(
        wall_map=walls,
        goal_pos=to_pos(goal),
        agent_pos=to_pos(agent),
        agent_dir=jax.random.randint(k_dir, (), 0, 4, dtype=jnp.int32),
    )


def sample_fixed(key: jax.Array, height: int = 13, width: int = 13, n_walls: int = 25) -> MazeLevel:
    """JaxUED's and minimax's generator: ``n_walls`` wall cells drawn uniformly *with*
    replacement (so repeats give fewer walls), then goal and agent on free cells."""
    if n_walls < 0 or n_walls > height * width - 2:
        raise ValueError(
            f"n_walls={n_walls} is out of range: allowed 0..{height * width - 2} "
            f"for a {height}x{width} maze"
        )
    k_walls, k_goal, k_agent, k_dir = jax.random.split(key, 4)
    cells = jax.random.randint(k_walls, (n_walls,), 0, height * width)
    free = jnp.ones(height * width, bool).at[cells].set(False)
    goal = jax.random.choice(k_goal, height * width, p=free / free.sum())
    free_a = free.at[goal].set(False)
    agent = jax.random.choice(k_agent, height * width, p=free_a / free_a.sum())
    to_pos = lambda i: jnp.stack([i // width, i % width]).astype(jnp.int32)
    return MazeLevel(
        wall_map=~free.reshape(height, width),
        goal_pos=to_pos(goal),
        agent_pos=to_pos(agent),
        agent_dir=jax.random.randint(k_dir, (), 0, 4, dtype=jnp.int32),
    )


def sample_empty(key: jax.Array, height: int = 13, width: int = 13) -> MazeLevel:
    """An empty room with a random goal and agent: ACCEL's simple starting point."""
    walls, goal, agent, agent_dir = _place_agent_and_goal(key, jnp.zeros((height, width), bool))
    return MazeLevel(wall_map=walls, goal_pos=goal, agent_pos=agent, agent_dir=agent_dir)


EDIT_ADD_WALL, EDIT_REMOVE_WALL, EDIT_MOVE_GOAL = 0, 1, 2


def edit_level(key: jax.Array, level: MazeLevel, num_edits: int = 5) -> MazeLevel:
    """Apply ``num_edits`` random edits, each one of: add a wall, remove a wall, move the goal.

    Edits never touch the agent's cell or the goal's cell (a wall added there is skipped, and the
    goal only moves to a free cell that is not the agent's), so the result is always valid.
    """
    h, w = level.wall_map.shape

    def one_edit(lvl: MazeLevel, k: jax.Array) -> tuple[MazeLevel, None]:
        k_kind, k_cell = jax.random.split(k)
        kind = jax.random.randint(k_kind, (), 0, 3)
        cell = jax.random.randint(k_cell, (), 0, h * w)
        pos = jnp.stack([cell // w, cell % w]).astype(jnp.int32)
        occupied = jnp.all(pos == lvl.agent_pos) | jnp.all(pos == lvl.goal_pos)
        flat = lvl.wall_map.reshape(-1)
        add = flat.at[cell].set(True).reshape(h, w)
        remove = flat.at[cell].set(False).reshape(h, w)
        wall_map = jnp.where(
            kind == EDIT_ADD_WALL,
            jnp.where(occupied, lvl.wall_map, add),
            jnp.where(kind == EDIT_REMOVE_WALL, remove, lvl.wall_map),
        )
        # Moving the goal: drawn among free, non-agent cells of the current map.
        agent_idx = lvl.agent_pos[0] * w + lvl.agent_pos[1]
        allowed = (~wall_map.reshape(-1)).at[agent_idx].set(False)
        new_goal_idx = jax.random.choice(k_cell, h * w, p=allowed / jnp.maximum(allowed.sum(), 1))
        new_goal = jnp.stack([new_goal_idx // w, new_goal_idx % w]).astype(jnp.int32)
        move = (kind == EDIT_MOVE_GOAL) & (allowed.sum() > 0)
        goal = jnp.where(move, new_goal, lvl.goal_pos)
        return lvl.replace(wall_map=wall_map, goal_pos=goal), None

    level, _ = jax.lax.scan(one_edit, level, jax.random.split(key, num_edits))
    return level
