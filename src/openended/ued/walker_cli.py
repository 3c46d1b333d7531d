"""``openended walker``: train a BipedalWalker curriculum (dr | plr | accel | alp-gmm)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from openended.ued.walker_train import WalkerConfig


@dataclass
class WalkerCommand:
    """Train on the BipedalWalker terrains, then evaluate on the test suite."""

    out: Path
    """Run directory; it must not exist yet, unless --resume."""
    config: Annotated[WalkerConfig, tyro.conf.arg(name="")] = dataclasses.field(
        default_factory=WalkerConfig
    )
    progress: bool = True
    resume: bool = False
    """Continue the run in --out from its last checkpoint (same config)."""
    checkpoint_every: int = 10
    """PPO updates between checkpoints."""


def walker_main(argv: list[str]) -> int:
    from openended.ued.walker_train import train_walker

    cmd = tyro.cli(WalkerCommand, args=argv, prog="openended walker")
    run = train_walker(
        cmd.config, cmd.out, cmd.progress, resume=cmd.resume, checkpoint_every=cmd.checkpoint_every
    )
    print(f"run directory: {run}")
    print(f"eval: {run / 'eval.json'}")
    return 0
