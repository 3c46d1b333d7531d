"""``openended``: train, evaluate and report UED runs. A thin layer over the Python API."""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from openended.config import TrainConfig, UEDConfig

USAGE = """usage: openended COMMAND [options]

commands:
  train     train on mazes or lava grids: dr | plr | robust-plr | accel | paired | minimax
  eval      zero-shot evaluation of a run directory on the held-out suite
  report    (re)write a run's report.md and plots
  compare   aggregate several runs (algorithms x seeds) with IQM and bootstrap CIs
  demo      a short ACCEL run that trains, evaluates and reports in under 10 minutes
"""


@dataclass
class TrainCommand:
    """Train a curriculum. Every config field is a flag; see the defaults below."""

    out: Path
    """Run directory. It must not exist yet unless --resume is given."""
    config: Annotated[TrainConfig, tyro.conf.arg(name="")] = dataclasses.field(
        default_factory=TrainConfig
    )
    resume: bool = False
    """Continue the run in --out from its last checkpoint (only --total-steps may change)."""
    progress: bool = True
    evaluate: bool = True
    """Evaluate on the suite and write the report when training ends."""


def _train(args: list[str]) -> int:
    from openended.ued.experiment import load_run_config, train

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--out", type=Path)
    pre.add_argument("--resume", action="store_true")
    known, _ = pre.parse_known_args(args)
    default = None
    if known.resume and known.out is not None:
        # Resuming starts from the saved config, so only flags given now can differ from it.
        default = TrainCommand(out=known.out, config=load_run_config(known.out), resume=True)
    cmd = tyro.cli(TrainCommand, args=args, default=default, prog="openended train")
    run_dir = train(
        cmd.config, cmd.out, resume=cmd.resume, progress=cmd.progress, evaluate=cmd.evaluate
    )
    print(f"run directory: {run_dir}")
    if (run_dir / "report.md").exists():
        print(f"report: {run_dir / 'report.md'}")
    return 0


@dataclass
class EvalCommand:
    run_dir: tyro.conf.Positional[Path]
    episodes: int | None = None
    """Episodes per level (default: the run's eval_episodes)."""
    levels: tuple[str, ...] = ()
    """Suite levels (default: the run's eval_suite, or the default suite)."""


def _eval(args: list[str]) -> int:
    from openended.evaluate.report import write_report
    from openended.ued.experiment import evaluate_run

    cmd = tyro.cli(EvalCommand, args=args, prog="openended eval")
    res = evaluate_run(cmd.run_dir, cmd.episodes, list(cmd.levels) or None)
    width = max(len(n) for n in res["levels"])
    for name, r in res["levels"].items():
        print(
            f"{name:<{width}}  solved {r['solved_rate']:.2f}  return {r['return_mean']:.3f}  "
            f"horizon {r['horizon']}"
        )
    print(f"eval.json: {cmd.run_dir / 'eval.json'}")
    write_report(cmd.run_dir)
    return 0


@dataclass
class ReportCommand:
    run_dir: tyro.conf.Positional[Path]


def _report(args: list[str]) -> int:
    from openended.evaluate.report import write_report

    cmd = tyro.cli(ReportCommand, args=args, prog="openended report")
    print(f"report: {write_report(cmd.run_dir)}")
    return 0


@dataclass
class CompareCommand:
    runs: tuple[str, ...]
    """Run directories, each as ALGO=DIR (repeat for seeds), e.g. accel=runs/accel-s0."""
    out: Path


def _compare(args: list[str]) -> int:
    from openended.evaluate.report import write_comparison_report

    cmd = tyro.cli(CompareCommand, args=args, prog="openended compare")
    groups: dict[str, list[Path]] = {}
    for item in cmd.runs:
        if "=" not in item:
            raise SystemExit(f"--runs item {item!r} is not ALGO=DIR")
        algo, d = item.split("=", 1)
        groups.setdefault(algo, []).append(Path(d))
    print(f"comparison: {write_comparison_report(groups, cmd.out)}")
    return 0


