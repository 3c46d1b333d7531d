"""Trainers on the population seam: ``init(key, hparams) -> state`` and
``train(state, hparams, n_steps) -> (state, metrics)``, both jittable and vmappable.

``hparams`` is a dict of scalar arrays (one agent; the runner vmaps over agents). Each trainer
is built from a static config (so ``init`` takes no config argument: the config is bound at
construction) and declares the hyperparameters it understands; a name it does not know is an
error, a name it knows but is not given keeps the config's value. ``metrics["score"]`` is the
number a scheduler ranks agents by. Every state has a ``key`` field: on exploit the runner
copies everything else from the parent, so a clone does not replay its parent's randomness.

- :class:`GymnaxPPO`: PPO (``openended.rl.ppo``) on any discrete-action gymnax environment, with
  the learning rate, clip range, entropy and value coefficients, GAE lambda and the optimizer
  (a categorical: adam, rmsprop or sgd with momentum, switched inside jit) as arrays.
- :class:`ACCELPopulationTrainer`: the foundation's UED trainer (ACCEL by default) on mazes,
  with the same PPO hyperparameters as arrays.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from flax.training.train_state import TrainState

from openended.rl import optim
from openended.rl.networks import ActorCritic
from openended.rl.ppo import PPOConfig, RolloutCarry, compute_advantages, ppo_update, rollout

OPTIMIZERS = ("adam", "rmsprop", "sgd")
PPO_HPARAMS = ("lr", "clip_eps", "ent_coef", "vf_coef", "gae_lambda", "optimizer")


def make_switchable_optimizer(cfg: PPOConfig, names: tuple[str, ...] = OPTIMIZERS):
    """Gradient clipping, then one of ``names`` (sgd with momentum 0.9); every learning rate
    lives in the state."""
    return optim.build_optimizer(
        cfg.lr, tuple(names), max_grad_norm=cfg.max_grad_norm, eps=cfg.adam_eps
    )


def _check_hparams(hparams: dict[str, Any], known: tuple[str, ...]) -> None:
    unknown = sorted(set(hparams) - set(known))
    if unknown:
        raise ValueError(f"unknown hyperparameters {unknown}; this trainer tunes {list(known)}")


def _ppo_with(cfg: PPOConfig, hparams: dict[str, Any]) -> PPOConfig:
    """The PPO config with the continuous hyperparameters replaced by (traced) arrays."""
    fields = {
        k: hparams[k]
        for k in ("clip_eps", "ent_coef", "vf_coef", "gae_lambda", "lr")
        if k in hparams
    }
    return dataclasses.replace(cfg, **fields)


def _apply_opt_hparams(ts: TrainState, hparams: dict[str, Any]) -> TrainState:
    clip_state, sw = ts.opt_state
    if "lr" in hparams:
        sw = optim.set_hyperparam(sw, "learning_rate", hparams["lr"])
    if "optimizer" in hparams:
        sw = optim.set_index(sw, hparams["optimizer"])
    return ts.replace(opt_state=(clip_state, sw))


# -- PPO on gymnax ---------------------------------------------------------------------------


@dataclass(frozen=True)
class GymnaxPPOConfig:
    env: str = "CartPole-v1"
    num_envs: int = 8
    num_steps: int = 64
    hidden_size: int = 64
    ppo: PPOConfig = dataclasses.field(
        default_factory=lambda: PPOConfig(
            lr=2.5e-4,
            anneal_lr=False,
            gamma=0.99,
            gae_lambda=0.95,
            clip_eps=0.2,
            ent_coef=0.01,
            epochs=4,
            minibatches=2,
            max_grad_norm=0.5,
        )
    )
    optimizers: tuple[str, ...] = OPTIMIZERS

    def validate(self) -> GymnaxPPOConfig:
        if self.num_envs < 1 or self.num_steps < 1 or self.hidden_size < 1:
            raise ValueError(f"num_envs, num_steps, hidden_size must be >= 1: {self}")
        self.ppo.validate(self.num_envs)
        return self


class _GymnaxEnv:
    """gymnax's ``step`` already auto-resets; add the ``solved`` info our rollout records."""

    def __init__(self, env: Any):
        self.env = env

    def step(self, key, state, action, params):
        obs, state, reward, done, _ = self.env.step(key, state, action, params)
        return obs, state, reward, done, {"solved": jnp.zeros((), bool)}


@struct.dataclass
class PPOAgent:
    train_state: TrainState
    carry: RolloutCarry
    ep_return: jax.Array  # [N] running return of the current episodes
    last_score: jax.Array  # mean return of the last completed episodes
    env_steps: jax.Array
    key: jax.Array


