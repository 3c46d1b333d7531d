"""Soft Actor-Critic (Haarnoja et al. 2018) as pure functions, with a learned temperature.

Actions are continuous in ``[-1, 1]^act_dim`` (a tanh-squashed Gaussian); environments scale
them to their own bounds. One update (:func:`sac_update`) takes any batch of transitions
``{obs, action, reward, next_obs, done}`` (``done`` = a true terminal, not a time-out), so the
same learner trains on real replay (online), on a fixed dataset, or on model rollouts (MOPO).

:func:`online_chunk` is a generic jitted online loop for a gymnax-style functional environment
(``reset(key, params)``, ``step(key, state, action, params)``) with many parallel copies, a ring
replay buffer (:mod:`openended.rl.replay`) and automatic resets.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState

from openended.rl.mlp import MLP
from openended.rl.optim import build_optimizer
from openended.rl.replay import ReplayBuffer, replay_add, replay_sample


@dataclass(frozen=True)
class SACConfig:
    """Defaults follow Haarnoja et al. (2018) and MOPO/MBPO's SAC (256 x 2, lr 3e-4, tau 5e-3)."""

    hidden: tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    init_alpha: float = 1.0
    auto_alpha: bool = True
    target_entropy: float | None = None
    """Defaults to ``-act_dim``."""
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    def validate(self) -> None:
        checks = [
            ("hidden", len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden), "non-empty"),
            ("actor_lr", self.actor_lr > 0, "> 0"),
            ("critic_lr", self.critic_lr > 0, "> 0"),
            ("alpha_lr", self.alpha_lr > 0, "> 0"),
            ("gamma", 0 <= self.gamma <= 1, "in [0, 1]"),
            ("tau", 0 < self.tau <= 1, "in (0, 1]"),
            ("batch_size", self.batch_size >= 1, ">= 1"),
            ("init_alpha", self.init_alpha > 0, "> 0"),
            ("log_std_min", self.log_std_min < self.log_std_max, "< log_std_max"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(
                    f"sac.{name}={getattr(self, name)!r} is invalid: must be {allowed}"
                )


class Actor(nn.Module):
    """A tanh-Gaussian policy's (mean, log_std) before the squash."""

    hidden: tuple[int, ...]
    act_dim: int
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    activation: Callable[[jax.Array], jax.Array] = nn.relu

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = MLP(self.hidden, 2 * self.act_dim, activation=self.activation)(obs)
        mean, log_std = jnp.split(out, 2, axis=-1)
        # A smooth squash of log_std into its bounds keeps gradients alive at the edges.
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (
            jnp.tanh(log_std) + 1
        )
        return mean, log_std


class DoubleQ(nn.Module):
    hidden: tuple[int, ...]

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, action], -1)
        q1 = MLP(self.hidden, 1, name="q1")(x)[..., 0]
        q2 = MLP(self.hidden, 1, name="q2")(x)[..., 0]
        return jnp.stack([q1, q2])


@struct.dataclass
class SACState:
    actor: TrainState
    critic: TrainState
    target_critic: Any
    log_alpha: jax.Array
    alpha_opt: Any
    steps: jax.Array
    """Number of gradient updates done."""


def _actor(cfg: SACConfig, act_dim: int) -> Actor:
    return Actor(tuple(cfg.hidden), act_dim, cfg.log_std_min, cfg.log_std_max)


@functools.cache
def _parts(cfg: SACConfig, act_dim: int) -> tuple[Actor, DoubleQ, Any, Any]:
    """The actor, the critic and their optimizers for one configuration, built once. A
    ``TrainState``'s ``apply_fn`` and ``tx`` are static metadata of every jitted function the
    state enters, and flax modules and optax transformations compare by identity: a second
    init with new ones (a resumed run, a collector's next dataset, another run in the process)
    traced and compiled each of those functions again."""
    actor_tx, critic_tx = build_optimizer(cfg.actor_lr), build_optimizer(cfg.critic_lr)
    return _actor(cfg, act_dim), DoubleQ(tuple(cfg.hidden)), actor_tx, critic_tx


def _train_state(module: nn.Module, params: Any, tx: Any) -> TrainState:
    # flax starts the step at the Python int 0, which a jitted function sees as a weakly typed
    # int32 and a restored checkpoint as a strong one (a compile each); the same int32 either way
    ts = TrainState.create(apply_fn=module.apply, params=params, tx=tx)
    return ts.replace(step=jnp.zeros((), jnp.int32))


