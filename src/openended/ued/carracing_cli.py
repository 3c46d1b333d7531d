"""``openended carracing``: train a CarRacing curriculum (dr | plr | robust-plr | accel)."""

from __future__ import annotations

from openended.ued.carracing_train import CarRacingConfig


def carracing_main(argv: list[str]) -> int:
    from openended.commands import run_command
    from openended.ued.carracing_train import CarRacingJob

    doc = (
        "Train a curriculum on CarRacing Bezier tracks with dcd's pixel PPO student, then "
        "evaluate it zero-shot on gymnasium's tracks and the F1 benchmark. The budget is "
        "--total-steps (agent steps of 8 frames); the curriculum's options are --ued.*."
    )
    return run_command(
        "openended carracing", CarRacingConfig, CarRacingConfig(), doc, CarRacingJob, argv
    )
