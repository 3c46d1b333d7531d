"""Diagonal-Gaussian actor-critic and PPO for continuous actions.

One network, :class:`GaussianActorCritic`, serves two students:

- Ready Policy One's model-trained policy (:mod:`openended.worldmodels.rp1`): ``hidden`` is a
  tuple of layer widths, ReLU, initial action sigma 0.5 (thesis table D.1). It is called with
  the shared recurrent convention ``apply(params, hidden, obs[T, N], done[T, N]) -> (hidden,
  (mean, log_std), value)``, so :func:`gaussian_ppo_loss` has the signature of
  :func:`openended.rl.ppo.ppo_loss` and ``ppo_update(..., loss_fn=gaussian_ppo_loss)`` reuses the
  shared epochs / minibatches update and :class:`~openended.rl.ppo.Transition`.
- The BipedalWalker student (:mod:`openended.ued.walker_train`; appendix B.3.3, after
  Kostrikov's PPO): ``hidden`` is one int, the width of two tanh layers, initial sigma 1. It
  is called on flat ``[B, obs]`` batches, ``apply(params, obs) -> (mean, log_std, value)``,
  and trained by :func:`act` and :func:`openended.rl.ppo.flat_ppo_update` with
  :func:`flat_gaussian_ppo_loss`, whose minibatches are random subsets of the batch.

Policy and value have separate torsos; the log standard deviation is a state-independent
learned vector. Actions are unsquashed samples; environments clip them to their bounds. The
learning rate lives in the optimizer state (:func:`openended.rl.ppo.make_optimizer`).
"""

from __future__ import annotations

import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from openended.rl.ppo import PPOConfig, clipped_objective, flat_objective

_ACTIVATIONS = {"relu": nn.relu, "tanh": nn.tanh}


class GaussianActorCritic(nn.Module):
    """``hidden``: a tuple of widths (ReLU, sigma 0.5 unless overridden) or an int ``w``, the
    walker's ``(w, w)`` tanh MLP with sigma 1. ``activation`` and ``init_std`` override the
    variant's default. Both variants keep the parameter names and initialisers of the two
    classes this one replaced (``pi{i}``, ``v{i}``, ``mean``, ``value``, ``log_std``), so
    checkpoints written before the merge still load."""

    act_dim: int
    hidden: int | tuple[int, ...] = (32, 32)
    activation: str | None = None
    init_std: float | None = None

    def _variant(self) -> tuple[tuple[int, ...], str, float]:
        if isinstance(self.hidden, int):
            widths, activation, init_std = (self.hidden, self.hidden), "tanh", 1.0
        else:
            widths, activation, init_std = tuple(self.hidden), "relu", 0.5
        return (
            widths,
            activation if self.activation is None else self.activation,
            init_std if self.init_std is None else self.init_std,
        )

    @nn.compact
    def __call__(self, *inputs: Any):
        """``(obs)`` -> ``(mean, log_std, value)``; ``(hidden, obs, done)`` -> ``(hidden,
        (mean, log_std), value)`` with ``hidden`` passed through (there is no recurrence)."""
        if len(inputs) == 1:
            hidden, (obs,) = None, inputs
        elif len(inputs) == 3:
            hidden, obs, _ = inputs
        else:
            raise TypeError(f"expected (obs) or (hidden, obs, done), got {len(inputs)} inputs")
        widths, activation, init_std = self._variant()
        act = _ACTIVATIONS[activation]
        ortho = nn.initializers.orthogonal

        def torso(x: jax.Array, name: str) -> jax.Array:
            for i, w in enumerate(widths):
                x = act(nn.Dense(w, kernel_init=ortho(np.sqrt(2)), name=f"{name}{i}")(x))
            return x

        mean = nn.Dense(self.act_dim, kernel_init=ortho(0.01), name="mean")(torso(obs, "pi"))
        log_std = self.param(
            "log_std", nn.initializers.constant(math.log(init_std)), (self.act_dim,)
        )
        value = nn.Dense(1, kernel_init=ortho(1.0), name="value")(torso(obs, "v"))[..., 0]
        log_std = jnp.broadcast_to(log_std, mean.shape)
        if len(inputs) == 1:
            return mean, log_std, value
        return hidden, (mean, log_std), value

    def initial_hidden(self, batch: int) -> jax.Array:
        return jnp.zeros((batch, 1), jnp.float32)


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
    z = (action - mean) * jnp.exp(-log_std)
    return (-0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    return (log_std + 0.5 * math.log(2 * math.pi * math.e)).sum(-1)


def gaussian_sample(key: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)


# -- time-major batches (the shared PPO update) -----------------------------------------------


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


# -- flat batches (the walker) ------------------------------------------------------------------


def act(
    apply_fn: Any, params: Any, obs: jax.Array, key: jax.Array, deterministic: bool = False
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(action, log_prob, value) for a flat batch of observations."""
    mean, log_std, value = apply_fn(params, obs)
    action = mean if deterministic else gaussian_sample(key, mean, log_std)
    return action, gaussian_log_prob(mean, log_std, action), value


def flat_gaussian_ppo_loss(
    params: Any, apply_fn: Any, batch: dict[str, jax.Array], cfg: PPOConfig
) -> tuple[jax.Array, dict[str, jax.Array]]:
    mean, log_std, value = apply_fn(params, batch["obs"])
    log_prob = gaussian_log_prob(mean, log_std, batch["action"])
    return flat_objective(log_prob, gaussian_entropy(log_std), value, batch, cfg)
