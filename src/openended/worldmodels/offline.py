"""Offline model-based RL in a learned ensemble: MOPO and Augmented World Models.

One epoch (jitted as a whole) does what MOPO (Yu et al. 2020) and Algorithm 11 describe:

1. draw ``rollout_batch`` start states from the dataset and roll the current policy out for
   ``horizon`` steps in the ensemble (a random elite per row and step), with the penalised
   reward ``r - penalty * max_i ||sigma_i(s, a)||``; rows whose model state terminates restart
   from fresh dataset states; every imagined transition goes to a ring buffer that keeps the
   last ``model_retain_epochs`` epochs;
2. ``updates_per_epoch`` SAC updates on batches of which ``real_ratio`` comes from the dataset
   and the rest from the imagined buffer.

Augmented World Models differ only in step 2: every sampled transition gets its own context
``z ~ Unif([z_low, z_high]^{|S|})``, is transformed by RAD, RANS or DAS
(:mod:`openended.worldmodels.augment`), and the policy sees ``z`` appended to its observations.
Rollouts (step 1) use the unaugmented model with ``z = 1``. MOPO is ``augmentation="none"``
with no context input.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from openended.rl.replay import (
    ReplayBuffer,
    replay_add,
    replay_init,
    replay_sample,
    transition_example,
)
from openended.rl.sac import SACConfig, SACState, sac_act, sac_init, sac_update
from openended.worldmodels.augment import (
    augment,
    check_augmentation,
    sample_z,
    with_context,
)
from openended.worldmodels.ensemble import EnsembleModel, model_step


@dataclass(frozen=True)
class OfflineConfig:
    """MOPO / AugWM settings. Defaults are MOPO's where they fit a small task (h=5, lambda=1)."""

    augmentation: str = "none"
    """none (MOPO) | rad | rans | das (AugWM's default)."""
    z_low: float = 0.5
    z_high: float = 1.5
    """Training range of the context (thesis table D.5: [0.5, 1.5])."""
    horizon: int = 5
    penalty: float = 1.0
    real_ratio: float = 0.05
    rollout_batch: int = 1000
    updates_per_epoch: int = 250
    model_retain_epochs: int = 5
    epochs: int = 100
    sac: SACConfig = field(default_factory=SACConfig)

    @property
    def uses_context(self) -> bool:
        return self.augmentation != "none"

    def validate(self) -> None:
        check_augmentation(self.augmentation, self.z_low, self.z_high)
        checks = [
            ("horizon", self.horizon >= 1, ">= 1"),
            ("penalty", self.penalty >= 0, ">= 0"),
            ("real_ratio", 0 <= self.real_ratio <= 1, "in [0, 1]"),
            ("rollout_batch", self.rollout_batch >= 1, ">= 1"),
            ("updates_per_epoch", self.updates_per_epoch >= 1, ">= 1"),
            ("model_retain_epochs", self.model_retain_epochs >= 1, ">= 1"),
            ("epochs", self.epochs >= 1, ">= 1"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(
                    f"offline.{name}={getattr(self, name)!r} is invalid: must be {allowed}"
                )
        self.sac.validate()


@struct.dataclass
class OfflineState:
    sac: SACState
    model_buffer: ReplayBuffer
    key: jax.Array
    """Raw uint32 key data (``jax.random.key_data``), so checkpoints serialise it."""
    epoch: jax.Array


def policy_obs_dim(obs_dim: int, cfg: OfflineConfig) -> int:
    return 2 * obs_dim if cfg.uses_context else obs_dim


def offline_init(key: jax.Array, obs_dim: int, act_dim: int, cfg: OfflineConfig) -> OfflineState:
    cfg.validate()
    k_sac, k_state = jax.random.split(key)
    sac = sac_init(k_sac, policy_obs_dim(obs_dim, cfg), act_dim, cfg.sac)
    example = transition_example(obs_dim, act_dim)
    cap = cfg.rollout_batch * cfg.horizon * cfg.model_retain_epochs
    return OfflineState(
        sac=sac,
        model_buffer=replay_init(example, cap),
        key=jax.random.key_data(k_state),
        epoch=jnp.int32(0),
    )


def policy_input(obs: jax.Array, z: jax.Array | None, cfg: OfflineConfig) -> jax.Array:
    if not cfg.uses_context:
        return obs
    z = jnp.ones_like(obs) if z is None else z
    return jnp.concatenate([obs, z], -1)


def imagine(
    key: jax.Array,
    sac: SACState,
    model: EnsembleModel,
    dataset: dict[str, jax.Array],
    cfg: OfflineConfig,
    termination_fn: Callable | None = None,
) -> tuple[dict[str, jax.Array], dict[str, jax.Array]]:
    """Branched rollouts from dataset states; returns ``[horizon * batch]`` transitions."""
    n_data = dataset["obs"].shape[0]
    b = cfg.rollout_batch
    k_start, k_scan = jax.random.split(key)
    obs0 = dataset["obs"][jax.random.randint(k_start, (b,), 0, n_data)]

    def step(obs, k):
        k_act, k_model, k_restart = jax.random.split(k, 3)
        action = sac_act(sac.actor.params, sac.actor.apply_fn, policy_input(obs, None, cfg), k_act)
        ms = model_step(k_model, model, obs, action, termination_fn)
        reward = ms.reward - cfg.penalty * ms.penalty
        trans = {
            "obs": obs,
            "action": action,
            "reward": reward,
            "next_obs": ms.next_obs,
            "done": ms.done,
        }
        fresh = dataset["obs"][jax.random.randint(k_restart, (b,), 0, n_data)]
        nxt = jnp.where(ms.done[:, None], fresh, ms.next_obs)
        stats = {"model_reward": ms.reward, "penalty": ms.penalty, "done": ms.done}
        return nxt, (trans, stats)

    _, (traj, stats) = jax.lax.scan(step, obs0, jax.random.split(k_scan, cfg.horizon))
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), traj)
    return flat, jax.tree.map(lambda x: x.astype(jnp.float32).mean(), stats)


