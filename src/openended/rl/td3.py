"""TD3 (Fujimoto et al., 2018): twin critics, target policy smoothing, delayed actor updates.

Generic and functional: `td3_init` builds the state, `critic_update` / `actor_update` /
`soft_update` are pure functions of it and a batch, so a caller can vmap them over a
population (DvD-TD3 does) or replace the actor loss (`actor_update` takes an optional extra
term). Published defaults: lr 3e-4, gamma 0.99, tau 0.005, policy noise 0.2 clipped at 0.5,
actor every 2 critic steps, exploration noise 0.1.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from openended.rl.mlp import MLP
from openended.rl.optim import build_optimizer


@dataclass(frozen=True)
class TD3Config:
    hidden: Sequence[int] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    expl_noise: float = 0.1
    batch_size: int = 256
    max_action: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.gamma <= 1.0 or not 0.0 < self.tau <= 1.0:
            raise ValueError(f"need gamma, tau in (0, 1], got {self.gamma}, {self.tau}")
        if self.policy_delay < 1 or self.batch_size < 1:
            raise ValueError("policy_delay and batch_size must be >= 1")


class Transition(NamedTuple):
    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    done: jax.Array
    """1.0 where the episode terminated (not truncated) at next_obs: no bootstrap."""


class Actor(nn.Module):
    act_dim: int
    hidden: Sequence[int]
    max_action: float

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return self.max_action * jnp.tanh(MLP(self.hidden, self.act_dim)(obs))


class TwinCritic(nn.Module):
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: jax.Array, act: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = jnp.concatenate([obs, act], axis=-1)
        return MLP(self.hidden, 1)(x)[..., 0], MLP(self.hidden, 1)(x)[..., 0]


@struct.dataclass
class TD3State:
    actor: Any
    critic: Any
    target_actor: Any
    target_critic: Any
    actor_opt: Any
    critic_opt: Any
    updates: jax.Array


class TD3:
    """The networks and optimisers of one TD3 agent; all state lives in `TD3State`."""

    def __init__(self, cfg: TD3Config, obs_dim: int, act_dim: int):
        self.cfg, self.obs_dim, self.act_dim = cfg, obs_dim, act_dim
        self.actor_net = Actor(act_dim, tuple(cfg.hidden), cfg.max_action)
        self.critic_net = TwinCritic(tuple(cfg.hidden))
        self.actor_tx = build_optimizer(cfg.actor_lr)
        self.critic_tx = build_optimizer(cfg.critic_lr)

    def init(self, key: jax.Array) -> TD3State:
        ka, kc = jax.random.split(key)
        o, a = jnp.zeros((1, self.obs_dim)), jnp.zeros((1, self.act_dim))
        actor = self.actor_net.init(ka, o)
        critic = self.critic_net.init(kc, o, a)
        return TD3State(
            actor=actor,
            critic=critic,
            target_actor=actor,
            target_critic=critic,
            actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic),
            updates=jnp.int32(0),
        )

    def act(self, actor_params: Any, obs: jax.Array) -> jax.Array:
        return self.actor_net.apply(actor_params, obs)

    def explore(self, key: jax.Array, actor_params: Any, obs: jax.Array) -> jax.Array:
        a = self.act(actor_params, obs)
        noise = self.cfg.expl_noise * self.cfg.max_action * jax.random.normal(key, a.shape)
        return jnp.clip(a + noise, -self.cfg.max_action, self.cfg.max_action)

    def critic_loss(self, critic: Any, state: TD3State, batch: Transition, key: jax.Array):
        cfg = self.cfg
        noise = jnp.clip(
            cfg.policy_noise * jax.random.normal(key, batch.action.shape),
            -cfg.noise_clip,
            cfg.noise_clip,
        )
        next_a = jnp.clip(
            self.act(state.target_actor, batch.next_obs) + noise * cfg.max_action,
            -cfg.max_action,
            cfg.max_action,
        )
        q1_t, q2_t = self.critic_net.apply(state.target_critic, batch.next_obs, next_a)
        target = batch.reward + cfg.gamma * (1.0 - batch.done) * jnp.minimum(q1_t, q2_t)
        target = jax.lax.stop_gradient(target)
        q1, q2 = self.critic_net.apply(critic, batch.obs, batch.action)
        return jnp.mean((q1 - target) ** 2) + jnp.mean((q2 - target) ** 2)

    def critic_update(self, state: TD3State, batch: Transition, key: jax.Array):
        loss, g = jax.value_and_grad(self.critic_loss)(state.critic, state, batch, key)
        upd, opt = self.critic_tx.update(g, state.critic_opt, state.critic)
        state = state.replace(
            critic=optax.apply_updates(state.critic, upd), critic_opt=opt, updates=state.updates + 1
        )
        return state, loss

    def q_value(self, critic: Any, actor: Any, obs: jax.Array) -> jax.Array:
        """Q1(s, pi(s)), the actor's objective."""
        return self.critic_net.apply(critic, obs, self.act(actor, obs))[0]

    def actor_loss(self, actor: Any, state: TD3State, batch: Transition) -> jax.Array:
        return -jnp.mean(self.q_value(state.critic, actor, batch.obs))

    def apply_actor_grad(self, state: TD3State, grad: Any) -> TD3State:
        upd, opt = self.actor_tx.update(grad, state.actor_opt, state.actor)
        return state.replace(actor=optax.apply_updates(state.actor, upd), actor_opt=opt)

    def soft_update(self, state: TD3State) -> TD3State:
        tau = self.cfg.tau
        mix = lambda t, s: jax.tree.map(lambda a, b: (1 - tau) * a + tau * b, t, s)
        return state.replace(
            target_actor=mix(state.target_actor, state.actor),
            target_critic=mix(state.target_critic, state.critic),
        )

    def update(
        self,
        state: TD3State,
        batch: Transition,
        key: jax.Array,
        extra_actor_loss: Callable[[Any], jax.Array] | None = None,
    ) -> tuple[TD3State, dict[str, jax.Array]]:
        """One TD3 step: critic always; actor and targets every `policy_delay` critic steps."""
        state, c_loss = self.critic_update(state, batch, key)

        def do_actor(s):
            def loss(actor):
                out = self.actor_loss(actor, s, batch)
                return out + (extra_actor_loss(actor) if extra_actor_loss else 0.0)

            a_loss, g = jax.value_and_grad(loss)(s.actor)
            return self.soft_update(self.apply_actor_grad(s, g)), a_loss

        state, a_loss = jax.lax.cond(
            state.updates % self.cfg.policy_delay == 0,
            do_actor,
            lambda s: (s, jnp.float32(0.0)),
            state,
        )
        return state, {"critic_loss": c_loss, "actor_loss": a_loss}
