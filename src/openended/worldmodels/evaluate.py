"""Zero-shot evaluation of offline policies on changed dynamics (JAX environments).

A policy is evaluated for ``horizon`` steps with deterministic actions. A context-conditioned
(AugWM) policy runs Algorithm 12: at each step it proposes an action with the previous context,
asks the world model for the change it predicts, estimates the context from the online linear
model of the episode's true changes, acts with that context, and adds the observed transition to
the linear model. The dynamics may switch from ``before`` to ``after`` at step ``change_at``
(figure 6.8). Everything is one ``lax.scan``, vmapped over episodes and dynamics settings.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from openended.rl.sac import sac_act
from openended.worldmodels.context import context_init, context_update, estimate_context
from openended.worldmodels.ensemble import EnsembleModel, mean_delta

THESIS_GRID = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75)
"""The thesis' HalfCheetah mass and damping scales."""


@dataclass(frozen=True)
class ContextConfig:
    """Test-time context estimation (thesis table D.5: k = 300, test range [0.93, 1.07])."""

    z_low: float = 0.93
    z_high: float = 1.07
    min_steps: int = 300
    """k: transitions collected before the estimate replaces z = 1."""
    with_action: bool = True
    """Feed the action as well as the state to the online linear model (the thesis' f takes
    only the state; the action makes the fit far better when the action drives the change)."""
    ridge: float = 1e-3

    def validate(self) -> None:
        if not 0 < self.z_low <= self.z_high:
            raise ValueError(f"context test range [{self.z_low}, {self.z_high}] is invalid")
        if self.min_steps < 1:
            raise ValueError(f"context min_steps={self.min_steps} must be >= 1")


@struct.dataclass
class Episode:
    rewards: jax.Array
    """[horizon]"""
    contexts: jax.Array
    """[horizon, obs_dim] the context the policy acted with (ones for MOPO)."""


def run_episode(
    key: jax.Array,
    env: Any,
    before: Any,
    after: Any,
    change_at: int | jax.Array,
    horizon: int,
    actor_params: Any,
    apply_fn: Any,
    model: EnsembleModel | None,
    context: ContextConfig | None,
) -> Episode:
    """One episode; ``context=None`` means a policy without context input (MOPO)."""
    k_reset, k_scan = jax.random.split(key)
    obs, state = env.reset(k_reset, before)
    obs_dim = obs.shape[-1]
    act_dim = env.act_dim
    in_dim = obs_dim + (act_dim if context is not None and context.with_action else 0)
    ctx0 = context_init(in_dim, obs_dim, context.ridge if context else 1e-3)

    def act(o, z):
        x = o if context is None else jnp.concatenate([o, z])
        return sac_act(actor_params, apply_fn, x[None], key, deterministic=True)[0]

    def step(carry, inp):
        obs, state, ctx, z_prev = carry
        t, k = inp
        if context is not None:
            a0 = act(obs, z_prev)
            d_hat = mean_delta(model, obs[None], a0[None])[0]
            x0 = jnp.concatenate([obs, a0]) if context.with_action else obs
            z = estimate_context(ctx, x0, d_hat, context.z_low, context.z_high, context.min_steps)
        else:
            z = jnp.ones(obs_dim)
        action = act(obs, z)
        params = jax.tree.map(lambda b, a: jnp.where(t < change_at, b, a), before, after)
        next_obs, state, reward, _, _ = env.step(k, state, action, params)
        if context is not None:
            x = jnp.concatenate([obs, action]) if context.with_action else obs
            ctx = context_update(ctx, x, next_obs - obs)
        return (next_obs, state, ctx, z), (reward, z)

    init = (obs, state, ctx0, jnp.ones(obs_dim))
    steps = (jnp.arange(horizon), jax.random.split(k_scan, horizon))
    _, (rewards, zs) = jax.lax.scan(step, init, steps)
    return Episode(rewards=rewards, contexts=zs)


def grid_scales(mass_scales, damping_scales) -> tuple[np.ndarray, np.ndarray]:
    """Every (mass, damping) scale pair, flattened row-major (mass outer)."""
    m, d = np.meshgrid(np.asarray(mass_scales), np.asarray(damping_scales), indexing="ij")
    return m.ravel(), d.ravel()


# One compiled program per (env, policy function, context rule, sizes), reused by every call: a
# jitted closure built inside each call would be traced and compiled again on every call (each
# round of a loop that evaluates as it trains). Environments, policy functions and context
# configs are static (hashable); keys, dynamics, parameters and the model are arguments.
_STATIC = ("env", "episodes", "horizon", "apply_fn", "context")


@partial(jax.jit, static_argnames=_STATIC)
def _grid_returns(
    key, env, base, masses, dampings, episodes, horizon, actor_params, apply_fn, model, context
):
    def cell(k, m, d):
        p = base.replace(mass=m, damping=d)
        ep = jax.vmap(
            lambda kk: run_episode(
                kk, env, p, p, horizon, horizon, actor_params, apply_fn, model, context
            )
        )(jax.random.split(k, episodes))
        return ep.rewards.sum(-1).mean()

    return jax.vmap(cell)(jax.random.split(key, masses.shape[0]), masses, dampings)


@partial(jax.jit, static_argnames=_STATIC)
def _change_episodes(
    key, env, before, after, change_at, episodes, horizon, actor_params, apply_fn, model, context
):
    f = lambda k: run_episode(
        k, env, before, after, change_at, horizon, actor_params, apply_fn, model, context
    )
    return jax.vmap(f)(jax.random.split(key, episodes))


def evaluate_grid(
    key: jax.Array,
    env: Any,
    base: Any,
    mass_scales,
    damping_scales,
    episodes: int,
    horizon: int,
    actor_params: Any,
    apply_fn: Any,
    model: EnsembleModel | None = None,
    context: ContextConfig | None = None,
) -> np.ndarray:
    """Mean undiscounted return per grid cell, ``[len(mass_scales), len(damping_scales)]``."""
    ms, ds = grid_scales(mass_scales, damping_scales)
    ms = jnp.asarray(ms * float(base.mass), jnp.float32)
    ds = jnp.asarray(ds * float(base.damping), jnp.float32)
    returns = _grid_returns(
        key, env, base, ms, ds, episodes, horizon, actor_params, apply_fn, model, context
    )
    return np.asarray(returns).reshape(len(mass_scales), len(damping_scales))


def evaluate_change(
    key: jax.Array,
    env: Any,
    before: Any,
    after: Any,
    change_at: int,
    horizon: int,
    episodes: int,
    actor_params: Any,
    apply_fn: Any,
    model: EnsembleModel | None = None,
    context: ContextConfig | None = None,
) -> Episode:
    """Episodes whose dynamics switch at ``change_at``; returns stacked ``[episodes, ...]``."""
    return _change_episodes(
        key,
        env,
        before,
        after,
        jnp.int32(change_at),
        episodes,
        horizon,
        actor_params,
        apply_fn,
        model,
        context,
    )
