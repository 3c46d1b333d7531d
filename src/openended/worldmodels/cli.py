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


@dataclass
class CollectCommand:
    """Make offline datasets with our own SAC agent on the source dynamics."""

    out: Path
    """Folder for ``<kind>.npz`` and ``collect.json``; must not exist yet."""
    env: Literal["pendulum"] = "pendulum"
    kinds: tuple[str, ...] = KINDS
    seed: int = 0
    mass: float = 1.0
    length: float = 1.0
    damping: float = 0.05
    max_steps: int = 200
    collect: Annotated[CollectConfig, tyro.conf.arg(name="")] = field(default_factory=CollectConfig)


@dataclass
class InfoCommand:
    path: tyro.conf.Positional[Path]


def _collect(args: list[str]) -> int:
    import jax

    from openended.envs.pendulum import Pendulum, make_params
    from openended.runs import prepare_run_dir, write_config, write_json
    from openended.worldmodels.data import collect_all, save_dataset
    from openended.worldmodels.experiment import json_ready

    cmd = tyro.cli(CollectCommand, args=args, prog="openended data collect")
    bad = [k for k in cmd.kinds if k not in KINDS]
    if bad:
        raise ValueError(f"--kinds {bad} unknown; allowed: {', '.join(KINDS)}")
    dynamics = dict(mass=cmd.mass, length=cmd.length, damping=cmd.damping, max_steps=cmd.max_steps)
    params = make_params(**dynamics)
    out = prepare_run_dir(cmd.out, resume=False)
    write_config(out, json_ready(dataclasses.asdict(cmd)), cmd.seed)
    datasets, info = collect_all(
        jax.random.key(cmd.seed), Pendulum(), params, cmd.collect, cmd.kinds
    )
    snapshots = info.pop("_snapshots")
    for kind, data in datasets.items():
        policy = {
            "random": "uniform random actions",
            "medium": f"SAC snapshot at {info['medium_env_steps']} env steps (stochastic)",
            "mixed": f"SAC replay buffer up to {info['medium_env_steps']} env steps",
            "medium-expert": "half medium SAC, half final SAC (stochastic)",
        }[kind]
        meta = {
            "env": cmd.env,
            "kind": kind,
            "seed": cmd.seed,
            "dynamics": dynamics,
            "policy": policy,
            "policy_returns": info["policy_returns"],
        }
        path = save_dataset(out / f"{kind}.npz", data, meta)
        print(f"  {kind:<14} {len(data['obs']):>7} transitions -> {path}")
    write_json(out / "collect.json", info)
    import flax.serialization

    from openended.atomic import atomic_write_bytes

    atomic_write_bytes(out / "agents.msgpack", flax.serialization.to_bytes(snapshots))
    return 0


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


@dataclass
class OfflineCommand:
    """Train a policy offline in a learned ensemble and evaluate it zero-shot on a dynamics grid."""

    out: Path
    """Run directory; it must not exist yet unless --resume is given."""
    config: Annotated[OfflineRunConfig, tyro.conf.arg(name="")] = field(
        default_factory=OfflineRunConfig
    )
    resume: bool = False


def _offline(argv: list[str], prog: str, default: OfflineRunConfig) -> int:
    from openended.worldmodels.experiment import train_offline

    cmd = tyro.cli(
        OfflineCommand, args=argv, prog=prog, default=OfflineCommand(out=Path(), config=default)
    )
    if cmd.out == Path():
        raise ValueError("--out is required: the run directory")
    run_dir, results = train_offline(cmd.config, cmd.out, cmd.resume)
    print(
        f"mean return over the {len(cmd.config.eval.mass_scales)}x"
        f"{len(cmd.config.eval.damping_scales)} grid: {results['mean_return']:.1f}"
    )
    print(f"run directory: {run_dir}")
    return 0


def mopo_main(argv: list[str]) -> int:
    """``openended mopo``: MOPO (reward minus lambda times the max-std penalty)."""
    return _offline(argv, "openended mopo", OfflineRunConfig())


def augwm_main(argv: list[str]) -> int:
    """``openended augwm``: Augmented World Models (DAS by default) with test-time context."""
    cfg = OfflineRunConfig()
    cfg = dataclasses.replace(cfg, offline=dataclasses.replace(cfg.offline, augmentation="das"))
    return _offline(argv, "openended augwm", cfg)


def rp1_main(argv: list[str]) -> int:
    """``openended rp1``: Ready Policy One and its greedy / V+R baselines."""
    from openended.worldmodels.rp1 import rp1_cli

    return rp1_cli(argv)