class GymnaxPPO:
    hparam_names = PPO_HPARAMS

    def __init__(self, cfg: GymnaxPPOConfig):
        import gymnax

        self.cfg = cfg.validate()
        try:
            env, self.env_params = gymnax.make(cfg.env)
        except (ValueError, KeyError) as e:
            raise ValueError(f"unknown gymnax environment {cfg.env!r}: {e}") from None
        self.env = _GymnaxEnv(env)
        n_act = env.action_space(self.env_params)
        if not hasattr(n_act, "n"):
            raise ValueError(f"{cfg.env} has a continuous action space; PPO here is discrete")
        self.net = ActorCritic(
            num_actions=int(n_act.n),
            encoder="flat",
            recurrent=False,
            hidden_size=cfg.hidden_size,
        )
        self.tx = make_switchable_optimizer(cfg.ppo, cfg.optimizers)

    def init(self, key: jax.Array, hparams: dict[str, Any]) -> PPOAgent:
        _check_hparams(hparams, self.hparam_names)
        n = self.cfg.num_envs
        k_net, k_env, k_state = jax.random.split(key, 3)
        obs, env_state = jax.vmap(self.env.env.reset, (0, None))(
            jax.random.split(k_env, n), self.env_params
        )
        hidden = self.net.initial_hidden(n)
        params = self.net.init(k_net, hidden, obs[None], jnp.ones((1, n), bool))
        ts = TrainState.create(apply_fn=self.net.apply, params=params, tx=self.tx)
        ts = _apply_opt_hparams(ts, hparams)
        carry = RolloutCarry(obs=obs, env_state=env_state, start=jnp.ones(n, bool), hidden=hidden)
        return PPOAgent(ts, carry, jnp.zeros(n), jnp.zeros(()), jnp.zeros((), jnp.int32), k_state)

    def train(
        self, state: PPOAgent, hparams: dict[str, Any], n_steps: int
    ) -> tuple[PPOAgent, dict[str, jax.Array]]:
        """``n_steps`` PPO iterations (each ``num_envs x num_steps`` env steps)."""
        _check_hparams(hparams, self.hparam_names)
        cfg = _ppo_with(self.cfg.ppo, hparams)
        state = state.replace(train_state=_apply_opt_hparams(state.train_state, hparams))

        def iteration(s: PPOAgent, _):
            key, k_roll, k_upd = jax.random.split(s.key, 3)
            ts = s.train_state
            carry, traj, last_value = rollout(
                k_roll,
                ts.params,
                ts.apply_fn,
                self.env,
                self.env_params,
                s.carry,
                self.cfg.num_steps,
            )
            adv, targets = compute_advantages(traj, last_value, cfg)
            ts, losses = ppo_update(k_upd, ts, s.carry.hidden, traj, adv, targets, cfg)

            def accumulate(ret, x):
                r, d = x
                ret = ret + r
                return jnp.where(d, 0.0, ret), (jnp.sum(jnp.where(d, ret, 0.0)), jnp.sum(d))

            ep_ret, (sums, counts) = jax.lax.scan(accumulate, s.ep_return, (traj.reward, traj.done))
            total, count = jnp.sum(sums), jnp.sum(counts)
            score = jnp.where(count > 0, total / jnp.maximum(count, 1), s.last_score)
            s = PPOAgent(ts, carry, ep_ret, score, s.env_steps + traj.reward.size, key)
            return s, {"return": score, "episodes": count.astype(jnp.float32), **losses}

        state, metrics = jax.lax.scan(iteration, state, None, length=n_steps)
        metrics = {k: v[-1] if k == "return" else jnp.mean(v) for k, v in metrics.items()}
        metrics["score"] = state.last_score
        metrics["env_steps"] = state.env_steps.astype(jnp.float32)
        return state, metrics


# -- ACCEL on mazes --------------------------------------------------------------------------


class ACCELPopulationTrainer:
    """The foundation's :class:`~openended.ued.train.UEDTrainer` with array hyperparameters.

    The agent's (traced) PPO fields are handed to :meth:`UEDTrainer.train_step` as its
    ``ppo`` argument, so the UED step itself is reused unchanged. The learning rate is set in
    the optimizer state; annealing is turned off (the scheduler owns the schedule).
    ``score`` is the mean training return over the interval's steps that trained.
    """

    hparam_names = ("lr", "clip_eps", "ent_coef", "vf_coef", "gae_lambda")

    def __init__(self, cfg: Any):
        from openended.ued.train import UEDTrainer

        cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, anneal_lr=False))
        self.cfg = cfg
        self.base = UEDTrainer(cfg)

    def init(self, key: jax.Array, hparams: dict[str, Any]):
        from openended.rl.ppo import set_learning_rate

        _check_hparams(hparams, self.hparam_names)
        state = self.base.init(key)
        if "lr" in hparams:
            state = state.replace(train_state=set_learning_rate(state.train_state, hparams["lr"]))
        return state

    def train(self, state: Any, hparams: dict[str, Any], n_steps: int):
        from openended.rl.ppo import set_learning_rate

        _check_hparams(hparams, self.hparam_names)
        ppo = _ppo_with(self.cfg.ppo, hparams)
        if "lr" in hparams:
            state = state.replace(train_state=set_learning_rate(state.train_state, hparams["lr"]))
        state, m = jax.lax.scan(
            lambda s, _: self.base.train_step(s, ppo), state, None, length=n_steps
        )
        trained = m["trained"]
        denom = jnp.maximum(jnp.sum(trained), 1.0)
        out = {
            "return": jnp.sum(m["train/return"] * trained) / denom,
            "solved_rate": jnp.sum(m["train/solved_rate"] * trained) / denom,
            "buffer_walls": m["complexity/buffer_walls"][-1],
            "env_steps": (state.iteration * self.cfg.steps_per_iteration).astype(jnp.float32),
        }
        out["score"] = out["return"]
        return state, out
