"""Datasets and zero-shot evaluation on gymnasium MuJoCo tasks (host loop, jitted policy step).

The same Algorithm 12 as :mod:`openended.worldmodels.evaluate`, for simulators that are not
JAX: each step calls one jitted function that proposes an action with the previous context,
estimates the context from the episode's online linear model and the world model's predicted
change, and returns the action; a second jitted function adds the observed transition.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.envs.mujoco import MujocoDynamicsEnv
from openended.rl.sac import sac_act
from openended.worldmodels.context import context_init, context_update, estimate_context
from openended.worldmodels.ensemble import EnsembleModel, mean_delta
from openended.worldmodels.evaluate import ContextConfig, grid_scales


def random_dataset(env: MujocoDynamicsEnv, size: int, seed: int, horizon: int = 1000) -> dict:
    """D4RL-style ``random``: uniform actions, episodes of at most ``horizon`` steps."""
    rng = np.random.default_rng(seed)
    act = lambda obs, t: rng.uniform(-1, 1, env.act_dim).astype(np.float32)
    return policy_dataset(env, act, size, seed, horizon)


def policy_dataset(
    env: MujocoDynamicsEnv,
    act: Callable[[np.ndarray, int], np.ndarray],
    size: int,
    seed: int,
    horizon: int = 1000,
) -> dict:
    """``size`` steps of ``act(obs, step) -> action`` (``step`` counts from 0 over the whole
    call), episodes of at most ``horizon`` steps, the first reset seeded by ``seed``."""
    out = {k: [] for k in ("obs", "action", "reward", "next_obs", "terminal", "timeout")}
    obs, t = env.reset(seed=seed), 0
    for i in range(size):
        a = act(obs, i)
        nxt, r, term, trunc = env.step(a)
        t += 1
        timeout = (trunc or t >= horizon) and not term
        for k, v in zip(out, (obs, a, r, nxt, term, timeout), strict=True):
            out[k].append(v)
        obs = nxt
        if term or timeout:
            obs, t = env.reset(), 0
    res = {k: np.asarray(v) for k, v in out.items()}
    res["reward"] = res["reward"].astype(np.float32)
    res["timeout"][-1] = not res["terminal"][-1]  # the file ends mid-episode: a truncation
    return res


def _act(actor_params, apply_fn, model, ctx, c, obs, z_prev):
    """Algorithm 12's action for one observation: propose with the previous context, estimate
    the context from the online linear model and the world model's predicted change, act."""
    obs = jnp.asarray(obs, jnp.float32)
    if ctx is None:
        return sac_act(actor_params, apply_fn, obs[None], jax.random.key(0), True)[0], z_prev
    pi = lambda z: sac_act(
        actor_params, apply_fn, jnp.concatenate([obs, z])[None], jax.random.key(0), True
    )[0]
    a0 = pi(z_prev)
    d_hat = mean_delta(model, obs[None], a0[None])[0]
    x0 = jnp.concatenate([obs, a0]) if ctx.with_action else obs
    z = estimate_context(c, x0, d_hat, ctx.z_low, ctx.z_high, ctx.min_steps)
    return pi(z), z


def _observe(ctx, c, obs, action, next_obs):
    if ctx is None:
        return c
    x = jnp.concatenate([obs, action]) if ctx.with_action else obs
    return context_update(c, x, next_obs - obs)


def _context_init(ctx, obs_dim: int, act_dim: int):
    in_dim = obs_dim + (act_dim if ctx is not None and ctx.with_action else 0)
    return context_init(in_dim, obs_dim, ctx.ridge if ctx else 1e-3)


def make_agent(
    actor_params: Any, apply_fn: Any, model: EnsembleModel | None, ctx: ContextConfig | None
):
    """``(reset, act, observe)`` closures; ``ctx=None`` is a policy without context (MOPO)."""
    act = jax.jit(lambda c, obs, z_prev: _act(actor_params, apply_fn, model, ctx, c, obs, z_prev))
    observe = jax.jit(lambda c, obs, action, next_obs: _observe(ctx, c, obs, action, next_obs))
    return lambda obs_dim, act_dim: _context_init(ctx, obs_dim, act_dim), act, observe


# Every cell's step in one call, compiled once per (policy function, context rule) and reused
# across calls with new parameters (a loop evaluates every round).
@partial(jax.jit, static_argnames=("apply_fn", "ctx"))
def _act_cells(actor_params, apply_fn, model, ctx, c, obs, z_prev):
    return jax.vmap(lambda c, o, z: _act(actor_params, apply_fn, model, ctx, c, o, z))(
        c, obs, z_prev
    )