def demo_config(seed: int = 0) -> TrainConfig:
    """ACCEL from empty rooms at the peers' rollout size, sized to finish in minutes on 2 cores."""
    return TrainConfig(
        algo="accel",
        total_steps=1_500_000,
        seed=seed,
        log_every=5,
        checkpoint_every=4,
        eval_episodes=10,
        ued=UEDConfig(generator="empty", buffer_size=1000, replay_prob=0.8, min_fill=0.1),
    )


@dataclass
class DemoCommand:
    out: Path | None = None
    """Run directory (default: runs/demo-<timestamp>, never an existing one)."""
    seed: int = 0
    total_steps: int | None = None


def _demo(args: list[str]) -> int:
    from openended.ued.experiment import train

    cmd = tyro.cli(DemoCommand, args=args, prog="openended demo")
    cfg = demo_config(cmd.seed)
    if cmd.total_steps is not None:
        cfg = dataclasses.replace(cfg, total_steps=cmd.total_steps)
    out = cmd.out or Path("runs") / f"demo-{_dt.datetime.now():%Y%m%d-%H%M%S}"
    print(f"openended demo: ACCEL on mazes for {cfg.total_steps:,} env steps -> {out}")
    run_dir = train(cfg, out)
    print(f"\ndone. run directory: {run_dir.resolve()}")
    print(f"  report:  {(run_dir / 'report.md').resolve()}")
    print(f"  eval:    {(run_dir / 'eval.json').resolve()}")
    print(f"  plots:   {(run_dir / 'plots').resolve()}")
    print(f"  gallery: {(run_dir / 'buffer_gallery.png').resolve()}")
    print(f"  episode: {(run_dir / 'episode.gif').resolve()}")
    return 0


COMMANDS = {"train": _train, "eval": _eval, "report": _report, "compare": _compare, "demo": _demo}

# Commands of the other parts live beside their code: name -> (module, function, one-line help).
# Each function takes the remaining argv and returns an exit code; modules load only when used.
PART_COMMANDS: dict[str, tuple[str, str, str]] = {
    "tune": ("openended.autorl.cli", "tune_main", "population-based tuning: pbt | pb2 | ..."),
    "dvd": ("openended.diversity.cli", "dvd_main", "diversity via determinants (DvD-ES, DvD-TD3)"),
    "ridge-rider": ("openended.diversity.cli", "ridge_rider_main", "Ridge Rider experiments"),
    "data": ("openended.worldmodels.cli", "data_main", "collect and inspect offline datasets"),
    "mopo": ("openended.worldmodels.cli", "mopo_main", "offline model-based RL with MOPO"),
    "augwm": ("openended.worldmodels.cli", "augwm_main", "Augmented World Models"),
    "rp1": ("openended.worldmodels.cli", "rp1_main", "Ready Policy One"),
    "walker": (
        "openended.ued.walker_cli",
        "walker_main",
        "BipedalWalker UED: dr | plr | accel | alp-gmm",
    ),
}


def _available_part_commands() -> dict[str, tuple[str, str, str]]:
    import importlib.util

    out = {}
    for name, (module, fn, text) in PART_COMMANDS.items():
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:
            found = False
        if found:
            out[name] = (module, fn, text)
    return out


def _usage() -> str:
    extra = "".join(f"  {n:<10}{t}\n" for n, (_, _, t) in _available_part_commands().items())
    return USAGE + extra


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    cmd = argv[0]
    parts = _available_part_commands()
    if cmd not in COMMANDS and cmd not in parts:
        allowed = ", ".join([*COMMANDS, *parts])
        print(f"unknown command {cmd!r}; allowed: {allowed}\n\n{_usage()}", file=sys.stderr)
        return 2
    from openended.runs import RunDirError

    if cmd in COMMANDS:
        fn = COMMANDS[cmd]
    else:
        import importlib

        module, name, _ = parts[cmd]
        fn = getattr(importlib.import_module(module), name)
    try:
        return fn(argv[1:])
    except (RunDirError, ValueError) as e:
        print(f"openended {cmd}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
