"""ACCEL vs PLR vs DR vs ALP-GMM on the BipedalWalker terrains (thesis table B.2), at an equal
env-step budget, on the walker test suite, with bootstrap CIs.

    .venv/bin/python benchmarks/bench_walker_ued.py --total-steps 20480 --seeds 0 1

Each (algorithm, seed) is a run directory ``ROOT/ALGO-sSEED-STEPS``; one with ``eval.json`` is
complete and skipped, so the comparison is built up over sittings (rerun the same command).
An interrupted run (no ``eval.json``) resumes from its last checkpoint (every 10 PPO updates;
the episodes in flight restart their levels, see ``train_walker``). Scores: the mean return
per suite level, mapped to [0, 1] by ``(return + 100) / 400`` (falling costs -100, a full
crossing pays about 300) for the IQM / mean / optimality gap; the raw returns are in the
table. Writes ``ROOT/comparison.json`` and ``ROOT/comparison.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from common import aggregate_markdown, run_grid
from openended.atomic import atomic_write_text
from openended.ued.walker_train import WALKER_ALGOS, WalkerConfig, train_walker


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--root", type=Path, default=Path("benchmarks/results/walker_ued"))
    ap.add_argument("--total-steps", type=int, default=20480)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--algos", nargs="+", default=list(WALKER_ALGOS), choices=WALKER_ALGOS)
    ap.add_argument("--eval-episodes", type=int, default=2)
    args = ap.parse_args()

    def train(algo: str, seed: int, run: Path, resume: bool) -> None:
        cfg = WalkerConfig(
            algo=algo, seed=seed, total_steps=args.total_steps, eval_episodes=args.eval_episodes
        )
        train_walker(cfg, run, progress=True, resume=resume)

    runs = run_grid(args.root, args.algos, args.seeds, args.total_steps, train)
    if runs is None:
        return 130

    levels = None
    raw: dict[str, np.ndarray] = {}
    for algo, dirs in runs.items():
        rows = []
        for d in dirs:
            ev = json.loads((d / "eval.json").read_text())
            levels = levels or list(ev["levels"])
            rows.append([ev["levels"][lv]["return_mean"] for lv in levels])
        raw[algo] = np.asarray(rows)
    scores = {a: np.clip((r + 100.0) / 400.0, 0.0, 1.0) for a, r in raw.items()}
    agg, poi_rows, table = aggregate_markdown(scores, "")
    out = {
        "levels": levels,
        "budget_env_steps": args.total_steps,
        "seeds": args.seeds,
        "normalisation": "(return + 100) / 400, clipped to [0, 1]",
        "returns": {a: r.tolist() for a, r in raw.items()},
        "aggregate": agg,
        "probability_of_improvement": poi_rows,
    }
    atomic_write_text(args.root / "comparison.json", json.dumps(out, indent=1))
    lines = [
        f"# Walker: {', '.join(runs)} at {args.total_steps} env steps, seeds {args.seeds}",
        "",
    ]
    lines += table
    lines += [
        "",
        "Mean return per level (over seeds):",
        "",
        "| level | " + " | ".join(runs) + " |",
        "|---|" + "---|" * len(runs),
    ]
    for j, lv in enumerate(levels):
        lines.append(f"| {lv} | " + " | ".join(f"{raw[a][:, j].mean():.1f}" for a in runs) + " |")
    atomic_write_text(args.root / "comparison.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
