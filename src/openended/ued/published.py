"""Published PPO settings of the UED experiments, as one table: a row per source, each value
written once.

A row is the student's PPO settings and its rollout shape. :func:`ppo_config` makes a row the
:class:`~openended.rl.ppo.PPOConfig` a host domain starts from (CarRacing);
:func:`preset_fields` gives the same values as preset fields (``ppo__lr``, ``num_envs``, ...),
what :data:`openended.ued.config.PRESETS` is built from.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from openended.rl.ppo import PPOConfig


class PPORow(NamedTuple):
    """The columns: every :class:`~openended.rl.ppo.PPOConfig` field a source fixes, then the
    rollout (``num_envs`` parallel environments, "PPO number of workers" in table B.7, times
    ``num_steps``, its "PPO rollout length")."""

    lr: float
    anneal_lr: bool
    gamma: float
    gae_lambda: float
    epochs: int
    minibatches: int
    clip_eps: float
    clip_value: bool
    vf_coef: float
    ent_coef: float
    max_grad_norm: float
    adam_eps: float
    num_envs: int
    num_steps: int


ROLLOUT = ("num_envs", "num_steps")

# Sources:
# - thesis-b7: the thesis' table B.7 (hyperparameters of the maze and car racing experiments),
#   its MiniGrid column; the table names no learning-rate schedule, so the rate is constant.
# - dcd-carracing: the CarRacing runs of dcd (facebookresearch/dcd), its
#   train_scripts/grid_configs/car_racing/cr_robust_plr.json (the same PPO in its cr_dr.json and
#   cr_plr.json), Adam's epsilon its arguments' default, no schedule.
# fmt: off
PUBLISHED_PPO: dict[str, PPORow] = {
    #                     lr  anneal  gamma  lambda ep mb clip clip_v vf  ent grad  eps envs T
    "thesis-b7": PPORow(1e-4, False, 0.995, 0.95, 5, 1, 0.2, True, 0.5, 0.0, 0.5, 1e-5, 32, 256),
    "dcd-carracing": PPORow(3e-4, False, 0.99, 0.9, 8, 4, 0.2, False, 0.5, 0.0, 0.5, 1e-5, 16, 125),
}
# fmt: on


def ppo_config(source: str) -> PPOConfig:
    """``source``'s PPO settings (its rollout shape is the run's: :func:`preset_fields`)."""
    row = PUBLISHED_PPO[source]._asdict()
    return PPOConfig(**{k: v for k, v in row.items() if k not in ROLLOUT})


def preset_fields(source: str) -> dict[str, Any]:
    """``source``'s row as preset fields: ``ppo__<name>`` for the PPO settings, the rollout's
    ``num_envs`` and ``num_steps`` as they are, in the table's column order."""
    row = PUBLISHED_PPO[source]._asdict()
    return {(k if k in ROLLOUT else f"ppo__{k}"): v for k, v in row.items()}