@partial(jax.jit, static_argnames="ctx")
def _observe_cells(ctx, c, obs, action, next_obs):
    return jax.vmap(lambda *a: _observe(ctx, *a))(c, obs, action, next_obs)


def run_mujoco_episode(
    env: MujocoDynamicsEnv,
    agent,
    horizon: int,
    seed: int,
    change: tuple[int, float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Rewards ``[horizon]`` (zeros after a termination) and contexts ``[horizon, obs_dim]``."""
    reset, act, observe = agent
    start = (env.mass_scale, env.damping_scale)
    obs = env.reset(seed=seed)
    c = reset(env.obs_dim, env.act_dim)
    z = jnp.ones(env.obs_dim)
    rewards, zs = np.zeros(horizon), np.ones((horizon, env.obs_dim))
    for t in range(horizon):
        if change is not None and t == change[0]:
            env.set_dynamics(change[1], change[2])
        a, z = act(c, obs, z)
        a = np.asarray(a)
        nxt, r, term, trunc = env.step(a)
        c = observe(c, obs, a, nxt)
        rewards[t], zs[t] = r, np.asarray(z)
        obs = nxt
        if term:
            break
    env.set_dynamics(*start)
    return rewards, zs


def evaluate_mujoco_grid(
    env: MujocoDynamicsEnv,
    agent,
    mass_scales,
    damping_scales,
    episodes: int,
    horizon: int,
    seed: int = 0,
) -> np.ndarray:
    """Mean return per (mass, damping) cell, ``[len(mass_scales), len(damping_scales)]``."""
    ms, ds = grid_scales(mass_scales, damping_scales)
    out = np.zeros(len(ms))
    for i, (m, d) in enumerate(zip(ms, ds, strict=True)):
        env.set_dynamics(float(m), float(d))
        rets = [
            run_mujoco_episode(env, agent, horizon, seed + 1000 * i + e)[0].sum()
            for e in range(episodes)
        ]
        out[i] = np.mean(rets)
    env.set_dynamics(1.0, 1.0)
    return out.reshape(len(mass_scales), len(damping_scales))


def evaluate_mujoco_grid_batched(
    envs: list[MujocoDynamicsEnv],
    actor_params: Any,
    apply_fn: Any,
    model: EnsembleModel | None,
    ctx: ContextConfig | None,
    mass_scales,
    damping_scales,
    episodes: int,
    horizon: int,
    seed: int = 0,
) -> np.ndarray:
    """:func:`evaluate_mujoco_grid` with one env per cell, all cells stepped together: one
    jitted policy call per step for the whole grid instead of one per cell (the same episodes,
    seeds and returns). ``envs`` holds at least one env per cell; their dynamics are restored."""
    ms, ds = grid_scales(mass_scales, damping_scales)
    n = len(ms)
    if len(envs) < n:
        raise ValueError(f"{len(envs)} envs for a grid of {n} cells: need one per cell")
    envs = envs[:n]
    start = [(e.mass_scale, e.damping_scale) for e in envs]
    od, ad = envs[0].obs_dim, envs[0].act_dim
    for e, m, d in zip(envs, ms, ds, strict=True):
        e.set_dynamics(float(m), float(d))
    out = np.zeros((n, episodes))
    c0 = _context_init(ctx, od, ad)
    for ep in range(episodes):
        obs = np.stack([e.reset(seed=seed + 1000 * i + ep) for i, e in enumerate(envs)])
        c = jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *a.shape)), c0)
        z = jnp.ones((n, od))
        alive = np.ones(n, bool)
        for _ in range(horizon):
            a, z = _act_cells(actor_params, apply_fn, model, ctx, c, obs, z)
            a = np.asarray(a)
            nxt = obs.copy()
            for i in np.flatnonzero(alive):
                nxt[i], r, term, _ = envs[i].step(a[i])
                out[i, ep] += r
                alive[i] = not term  # run_mujoco_episode stops an episode at a termination
            c = _observe_cells(ctx, c, jnp.asarray(obs), jnp.asarray(a), jnp.asarray(nxt))
            obs = nxt
            if not alive.any():
                break
    for e, s0 in zip(envs, start, strict=True):
        e.set_dynamics(*s0)
    return out.mean(1).reshape(len(mass_scales), len(damping_scales))
