"""Batch GP-UCB for PB2 (thesis eq. 3.3, GP-BUCB of Desautels et al.).

For the agents that explore in round ``t`` we pick hyperparameters one after another by
maximising ``mu(x) + sqrt(beta_t) * sigma_b(x)``: the mean comes from the fitted GP and stays
fixed for the whole batch, while the standard deviation ``sigma_b`` is conditioned on the points
already chosen in this round (with the same kernel hyperparameters; the GP variance does not
depend on ``y``). That is the standard deviation, not the variance that the public PB2 code
adds. ``beta_t = c1 + log(c2 t)`` with ``c1 = 0.2, c2 = 0.4`` (thesis A.1) and ``t`` the round.

The GP input is ``[hyperparameters in the unit cube, context]``, where the context holds fixed
features of the agent being explored: the score of the clone's parent before the interval (the
improvement an agent makes depends on where it starts). Only the hyperparameter dimensions are
optimised; the query time is the round being planned.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from openended.autorl.gp import GPData, KernelParams, condition, predict

C1, C2 = 0.2, 0.4
BETA_FLOOR = 0.1


def beta_t(t: jax.Array | float, c1: float = C1, c2: float = C2, floor: float = BETA_FLOOR):
    """``c1 + log(c2 t)``, floored: with the thesis' constants it is negative for ``t <= 2``,
    where ``sqrt(beta)`` is undefined, so early rounds use ``floor`` instead."""
    return jnp.maximum(c1 + jnp.log(c2 * jnp.maximum(jnp.asarray(t, jnp.float32), 1e-6)), floor)


def ucb(
    params: KernelParams,
    kind: str,
    mean_post,
    var_post,
    x: jax.Array,
    t: jax.Array,
    c: jax.Array,
    beta: jax.Array,
) -> jax.Array:
    """UCB of query points: mean from ``mean_post``, standard deviation from ``var_post``."""
    mean, _ = predict(mean_post, kind, x, t, c)
    _, var = predict(var_post, kind, x, t, c)
    return mean + jnp.sqrt(beta) * jnp.sqrt(var)


@partial(jax.jit, static_argnames=("kind", "dim", "n_candidates", "n_refine"))
def select_batch(
    key: jax.Array,
    params: KernelParams,
    data: GPData,
    kind: str,
    dim: int,
    context: jax.Array,
    t_query: jax.Array,
    cats: jax.Array,
    beta: jax.Array,
    n_candidates: int = 256,
    n_refine: int = 8,
    pending: GPData | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Choose one point in ``[0, 1]^dim`` for each of the ``B = len(context)`` explorers.

    Args:
        data: the padded GP data; its ``x`` has ``dim + context.shape[1]`` columns.
        context: ``[B, k]`` fixed input features per explorer (appended to the hyperparameters).
        t_query: the round index being planned.
        cats: ``[B, m]`` categories each explorer will use (``m`` may be 0).
        pending: points chosen earlier in this round by other calls (asynchronous schedulers);
            they reduce the standard deviation like the batch's own choices.

    Returns:
        ``(u [B, dim], ucb_value [B])``.
    """
    n_sel = context.shape[0]
    mean_post = condition(params, kind, data)
    # Pending slots: the batch's chosen points are appended masked-off, and switched on one by
    # one, so every sigma_b is an exact posterior with the earlier choices as noisy data.
    pend = GPData(
        x=jnp.zeros((n_sel, data.x.shape[1]), data.x.dtype),
        t=jnp.full((n_sel,), t_query, data.t.dtype),
        c=cats.astype(data.c.dtype).reshape(n_sel, data.c.shape[1]),
        y=jnp.zeros((n_sel,), data.y.dtype),
        mask=jnp.zeros((n_sel,), bool),
    )
    parts = [data] if pending is None else [data, pending]
    aug = jax.tree.map(lambda *a: jnp.concatenate(a), *parts, pend)
    n0 = data.y.shape[0] + (0 if pending is None else pending.y.shape[0])

    def choose(b: int, carry):
        aug, us, vals, key = carry
        key, k_cand = jax.random.split(key)
        var_post = condition(params, kind, aug)
        ctx, cat = context[b], cats[b].reshape(1, -1)

        def acq(u: jax.Array) -> jax.Array:  # u [n, dim]
            n = u.shape[0]
            x = jnp.concatenate([u, jnp.broadcast_to(ctx, (n, ctx.shape[0]))], -1)
            tq = jnp.full((n,), t_query, data.t.dtype)
            cq = jnp.broadcast_to(cat, (n, cat.shape[1])).astype(data.c.dtype)
            return ucb(params, kind, mean_post, var_post, x, tq, cq, beta)

        # Maximise by random search, then two rounds of local search around the best points:
        # only matrix products, no gradients, so it compiles quickly and is robust to the
        # flat regions and kinks that the box boundary gives UCB.
        k_u, k_l1, k_l2 = jax.random.split(k_cand, 3)
        pool = jax.random.uniform(k_u, (n_candidates, dim))
        pool_vals = acq(pool)
        for k_loc, scale in ((k_l1, 0.1), (k_l2, 0.02)):
            top = pool[jnp.argsort(-pool_vals)[:n_refine]]
            per = max(1, n_candidates // n_refine)
            local = top[:, None, :] + scale * jax.random.normal(k_loc, (n_refine, per, dim))
            local = jnp.clip(local.reshape(-1, dim), 0.0, 1.0)
            pool = jnp.concatenate([top, local])
            pool_vals = acq(pool)
        pool_vals = jnp.where(jnp.isfinite(pool_vals), pool_vals, -jnp.inf)
        i = jnp.argmax(pool_vals)
        u_best = pool[i]
        x_best = jnp.concatenate([u_best, ctx])
        aug = aug._replace(x=aug.x.at[n0 + b].set(x_best), mask=aug.mask.at[n0 + b].set(True))
        return aug, us.at[b].set(u_best), vals.at[b].set(pool_vals[i]), key

    init = (aug, jnp.zeros((n_sel, dim)), jnp.zeros((n_sel,)), key)
    _, us, vals, _ = jax.lax.fori_loop(0, n_sel, choose, init)
    return us, vals
