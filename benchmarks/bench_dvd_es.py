"""DvD-ES vs ES vs novelty search on the deceptive point maze (thesis sec. 5.3.4, DvD's point task).

For each method and seed: `--iterations` population updates (5 agents, 16 antithetic pairs,
sigma 0.1, lr 0.05, 20 embedding states). Reported per method over seeds: the fraction of runs
whose best agent reached the goal at some iteration, the fraction whose final population holds
an agent at the goal, the final best reward, and the final population diversity det K.
Resumable: each (method, seed) is one JSON file under benchmarks/results/dvd_es/, skipped if
present.

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_dvd_es.py --seeds 8
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS_DIR, machine_info  # noqa: E402
from openended.atomic import atomic_write_text  # noqa: E402
from openended.diversity import dvd_es as de  # noqa: E402

OUT = RESULTS_DIR / "dvd_es"


def run_one(method: str, seed: int, iterations: int) -> dict:
    algo = de.PopulationES(de.DvDESConfig(method=method, seed=seed))
    state = algo.init(jax.random.PRNGKey(seed))
    t0 = time.time()
    state, m = algo.run(state, iterations)
    ev = algo.evaluate(state)
    jax.block_until_ready(ev)
    reached = np.asarray(m["reached_any"])
    return {
        "method": method,
        "seed": seed,
        "iterations": iterations,
        "seconds": time.time() - t0,
        "reached_ever": bool(reached.any()),
        "first_reached": int(np.argmax(reached)) if reached.any() else None,
        "reached_final": bool(ev["reached_any"]),
        "final_reward_max": float(ev["reward_max"]),
        "final_reward_mean": float(ev["reward_mean"]),
        "final_diversity": float(ev["diversity"]),
        "final_pos_spread": float(ev["final_pos_spread"]),
        "lambda_mean": float(np.asarray(m["lambda"]).mean()),
        "final_positions": np.asarray(ev["positions"][:, -1]).tolist(),
    }


def summarise(rows: list[dict]) -> dict:
    def mean_se(x):
        x = np.asarray(x, float)
        return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else 0.0

    out = {}
    for method in de.METHODS:
        r = [x for x in rows if x["method"] == method]
        if not r:
            continue
        out[method] = {
            "runs": len(r),
            "reached_ever": mean_se([x["reached_ever"] for x in r]),
            "reached_final": mean_se([x["reached_final"] for x in r]),
            "final_reward_max": mean_se([x["final_reward_max"] for x in r]),
            "final_diversity": mean_se([x["final_diversity"] for x in r]),
            "final_pos_spread": mean_se([x["final_pos_spread"] for x in r]),
            "seconds_per_run": float(np.mean([x["seconds"] for x in r])),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--methods", nargs="+", default=list(de.METHODS))
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    for seed in range(args.seeds):
        for method in args.methods:
            path = OUT / f"{method}-s{seed}-i{args.iterations}.json"
            if path.exists():
                continue
            row = run_one(method, seed, args.iterations)
            atomic_write_text(path, json.dumps(row) + "\n")
            print(
                f"{method:4s} seed {seed}: reached ever {row['reached_ever']} final "
                f"{row['reached_final']} best {row['final_reward_max']:.3f} "
                f"div {row['final_diversity']:.3f} ({row['seconds']:.1f}s)",
                flush=True,
            )
    rows = [json.loads(p.read_text()) for p in sorted(OUT.glob(f"*-i{args.iterations}.json"))]
    rows = [r for r in rows if r["seed"] < args.seeds]
    summary = summarise(rows)
    atomic_write_text(
        OUT / f"summary-i{args.iterations}.json",
        json.dumps({"summary": summary, "machine": machine_info()}, indent=2) + "\n",
    )
    print(
        f"\n{'method':6s} {'runs':>4s} {'reached ever':>14s} {'reached final':>14s} "
        f"{'best reward':>14s} {'det K':>14s}"
    )
    for method, s in summary.items():
        f = lambda v: f"{v[0]:.2f} ± {v[1]:.2f}"
        print(
            f"{method:6s} {s['runs']:4d} {f(s['reached_ever']):>14s} {f(s['reached_final']):>14s} "
            f"{f(s['final_reward_max']):>14s} {f(s['final_diversity']):>14s}"
        )


if __name__ == "__main__":
    main()
