"""Zero-shot on the 51x51 PerfectMaze (thesis line 938: horizon 5618 steps) for finished runs.

    .venv/bin/python benchmarks/bench_perfect_maze51.py benchmarks/results/ued_breadth/*-s0-*

Restores each run's last checkpoint, plays ``--episodes`` freshly generated 51x51 perfect mazes
and records the solved rate with a Wilson 95% interval, in ``--out`` (a JSON file keyed by run,
written atomically after every run; runs already in it are skipped). The runs' own
``eval.json`` is not touched.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

from openended.atomic import atomic_write_text
from openended.evaluate.stats import binomial_ci
from openended.ued.experiment import restore_run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/perfect_maze51.json"))
    args = ap.parse_args()
    done = json.loads(args.out.read_text()) if args.out.exists() else {}
    for run in args.runs:
        if str(run) in done:
            print(f"[skip] {run}")
            continue
        if not (run / "eval.json").exists():
            print(f"[skip] {run}: not finished")
            continue
        cfg, trainer, state = restore_run(run)
        t = time.time()
        key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 51)
        res = trainer.domain.evaluate(
            trainer.net, state.train_state.params, key, ["PerfectMaze51"], args.episodes
        )["PerfectMaze51"]
        lo, hi = binomial_ci(res["solved_rate"], args.episodes)
        done[str(run)] = {
            **res,
            "ci95": [lo, hi],
            "algo": cfg.algo,
            "seed": cfg.seed,
            "env_steps": int(state.iteration) * cfg.steps_per_iteration,
        }
        atomic_write_text(args.out, json.dumps(done, indent=1))
        print(
            f"[done] {run}: solved {res['solved_rate']:.2f} [{lo:.2f}, {hi:.2f}] "
            f"in {time.time() - t:.0f}s",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
