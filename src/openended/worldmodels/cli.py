"""``openended data | mopo | augwm | rp1``: thin tyro layers over the world-model API."""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro

from openended.worldmodels.data import KINDS, CollectConfig
from openended.worldmodels.experiment import OfflineRunConfig

DATA_USAGE = """usage: openended data {collect,info} [options]

  collect   train SAC once and write random / medium / mixed / medium-expert datasets (.npz)
  info      print a dataset's metadata and statistics
"""


@dataclass(frozen=True)
class CollectRunConfig:
    """Make offline datasets with our own SAC agent on the source dynamics: one SAC run (the
    budget is --total-steps) yields every kind of dataset."""

    env: Literal["pendulum"] = "pendulum"
    kinds: tuple[str, ...] = KINDS
    seed: int = 0
    mass: float = 1.0
    length: float = 1.0
    damping: float = 0.05
    max_steps: int = 200
    collect: Annotated[CollectConfig, tyro.conf.arg(name="")] = field(default_factory=CollectConfig)

    def __post_init__(self) -> None:
        bad = [k for k in self.kinds if k not in KINDS]
        if bad:
            raise ValueError(f"--kinds {bad} unknown; allowed: {', '.join(KINDS)}")


POLICY_TEXT = {
    "random": "uniform random actions",
    "medium": "SAC snapshot at {steps} env steps (stochastic)",
    "mixed": "SAC replay buffer up to {steps} env steps",
    "medium-expert": "half medium SAC, half final SAC (stochastic)",
}


def collect_job(cfg: CollectRunConfig):
    import jax

    from openended import driver
    from openended.envs.pendulum import Pendulum, make_params
    from openended.worldmodels.data import CollectState, SACCollector, save_dataset

    class CollectJob(driver.Job):
        """``openended data collect``: one chunk is ``snapshot_every`` env steps of SAC."""

        spec = driver.RunSpec(
            "data collect", "collect.total_steps", "env steps", primary="expert_return"
        )
        watch = ("eval_return",)

        def __init__(self) -> None:
            self.cfg = cfg
            self.dynamics = dict(
                mass=cfg.mass, length=cfg.length, damping=cfg.damping, max_steps=cfg.max_steps
            )
            params = make_params(**self.dynamics)
            self.col = SACCollector(jax.random.key(cfg.seed), Pendulum(), params, cfg.collect)
            self.chunk = cfg.collect.snapshot_every

        @property
        def budget(self) -> int:
            return self.col.n_chunks * self.chunk

        def check_resume(self, saved: dict) -> None:
            if saved["collect"]["total_steps"] != cfg.collect.total_steps:
                raise driver.RunDirError(
                    "data collect cannot change --total-steps on resume: the replay buffer "
                    "(the 'mixed' dataset) is sized to it"
                )

        def init(self) -> CollectState:
            return self.col.init()

        def progress(self, st: CollectState) -> int:
            return len(st.snapshots) * self.chunk

        def checkpoint(self, st: CollectState):
            return st.carry, {"snapshots": st.snapshots, "returns": st.returns, "sizes": st.sizes}

        def restore(self, template, tree, host) -> CollectState:
            return CollectState(tree, host["snapshots"], host["returns"], host["sizes"])

        def advance(self, st, limit):
            return self.col.advance(st)

        def postfix(self, row):
            return {"return": f"{row['eval_return']:.1f}"}

        def finish(self, run_dir: Path, st: CollectState) -> dict:
            import flax.serialization

            from openended.atomic import atomic_write_bytes
            from openended.runs import write_json

            datasets, info = self.col.datasets(st, cfg.kinds)
            snapshots = info.pop("_snapshots")
            files = {}
            for kind, data in datasets.items():
                meta = {
                    "env": cfg.env,
                    "kind": kind,
                    "seed": cfg.seed,
                    "dynamics": self.dynamics,
                    "policy": POLICY_TEXT[kind].format(steps=info["medium_env_steps"]),
                    "policy_returns": info["policy_returns"],
                }
                files[kind] = save_dataset(run_dir / f"{kind}.npz", data, meta).name
            write_json(run_dir / "collect.json", info)
            atomic_write_bytes(run_dir / "agents.msgpack", flax.serialization.to_bytes(snapshots))
            sizes = {k: len(d["obs"]) for k, d in datasets.items()}
            return {**info, "datasets": files, "transitions": sizes}

        def summary(self, result) -> str:
            return ", ".join(f"{k} {n}" for k, n in result["transitions"].items()) + " transitions"

    return CollectJob()


