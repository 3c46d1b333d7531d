"""Parts shared by the UED trainers whose environments run on the host (BipedalWalker,
CarRacing): their run-driver job and the host copy of their jitted state.

Such a trainer holds its student and level buffer as pytrees (``trainer.state``,
``trainer.buffer``) next to host-side streams, and checkpoints everything as host values (a
Box2D world cannot be saved, so rollouts restart their levels). One driver chunk is one rollout
and its PPO update.
"""

from __future__ import annotations

from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from openended import driver


def check_rollouts(cfg: Any) -> None:
    """The curriculum's probabilities and temperature (``cfg.ued``) and the PPO batch of one
    rollout (``num_envs x num_steps``, split into ``ppo.minibatches``), then ``cfg.ppo``."""
    ued = cfg.ued
    for name in ("replay_prob", "min_fill", "staleness_coef"):
        if not 0.0 <= getattr(ued, name) <= 1.0:
            raise ValueError(f"ued.{name}={getattr(ued, name)!r} is invalid: allowed [0, 1]")
    if not ued.temperature > 0:
        raise ValueError(f"ued.temperature={ued.temperature!r} is invalid: allowed > 0")
    if (cfg.num_envs * cfg.num_steps) % cfg.ppo.minibatches:
        raise ValueError(
            f"ppo.minibatches={cfg.ppo.minibatches} must divide num_envs x num_steps "
            f"= {cfg.num_envs * cfg.num_steps}"
        )
    cfg.ppo.validate()


def host_leaves(tree: Any) -> list[np.ndarray]:
    """The leaves of a pytree as host arrays (for a host-side checkpoint)."""
    return [np.asarray(x) for x in jax.device_get(jax.tree.leaves(tree))]


def restore_leaves(template: Any, leaves: list[Any], name: str) -> Any:
    """``template``'s pytree rebuilt from saved ``leaves`` with ``template``'s dtypes; a count or
    shape that differs (another network or buffer size) is a ValueError naming ``name``."""
    ours = jax.tree.leaves(template)
    if len(leaves) != len(ours) or any(np.shape(a) != np.shape(b) for a, b in zip(leaves, ours)):
        raise ValueError(f"checkpoint does not match this {name} config (network or buffer)")
    cast = [jnp.asarray(a, dtype=getattr(b, "dtype", None)) for a, b in zip(leaves, ours)]
    return jax.tree.unflatten(jax.tree.structure(template), cast)


class HostUEDJob(driver.Job):
    """The driver job of a host-environment UED trainer: progress in env steps counted by whole
    rollouts, a host-only checkpoint (``trainer.state_dict()``), and a clear error when a
    checkpoint belongs to another config. Subclasses give ``spec``, ``trainer_cls`` and
    ``advance`` / ``finish``."""

    trainer_cls: ClassVar[type]
    watch = ("loss/",)

    def __init__(self, cfg: Any):
        self.cfg = cfg.validate()
        self.chunk = cfg.num_envs * cfg.num_steps
        self.checkpoint_every = cfg.checkpoint_every

    @property
    def budget(self) -> int:  # whole rollouts: the last one may pass total_steps
        return -(-self.cfg.total_steps // self.chunk) * self.chunk

    def init(self) -> Any:
        return self.trainer_cls(self.cfg)

    def progress(self, tr: Any) -> int:
        return tr.env_steps

    def checkpoint(self, tr: Any) -> tuple[None, dict[str, Any]]:
        return None, tr.state_dict()

    def restore(self, tr: Any, tree: Any, host: Any) -> Any:
        try:
            tr.load_state_dict(host)
        except (KeyError, ValueError) as e:
            raise driver.RunDirError(
                f"the {self.spec.command} checkpoint does not match this config: {e}"
            ) from e
        return tr
