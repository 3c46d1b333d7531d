"""Generalised advantage estimation (Schulman et al. 2016), shared by PPO and the UED scores."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def gae(
    rewards: jax.Array,
    values: jax.Array,
    dones: jax.Array,
    last_value: jax.Array,
    gamma: float | jax.Array,
    lam: float | jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """GAE advantages and value targets for a time-major rollout.

    Args:
        rewards, values, dones: ``[T, ...]``. ``dones[t]`` means the episode ended at step ``t``,
            so ``values[t + 1]`` belongs to the next episode (after the reset) and is neither
            bootstrapped from nor accumulated across. A time-out counts as an episode end.
        last_value: ``[...]``, the value of the state after the last step (bootstraps step
            ``T - 1`` unless ``dones[T - 1]``).
        gamma, lam: discount and GAE lambda (Python floats or traced scalars).

    Returns:
        ``(advantages, targets)``, both ``[T, ...]``, with ``targets = advantages + values``.
    """
    values = jnp.asarray(values)
    dtype = values.dtype
    not_done = 1.0 - jnp.asarray(dones).astype(dtype)
    next_values = jnp.concatenate([values[1:], jnp.asarray(last_value, dtype)[None]], axis=0)
    deltas = jnp.asarray(rewards, dtype) + gamma * next_values * not_done - values

    def step(next_adv: jax.Array, x: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        delta, nd = x
        adv = delta + gamma * lam * nd * next_adv
        return adv, adv

    _, advantages = lax.scan(step, jnp.zeros_like(values[0]), (deltas, not_done), reverse=True)
    return advantages, advantages + values
