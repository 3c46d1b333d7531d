"""``openended tune``: population-based tuning of PPO (gymnax) or ACCEL (mazes)."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from openended.autorl.experiment import TuneConfig


@dataclass
class TuneCommand:
    """Tune a population; every config field is a flag."""

    out: Path
    """Run directory. It must not exist yet unless --resume is given."""
    config: Annotated[TuneConfig, tyro.conf.arg(name="")] = dataclasses.field(
        default_factory=TuneConfig
    )
    resume: bool = False
    """Continue the run in --out from its last checkpoint (its saved config is used)."""
    progress: bool = True


def tune_main(argv: list[str]) -> int:
    from openended.autorl.experiment import tune

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--resume", action="store_true")
    pre.add_argument("--out", type=Path)
    known, _ = pre.parse_known_args(argv)
    if known.resume and known.out is not None:
        cmd = TuneCommand(out=known.out, resume=True)
    else:
        cmd = tyro.cli(TuneCommand, args=argv, prog="openended tune")
    try:
        run_dir = tune(cmd.config, cmd.out, resume=cmd.resume, progress=cmd.progress)
    except ValueError as e:
        print(f"openended tune: error: {e}")
        return 2
    print(f"run directory: {run_dir}")
    print(f"report: {run_dir / 'report.md'}")
    return 0
