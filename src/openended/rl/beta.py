"""A Beta policy for bounded continuous actions, and dcd's CarRacing CNN that outputs one.

Each action dimension is a Beta(alpha, beta) distribution on [0, 1] with alpha, beta > 1
(``1 + softplus``), so the density is unimodal and actions never need clipping to a box (a
Gaussian's mass outside it is what the Beta avoids). :func:`beta_ppo_loss` is PPO's shared
clipped objective for it on flat minibatches (:func:`openended.rl.ppo.flat_ppo_update`).
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.scipy.special import betaln, digamma

from openended.rl.networks import PatchConv
from openended.rl.ppo import PPOConfig, flat_objective

ACTION_DIM = 3
"""The CNN's action dimensions (CarRacing: steer, gas, brake)."""


CNN_LAYERS = ((8, 4, 2), (16, 3, 2), (32, 3, 2), (64, 3, 2), (128, 3, 1), (256, 3, 1))
"""dcd's convolutions as (channels, kernel, stride), all VALID."""


class BetaCNN(nn.Module):
    """dcd's ``CarRacingNetwork`` (uncropped): ``obs [B, 96, 96, 12] uint8 -> (alpha, beta
    [B, 3], value [B])``; convolutions Xavier-initialised with bias 0.1 as dcd does. They are
    ``PatchConv`` (``nn.Conv``'s parameters and outputs): inside the PPO update's scans XLA's
    CPU gradient of the native strided convolution is ~15x slower (``bench_conv_in_loop.py``)."""

    hidden: int = 100

    @nn.compact
    def __call__(self, obs: jax.Array):
        x = obs.astype(jnp.float32) / 128.0 - 1.0
        conv = nn.initializers.xavier_uniform()
        for i, (ch, k, s) in enumerate(CNN_LAYERS):
            x = nn.relu(
                PatchConv(
                    ch,
                    (k, k),
                    (s, s),
                    kernel_init=conv,
                    bias_init=nn.initializers.constant(0.1),
                    name=f"Conv_{i}",  # nn.Conv's names: checkpoints from before still load
                )(x)
            )
        x = x.reshape(x.shape[0], -1)  # [B, 256]
        h = nn.relu(nn.Dense(self.hidden)(x))
        alpha = 1.0 + nn.softplus(nn.Dense(ACTION_DIM)(h))
        beta = 1.0 + nn.softplus(nn.Dense(ACTION_DIM)(h))
        value = nn.Dense(1)(nn.relu(nn.Dense(self.hidden)(x)))[:, 0]
        return alpha, beta, value


_EPS = 1e-6


def beta_log_prob(alpha: jax.Array, beta: jax.Array, u: jax.Array) -> jax.Array:
    u = jnp.clip(u, _EPS, 1 - _EPS)
    lp = (alpha - 1) * jnp.log(u) + (beta - 1) * jnp.log1p(-u) - betaln(alpha, beta)
    return lp.sum(-1)


def beta_entropy(alpha: jax.Array, beta: jax.Array) -> jax.Array:
    ent = (
        betaln(alpha, beta)
        - (alpha - 1) * digamma(alpha)
        - (beta - 1) * digamma(beta)
        + (alpha + beta - 2) * digamma(alpha + beta)
    )
    return ent.sum(-1)


def act(
    apply_fn: Any, params: Any, obs: jax.Array, key: jax.Array, deterministic: bool = False
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(action in [0, 1]^3, log prob, value); the Beta mean when ``deterministic``."""
    alpha, beta, value = apply_fn(params, obs)
    u = alpha / (alpha + beta) if deterministic else jax.random.beta(key, alpha, beta)
    u = jnp.clip(u, _EPS, 1 - _EPS)
    return u, beta_log_prob(alpha, beta, u), value


def beta_ppo_loss(
    params: Any, apply_fn: Any, batch: dict[str, jax.Array], cfg: PPOConfig
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """PPO's clipped objective (the shared one) for the Beta policy, on a flat minibatch."""
    alpha, beta, value = apply_fn(params, batch["obs"])
    log_prob = beta_log_prob(alpha, beta, batch["action"])
    return flat_objective(log_prob, beta_entropy(alpha, beta), value, batch, cfg)
