"""Zero-shot DR vs Robust PLR vs ACCEL at an equal env-step budget, several seeds (thesis B.1).

Each (algorithm, seed) is an ordinary run directory under ``--root``. A run with ``eval.json``
is complete and skipped; a run with checkpoints but no ``eval.json`` is resumed from its last
checkpoint. So the comparison can be built up over several sittings: rerun the same command.
When every run is complete it writes ``ROOT/comparison/comparison.md`` (IQM, mean, optimality
gap with stratified bootstrap CIs, probability of improvement) and prints the summary.

    .venv/bin/python benchmarks/bench_zero_shot.py --total-steps 3000000 --seeds 0 1 2

Configs: the peers' maze config (32 envs x 256 steps, LSTM 256, 5 epochs, 1 minibatch, lr 1e-4,
gamma 0.995, GAE lambda 0.98, buffer 4000, rank prioritisation, temperature 0.3, staleness 0.3,
min fill 0.5). DR places U{0..60} walls. Robust PLR: DR generator, replay rate 0.5 (table B.7).
ACCEL: empty-room generator, replay rate 0.8, 5 random edits of the 4 "easy" levels (table B.7,
ACCEL from empty rooms as in the thesis' main maze result).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from openended.ued.config import TrainConfig, UEDConfig
from openended.ued.experiment import train

ALGOS = {
    "dr": TrainConfig(algo="dr"),
    "robust-plr": TrainConfig(algo="robust-plr", ued=UEDConfig(replay_prob=0.5)),
    "accel": TrainConfig(algo="accel", ued=UEDConfig(replay_prob=0.8, generator="empty")),
}


def main(
    algos: dict[str, TrainConfig] = ALGOS,
    root: str = "benchmarks/results/zero_shot",
    doc: str | None = None,
) -> int:
    """Also the driver of other comparisons (``benchmarks/bench_ued_breadth.py``): they pass
    their own ``algos`` (name -> config) and results folder."""
    ALGOS = algos  # noqa: N806 (shadows the default set for the rest of this function)
    ap = argparse.ArgumentParser(
        description=doc or __doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("--root", type=Path, default=Path(root))
    ap.add_argument("--total-steps", type=int, default=3_000_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--algos", nargs="+", default=list(ALGOS), choices=list(ALGOS))
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument("--progress", action="store_true")
    ap.add_argument(
        "--checkpoint-every",
        type=int,
        default=5,
        help="checkpoint every N logged chunks of 10 steps (lower for slow methods run in "
        "time-limited sittings)",
    )
    ap.add_argument(
        "--comparison",
        default="comparison",
        help="folder under --root for the comparison report (one per budget or algorithm set)",
    )
    ap.add_argument(
        "--report-only",
        action="store_true",
        help="train nothing; compare the runs that are complete so far",
    )
    args = ap.parse_args()

    groups: dict[str, list[Path]] = {a: [] for a in args.algos}
    for seed in args.seeds:  # seed-major, so a partial sitting covers every algorithm
        for algo in args.algos:
            run = args.root / f"{algo}-s{seed}-{args.total_steps}"
            groups[algo].append(run)
            if (run / "eval.json").exists():
                print(f"[skip] {run} is complete", flush=True)
                continue
            if args.report_only:
                groups[algo].remove(run)
                continue
            cfg = dataclasses.replace(
                ALGOS[algo],
                seed=seed,
                total_steps=args.total_steps,
                eval_episodes=args.eval_episodes,
                log_every=10,
                checkpoint_every=args.checkpoint_every,
            )
            resume = (run / "config.json").exists()
            print(f"[{'resume' if resume else 'start'}] {run}", flush=True)
            t = time.time()
            train(cfg, run, resume=resume, progress=args.progress)
            print(f"[done] {run} in {time.time() - t:.0f}s", flush=True)

    from openended.ued.report import write_comparison_report

    groups = {a: runs for a, runs in groups.items() if runs}
    if not groups:
        print("no complete runs yet")
        return 0
    out = write_comparison_report(groups, args.root / args.comparison)
    summary = json.loads((args.root / args.comparison / "comparison.json").read_text())
    print(f"comparison: {out}")
    print(json.dumps(summary.get("aggregate", summary), indent=1)[:4000])
    return 0


if __name__ == "__main__":
    sys.exit(main())
