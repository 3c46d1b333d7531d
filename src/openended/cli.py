"""``openended``: train, evaluate and report UED runs. A thin layer over the Python API."""

from __future__ import annotations

import datetime as _dt
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import tyro

from openended.ued.config import TrainConfig, apply_preset, preset_table

USAGE = "usage: openended COMMAND [options]   (openended COMMAND --help: every flag and default)"


def preset_default(
    args: list[str], preset: str = "thesis", algo: str = "accel", env: str = "maze"
) -> TrainConfig:
    """The defaults the flags start from: ``--preset``'s values for ``--algo`` (both read from
    ``args`` first) on ``env`` (a preset's maze-only fields apply on the maze alone), so that
    every other flag overrides the preset and ``--help`` shows them."""
    import argparse

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default=preset)
    pre.add_argument("--algo", default=algo)
    known, _ = pre.parse_known_args(args)
    return apply_preset(TrainConfig(algo=known.algo, env=env), known.preset)


def train_env(args: list[str]) -> str:
    """The domain a ``train`` command line names: ``--env``, else (on ``--resume``) the saved
    run's, else maze. Runs made by the old ``walker`` / ``carracing`` commands count as theirs."""
    import argparse

    from openended import runs

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--env")
    pre.add_argument("--out", type=Path)
    pre.add_argument("--resume", action="store_true")
    known, _ = pre.parse_known_args(args)
    if known.env is not None:
        return known.env
    path = known.out / "config.json" if known.out is not None else None
    if known.resume and path is not None and path.is_file():
        saved = runs.read_json(path)
        old = {"walker": "bipedalwalker", "carracing": "carracing"}
        return saved["config"].get("env") or old.get(saved.get("command", ""), "maze")
    return "maze"


def _train(args: list[str]) -> int:
    from openended.commands import error_exit, run_command
    from openended.ued.host_cli import HOST_ENVS, train_host
    from openended.ued.seed_group import make_train_job

    env = train_env(args)
    if env in HOST_ENVS:
        return train_host(env, args)
    doc = (
        "Train a curriculum on a jittable domain (--env maze | lava | a registered one; "
        "--env carracing | bipedalwalker run their own host loops: openended train --env "
        "carracing --help). Every config field is a flag; the defaults"
        " are --preset's values for --algo (thesis: table B.7), and every other flag overrides"
        " them. Presets:\n" + preset_table()
    )
    # messages and the resume hint name a domain other than the default maze, as the host-side
    # domains' do
    prog = "openended train" if env == "maze" else f"openended train --env {env}"
    try:
        default = preset_default(args, env=env)
    except ValueError as e:
        return error_exit(prog, e)
    return run_command(prog, TrainConfig, default, doc, make_train_job, args)


@dataclass
class EvalCommand:
    run_dir: tyro.conf.Positional[Path]
    episodes: int | None = None
    """Episodes per level (default: the run's eval_episodes)."""
    levels: tuple[str, ...] = ()
    """Suite levels (default: the run's eval_suite, or the default suite)."""


def _eval(args: list[str]) -> int:
    from openended.ued.experiment import evaluate_run
    from openended.ued.report import write_report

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
    from openended.ued.report import write_report
    from openended.ued.seed_group import is_seed_group, write_group_report
    from openended.worldmodels.cascade_report import is_cascade_run, write_cascade_report
    from openended.worldmodels.recipe_report import is_recipe_run, write_recipe_report

    cmd = tyro.cli(ReportCommand, args=args, prog="openended report")
    write = write_cascade_report if is_cascade_run(cmd.run_dir) else write_report
    if is_recipe_run(cmd.run_dir):
        write = write_recipe_report
    if is_seed_group(cmd.run_dir):
        write = write_group_report
    print(f"report: {write(cmd.run_dir)}")
    return 0


@dataclass
class CompareCommand:
    runs: tuple[str, ...]
    """Run directories, each as ALGO=DIR (repeat for seeds), e.g. accel=runs/accel-s0."""
    out: Path


