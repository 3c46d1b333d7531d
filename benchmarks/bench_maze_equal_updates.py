"""DR vs PLR vs Robust PLR vs ACCEL on mazes at an equal number of PPO updates (thesis B.1).

The thesis compares the curricula at equal gradient updates (20k, table B.6), not equal
environment steps: Robust PLR and ACCEL spend rollouts on new and edited levels without taking a
gradient. Every run uses ``--preset`` (default: the thesis' table B.7, constant learning rate),
stops at exactly ``--total-updates`` PPO updates and writes a learning curve (zero-shot solved
rate on the held-out suite every ``--curve-every`` updates).

Each (algorithm, seed) is an ordinary run directory, trained under ``--work`` (ignored by git)
and copied, once finished, without its checkpoints to ``--root`` (committed). A run complete in
``--root`` is skipped; a run with a checkpoint under ``--work`` is resumed; a run whose
checkpoint is gone (a fresh work tree) starts again. So the comparison is built up over
sittings: rerun the same command. It then writes ``ROOT/comparison-u<updates>/`` (IQM,
probability of improvement, bootstrap CIs, learning curves with bands; ``ROOT/comparison/`` where
that folder already compares runs of this budget, as the 500-update one does) from the runs of
this budget complete so far, of every algorithm found in ``--root``, not only ``--algos``, and
prints the aggregate.

    .venv/bin/python benchmarks/bench_maze_equal_updates.py --total-updates 500 --seeds 0 1 2

``--env minigrid-fourrooms`` (or any registered jittable domain) runs the same comparison there,
under ``benchmarks/results/<env>_equal_updates`` and ``runs/<env>_equal_updates`` by default;
the primary metric is then the solved rate on that domain's held-out layouts.

The seeds of an algorithm that are not complete yet train as one seed group, in one jitted
program (``openended train --seeds``: ``WORK/<algo>-g<seeds>-u<updates>/``, which resumes as
one run); each seed's directory in the group is an ordinary run directory and is copied to
``--root`` as a single run's would be. ``--one-by-one`` trains the seeds one after the other
instead (the layout of the runs made before the group mode existed).

``--algos accel-dr`` runs a one-change variant (ACCEL editing DR levels, not empty rooms) into
the same comparison, to test whether ACCEL's place at this budget comes from its levels.

Long groups (hours, over several sittings): at each learning-curve point the seeds' small
files (``config.json``, ``metrics.jsonl`` with the curve and the buffer's wall count, and
``partial.json`` saying how far the seed is) are copied, each file atomically, into
``ROOT/<algo>-s<seed>-u<updates>.partial/``, so that the progress can be committed while the
group trains; the finished seed's copy replaces it. A partial copy only moves forward: a group
restarted from scratch (its checkpoints went with a lost work tree) overwrites it once it has
passed it, with the same numbers (same seed, same result). ``--max-minutes`` ends a sitting,
checkpointed, after the chunk that passes it. The comparison step then writes, besides the
comparison of the finished runs, ``ROOT/progress-u<updates>/``: IQM
and probability of improvement with bootstrap CIs at ``--milestones`` (default a fifth, half
and all of the budget) from the curves of finished and partial runs alike, naming the points
still missing, with the curves and the wall counts over PPO updates.

``--smoke`` shrinks everything (7x7 mazes, 8 envs x 16 steps, an MLP of 16, two held-out
levels) to check the tooling, resuming and the copies in a minute; its runs are no result and
go under ``runs/<env>_equal_updates_smoke/`` unless ``--root`` / ``--work`` say otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

from openended import driver, runs
from openended.ued.config import TrainConfig
from openended.ued.experiment import train
from openended.ued.seed_group import SeedGroupJob, seed_dir

ALGOS = ("dr", "plr", "robust-plr", "accel")
# One-change variants, to test a reading of the comparison: name -> (algo, config fields).
# accel-dr: ACCEL at the thesis preset but editing DR levels instead of empty rooms (is its
# place down to its levels' complexity at this budget?).
VARIANTS = {"accel-dr": ("accel", {"ued__generator": "dr"})}
LOG_EVERY = 10  # training steps per chunk (one metrics line), DR's 10 PPO updates, ACCEL's fewer
CHECKPOINT_EVERY = 2
# --smoke: a size at which the whole pipeline (group, curves, copies, evaluation, reports) runs
# in about a minute; the numbers mean nothing
SMOKE = dict(
    num_envs=8,
    num_steps=16,
    maze_size=7,
    max_episode_steps=30,
    hidden_size=16,
    network="mlp",
    eval_suite=("SixteenRooms", "FourRooms"),
    ued__buffer_size=32,
    ued__min_fill=0.25,
    ued__max_walls=10,
    ued__num_edit_parents=4,
    ppo__epochs=1,
)
SMOKE_LOG_EVERY = 2
PARTIAL = ".partial"
PARTIAL_FILE = "partial.json"
COPIED = ("config.json", "metrics.jsonl")  # a partial copy: the small files, no checkpoints


def run_dir(root: Path, algo: str, seed: int, updates: int) -> Path:
    return root / f"{algo}-s{seed}-u{updates}"


def partial_dir(root: Path, algo: str, seed: int, updates: int) -> Path:
    """Where a seed still training is copied (``ROOT/<algo>-s<seed>-u<updates>.partial``)."""
    done = run_dir(root, algo, seed, updates)
    return done.with_name(done.name + PARTIAL)


def group_dir(root: Path, algo: str, seeds: list[int], updates: int) -> Path:
    return root / f"{algo}-g{'-'.join(map(str, seeds))}-u{updates}"


def run_config(args: argparse.Namespace, algo: str, seed: int) -> TrainConfig:
    base, change = VARIANTS.get(algo, (algo, {}))
    size = {**SMOKE, "log_every": SMOKE_LOG_EVERY, "checkpoint_every": 1} if args.smoke else {}
    fields = dict(log_every=LOG_EVERY, checkpoint_every=CHECKPOINT_EVERY, **change)
    return TrainConfig.from_preset(
        args.preset,
        algo=base,
        env=args.env,
        seed=seed,
        total_updates=args.total_updates,
        curve_every=args.curve_every,
        curve_episodes=args.curve_episodes,
        eval_episodes=args.eval_episodes,
        **{**fields, **size},
    )


def fresh_or_resumed(run: Path) -> bool:
    """Whether ``run`` resumes (it has a checkpoint); a directory left without one (its
    checkpoint went with an old work tree) is removed so that the run starts again."""
    resume = runs.latest_checkpoint(run) is not None
    if run.exists() and not resume:
        shutil.rmtree(run)
    return resume


IGNORE = shutil.ignore_patterns("checkpoints", "run.lock")


def copy_finished(src: Path, dest: Path) -> Path:
    """A finished run directory, without its checkpoints, into ``--root`` as ``dest``: copied
    beside it and renamed into place, then its partial copy removed."""
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp, ignore=IGNORE)
    if dest.exists():  # a copy left without eval.json by an older version of this script
        shutil.rmtree(dest)
    tmp.rename(dest)
    shutil.rmtree(dest.with_name(dest.name + PARTIAL), ignore_errors=True)
    return dest


def copy_partial(job: SeedGroupJob, root: Path, algo: str, updates: int, status: str) -> None:
    """Each seed's small files, as far as the group has trained, into its partial copy."""
    job.write_seed_metrics()  # the seeds' files follow the group's metrics at checkpoints only
    for seed, src in zip(job.seeds, job.seed_dirs):
        dest = partial_dir(root, algo, seed, updates)
        lines = runs.MetricsLog(src).read()
        done = max((int(r["grad_updates"]) for r in lines if "grad_updates" in r), default=0)
        old = dest / PARTIAL_FILE
        if old.is_file() and runs.read_json(old)["grad_updates"] > done:
            continue  # a group started again from scratch has not caught up with this copy
        dest.mkdir(parents=True, exist_ok=True)
        for name in COPIED:
            if (src / name).is_file():
                runs.atomic_write_bytes(dest / name, (src / name).read_bytes())
        curve = [int(r["curve/update"]) for r in lines if "curve/update" in r]
        note = {
            "status": status,
            "grad_updates": done,
            "total_updates": updates,
            "curve_updates": curve,
            "group": str(job.run_dir),
            "copied": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "note": f"a copy of a seed still training; {dest.name.removesuffix(PARTIAL)} "
            "replaces it when the seed is finished",
        }
        runs.write_json(dest / PARTIAL_FILE, note)


