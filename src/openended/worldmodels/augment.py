"""Dynamics augmentations of Augmented World Models (thesis eqs. 6.10-6.12).

Each maps a batch of transitions ``(s, a, r, s')`` with one context ``z`` per transition
(``z ~ Unif([c, d]^{|S|})``) to an augmented batch:

- RAD  (6.10): ``(z * s,  a, r, z * s')``
- RANS (6.11): ``(s,      a, r, z * s')``
- DAS  (6.12): ``(s,      a, r, s + z * (s' - s))``

``none`` is the identity with ``z = 1`` (MOPO). The policy sees the context: :func:`with_context`
appends ``z`` to both observations, as in figure 6.6.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

AUGMENTATIONS = ("none", "rad", "rans", "das")


def rad(obs: jax.Array, next_obs: jax.Array, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    return z * obs, z * next_obs


def rans(obs: jax.Array, next_obs: jax.Array, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    return obs, z * next_obs


def das(obs: jax.Array, next_obs: jax.Array, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    return obs, obs + z * (next_obs - obs)


_FNS = {"none": lambda s, s2, z: (s, s2), "rad": rad, "rans": rans, "das": das}


def check_augmentation(name: str, low: float, high: float) -> None:
    if name not in AUGMENTATIONS:
        raise ValueError(f"augmentation {name!r} is unknown; allowed: {', '.join(AUGMENTATIONS)}")
    if not (0 < low <= high):
        raise ValueError(f"context range [{low}, {high}] is invalid: need 0 < low <= high")


def sample_z(key: jax.Array, batch: int, obs_dim: int, low: float, high: float) -> jax.Array:
    """One context per transition, each coordinate uniform on ``[low, high]``."""
    return jax.random.uniform(key, (batch, obs_dim), minval=low, maxval=high)


def augment(name: str, batch: dict[str, jax.Array], z: jax.Array) -> dict[str, jax.Array]:
    """Apply augmentation ``name`` with contexts ``z`` [batch, obs_dim] to a transition batch."""
    obs, next_obs = _FNS[name](batch["obs"], batch["next_obs"], z)
    return {**batch, "obs": obs, "next_obs": next_obs}


def with_context(batch: dict[str, jax.Array], z: jax.Array) -> dict[str, jax.Array]:
    """Append the context to both observations: the policy is conditioned on ``z``."""
    return {
        **batch,
        "obs": jnp.concatenate([batch["obs"], z], -1),
        "next_obs": jnp.concatenate([batch["next_obs"], z], -1),
    }