def _compare(args: list[str]) -> int:
    from openended.ued.report import write_comparison_report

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
    """ACCEL from empty rooms with table B.7's PPO (constant learning rate), sized to finish in
    minutes on 2 cores: a buffer of 1,000 that starts replaying at 10% full (B.7: 4,000 and
    50%), so that most of a short run's rollouts train the student."""
    return TrainConfig.from_preset(
        "thesis",
        algo="accel",
        total_updates=100,
        seed=seed,
        log_every=5,
        checkpoint_every=4,
        eval_episodes=10,
        curve_every=20,
        curve_episodes=10,
        ued__buffer_size=1000,
        ued__min_fill=0.1,
    )


def _demo(args: list[str]) -> int:
    from openended.commands import run_command
    from openended.ued.experiment import TrainJob

    out = Path("runs") / f"demo-{_dt.datetime.now():%Y%m%d-%H%M%S}"
    doc = "A short ACCEL run on mazes that trains, evaluates and reports in minutes."
    code = run_command("openended demo", TrainConfig, demo_config(), doc, TrainJob, args, out)
    if code == 0:
        import argparse

        pre = argparse.ArgumentParser(add_help=False)
        pre.add_argument("--out", type=Path, default=out)
        from openended.ued.pretrained import demo_agents

        print_before_after(pre.parse_known_args(args)[0].out, shipped=demo_agents())
    return code


def print_before_after(
    run_dir: Path, shipped: Sequence[str] = (), root: Path | None = None
) -> None:
    """The demo's closing table: solved rate per held-out level before training (update 0) and
    at the end, from the run's learning curve; beside them, one column per name in
    ``shipped``, the same levels played by agents the project trained for longer
    (:mod:`openended.ued.pretrained`, from ``root``, default the package's own)."""
    from openended.evaluate.plots import curve_points, read_metrics

    if not (run_dir / "metrics.jsonl").is_file():
        return
    import numpy as np

    metrics = read_metrics(run_dir)
    updates, levels = curve_points(metrics)
    if len(updates) < 2:
        return

    def first_last(key: str) -> tuple[float, float]:
        v = metrics.get(key, np.array([np.nan]))
        v = v[np.isfinite(v)]
        return (float(v[0]), float(v[-1])) if len(v) else (float("nan"), float("nan"))

    from openended.ued import pretrained

    root = Path(root) if root is not None else pretrained.PRETRAINED_DIR
    shipped = [shipped] if isinstance(shipped, str) else list(shipped)  # one name, not letters
    far: dict[str, dict[str, float]] = {}  # agent -> level -> solved rate
    for name in shipped:
        played = pretrained.evaluate(name, [n for n in levels if n != "mean"], root=root)
        far[name] = {k: v["solved_rate"] for k, v in played.items()}
        far[name]["mean"] = float(np.mean(list(far[name].values())))  # as the curve's: levels
    (s0, s1), (e0, e1) = first_last("train/solved_rate"), first_last("loss/entropy")
    # the uniform policy's entropy is log of the run's own action count (3 or 7 in a maze)
    uniform = ""
    if (run_dir / "config.json").is_file():
        from openended.ued.domain import make_domain
        from openended.ued.experiment import load_run_config

        uniform = f" (uniform: {np.log(make_domain(load_run_config(run_dir)).num_actions):.2f})"
    print(
        f"\n  training levels: solved rate {s0:.2f} in the first chunk, {s1:.2f} in the last;"
        f" policy entropy {e0:.2f} -> {e1:.2f}{uniform}"
    )
    width = max(len(n) for n in levels)
    print(f"  held-out levels, zero-shot solved rate ({run_dir.name}, trained from scratch here)")
    head = f"  {'level':<{width}}  update {int(updates[0]):>4}  update {int(updates[-1]):>4}"
    print(head + "".join(f"  {a:>{max(8, len(a))}}" for a in far))
    for name, v in levels.items():
        line = f"  {name:<{width}}  {v[0]:>11.2f}  {v[-1]:>11.2f}"
        print(line + "".join(f"  {r[name]:>{max(8, len(a))}.2f}" for a, r in far.items()))
    print("  (a run this short learns its training levels, not the held-out mazes)")
    where = "src/openended/data/pretrained" if root == pretrained.PRETRAINED_DIR else root
    for a in far:
        print(
            f"  shipped {a}: {pretrained.describe(a, root)}, trained by the project ({where}/{a})"
        )
    print(
        f"  pictures: {run_dir}/plots/learning_curves.png, buffer_gallery.png, episode.gif;"
        f" report: {run_dir}/report.md\n"
    )


