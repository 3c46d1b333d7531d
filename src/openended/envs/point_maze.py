"""A deceptive 2-D point maze in JAX: the goal sits behind a U-shaped wall (the DvD point task).

The arena is the square [-1, 1]^2. The agent starts below a cup-shaped wall that opens towards
it; the goal lies above the cup's closed top. Heading straight for the goal leads into the cup,
where the distance to the goal is small but cannot shrink further: a local optimum for any
method that greedily reduces the distance. Reaching the goal needs a detour around the cup's
side, first *away* from the goal.

Dynamics: the action in [-1, 1]^2 (clipped) is a velocity scaled by `max_speed`. A move whose
segment crosses a wall is cancelled (the agent stays), and positions are clipped to the arena.
Reaching within `goal_radius` of the goal ends the episode (the position then stays). The
return is minus the final distance to the goal, 0 when reached: the classic deceptive fitness.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class PointMaze:
    start: jax.Array = struct.field(default_factory=lambda: jnp.array([0.0, -0.7]))
    goal: jax.Array = struct.field(default_factory=lambda: jnp.array([0.0, 0.75]))
    walls: jax.Array = struct.field(
        # Segments (x1, y1, x2, y2): the cup's top and its two sides, open at the bottom.
        default_factory=lambda: jnp.array(
            [[-0.5, 0.35, 0.5, 0.35], [-0.5, 0.35, -0.5, -0.35], [0.5, 0.35, 0.5, -0.35]]
        )
    )
    max_speed: float = struct.field(pytree_node=False, default=0.06)
    goal_radius: float = struct.field(pytree_node=False, default=0.1)
    horizon: int = struct.field(pytree_node=False, default=100)

    @property
    def obs_dim(self) -> int:
        return 2

    @property
    def action_dim(self) -> int:
        return 2


class PointState(NamedTuple):
    pos: jax.Array
    done: jax.Array
    t: jax.Array


def _cross(o, a, b):
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
        b[..., 0] - o[..., 0]
    )


def segments_intersect(p: jax.Array, q: jax.Array, walls: jax.Array) -> jax.Array:
    """Whether segment p->q crosses (or touches) any wall segment [W, 4]."""
    a, b = walls[:, :2], walls[:, 2:]
    d1 = _cross(a, b, p)
    d2 = _cross(a, b, q)
    d3 = _cross(p, q, a)
    d4 = _cross(p, q, b)
    # Proper crossings, plus touching (a zero cross product) within the bounding boxes.
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)

    def on_seg(o, s, e):
        return (
            (jnp.minimum(s[..., 0], e[..., 0]) - 1e-9 <= o[..., 0])
            & (o[..., 0] <= jnp.maximum(s[..., 0], e[..., 0]) + 1e-9)
            & (jnp.minimum(s[..., 1], e[..., 1]) - 1e-9 <= o[..., 1])
            & (o[..., 1] <= jnp.maximum(s[..., 1], e[..., 1]) + 1e-9)
        )

    touch = (
        ((d1 == 0) & on_seg(p, a, b))
        | ((d2 == 0) & on_seg(q, a, b))
        | ((d3 == 0) & on_seg(a, p, q))
        | ((d4 == 0) & on_seg(b, p, q))
    )
    return jnp.any(proper | touch)


def reset(env: PointMaze) -> PointState:
    return PointState(pos=env.start, done=jnp.bool_(False), t=jnp.int32(0))


def obs(env: PointMaze, state: PointState) -> jax.Array:
    return state.pos


def step(env: PointMaze, state: PointState, action: jax.Array) -> PointState:
    move = jnp.clip(action, -1.0, 1.0) * env.max_speed
    target = jnp.clip(state.pos + move, -1.0, 1.0)
    blocked = segments_intersect(state.pos, target, env.walls)
    pos = jnp.where(blocked | state.done, state.pos, target)
    done = state.done | (jnp.linalg.norm(pos - env.goal) < env.goal_radius)
    return PointState(pos=pos, done=done, t=state.t + 1)


def rollout(env: PointMaze, policy, params) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Run one episode of a deterministic `policy(params, obs) -> action`.

    Returns (positions [horizon + 1, 2] including the start, return, reached goal).
    """

    def body(state, _):
        nxt = step(env, state, policy(params, obs(env, state)))
        return nxt, nxt.pos

    s0 = reset(env)
    final, pos = jax.lax.scan(body, s0, None, length=env.horizon)
    positions = jnp.concatenate([s0.pos[None], pos], axis=0)
    ret = jnp.where(final.done, 0.0, -jnp.linalg.norm(final.pos - env.goal))
    return positions, ret, final.done
