"""``openended tune``: a population run with a run directory, resume and a report.

The run directory holds ``config.json`` (full config, seed, versions), ``metrics.jsonl`` (one
line per ready step: every agent's score, hyperparameters, parent and whether it explored),
``checkpoints/`` (all agents and the scheduler state after each round, in the driver's format),
``eval.json``, ``report.md`` and ``plots/``. A resumed run continues from the checkpoint and
reproduces the uninterrupted run exactly (the round keys are ``fold_in(key, round)``). Raising
``--rounds`` on resume also raises the scheduler's horizon (TV.EXP3.M's gamma and alpha use
``num_rounds``), so an extended bandit run differs from one started with the larger budget.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import jax
import numpy as np

from openended import driver
from openended.autorl.population import (
    CHECKPOINT_TYPES,
    PopulationRunner,
    RoundRecord,
    population_from_host,
    population_to_host,
)
from openended.autorl.schedulers import METHODS, Scheduler, SchedulerConfig
from openended.autorl.space import Categorical, Continuous, SearchSpace
from openended.runs import MetricsLog

Method = Literal["pbt", "pb2", "pb2-mult", "pb2-mix", "pb2-indep", "random", "asha"]

# Bounds in the spirit of thesis tables A.2 / A.4, widened for CartPole-sized problems.
DEFAULT_BOUNDS: dict[str, dict[str, Any]] = {
    "ppo": {
        "lr": (1e-4, 1e-2, "log"),
        "clip_eps": (0.1, 0.5),
        "ent_coef": (0.0, 0.05),
        "gae_lambda": (0.9, 0.99),
        "vf_coef": (0.25, 1.0),
        "optimizer": ["adam", "rmsprop", "sgd"],
    },
    "accel": {
        "lr": (1e-5, 1e-3, "log"),
        "clip_eps": (0.1, 0.3),
        "ent_coef": (0.0, 0.01),
        "gae_lambda": (0.9, 0.99),
        "vf_coef": (0.25, 1.0),
    },
}
DEFAULT_HPARAMS = {
    "ppo": ("lr", "clip_eps", "ent_coef", "optimizer"),
    "accel": ("lr", "ent_coef"),
}


@dataclass(frozen=True)
class TuneConfig:
    method: Method = "pb2"
    trainer: Literal["ppo", "accel"] = "ppo"
    env: str = "CartPole-v1"
    """A gymnax environment id for --trainer ppo; 'maze' for --trainer accel."""
    population: int = 4
    t_ready: int = 10
    """Training iterations between ready steps (one iteration = num_envs x num_steps steps)."""
    rounds: int = 20
    seed: int = 0
    quantile: float = 0.25
    hparams: tuple[str, ...] = ()
    """Hyperparameters to tune (default: per trainer, see DEFAULT_HPARAMS)."""
    bounds: tuple[str, ...] = ()
    """Overrides: 'lr=1e-5:1e-3:log', 'clip_eps=0.1:0.3', 'optimizer=adam,sgd'. A continuous
    hyperparameter takes LOW:HIGH[:log|:linear], a categorical one a comma list of choices."""
    gp_noise: tuple[float, float] = SchedulerConfig.gp_noise
    """PB2 family: bounds of the GP's learned noise variance (y standardised); a floor near 0
    lets the GP interpolate its data as Ray's PB2 does."""
    perturb: tuple[float, float] = SchedulerConfig.perturb
    """PBT: the two factors a continuous hyperparameter is multiplied by on explore."""
    resample_prob: float = SchedulerConfig.resample_prob
    """PBT: probability of resampling a hyperparameter from the space instead of perturbing."""
    num_envs: int = 8
    num_steps: int = 64
    hidden_size: int = 64

    def validate(self) -> TuneConfig:
        if self.method not in METHODS:
            raise ValueError(f"--method {self.method!r}: expected one of {METHODS}")
        if self.trainer == "accel" and self.env != "maze":
            raise ValueError(f"--trainer accel runs on --env maze, got {self.env!r}")
        for name, v in (
            ("population", self.population),
            ("t_ready", self.t_ready),
            ("rounds", self.rounds),
            ("num_envs", self.num_envs),
            ("num_steps", self.num_steps),
        ):
            if v < 1:
                raise ValueError(f"--{name.replace('_', '-')}={v} must be >= 1")
        self.space()
        try:
            self.scheduler_config().validate()
        except ValueError as e:  # name the flag, not the config field
            raise ValueError(f"{e} (flags --gp-noise, --perturb, --resample-prob)") from None
        return self

    def scheduler_config(self) -> SchedulerConfig:
        return SchedulerConfig(
            method=self.method,
            population=self.population,
            quantile=self.quantile,
            num_rounds=self.rounds,
            perturb=tuple(self.perturb),
            resample_prob=self.resample_prob,
            gp_noise=tuple(self.gp_noise),
        )

    def space(self) -> SearchSpace:
        table = DEFAULT_BOUNDS[self.trainer]
        names = self.hparams or DEFAULT_HPARAMS[self.trainer]
        spec: dict[str, Any] = {}
        for n in names:
            if n not in table:
                raise ValueError(
                    f"unknown hyperparameter {n!r} for --trainer {self.trainer}; "
                    f"choose from {list(table)}"
                )
            spec[n] = table[n]
        for item in self.bounds:
            name, sep, value = item.partition("=")
            if not sep or name not in spec:
                raise ValueError(
                    f"--bounds {item!r}: expected NAME=LOW:HIGH[:log] or NAME=a,b,c with NAME "
                    f"one of the tuned hyperparameters {list(spec)}"
                )
            # The kind (continuous or categorical) is the trainer's, not the flag's: a trainer
            # reads a categorical as a choice index, so ent_coef=0.0,0.05 would train with
            # ent_coef in {0, 1}.
            continuous = not isinstance(table[name], list)
            if continuous:
                parts = value.split(":")
                if len(parts) not in (2, 3):
                    raise ValueError(
                        f"--bounds {item!r}: {name} is continuous; expected "
                        f"{name}=LOW:HIGH[:log|:linear], e.g. {name}=0.1:0.3"
                    )
                try:
                    lo, hi = float(parts[0]), float(parts[1])
                except ValueError:
                    raise ValueError(f"--bounds {item!r}: LOW and HIGH must be numbers") from None
                scale = parts[2] if len(parts) == 3 else "linear"
                if scale not in ("log", "linear"):
                    raise ValueError(
                        f"--bounds {item!r}: scale {scale!r} must be 'log' or 'linear'"
                    )
                spec[name] = Continuous(name, lo, hi, scale == "log")
            else:
                if ":" in value:
                    raise ValueError(
                        f"--bounds {item!r}: {name} is categorical; expected {name}=a,b,c "
                        f"with choices from {table[name]}"
                    )
                spec[name] = Categorical(name, tuple(value.split(",")))
        if self.trainer == "ppo" and "optimizer" in spec:
            known = DEFAULT_BOUNDS["ppo"]["optimizer"]
            p = SearchSpace.from_dict({"optimizer": spec["optimizer"]})["optimizer"]
            bad = [c for c in p.choices if c not in known]
            if bad:
                raise ValueError(f"--bounds optimizer: unknown optimizers {bad}; use {known}")
        return SearchSpace.from_dict(spec)