# name -> (module, function, one-line help). Each function takes the remaining argv and returns
# an exit code; modules load only when used, so `openended --help` starts fast.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "train": (
        "openended.cli",
        "_train",
        "UED: --env maze | lava | carracing | bipedalwalker | a registered domain; --algo ...",
    ),
    "eval": ("openended.cli", "_eval", "zero-shot evaluation of a train run on the held-out suite"),
    "report": (
        "openended.cli",
        "_report",
        "(re)write a train, cascade or recipe run's report and plots",
    ),
    "compare": (
        "openended.cli",
        "_compare",
        "aggregate runs (algorithms x seeds): IQM, bootstrap CIs",
    ),
    "demo": ("openended.cli", "_demo", "a short ACCEL maze run that trains, evaluates and reports"),
    "walker": (
        "openended.ued.host_cli",
        "walker_main",
        "alias of: train --env bipedalwalker (dr | plr | accel | alp-gmm)",
    ),
    "carracing": (
        "openended.ued.host_cli",
        "carracing_main",
        "alias of: train --env carracing (dr | plr | robust-plr | accel; zero-shot on F1)",
    ),
    "tune": (
        "openended.autorl.cli",
        "tune_main",
        "population-based tuning: pbt | pb2 | pb2-mult | pb2-mix | ...",
    ),
    "dvd": (
        "openended.diversity.cli",
        "dvd_main",
        "DvD-ES | ES | novelty search on the point maze",
    ),
    "dvd-td3": ("openended.diversity.cli", "dvd_td3_main", "DvD-TD3 | TD3 on the point maze"),
    "ridge-rider": (
        "openended.diversity.cli",
        "ridge_rider_main",
        "Ridge Rider on the tree MDP or a 2-D surface",
    ),
    "data": (
        "openended.worldmodels.cli",
        "data_main",
        "collect (data collect) or inspect (data info) offline datasets",
    ),
    "mopo": ("openended.worldmodels.cli", "mopo_main", "offline model-based RL with MOPO"),
    "augwm": (
        "openended.worldmodels.cli",
        "augwm_main",
        "Augmented World Models (MOPO + dynamics augmentation)",
    ),
    "rp1": (
        "openended.worldmodels.cli",
        "rp1_main",
        "Ready Policy One | greedy | V+R, model-based exploration",
    ),
    "recipe": (
        "openended.worldmodels.recipe",
        "recipe_main",
        "thesis 7.1: data -> world model -> curriculum over imagined worlds -> PB2 -> zero-shot",
    ),
    "cascade": (
        "openended.worldmodels.cascade_run",
        "cascade_main",
        "CASCADE | P2E | PP2E | random: reward-free deployments of explorers in a world model",
    ),
}


def _usage() -> str:
    width = max(map(len, COMMANDS)) + 2
    lines = [f"  {name:<{width}}{text}" for name, (_, _, text) in COMMANDS.items()]
    return USAGE + "\n\ncommands:\n" + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    import importlib

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    cmd = argv[0]
    if cmd not in COMMANDS:
        print(
            f"unknown command {cmd!r}; allowed: {', '.join(COMMANDS)}\n\n{_usage()}",
            file=sys.stderr,
        )
        return 2
    module, name, _ = COMMANDS[cmd]
    prog = f"openended {cmd}"
    from openended.extras import missing

    if (line := missing(cmd, argv[1:])) is not None:  # before any run directory is made
        print(line, file=sys.stderr)
        return 2
    try:
        fn = getattr(importlib.import_module(module), name)
        return fn(argv[1:])
    except KeyboardInterrupt:
        # Ctrl-C outside a run's loop (while compiling, evaluating): nothing new to save.
        print(
            f"\n{prog}: interrupted; the run directory keeps its last checkpoint", file=sys.stderr
        )
        return 130
    except ImportError as e:
        print(f"{prog}: error: {e}; install the extra it needs (see README)", file=sys.stderr)
        return 2
    except (ValueError, FloatingPointError, OSError) as e:
        from openended.commands import error_exit

        return error_exit(prog, e)
    except Exception as e:
        from openended.runs import RunDirError

        # gymnasium's DependencyNotInstalled (Box2D, MuJoCo) is no ImportError
        if isinstance(e, RunDirError) or type(e).__name__ == "DependencyNotInstalled":
            print(f"{prog}: error: {e}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
