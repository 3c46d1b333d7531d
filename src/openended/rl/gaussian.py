"""A diagonal-Gaussian actor-critic for continuous actions that plugs into :mod:`openended.rl.ppo`.

It keeps the shared calling convention ``apply(params, hidden, obs[T, N], done[T, N]) ->
(hidden, dist, value)``, where ``dist`` is ``(mean, log_std)`` instead of logits, so
:func:`gaussian_ppo_loss` has the signature of :func:`openended.rl.ppo.ppo_loss` and
``ppo_update(..., loss_fn=gaussian_ppo_loss)`` reuses the shared epochs / minibatches update and
the shared :class:`~openended.rl.ppo.Transition`. Actions are unsquashed samples; environments
clip them to their bounds. The log standard deviation is a state-independent learned vector
(thesis table D.1: initial action sigma 0.5).
"""

from __future__ import annotations

import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from openended.rl.ppo import PPOConfig, clipped_objective


class GaussianActorCritic(nn.Module):
    act_dim: int
    hidden: tuple[int, ...] = (32, 32)
    init_std: float = 0.5
    activation: str = "relu"

    @nn.compact
    def __call__(self, hidden: Any, obs: jax.Array, done: jax.Array):
        del done
        act = {"relu": nn.relu, "tanh": nn.tanh}[self.activation]
        ortho = nn.initializers.orthogonal

        def torso(x, name):
            for i, w in enumerate(self.hidden):
                x = act(nn.Dense(w, kernel_init=ortho(np.sqrt(2)), name=f"{name}{i}")(x))
            return x

        mean = nn.Dense(self.act_dim, kernel_init=ortho(0.01), name="mean")(torso(obs, "pi"))
        log_std = self.param(
            "log_std", nn.initializers.constant(math.log(self.init_std)), (self.act_dim,)
        )
        value = nn.Dense(1, kernel_init=ortho(1.0), name="value")(torso(obs, "v"))[..., 0]
        return hidden, (mean, jnp.broadcast_to(log_std, mean.shape)), value

    def initial_hidden(self, batch: int) -> jax.Array:
        return jnp.zeros((batch, 1), jnp.float32)


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
    z = (action - mean) * jnp.exp(-log_std)
    return (-0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    return (log_std + 0.5 * math.log(2 * math.pi * math.e)).sum(-1)


def gaussian_sample(key: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)


def gaussian_ppo_loss(
    params: Any,
    apply_fn: Any,
    init_hidden: Any,
    traj: Any,
    advantages: jax.Array,
    targets: jax.Array,
    cfg: PPOConfig,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """PPO's clipped objective (eqs. 2.14-2.15) for a diagonal Gaussian policy."""
    _, (mean, log_std), value = apply_fn(params, init_hidden, traj.obs, traj.start)
    log_prob = gaussian_log_prob(mean, log_std, traj.action)
    return clipped_objective(
        log_prob,
        gaussian_entropy(log_std),
        value,
        traj.log_prob,
        traj.value,
        advantages,
        targets,
        cfg,
    )
