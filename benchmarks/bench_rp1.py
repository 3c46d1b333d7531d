"""Ready Policy One vs greedy vs V+R (thesis table 6.1 layout) on the JAX Pendulum.

Each method learns an ensemble and a Gaussian PPO policy from scratch; the only differences
are how lambda is chosen (exponential weights / 0 / 0.5), RP1's early stopping of data
collection, and the greedy baseline's collection noise. We report the best evaluation return
reached within each real-step budget (median over seeds, as the thesis) and Welch t-statistics.

Resumable (each run saves its state every round); ``--max-minutes`` bounds one invocation:

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_rp1.py --max-minutes 9
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import jax  # noqa: E402

from common import REPO, machine_info, print_table  # noqa: E402

jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "openended-jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import numpy as np  # noqa: E402

from openended.envs.pendulum import Pendulum, make_params, pendulum_termination  # noqa: E402
from openended.runs import prepare_run_dir, read_json, write_config, write_json  # noqa: E402
from openended.worldmodels.rp1 import METHODS, RP1Config, _cfg_json, best_at, run_rp1  # noqa: E402

OUT = REPO / "benchmarks" / "results" / "rp1"


def config(args, method: str, seed: int) -> RP1Config:
    return RP1Config(
        method=method,
        seed=seed,
        real_steps=max(args.budgets),
        init_samples=1000,
        max_samples=1000,
        alpha=args.alpha,
        ppo_iters=args.ppo_iters,
    )


def train_all(args) -> None:
    t0 = time.time()
    for seed in range(args.seeds):
        for method in METHODS:
            d = OUT / f"{method}_s{seed}"
            if (d / "result.json").exists():
                continue
            if (time.time() - t0) / 60 > args.max_minutes:
                print(f"time budget of {args.max_minutes} min used; rerun to continue")
                return
            cfg = config(args, method, seed)
            resume = (d / "config.json").exists()
            prepare_run_dir(d, resume)
            if not resume:
                write_config(d, _cfg_json(cfg), seed)
            print(f"== {method} seed {seed}")
            res = run_rp1(cfg, Pendulum(), make_params(), pendulum_termination, run_dir=d)
            write_json(d / "result.json", res)


def report(args) -> None:
    from scipy import stats

    table, rows = {}, []
    for budget in args.budgets:
        vals = {}
        for method in METHODS:
            vals[method] = [
                best_at(read_json(p)["rounds"], budget)
                for p in sorted(OUT.glob(f"{method}_s*/result.json"))
            ]
        if not all(vals.values()):
            continue
        t = lambda a, b: (
            float(stats.ttest_ind(vals[a], vals[b], equal_var=False).statistic)
            if min(len(vals[a]), len(vals[b])) > 1
            else float("nan")
        )
        table[budget] = {
            "best_return": vals,
            "median": {m: float(np.median(v)) for m, v in vals.items()},
            "t_rp1_vs_greedy": t("rp1", "greedy"),
            "t_rp1_vs_vr": t("rp1", "vr"),
        }
        med = table[budget]["median"]
        rows.append(
            [
                budget,
                len(vals["rp1"]),
                f"{med['greedy']:.0f}",
                f"{med['vr']:.0f}",
                f"{med['rp1']:.0f}",
                f"{table[budget]['t_rp1_vs_greedy']:.2f}",
                f"{table[budget]['t_rp1_vs_vr']:.2f}",
            ]
        )
    print_table(["real steps", "seeds", "Greedy", "V+R", "RP1", "T1", "T2"], rows)
    lam_rows = []
    for p in sorted(OUT.glob("rp1_s*/result.json")):
        rounds = read_json(p)["rounds"]
        lam_rows.append(
            {
                "run": p.parent.name,
                "lambdas": [r["lambda"] for r in rounds],
                "new_samples": [r["new_samples"] for r in rounds],
            }
        )
    first = OUT / "rp1_s0" / "result.json"
    if first.exists():
        from openended.worldmodels.plots import plot_lambdas

        rounds = read_json(first)["rounds"]
        plot_lambdas(
            OUT / "lambdas_rp1_s0.png",
            [r["lambda"] for r in rounds],
            np.asarray([r["probs"] for r in rounds]),
            RP1Config().lambdas,
        )
    write_json(
        OUT / "summary.json",
        {"table": table, "rp1_choices": lam_rows, "machine": machine_info(), "args": vars(args)},
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--budgets", type=int, nargs="+", default=[5000, 10000])
    ap.add_argument("--alpha", type=float, default=0.02)
    ap.add_argument("--ppo-iters", type=int, default=20)
    ap.add_argument("--max-minutes", type=float, default=9.0)
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    if not args.report_only:
        train_all(args)
    report(args)


if __name__ == "__main__":
    main()