def sac_init(key: jax.Array, obs_dim: int, act_dim: int, cfg: SACConfig) -> SACState:
    cfg.validate()
    k_a, k_c = jax.random.split(key)
    actor, critic, actor_tx, critic_tx = _parts(cfg, act_dim)
    obs, act = jnp.zeros((1, obs_dim)), jnp.zeros((1, act_dim))
    a_params = actor.init(k_a, obs)
    c_params = critic.init(k_c, obs, act)
    log_alpha = jnp.log(jnp.asarray(cfg.init_alpha, jnp.float32))
    return SACState(
        actor=_train_state(actor, a_params, actor_tx),
        critic=_train_state(critic, c_params, critic_tx),
        # a copy, so that donating the state never hands XLA the same buffer twice
        target_critic=jax.tree.map(jnp.copy, c_params),
        log_alpha=log_alpha,
        alpha_opt=build_optimizer(cfg.alpha_lr).init(log_alpha),
        steps=jnp.zeros((), jnp.int32),
    )


def _sample(mean: jax.Array, log_std: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A tanh-squashed Gaussian sample and its log-density (with the change of variables)."""
    std = jnp.exp(log_std)
    eps = jax.random.normal(key, mean.shape)
    pre = mean + std * eps
    action = jnp.tanh(pre)
    log_prob = (-0.5 * eps**2 - log_std - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)
    # log(1 - tanh(x)^2) written stably as 2 (log 2 - x - softplus(-2x))
    log_prob -= (2 * (jnp.log(2.0) - pre - jax.nn.softplus(-2 * pre))).sum(-1)
    return action, log_prob


def sac_act(
    actor_params: Any, apply_fn: Any, obs: jax.Array, key: jax.Array, deterministic: bool = False
) -> jax.Array:
    """An action for each row of ``obs``: a sample, or ``tanh(mean)`` when deterministic."""
    mean, log_std = apply_fn(actor_params, obs)
    if deterministic:
        return jnp.tanh(mean)
    return _sample(mean, log_std, key)[0]


def sac_update(
    key: jax.Array,
    state: SACState,
    batch: dict[str, jax.Array],
    cfg: SACConfig,
    target_entropy: float | jax.Array | None = None,
) -> tuple[SACState, dict[str, jax.Array]]:
    """One gradient step on critic, actor and temperature from a batch of transitions.
    ``target_entropy`` overrides ``cfg.target_entropy`` (it may be traced: one value per agent
    of a vmapped population whose entropy target is tuned)."""
    k_next, k_pi = jax.random.split(key)
    act_dim = batch["action"].shape[-1]
    if target_entropy is None:
        target_entropy = -float(act_dim) if cfg.target_entropy is None else cfg.target_entropy
    alpha = jnp.exp(state.log_alpha)

    mean, log_std = state.actor.apply_fn(state.actor.params, batch["next_obs"])
    next_a, next_logp = _sample(mean, log_std, k_next)
    q_next = state.critic.apply_fn(state.target_critic, batch["next_obs"], next_a).min(0)
    not_done = 1.0 - batch["done"].astype(jnp.float32)
    target = batch["reward"] + cfg.gamma * not_done * (q_next - alpha * next_logp)
    target = jax.lax.stop_gradient(target)

    def critic_loss(params):
        q = state.critic.apply_fn(params, batch["obs"], batch["action"])
        return 0.5 * jnp.square(q - target[None]).sum(0).mean(), q.mean()

    (c_loss, q_mean), c_grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critic.params)
    critic = state.critic.apply_gradients(grads=c_grads)

    def actor_loss(params):
        mean, log_std = state.actor.apply_fn(params, batch["obs"])
        a, logp = _sample(mean, log_std, k_pi)
        q = critic.apply_fn(critic.params, batch["obs"], a).min(0)
        return (alpha * logp - q).mean(), logp

    (a_loss, logp), a_grads = jax.value_and_grad(actor_loss, has_aux=True)(state.actor.params)
    actor = state.actor.apply_gradients(grads=a_grads)

    log_alpha, alpha_opt = state.log_alpha, state.alpha_opt
    if cfg.auto_alpha:
        entropy_gap = jax.lax.stop_gradient(logp + target_entropy).mean()
        grad = -entropy_gap  # d/d log_alpha of -log_alpha * (logp + target_entropy)
        tx = build_optimizer(cfg.alpha_lr)
        upd, alpha_opt = tx.update(grad, alpha_opt, log_alpha)
        log_alpha = optax.apply_updates(log_alpha, upd)

    target_critic = optax.incremental_update(critic.params, state.target_critic, cfg.tau)
    new = SACState(
        actor=actor,
        critic=critic,
        target_critic=target_critic,
        log_alpha=log_alpha,
        alpha_opt=alpha_opt,
        steps=state.steps + 1,
    )
    metrics = {
        "sac/critic_loss": c_loss,
        "sac/actor_loss": a_loss,
        "sac/alpha": jnp.exp(log_alpha),
        "sac/entropy": -logp.mean(),
        "sac/q": q_mean,
    }
    return new, metrics


# -- a generic online loop for functional environments ------------------------------------


@struct.dataclass
class OnlineCarry:
    sac: SACState
    buffer: ReplayBuffer
    obs: jax.Array
    env_state: Any
    episode_return: jax.Array
    env_steps: jax.Array


def online_init(
    key: jax.Array, env: Any, env_params: Any, sac: SACState, buffer: ReplayBuffer, num_envs: int
) -> OnlineCarry:
    obs, env_state = jax.vmap(env.reset, (0, None))(jax.random.split(key, num_envs), env_params)
    return OnlineCarry(
        sac=sac,
        buffer=buffer,
        obs=obs,
        env_state=env_state,
        episode_return=jnp.zeros(num_envs),
        env_steps=jnp.zeros((), jnp.int32),
    )


def online_chunk(
    key: jax.Array,
    carry: OnlineCarry,
    env: Any,
    env_params: Any,
    cfg: SACConfig,
    num_steps: int,
    random_steps: int = 0,
    updates_per_step: int = 1,
    learn_after: int = 1000,
) -> tuple[OnlineCarry, dict[str, jax.Array]]:
    """``num_steps`` vectorised env steps, each followed by ``updates_per_step`` SAC updates.

    Actions are uniform until ``random_steps`` env steps have passed; learning starts once the
    buffer holds ``learn_after`` transitions. Returns per-step metrics, including the return
    of every episode that finished (``episode_return`` where ``episode_done``).
    """
    n = carry.obs.shape[0]
    act_dim = carry.buffer.data["action"].shape[-1]

    def step(c: OnlineCarry, k: jax.Array):
        k_act, k_rand, k_env, k_reset, k_upd = jax.random.split(k, 5)
        policy_a = sac_act(c.sac.actor.params, c.sac.actor.apply_fn, c.obs, k_act)
        rand_a = jax.random.uniform(k_rand, (n, act_dim), minval=-1.0, maxval=1.0)
        action = jnp.where(c.env_steps < random_steps, rand_a, policy_a)
        next_obs, env_state, reward, done, info = jax.vmap(env.step, (0, 0, 0, None))(
            jax.random.split(k_env, n), c.env_state, action, env_params
        )
        trans = {
            "obs": c.obs,
            "action": action,
            "reward": reward,
            "next_obs": next_obs,
            "done": info["terminal"],
        }
        buffer = replay_add(c.buffer, trans)
        ret = c.episode_return + reward
        reset_obs, reset_state = jax.vmap(env.reset, (0, None))(
            jax.random.split(k_reset, n), env_params
        )
        pick = lambda a, b: jnp.where(done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
        obs = pick(reset_obs, next_obs)
        env_state = jax.tree.map(pick, reset_state, env_state)

        def learn(s: SACState, kk: jax.Array):
            batch = replay_sample(kk, buffer, cfg.batch_size)
            return sac_update(kk, s, batch, cfg)

        def do_learn(s):
            s, m = jax.lax.scan(learn, s, jax.random.split(k_upd, updates_per_step))
            return s, jax.tree.map(jnp.mean, m)

        def no_learn(s):
            _, m = jax.eval_shape(do_learn, s)
            return s, jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), m)

        sac, metrics = jax.lax.cond(buffer.size >= learn_after, do_learn, no_learn, c.sac)
        metrics = {**metrics, "episode_return": ret, "episode_done": done}
        new = OnlineCarry(
            sac=sac,
            buffer=buffer,
            obs=obs,
            env_state=env_state,
            episode_return=jnp.where(done, 0.0, ret),
            env_steps=c.env_steps + n,
        )
        return new, metrics

    return jax.lax.scan(step, carry, jax.random.split(key, num_steps))