def train_group(args: argparse.Namespace, algo: str, seeds: list[int]) -> list[Path] | None:
    """``seeds`` of ``algo`` as one seed group; their directories copied to ``--root``, or
    None if the sitting was stopped (Ctrl-C, ``--max-minutes``: checkpointed, rerun to
    resume). At each curve point the seeds' small files go to their partial copies."""
    work = group_dir(args.work, algo, seeds, args.total_updates)
    resume = fresh_or_resumed(work)
    print(f"[{'resume' if resume else 'start'}] {work}", flush=True)
    t = time.time()
    cfg = dataclasses.replace(run_config(args, algo, seeds[0]), seeds=tuple(seeds))
    job = SeedGroupJob(cfg)

    sitting = [0]  # chunks this sitting (the driver's count goes on from the checkpoint's)

    def on_chunk(chunks: int, row: dict) -> bool:
        sitting[0] += 1
        if any("curve/update" in r for r in row.get("seeds", {}).values()):
            copy_partial(job, args.root, algo, args.total_updates, "training")
        return args.stop_after_chunks is not None and sitting[0] >= args.stop_after_chunks

    max_s = args.max_minutes * 60 if args.max_minutes is not None else None
    driver.run(job, work, resume, args.progress, max_seconds=max_s, on_chunk=on_chunk)
    if not (work / "eval.json").exists():
        if runs.latest_checkpoint(work) is not None:  # the seeds' files are at the checkpoint
            copy_partial(job, args.root, algo, args.total_updates, "stopped")
        print(f"[stopped] {work}; rerun the same command to resume", flush=True)
        return None
    print(f"[done] {work} in {time.time() - t:.0f}s", flush=True)
    return [
        copy_finished(seed_dir(work, s), run_dir(args.root, algo, s, args.total_updates))
        for s in seeds
    ]