@dataclass
class InfoCommand:
    path: tyro.conf.Positional[Path]


def _collect(args: list[str]) -> int:
    from openended.commands import run_command

    cfg = CollectRunConfig
    return run_command("openended data collect", cfg, cfg(), cfg.__doc__, collect_job, args)


def _info(args: list[str]) -> int:
    import numpy as np

    from openended.worldmodels.data import load_dataset

    cmd = tyro.cli(InfoCommand, args=args, prog="openended data info")
    data, meta = load_dataset(cmd.path)
    for k, v in meta.items():
        print(f"{k}: {v}")
    ends = data["terminal"] | data["timeout"]
    print(
        f"reward: mean {data['reward'].mean():.3f}, min {data['reward'].min():.3f}, "
        f"max {data['reward'].max():.3f}; episode ends: {int(ends.sum())}"
    )
    print(f"obs mean {np.round(data['obs'].mean(0), 3)}  std {np.round(data['obs'].std(0), 3)}")
    return 0


def data_main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(DATA_USAGE)
        return 0
    sub = {"collect": _collect, "info": _info}
    if argv[0] not in sub:
        print(f"unknown data command {argv[0]!r}\n\n{DATA_USAGE}", file=sys.stderr)
        return 2
    return sub[argv[0]](argv[1:])


def _offline(argv: list[str], command: str, default: OfflineRunConfig) -> int:
    from openended.commands import run_command
    from openended.worldmodels.experiment import OfflineJob

    doc = (
        "Train a policy offline in a learned ensemble and evaluate it zero-shot on a dynamics "
        "grid. The budget is --offline.epochs."
    )
    return run_command(
        f"openended {command}",
        OfflineRunConfig,
        default,
        doc,
        lambda cfg: OfflineJob(cfg, command),
        argv,
    )


def mopo_main(argv: list[str]) -> int:
    """``openended mopo``: MOPO (reward minus lambda times the max-std penalty)."""
    return _offline(argv, "mopo", OfflineRunConfig())


def augwm_main(argv: list[str]) -> int:
    """``openended augwm``: Augmented World Models (DAS by default) with test-time context."""
    cfg = OfflineRunConfig()
    cfg = dataclasses.replace(cfg, offline=dataclasses.replace(cfg.offline, augmentation="das"))
    return _offline(argv, "augwm", cfg)


def rp1_job(cfg):
    """The RP1 job of ``cfg.task``: the JAX Pendulum or a gymnasium MuJoCo task."""
    from openended.worldmodels.rp1 import RP1Job

    if cfg.task == "pendulum":
        from openended.envs.pendulum import Pendulum, make_params, pendulum_termination

        return RP1Job(cfg, Pendulum(), make_params(), pendulum_termination)
    from openended.envs.mujoco import MujocoDynamicsEnv, termination_fn

    env = MujocoDynamicsEnv(cfg.task, seed=cfg.seed, velocity_state=cfg.velocity_state)
    return RP1Job(cfg, env, None, termination_fn(cfg.task))


def rp1_main(argv: list[str]) -> int:
    """``openended rp1``: Ready Policy One and its greedy / V+R baselines."""
    from openended.commands import run_command
    from openended.worldmodels.rp1 import RP1Config

    doc = (
        "Ready Policy One (or --method greedy | vr) on the JAX Pendulum or a MuJoCo task. The "
        "budget is --total-steps (real environment steps, the initial random ones included)."
    )
    return run_command("openended rp1", RP1Config, RP1Config(), doc, rp1_job, argv)
