"""PPO as pure functions: one rollout, one loss, one update, shared by every algorithm.

The rollout runs a batch of environments for a fixed number of steps under ``lax.scan``; the
update takes the whole time-major batch and does ``epochs x minibatches`` gradient steps, with
minibatches split across environments so that recurrent policies see whole sequences.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct
from flax.training.train_state import TrainState

from openended.rl.gae import gae
from openended.rl.optim import build_optimizer


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters; defaults are the thesis' for mazes (table B.7, MiniGrid column)."""

    lr: float = 1e-4
    anneal_lr: bool = False
    """Fall linearly from ``lr`` to 0 over ``anneal_updates`` PPO updates (table B.7 and
    minimax keep it constant; JaxUED anneals over 30k updates)."""
    anneal_updates: int = 30_000
    """The annealing horizon in PPO updates of this policy, not environment steps or the run's
    budget, so a resumed or extended run follows the schedule it started on."""
    gamma: float = 0.995
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    clip_value: bool = True
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    adam_eps: float = 1e-5
    epochs: int = 5
    minibatches: int = 1
    bptt_chunk: int = 0
    """Truncated backpropagation through time: the update splits each rollout sequence into
    chunks of this many steps, each starting from the recurrent state the rollout stored there
    (as large-scale PPO implementations do), cutting the update's sequential loop by
    num_steps / bptt_chunk. 0: whole sequences, the exact gradient."""

    def validate(self, num_envs: int | None = None) -> None:
        checks = [
            ("lr", self.lr > 0, "> 0"),
            ("gamma", 0 < self.gamma <= 1, "in (0, 1]"),
            ("gae_lambda", 0 <= self.gae_lambda <= 1, "in [0, 1]"),
            ("clip_eps", self.clip_eps > 0, "> 0"),
            ("vf_coef", self.vf_coef >= 0, ">= 0"),
            ("ent_coef", self.ent_coef >= 0, ">= 0"),
            ("max_grad_norm", self.max_grad_norm > 0, "> 0"),
            ("adam_eps", self.adam_eps > 0, "> 0"),
            ("anneal_updates", self.anneal_updates >= 1, ">= 1"),
            ("epochs", self.epochs >= 1, ">= 1"),
            ("minibatches", self.minibatches >= 1, ">= 1"),
            ("bptt_chunk", self.bptt_chunk >= 0, ">= 0 (0: whole sequences)"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(
                    f"ppo.{name}={getattr(self, name)!r} is invalid: must be {allowed}"
                )
        if num_envs is not None and num_envs % self.minibatches:
            raise ValueError(
                f"ppo.minibatches={self.minibatches} must divide num_envs={num_envs}: "
                "minibatches split the batch across environments"
            )


@functools.cache
def make_optimizer(cfg: PPOConfig) -> optax.GradientTransformation:
    # The learning rate lives in the optimizer state so that annealing (and, later, population
    # schedulers) can set it as an array inside jit without recompiling. One per config: a
    # TrainState's ``tx`` is static metadata of the jitted functions it enters, compared by
    # identity, so each new one (a resumed run's init) compiled them again.
    return build_optimizer(
        cfg.lr, max_grad_norm=cfg.max_grad_norm, eps=cfg.adam_eps, lr_in_state=True
    )


def set_learning_rate(state: TrainState, lr: jax.Array) -> TrainState:
    opt_state = state.opt_state
    hp = dict(opt_state[1].hyperparams)
    hp["learning_rate"] = jnp.asarray(lr, jnp.float32)
    return state.replace(opt_state=(opt_state[0], opt_state[1]._replace(hyperparams=hp)))


def get_learning_rate(state: TrainState) -> jax.Array:
    return state.opt_state[1].hyperparams["learning_rate"]


def updates_done(state: TrainState, cfg: PPOConfig) -> jax.Array:
    """PPO updates this policy has had: its optimizer steps over the steps one update takes."""
    return state.step // (cfg.epochs * cfg.minibatches)


def scheduled_lr(cfg: PPOConfig, updates: jax.Array) -> jax.Array:
    """The learning rate of the next update after ``updates`` updates (constant unless
    ``anneal_lr``; then linear to 0 at ``anneal_updates``, and 0 after)."""
    if not cfg.anneal_lr:
        return jnp.asarray(cfg.lr, jnp.float32)
    frac = jnp.clip(1.0 - updates.astype(jnp.float32) / cfg.anneal_updates, 0.0, 1.0)
    return cfg.lr * frac


@struct.dataclass
class Transition:
    obs: Any
    start: jax.Array  # bool[N]: obs starts a new episode (reset the recurrent state)
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array  # bool[N]: the episode ended with this step
    solved: jax.Array
    hidden: Any = None  # the recurrent state before this step (kept for truncated BPTT)


@struct.dataclass
class RolloutCarry:
    obs: Any
    env_state: Any
    start: jax.Array
    hidden: Any


def _add_time(x: Any) -> Any:
    return jax.tree.map(lambda a: a[None], x)


def reset_carry(
    key: jax.Array, env: Any, env_params: Any, levels: Any, hidden: Any
) -> RolloutCarry:
    """Start one episode per environment on the given (batched) levels."""
    n = jax.tree.leaves(levels)[0].shape[0]
    obs, env_state = jax.vmap(env.reset_to_level, (0, 0, None))(
        jax.random.split(key, n), levels, env_params
    )
    return RolloutCarry(obs=obs, env_state=env_state, start=jnp.ones(n, bool), hidden=hidden)


def rollout(
    key: jax.Array,
    params: Any,
    apply_fn: Any,
    env: Any,
    env_params: Any,
    carry: RolloutCarry,
    num_steps: int,
    keep_hidden: bool = False,
) -> tuple[RolloutCarry, Transition, jax.Array]:
    """Run ``num_steps`` steps in every environment; returns the last value for bootstrapping.
    ``keep_hidden`` stores each step's incoming recurrent state in the trajectory."""
    n = carry.start.shape[0]

    def step(c: RolloutCarry, k: jax.Array) -> tuple[RolloutCarry, Transition]:
        k_act, k_env = jax.random.split(k)
        hidden, logits, value = apply_fn(params, c.hidden, _add_time(c.obs), c.start[None])
        logits, value = logits[0], value[0]
        action = jax.random.categorical(k_act, logits)
        log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], -1)[:, 0]
        obs, env_state, reward, done, info = jax.vmap(env.step, (0, 0, 0, None))(
            jax.random.split(k_env, n), c.env_state, action, env_params
        )
        trans = Transition(
            obs=c.obs,
            start=c.start,
            action=action,
            log_prob=log_prob,
            value=value,
            reward=reward,
            done=done,
            solved=info["solved"],
            hidden=c.hidden if keep_hidden else None,
        )
        return RolloutCarry(obs=obs, env_state=env_state, start=done, hidden=hidden), trans

    carry, traj = jax.lax.scan(step, carry, jax.random.split(key, num_steps))
    _, _, last_value = apply_fn(params, carry.hidden, _add_time(carry.obs), carry.start[None])
    return carry, traj, last_value[0]


