"""``openended walker``: train a BipedalWalker curriculum (dr | plr | accel | alp-gmm)."""

from __future__ import annotations

from openended.ued.walker_train import WalkerConfig


def walker_main(argv: list[str]) -> int:
    from openended.commands import run_command
    from openended.ued.walker_train import WalkerJob

    doc = (
        "Train a curriculum on the BipedalWalker terrains, then evaluate it on the test suite. "
        "The budget is --total-steps; the curriculum's options are --ued.*."
    )
    return run_command("openended walker", WalkerConfig, WalkerConfig(), doc, WalkerJob, argv)
