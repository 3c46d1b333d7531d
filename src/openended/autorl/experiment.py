"""``openended tune``: a population run with a run directory, resume and a report.

The run directory holds ``config.json`` (full config, seed, versions), ``metrics.jsonl`` (one
line per ready step: every agent's score, hyperparameters, parent and whether it explored),
``checkpoints/population.npz`` (all agents and the scheduler state, rewritten atomically after
every round), ``report.md`` and ``plots/``. A resumed run continues from the checkpoint and
reproduces the uninterrupted run exactly (the round keys are ``fold_in(key, round)``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import jax
import numpy as np

from openended.autorl.population import (
    PopulationRunner,
    RoundRecord,
    load_population,
    save_population,
)
from openended.autorl.schedulers import METHODS, Scheduler, SchedulerConfig
from openended.autorl.space import Categorical, Continuous, SearchSpace
from openended.runs import MetricsLog, prepare_run_dir, read_json, write_config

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
    """Overrides: 'lr=1e-5:1e-3:log', 'clip_eps=0.1:0.3', 'optimizer=adam,sgd'."""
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
        return self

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
            if ":" in value:
                parts = value.split(":")
                try:
                    lo, hi = float(parts[0]), float(parts[1])
                except (ValueError, IndexError):
                    raise ValueError(f"--bounds {item!r}: LOW and HIGH must be numbers") from None
                spec[name] = Continuous(name, lo, hi, len(parts) > 2 and parts[2] == "log")
            else:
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
        from openended.config import TrainConfig, UEDConfig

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
    sched = Scheduler(
        space,
        SchedulerConfig(
            method=cfg.method,
            population=cfg.population,
            quantile=cfg.quantile,
            num_rounds=cfg.rounds,
        ),
    )
    return PopulationRunner(trainer, sched, cfg.t_ready)


def _row(rec: RoundRecord) -> dict[str, Any]:
    return {"iteration": rec.round + 1, **dataclasses.asdict(rec)}


def tune(cfg: TuneConfig, out: str | Path, resume: bool = False, progress: bool = True) -> Path:
    """Run (or resume) a population and write its report; returns the run directory."""
    run_dir = prepare_run_dir(out, resume)
    if resume:
        saved = read_json(run_dir / "config.json")["config"]
        cfg = TuneConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()})
    cfg.validate()
    runner = build(cfg)
    if not resume:
        write_config(run_dir, dataclasses.asdict(cfg), cfg.seed)
    key = jax.random.key(cfg.seed)
    k_init, k_loop = jax.random.split(key)
    states, sched_state = runner.init(k_init)
    start = 0
    ckpt = run_dir / "checkpoints" / "population.npz"
    log = MetricsLog(run_dir)
    if resume and ckpt.exists():
        states, sched_state, start = load_population(ckpt, states)
        log.truncate_after(start)
    elif resume:
        log.truncate_after(0)
    for r in range(start, cfg.rounds):
        states, sched_state, rec = runner.round(
            states, sched_state, jax.random.fold_in(k_loop, r), r
        )
        log.append(_row(rec))
        save_population(ckpt, states, sched_state, r + 1)
        if progress:
            s = np.asarray(rec.scores)
            print(
                f"round {r + 1}/{cfg.rounds}  best {np.nanmax(s):.2f}  mean {np.nanmean(s):.2f}"
                f"  explored {sum(rec.explored)}  {rec.seconds:.1f}s",
                flush=True,
            )
    from openended.autorl.report import write_tune_report

    write_tune_report(run_dir)
    return run_dir