def rollout_on_levels(
    key: jax.Array,
    params: Any,
    net: Any,
    env: Any,
    env_params: Any,
    levels: Any,
    num_steps: int,
    cfg: PPOConfig,
) -> tuple[Any, Transition, jax.Array, jax.Array]:
    """Fresh episodes on a batch of levels, `num_steps` steps each, with GAE.

    Returns ``(initial hidden, trajectory, advantages, value targets)``: the batch a PPO update
    or a level score needs. Every curriculum (DR/PLR/ACCEL, PAIRED's students) rolls out here.
    """
    k_reset, k_roll = jax.random.split(key)
    hidden0 = net.initial_hidden(jax.tree.leaves(levels)[0].shape[0])
    carry = reset_carry(k_reset, env, env_params, levels, hidden0)
    _, traj, last_value = rollout(
        k_roll, params, net.apply, env, env_params, carry, num_steps, cfg.bptt_chunk > 0
    )
    adv, targets = compute_advantages(traj, last_value, cfg)
    return hidden0, traj, adv, targets


def compute_advantages(traj: Transition, last_value: jax.Array, cfg: PPOConfig):
    return gae(traj.reward, traj.value, traj.done, last_value, cfg.gamma, cfg.gae_lambda)


def clipped_objective(
    log_prob: jax.Array,
    entropy: jax.Array,
    value: jax.Array,
    old_log_prob: jax.Array,
    old_value: jax.Array,
    advantages: jax.Array,
    targets: jax.Array,
    cfg: PPOConfig,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """PPO's clipped surrogate (thesis eqs. 2.14-2.15), value loss and entropy bonus.

    Independent of the action distribution: every policy (categorical, Gaussian, recurrent or
    not) computes its log-probabilities and entropy and hands them here, so there is one PPO
    objective in the project. Advantages are normalised over the batch given.
    """
    ratio = jnp.exp(log_prob - old_log_prob)
    adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    pg_loss = -jnp.minimum(
        ratio * adv, jnp.clip(ratio, 1 - cfg.clip_eps, 1 + cfg.clip_eps) * adv
    ).mean()
    v_err = jnp.square(value - targets)
    if cfg.clip_value:
        v_clipped = old_value + jnp.clip(value - old_value, -cfg.clip_eps, cfg.clip_eps)
        v_err = jnp.maximum(v_err, jnp.square(v_clipped - targets))
    value_loss = 0.5 * v_err.mean()
    entropy = entropy.mean()
    total = pg_loss + cfg.vf_coef * value_loss - cfg.ent_coef * entropy
    return total, {
        "loss/total": total,
        "loss/policy": pg_loss,
        "loss/value": value_loss,
        "loss/entropy": entropy,
        "ppo/approx_kl": ((ratio - 1) - jnp.log(ratio)).mean(),
        "ppo/clip_frac": (jnp.abs(ratio - 1) > cfg.clip_eps).mean(),
    }


def ppo_loss(
    params: Any,
    apply_fn: Any,
    init_hidden: Any,
    traj: Transition,
    advantages: jax.Array,
    targets: jax.Array,
    cfg: PPOConfig,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """The PPO loss of a categorical policy over a time-major trajectory."""
    _, logits, value = apply_fn(params, init_hidden, traj.obs, traj.start)
    log_probs = jax.nn.log_softmax(logits)
    log_prob = jnp.take_along_axis(log_probs, traj.action[..., None], -1)[..., 0]
    entropy = -(jnp.exp(log_probs) * log_probs).sum(-1)
    return clipped_objective(
        log_prob, entropy, value, traj.log_prob, traj.value, advantages, targets, cfg
    )


def chunk_sequences(
    length: int, traj: Transition, advantages: jax.Array, targets: jax.Array
) -> tuple[Any, Transition, jax.Array, jax.Array]:
    """Cut time-major ``[T, N]`` sequences into ``T / length`` chunks per environment: a
    ``[length, (T / length) N]`` batch (index chunk x N + env) whose initial recurrent states
    are the ones the rollout stored at each chunk's first step."""
    t = traj.start.shape[0]
    if traj.hidden is None:
        raise ValueError("bptt_chunk needs a rollout that kept its recurrent states")
    if t % length:
        raise ValueError(f"ppo.bptt_chunk={length} must divide the rollout length {t}")
    k = t // length

    def cut(x: jax.Array) -> jax.Array:
        x = x.reshape(k, length, *x.shape[1:])
        return jnp.swapaxes(x, 0, 1).reshape(length, k * x.shape[2], *x.shape[3:])

    init_hidden = jax.tree.map(lambda h: h[::length].reshape(-1, *h.shape[2:]), traj.hidden)
    chunked = jax.tree.map(cut, traj.replace(hidden=None))
    return init_hidden, chunked, cut(advantages), cut(targets)


def ppo_update(
    key: jax.Array,
    state: TrainState,
    init_hidden: Any,
    traj: Transition,
    advantages: jax.Array,
    targets: jax.Array,
    cfg: PPOConfig,
    loss_fn: Any = None,
) -> tuple[TrainState, dict[str, jax.Array]]:
    """``epochs`` passes over the batch, each split into ``minibatches`` groups of environments.

    ``loss_fn`` (default :func:`ppo_loss`, same signature) lets other action distributions,
    such as :func:`openended.rl.gaussian.gaussian_ppo_loss`, share this update.

    With ``cfg.anneal_lr`` the learning rate is set here from the policy's own update count
    (:func:`scheduled_lr`); otherwise it is left as the optimizer state holds it, which is
    where population schedulers put theirs.
    """
    if cfg.anneal_lr:
        state = set_learning_rate(state, scheduled_lr(cfg, updates_done(state, cfg)))
    if cfg.bptt_chunk:
        init_hidden, traj, advantages, targets = chunk_sequences(
            cfg.bptt_chunk, traj, advantages, targets
        )
    n = traj.start.shape[1]
    mb = n // cfg.minibatches
    grad_fn = jax.value_and_grad(ppo_loss if loss_fn is None else loss_fn, has_aux=True)

    def take(x: Any, idx: jax.Array, axis: int) -> Any:
        return jax.tree.map(lambda a: jnp.take(a, idx, axis=axis), x)

    def epoch(state: TrainState, k: jax.Array):
        perm = jax.random.permutation(k, n) if cfg.minibatches > 1 else jnp.arange(n)

        def minibatch(state: TrainState, idx: jax.Array):
            if cfg.minibatches == 1:  # the whole batch: no gather (it costs ~0.1 s per epoch)
                batch = (init_hidden, (traj, advantages, targets))
            else:
                batch = (take(init_hidden, idx, 0), take((traj, advantages, targets), idx, 1))
            (_, metrics), grads = grad_fn(state.params, state.apply_fn, batch[0], *batch[1], cfg)
            return state.apply_gradients(grads=grads), metrics

        return jax.lax.scan(minibatch, state, perm.reshape(cfg.minibatches, mb))

    state, metrics = jax.lax.scan(epoch, state, jax.random.split(key, cfg.epochs))
    metrics = jax.tree.map(jnp.mean, metrics)
    return state, metrics


def flat_objective(
    log_prob: jax.Array, entropy: jax.Array, value: jax.Array, batch: dict, cfg: PPOConfig
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """:func:`clipped_objective` with the old log probs, values, advantages and targets read
    from a :func:`flat_batch` minibatch (what every flat policy's loss ends with)."""
    return clipped_objective(
        log_prob,
        entropy,
        value,
        batch["log_prob"],
        batch["value"],
        batch["advantage"],
        batch["target"],
        cfg,
    )


def flat_batch(
    obs: Any, action: Any, log_prob: Any, value: Any, advantage: Any, target: Any
) -> dict[str, jax.Array]:
    """A host rollout's time-major ``[T, N, ...]`` arrays as one flat ``[T * N, ...]`` batch
    of :func:`flat_ppo_update`."""
    cols = dict(
        obs=obs, action=action, log_prob=log_prob, value=value, advantage=advantage, target=target
    )
    return {k: jnp.asarray(v).reshape(-1, *v.shape[2:]) for k, v in cols.items()}


def flat_ppo_update(
    key: jax.Array,
    state: TrainState,
    batch: dict[str, jax.Array],
    cfg: PPOConfig,
    loss_fn: Any,
) -> tuple[TrainState, dict[str, jax.Array]]:
    """PPO on a flat batch (no recurrence, any policy): ``epochs`` passes, each in
    ``minibatches`` random subsets of the rows. ``loss_fn(params, apply_fn, minibatch, cfg) ->
    (loss, metrics)`` is the policy's loss (:func:`openended.rl.gaussian.flat_gaussian_ppo_loss`,
    :func:`openended.rl.beta.beta_ppo_loss`). The host-side UED students train with it."""
    n = batch["obs"].shape[0]
    if n % cfg.minibatches:
        raise ValueError(f"ppo.minibatches={cfg.minibatches} must divide the batch size {n}")
    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def epoch(state: TrainState, k: jax.Array):
        perm = jax.random.permutation(k, n).reshape(cfg.minibatches, -1)

        def minibatch(state: TrainState, idx: jax.Array):
            mb = jax.tree.map(lambda a: a[idx], batch)
            (_, m), g = grad_fn(state.params, state.apply_fn, mb, cfg)
            return state.apply_gradients(grads=g), m

        return jax.lax.scan(minibatch, state, perm)

    state, metrics = jax.lax.scan(epoch, state, jax.random.split(key, cfg.epochs))
    return state, jax.tree.map(jnp.mean, metrics)
