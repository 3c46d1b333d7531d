"""PPO for continuous actions with a diagonal Gaussian MLP policy (the BipedalWalker student).

The thesis' walker agent (appendix B.3.3, after Kostrikov's PPO): two hidden layers of 64 tanh
units for the policy and for the value, a state-independent log standard deviation. Samples
are flat ``[B, ...]`` (no recurrence), so minibatches are random subsets of the batch. The
hyperparameters are :class:`openended.rl.ppo.PPOConfig`'s, and the learning rate lives in the
optimizer state as in :func:`openended.rl.ppo.make_optimizer`.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax.training.train_state import TrainState

from openended.rl.gaussian import gaussian_entropy, gaussian_log_prob
from openended.rl.ppo import PPOConfig, clipped_objective


class GaussianActorCritic(nn.Module):
    action_dim: int
    hidden: int = 64

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        ortho = nn.initializers.orthogonal

        def torso(x: jax.Array, name: str) -> jax.Array:
            for i in range(2):
                x = nn.tanh(
                    nn.Dense(self.hidden, kernel_init=ortho(np.sqrt(2)), name=f"{name}{i}")(x)
                )
            return x

        mean = nn.Dense(self.action_dim, kernel_init=ortho(0.01), name="mean")(torso(obs, "pi"))
        log_std = self.param("log_std", nn.initializers.zeros, (self.action_dim,))
        value = nn.Dense(1, kernel_init=ortho(1.0), name="value")(torso(obs, "v"))[..., 0]
        return mean, jnp.broadcast_to(log_std, mean.shape), value


def act(
    apply_fn: Any, params: Any, obs: jax.Array, key: jax.Array, deterministic: bool = False
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(action, log_prob, value) for a batch of observations."""
    mean, log_std, value = apply_fn(params, obs)
    noise = jax.random.normal(key, mean.shape)
    action = mean if deterministic else mean + jnp.exp(log_std) * noise
    return action, gaussian_log_prob(mean, log_std, action), value


def loss(
    params: Any, apply_fn: Any, batch: dict[str, jax.Array], cfg: PPOConfig
) -> tuple[jax.Array, dict[str, jax.Array]]:
    mean, log_std, value = apply_fn(params, batch["obs"])
    return clipped_objective(
        gaussian_log_prob(mean, log_std, batch["action"]),
        gaussian_entropy(log_std),
        value,
        batch["log_prob"],
        batch["value"],
        batch["advantage"],
        batch["target"],
        cfg,
    )


def update(
    key: jax.Array, state: TrainState, batch: dict[str, jax.Array], cfg: PPOConfig
) -> tuple[TrainState, dict[str, jax.Array]]:
    """``epochs`` passes over the flat batch, each in ``minibatches`` random subsets."""
    n = batch["obs"].shape[0]
    if n % cfg.minibatches:
        raise ValueError(f"ppo.minibatches={cfg.minibatches} must divide the batch size {n}")
    grad_fn = jax.value_and_grad(loss, has_aux=True)

    def epoch(state: TrainState, k: jax.Array):
        perm = jax.random.permutation(k, n).reshape(cfg.minibatches, -1)

        def minibatch(state: TrainState, idx: jax.Array):
            mb = jax.tree.map(lambda a: a[idx], batch)
            (_, m), g = grad_fn(state.params, state.apply_fn, mb, cfg)
            return state.apply_gradients(grads=g), m

        return jax.lax.scan(minibatch, state, perm)

    state, metrics = jax.lax.scan(epoch, state, jax.random.split(key, cfg.epochs))
    return state, jax.tree.map(jnp.mean, metrics)
