"""Self-supervised context estimation at test time (thesis section 6.3.2, Algorithm 12).

During a test episode we fit, online, a linear model ``f(x) = W^T [x; 1]`` of the true state
change ``delta_t = s_{t+1} - s_t`` from the transitions seen so far in that episode (``x`` is
the state, or state and action). Its prediction for the current step, divided elementwise by
the world model's predicted change ``delta_hat_t``, estimates the DAS context
``z_t = delta_t / delta_hat_t``. The estimate is clipped to the test range, falls back to 1
where the world model predicts (almost) no change, and is only used after ``min_steps``
transitions (the thesis' ``k``); before that the context is all ones.

The fit is exact ridge least squares over all transitions so far, kept as the sufficient
statistics ``A = rho I + sum x x^T`` and ``B = sum x delta^T``, so one update is O(d^2) and the
whole estimator runs inside ``lax.scan``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class LinearContext:
    xtx: jax.Array
    """[d + 1, d + 1]: ridge * I + sum of [x; 1][x; 1]^T."""
    xty: jax.Array
    """[d + 1, obs_dim]: sum of [x; 1] delta^T."""
    count: jax.Array


def context_init(in_dim: int, obs_dim: int, ridge: float = 1e-3) -> LinearContext:
    if ridge <= 0:
        raise ValueError(f"ridge={ridge!r} must be > 0 (it keeps the normal equations solvable)")
    return LinearContext(
        xtx=ridge * jnp.eye(in_dim + 1),
        xty=jnp.zeros((in_dim + 1, obs_dim)),
        count=jnp.zeros((), jnp.int32),
    )


def _features(x: jax.Array) -> jax.Array:
    return jnp.concatenate([x, jnp.ones(x.shape[:-1] + (1,), x.dtype)], -1)


def context_update(ctx: LinearContext, x: jax.Array, delta: jax.Array) -> LinearContext:
    """Add one observed transition (input ``x`` [d], true change ``delta`` [obs_dim])."""
    f = _features(x)
    return LinearContext(
        xtx=ctx.xtx + jnp.outer(f, f), xty=ctx.xty + jnp.outer(f, delta), count=ctx.count + 1
    )


def linear_predict(ctx: LinearContext, x: jax.Array) -> jax.Array:
    """The online linear model's predicted state change at ``x``."""
    w = jnp.linalg.solve(ctx.xtx, ctx.xty)
    return _features(x) @ w


def estimate_context(
    ctx: LinearContext,
    x: jax.Array,
    model_delta: jax.Array,
    low: float,
    high: float,
    min_steps: int,
    eps: float = 1e-3,
) -> jax.Array:
    """``clip(f(x) / delta_hat, low, high)``, or ones before ``min_steps`` transitions."""
    pred = linear_predict(ctx, x)
    safe = jnp.abs(model_delta) > eps
    z = jnp.where(safe, pred / jnp.where(safe, model_delta, 1.0), 1.0)
    z = jnp.clip(z, low, high)
    return jnp.where(ctx.count >= min_steps, z, jnp.ones_like(z))
