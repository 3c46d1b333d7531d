"""A fixed-capacity ring replay buffer as a pytree, shared by every off-policy learner.

Transitions are any pytree whose leaves have a leading batch axis; the buffer stores them in
preallocated arrays so it can live inside `jax.jit` / `lax.scan` and under `vmap`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ReplayBuffer:
    data: Any
    """Pytree of arrays shaped [capacity, ...]."""
    position: jax.Array
    """Next slot to write (int32)."""
    size: jax.Array
    """Number of filled slots (int32), at most capacity."""

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def transition_example(obs_dim: int, act_dim: int, **extra: jax.Array) -> dict[str, jax.Array]:
    """One zero transition (obs, action, reward, next_obs, done, plus ``extra`` fields) of the
    layout every off-policy learner here stores, as `replay_init`'s ``example``."""
    return {
        "obs": jnp.zeros(obs_dim),
        "action": jnp.zeros(act_dim),
        "reward": jnp.float32(0),
        "next_obs": jnp.zeros(obs_dim),
        "done": jnp.bool_(False),
        **extra,
    }


def replay_init(example: Any, capacity: int) -> ReplayBuffer:
    """An empty buffer for transitions shaped like `example` (one transition, no batch axis)."""
    if capacity < 1:
        raise ValueError(f"replay capacity must be >= 1, got {capacity}")
    data = jax.tree.map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example
    )
    return ReplayBuffer(data=data, position=jnp.int32(0), size=jnp.int32(0))


def replay_add(buffer: ReplayBuffer, batch: Any, count: jax.Array | None = None) -> ReplayBuffer:
    """Write a batch of transitions (leading axis n <= capacity), overwriting the oldest.

    ``count`` (may be traced) writes only the batch's first ``count`` rows, the rest being
    padding of a fixed shape (a tuned rollout length under one compiled program)."""
    n = jax.tree.leaves(batch)[0].shape[0]
    cap = buffer.capacity
    if n > cap:
        raise ValueError(f"batch of {n} transitions does not fit a buffer of capacity {cap}")
    idx = (buffer.position + jnp.arange(n)) % cap
    if count is None:
        data = jax.tree.map(lambda d, b: d.at[idx].set(b.astype(d.dtype)), buffer.data, batch)
        written = n
    else:
        # n <= capacity, so idx has no repeats: padding rows rewrite what their slots held
        written = jnp.clip(count, 0, n).astype(jnp.int32)
        keep = jnp.arange(n) < written

        def put(d, b):
            mask = keep.reshape((n,) + (1,) * (d.ndim - 1))
            return d.at[idx].set(jnp.where(mask, b.astype(d.dtype), d[idx]))

        data = jax.tree.map(put, buffer.data, batch)
    return ReplayBuffer(
        data=data,
        position=(buffer.position + written) % cap,
        size=jnp.minimum(buffer.size + written, cap),
    )


def replay_sample(key: jax.Array, buffer: ReplayBuffer, batch_size: int) -> Any:
    """Sample `batch_size` transitions uniformly with replacement from the filled slots.

    Sampling an empty buffer returns slot 0 (zeros); callers gate learning on `buffer.size`.
    """
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[idx], buffer.data)