def comparison_dir(root: Path, updates: int) -> Path:
    """``ROOT/comparison-u<updates>``, or ``ROOT/comparison`` where that one compares runs of
    this budget (the layout before the long runs, when a root held one budget)."""
    legacy = root / "comparison" / "comparison.json"
    if legacy.is_file():
        paths = [r["path"] for rs in runs.read_json(legacy)["runs"].values() for r in rs]
        if paths and all(Path(p).name.endswith(f"-u{updates}") for p in paths):
            return legacy.parent
    return root / f"comparison-u{updates}"


def report(args: argparse.Namespace) -> None:
    """The comparison of the finished runs and the report at the milestones over finished and
    partial runs alike, of every algorithm with runs of this budget and these seeds in
    ``--root`` (``--algos`` first): a sitting of one group keeps the others in both."""
    from openended.ued.report import write_comparison_report, write_milestone_report

    finished: dict[str, list[Path]] = {}
    so_far: dict[str, list[Path]] = {}
    for algo in dict.fromkeys([*args.algos, *ALGOS, *VARIANTS]):
        for seed in args.seeds:
            done = run_dir(args.root, algo, seed, args.total_updates)
            part = partial_dir(args.root, algo, seed, args.total_updates)
            if (done / "eval.json").exists():
                finished.setdefault(algo, []).append(done)
                so_far.setdefault(algo, []).append(done)
            elif part.is_dir():
                so_far.setdefault(algo, []).append(part)
    if so_far:
        out = args.root / f"progress-u{args.total_updates}"
        # ACCEL's and Robust PLR's chunks end where their updates have got to, so a curve
        # point comes up to a chunk after its multiple of curve_every
        tol = args.curve_every - 1
        print(f"progress: {write_milestone_report(so_far, out, args.milestones, tolerance=tol)}")
    if not finished:
        print("no complete runs yet")
        return
    cmp_dir = comparison_dir(args.root, args.total_updates)
    out = write_comparison_report(finished, cmp_dir)
    summary = json.loads((cmp_dir / "comparison.json").read_text())
    print(f"comparison: {out}")
    print(json.dumps(summary["aggregate"], indent=1)[:3000])


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--env", default="maze", help="a registered jittable domain")
    ap.add_argument("--root", type=Path, default=None, help="default: results/<env>_equal_updates")
    ap.add_argument("--work", type=Path, default=None, help="default: runs/<env>_equal_updates")
    ap.add_argument("--total-updates", type=int, default=500)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--algos", nargs="+", default=list(ALGOS), choices=[*ALGOS, *VARIANTS])
    ap.add_argument("--preset", default="thesis", choices=["thesis", "jaxued", "minimax"])
    ap.add_argument("--curve-every", type=int, default=25)
    ap.add_argument("--curve-episodes", type=int, default=4)
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument(
        "--milestones",
        type=int,
        nargs="+",
        default=None,
        help="PPO updates to report IQM and P(improvement) at, from the curves "
        "(default: a fifth, half and all of --total-updates, where they are curve points)",
    )
    ap.add_argument("--max-minutes", type=float, default=None, help="end the sitting after this")
    ap.add_argument(
        "--stop-after-chunks",
        type=int,
        default=None,
        help="end each group's sitting after this many chunks, as Ctrl-C would (to check resuming)",
    )
    ap.add_argument("--smoke", action="store_true", help="a tiny size to check the tooling")
    ap.add_argument("--progress", action="store_true")
    ap.add_argument("--one-by-one", action="store_true", help="train the seeds one after the other")
    ap.add_argument("--report-only", action="store_true", help="compare the complete runs only")
    args = ap.parse_args(argv)
    where = f"runs/{args.env}_equal_updates_smoke/" if args.smoke else None
    args.root = args.root or Path(
        f"{where}results" if where else f"benchmarks/results/{args.env}_equal_updates"
    )
    args.work = args.work or Path(f"{where}work" if where else f"runs/{args.env}_equal_updates")

    if args.max_minutes is not None and not args.max_minutes > 0:
        ap.error(f"--max-minutes {args.max_minutes} is invalid: allowed minutes > 0")
    if args.stop_after_chunks is not None and args.stop_after_chunks < 1:
        ap.error(f"--stop-after-chunks {args.stop_after_chunks} is invalid: allowed chunks >= 1")

    def on_curve(m: int) -> bool:  # a curve point is taken at the chunk that passes m
        return m == args.total_updates or m % args.curve_every == 0

    if args.milestones is None:
        half = [args.total_updates // 5, args.total_updates // 2, args.total_updates]
        args.milestones = [m for m in dict.fromkeys(half) if on_curve(m)]
    else:
        off = [m for m in args.milestones if not 0 <= m <= args.total_updates or not on_curve(m)]
        if off:
            ap.error(
                f"--milestones {off} are not curve points: allowed multiples of --curve-every "
                f"{args.curve_every} up to --total-updates {args.total_updates}, and "
                "--total-updates itself"
            )
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if not args.one_by_one:
        for algo in args.algos:
            todo = []
            for seed in args.seeds:
                done = run_dir(args.root, algo, seed, args.total_updates)
                if (done / "eval.json").exists():
                    print(f"[skip] {done} is complete", flush=True)
                else:
                    todo.append(seed)
            if todo and not args.report_only and train_group(args, algo, todo) is None:
                report(args)  # what the sitting reached, in the progress report
                return 130
    for seed in args.seeds if args.one_by_one else []:  # seed-major: every algorithm per sitting
        for algo in args.algos:
            done = run_dir(args.root, algo, seed, args.total_updates)
            run = run_dir(args.work, algo, seed, args.total_updates)
            if (done / "eval.json").exists():
                print(f"[skip] {done} is complete", flush=True)
                continue
            if args.report_only:
                continue
            resume = fresh_or_resumed(run)
            print(f"[{'resume' if resume else 'start'}] {run}", flush=True)
            t = time.time()
            train(run_config(args, algo, seed), run, resume=resume, progress=args.progress)
            if not (run / "eval.json").exists():  # Ctrl-C: checkpointed; stop the sitting
                print(f"[stopped] {run}; rerun the same command to resume", flush=True)
                return 130
            print(f"[done] {run} in {time.time() - t:.0f}s", flush=True)
            copy_finished(run, done)
    report(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
