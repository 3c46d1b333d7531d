"""DvD-ES vs ES vs novelty search on the deceptive point maze (thesis sec. 5.3.4, DvD's point task).

For each method and seed: `--iterations` population updates (5 agents, 16 antithetic pairs,
sigma 0.1, lr 0.05, 20 embedding states). Reported per method over seeds: the fraction of runs
whose best agent reached the goal at some iteration, the fraction whose final population holds
an agent at the goal, the final best reward, and the final population diversity det K.
For every pair of methods, the difference in those escape fractions is tested with Fisher's
exact test (two-sided, and one-sided in the pair's order, e.g. DvD-ES > ES, the direction the DvD
paper predicts) and given a 95% Newcombe (hybrid Wilson score) interval; each method's fraction
gets a 95% Wilson interval. Resumable: each (method, seed) is one JSON file under
benchmarks/results/dvd_es/, skipped if present, so more seeds can be added in pieces.

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_dvd_es.py --seeds 20
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np
import scipy.stats

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS_DIR, machine_info  # noqa: E402
from openended.atomic import atomic_write_text  # noqa: E402
from openended.diversity import dvd_es as de  # noqa: E402
from openended.evaluate.stats import binomial_ci  # noqa: E402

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
        for key in ("reached_ever", "reached_final"):
            k = sum(bool(x[key]) for x in r)
            out[method][f"{key}_count"] = k
            out[method][f"{key}_wilson95"] = binomial_ci(k / len(r), len(r))
    methods = [m for m in de.METHODS if m in out]
    out["tests"] = {
        f"{a}_vs_{b}": {
            key: compare_proportions(
                out[a][f"{key}_count"], out[a]["runs"], out[b][f"{key}_count"], out[b]["runs"]
            )
            for key in ("reached_ever", "reached_final")
        }
        | {"final_diversity_mannwhitney_p": diversity_test(rows, a, b)}
        for i, a in enumerate(methods)
        for b in methods[i + 1 :]
    }
    return out


def diversity_test(rows: list[dict], a: str, b: str) -> float:
    """Two-sided Mann-Whitney U p-value for the final det K of methods a and b."""
    x, y = ([r["final_diversity"] for r in rows if r["method"] == m] for m in (a, b))
    return float(scipy.stats.mannwhitneyu(x, y, alternative="two-sided").pvalue)


def compare_proportions(k1: int, n1: int, k2: int, n2: int) -> dict:
    """p1 - p2 with Fisher's exact test and a 95% Newcombe (hybrid score) interval.

    Newcombe's method 10 (Stat. Med. 1998) combines the two Wilson intervals; unlike the Wald
    interval it stays inside [-1, 1] and keeps its coverage at small n and at 0 or 1."""
    table = [[k1, n1 - k1], [k2, n2 - k2]]
    p1, p2 = k1 / n1, k2 / n2
    (l1, u1), (l2, u2) = binomial_ci(p1, n1), binomial_ci(p2, n2)
    d = p1 - p2
    lo = d - np.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2)
    hi = d + np.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2)
    return {
        "counts": [k1, n1, k2, n2],
        "difference": d,
        "newcombe95": [float(lo), float(hi)],
        "fisher_p_two_sided": float(scipy.stats.fisher_exact(table)[1]),
        "fisher_p_greater": float(scipy.stats.fisher_exact(table, alternative="greater")[1]),
    }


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
    rows = [
        json.loads(p.read_text())
        for method in args.methods
        for p in sorted(OUT.glob(f"{method}-s*-i{args.iterations}.json"))
    ]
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
        if method == "tests":
            continue
        f = lambda v: f"{v[0]:.2f} ± {v[1]:.2f}"
        print(
            f"{method:6s} {s['runs']:4d} {f(s['reached_ever']):>14s} {f(s['reached_final']):>14s} "
            f"{f(s['final_reward_max']):>14s} {f(s['final_diversity']):>14s}"
        )
    print("\nescape fraction differences (Fisher's exact test, 95% Newcombe interval):")
    for pair, t in summary["tests"].items():
        print(f"  {pair:10s} final det K: Mann-Whitney p {t['final_diversity_mannwhitney_p']:.4f}")
        for key in ("reached_ever", "reached_final"):
            c = t[key]
            k1, n1, k2, n2 = c["counts"]
            lo, hi = c["newcombe95"]
            print(
                f"  {pair:10s} {key:13s} {k1}/{n1} vs {k2}/{n2}: diff {c['difference']:+.2f} "
                f"[{lo:+.2f}, {hi:+.2f}], p two-sided {c['fisher_p_two_sided']:.3f}, "
                f"one-sided {c['fisher_p_greater']:.3f}"
            )


if __name__ == "__main__":
    main()