def mixed_batch(
    key: jax.Array, dataset: dict[str, jax.Array], buffer: ReplayBuffer, cfg: OfflineConfig
) -> dict[str, jax.Array]:
    """``real_ratio`` of the batch from the dataset, the rest from imagined transitions."""
    bs = cfg.sac.batch_size
    n_real = int(round(bs * cfg.real_ratio))
    k_real, k_model, k_z = jax.random.split(key, 3)
    real_idx = jax.random.randint(k_real, (n_real,), 0, dataset["obs"].shape[0])
    real = {k: dataset[k][real_idx] for k in ("obs", "action", "reward", "next_obs", "done")}
    fake = replay_sample(k_model, buffer, bs - n_real)
    batch = jax.tree.map(lambda a, b: jnp.concatenate([a, b.astype(a.dtype)]), real, fake)
    if cfg.uses_context:
        z = sample_z(k_z, bs, batch["obs"].shape[-1], cfg.z_low, cfg.z_high)
        batch = with_context(augment(cfg.augmentation, batch, z), z)
    return batch


def offline_epoch(
    state: OfflineState,
    model: EnsembleModel,
    dataset: dict[str, jax.Array],
    cfg: OfflineConfig,
    termination_fn: Callable | None = None,
) -> tuple[OfflineState, dict[str, jax.Array]]:
    """Imagine, store, then ``updates_per_epoch`` SAC updates. Jit with ``cfg`` static."""
    key, k_imag, k_upd = jax.random.split(jax.random.wrap_key_data(state.key), 3)
    trans, imag_stats = imagine(k_imag, state.sac, model, dataset, cfg, termination_fn)
    buffer = replay_add(state.model_buffer, trans)

    def update(sac: SACState, k: jax.Array):
        k_batch, k_sac = jax.random.split(k)
        return sac_update(k_sac, sac, mixed_batch(k_batch, dataset, buffer, cfg), cfg.sac)

    sac, metrics = jax.lax.scan(update, state.sac, jax.random.split(k_upd, cfg.updates_per_epoch))
    metrics = {
        **jax.tree.map(jnp.mean, metrics),
        **{f"imagine/{k}": v for k, v in imag_stats.items()},
    }
    new = OfflineState(
        sac=sac, model_buffer=buffer, key=jax.random.key_data(key), epoch=state.epoch + 1
    )
    return new, metrics


def make_epoch_fn(cfg: OfflineConfig, termination_fn: Callable | None = None) -> Callable:
    return jax.jit(lambda s, m, d: offline_epoch(s, m, d, cfg, termination_fn), donate_argnums=0)


def dataset_arrays(data: Any) -> dict[str, jax.Array]:
    """The fields SAC and the model need, as float32 device arrays (``done`` = terminal)."""
    return {
        "obs": jnp.asarray(data["obs"], jnp.float32),
        "action": jnp.asarray(data["action"], jnp.float32),
        "reward": jnp.asarray(data["reward"], jnp.float32),
        "next_obs": jnp.asarray(data["next_obs"], jnp.float32),
        "done": jnp.asarray(data["terminal"], bool),
    }
