"""``openended tune``: population-based tuning of PPO (gymnax) or ACCEL (mazes)."""

from __future__ import annotations

from openended.autorl.experiment import TuneConfig


def tune_main(argv: list[str]) -> int:
    from openended.autorl.experiment import TuneJob
    from openended.commands import run_command

    doc = (
        "Tune a population (PBT, the PB2 family, random search, ASHA); every config field is a "
        "flag. The budget is --rounds (ready steps of --t-ready iterations each)."
    )
    return run_command("openended tune", TuneConfig, TuneConfig(), doc, TuneJob, argv)