def build(cfg: TuneConfig) -> PopulationRunner:
    cfg.validate()
    space = cfg.space()
    if cfg.trainer == "ppo":
        from openended.autorl.trainers import GymnaxPPO, GymnaxPPOConfig

        opt = space["optimizer"].choices if "optimizer" in space.names else ("adam",)
        trainer: Any = GymnaxPPO(
            GymnaxPPOConfig(
                env=cfg.env,
                num_envs=cfg.num_envs,
                num_steps=cfg.num_steps,
                hidden_size=cfg.hidden_size,
                optimizers=tuple(opt),
            )
        )
    else:
        from openended.autorl.trainers import ACCELPopulationTrainer
        from openended.ued.config import TrainConfig, UEDConfig

        ued = dataclasses.replace(UEDConfig(), buffer_size=max(64, cfg.num_envs))
        trainer = ACCELPopulationTrainer(
            TrainConfig(
                algo="accel",
                num_envs=cfg.num_envs,
                num_steps=cfg.num_steps,
                network="mlp",
                hidden_size=cfg.hidden_size,
                seed=cfg.seed,
                ued=ued,
            )
        )
    sched = Scheduler(space, cfg.scheduler_config())
    return PopulationRunner(trainer, sched, cfg.t_ready)


def _row(rec: RoundRecord) -> dict[str, Any]:
    return {"iteration": rec.round + 1, **dataclasses.asdict(rec)}


SPEC = driver.RunSpec(command="tune", budget="rounds", unit="rounds", primary="best_score")


class TuneJob(driver.Job):
    """``openended tune``: one chunk is one round (``t_ready`` iterations, then the ready step).

    The state is ``(agents, scheduler state, rounds done)``; round ``r``'s key is
    ``fold_in(key, r)``, so a resumed run reproduces an uninterrupted one exactly.
    """

    spec = SPEC
    watch = ()  # a diverged agent is the scheduler's business (it is reset), not a run failure
    host_types = CHECKPOINT_TYPES

    def __init__(self, cfg: TuneConfig):
        self.cfg = cfg.validate()
        self.runner = build(cfg)
        self.k_init, self.k_loop = jax.random.split(jax.random.key(cfg.seed))

    def init(self):
        states, sched_state = self.runner.init(self.k_init)
        return states, sched_state, 0

    def progress(self, state) -> int:
        return state[2]

    def checkpoint(self, state):
        return None, population_to_host(*state)

    def restore(self, template, tree, host):
        return population_from_host(host, template[0])

    def advance(self, state, limit):
        states, sched_state, r = state
        states, sched_state, rec = self.runner.round(
            states, sched_state, jax.random.fold_in(self.k_loop, r), r
        )
        return (states, sched_state, r + 1), _row(rec)

    def postfix(self, row):
        s = np.asarray(row["scores"], float)
        return {"best": f"{np.nanmax(s):.2f}", "mean": f"{np.nanmean(s):.2f}"}

    def finish(self, run_dir: Path, state) -> dict[str, Any]:
        last = MetricsLog(run_dir).read()[-1]
        scores = np.asarray(last["scores"], float)
        best = int(np.nanargmax(scores))
        return {
            "best_score": float(scores[best]),
            "mean_score": float(np.nanmean(scores)),
            "scores": scores.tolist(),
            "best_agent": best,
            "best_hparams": {k: v[best] for k, v in last["hparams"].items()},
        }

    def after_eval(self, run_dir: Path, state, result) -> None:
        from openended.autorl.report import write_tune_report

        write_tune_report(run_dir)

    def summary(self, result) -> str:
        return f"best score {result['best_score']:.2f}, hyperparameters {result['best_hparams']}"


def tune(cfg: TuneConfig, out: str | Path, resume: bool = False, progress: bool = True) -> Path:
    """Run (or resume) a population and write its report; returns the run directory."""
    return driver.run(TuneJob(cfg), out, resume, progress).run_dir
