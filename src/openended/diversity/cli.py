"""``openended dvd`` (DvD-ES / ES / novelty search on the point maze), ``openended dvd-td3``
(DvD-TD3 / TD3) and ``openended ridge-rider`` (Ridge Rider on the tree MDP or the 2-D
surfaces): the shared command shape over :mod:`openended.diversity.experiment`."""

from __future__ import annotations

from openended.commands import run_command
from openended.diversity import experiment as ex


def dvd_main(argv: list[str]) -> int:
    if argv[:1] == ["td3"]:  # the spelling before dvd-td3 was its own command
        return dvd_td3_main(argv[1:])
    doc = ex.DvdRunConfig.__doc__ + " The budget is --iterations."
    return run_command("openended dvd", ex.DvdRunConfig, ex.DvdRunConfig(), doc, ex.DvdJob, argv)


def dvd_td3_main(argv: list[str]) -> int:
    cfg = ex.DvdTD3RunConfig
    doc = cfg.__doc__ + " The budget is --total-steps (environment steps per agent)."
    return run_command("openended dvd-td3", cfg, cfg(), doc, ex.DvdTD3Job, argv)


def ridge_rider_main(argv: list[str]) -> int:
    cfg = ex.RidgeRiderRunConfig
    doc = cfg.__doc__ + (
        " The budget is --iterations; --seed draws the tree's rewards (another seed is another"
        " tree) and seeds the random ridges and the matrix-free GetRidges."
    )
    return run_command("openended ridge-rider", cfg, cfg(), doc, ex.RidgeRiderJob, argv)
