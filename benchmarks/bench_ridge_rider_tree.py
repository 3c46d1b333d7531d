"""Thesis fig. 5.5: Ridge Rider vs gradient descent on random binary-tree MDPs.

For each depth, random trees (leaf rewards -1 or +10, each +10 with probability 1/2): Ridge
Rider (BFS, N = 6 ridges, delta_break = 0.5, step halving; exact Hessian up to 128 parameters,
i.e. depth <= 6, matrix-free Lanczos from Hessian-vector products above) from the MIS, and with the
*same number of iterations* RR used on that tree:
  * gd_random: gradient descent restarts from N(0, 1) logits (100 steps each, lr 1),
  * gd_mis: gradient descent restarts from the MIS plus N(0, 0.1^2) noise,
  * random_mis: the RR search with random unit vectors (kept fixed) instead of eigenvectors.
Metric: the fraction of the tree's positive leaves reached (the most probable leaf of each
solution), mean and standard error over trees. An RR iteration is one tried step (one Hessian +
eigh, or one Lanczos run of `lanczos_iters` Hessian-vector products); a GD iteration is one
gradient step, so GD gets the cheaper iterations. Resumable: one JSON per (depth, tree) under
benchmarks/results/ridge_rider_tree/, written atomically as each tree finishes.

Depth 20 (2^20 - 1 = 1,048,575 parameters; the exact Hessian would be 4 TB in float32) is only
timed: `--time-depth 20` measures one Hessian-vector product, one RR iteration and one MIS step
matrix-free; its ~524k positive leaves are out of reach of any iteration budget here.

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_ridge_rider_tree.py
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS_DIR, machine_info  # noqa: E402
from openended.atomic import atomic_write_text  # noqa: E402
from openended.diversity import ridge_rider as rr  # noqa: E402
from openended.diversity import tree_mdp as tm  # noqa: E402

OUT = RESULTS_DIR / "ridge_rider_tree"
METHODS = ("rr", "gd_random", "gd_mis", "random_mis")
RR_CFG = rr.RidgeRiderConfig(
    n_ridges=6,
    delta_break=0.5,
    degenerate_tol=0.05,
    alpha_max=8.0,
    alpha_min=1e-2,
    improve_tol=1e-4,
    descent_only=False,
    archive="bfs",
    hessian="auto",
    exact_max_dim=128,
)
GD_STEPS, GD_LR = 100, 1.0
MIS_LAMBDA = 2.0


def _gd_batch(starts: jax.Array, rewards: jax.Array) -> jax.Array:
    return jax.vmap(
        lambda t: rr.gradient_descent(lambda x: tm.tree_loss_fn(x, rewards), t, GD_LR, GD_STEPS)
    )(starts)


_gd_batch_jit = jax.jit(_gd_batch)


def run_tree(depth: int, tree: int, budget: int, rr_cfg: rr.RidgeRiderConfig = RR_CFG) -> dict:
    rng = np.random.default_rng(10_000 * depth + tree)
    rewards = tm.random_tree(rng, depth)
    r = jnp.asarray(rewards)
    n = tm.n_nodes(depth)
    mis = rr.find_mis(tm.tree_loss(rewards), tm.policy_entropy, jnp.zeros(n), MIS_LAMBDA, 1000)
    out = {"depth": depth, "tree": tree, "positive_leaves": int((rewards > 0).sum())}
    out["hessian"] = rr.resolve_hessian(rr_cfg, n)

    t0 = time.time()
    res = rr.ridge_rider(tm.tree_loss_fn, mis, rr.replace(rr_cfg, iterations=budget), args=(r,))
    used = res.iterations
    found, total = tm.positive_leaves_found(res.solutions, rewards)
    out["rr"] = {"found": found, "iterations": used, "rides": len(res.rides), "s": time.time() - t0}

    restarts = max(1, used // GD_STEPS)
    starts = jnp.asarray(rng.normal(size=(restarts, n)), jnp.float32)
    found, _ = tm.positive_leaves_found(_gd_batch_jit(starts, r), rewards)
    out["gd_random"] = {"found": found, "iterations": restarts * GD_STEPS}
    starts = mis + 0.1 * jnp.asarray(rng.normal(size=(restarts, n)), jnp.float32)
    found, _ = tm.positive_leaves_found(_gd_batch_jit(starts, r), rewards)
    out["gd_mis"] = {"found": found, "iterations": restarts * GD_STEPS}

    t0 = time.time()
    cfg = rr.replace(rr_cfg, iterations=used, ridges="random", seed=tree)
    res = rr.ridge_rider(tm.tree_loss_fn, mis, cfg, args=(r,))
    found, _ = tm.positive_leaves_found(res.solutions, rewards)
    out["random_mis"] = {"found": found, "iterations": res.iterations, "s": time.time() - t0}
    for m in METHODS:
        out[m]["fraction"] = out[m]["found"] / total
    return out


def time_depth(depth: int, iters: int, rr_cfg: rr.RidgeRiderConfig) -> dict:
    """Seconds per Hessian-vector product, MIS step and RR iteration at one depth (matrix-free)."""

    def timed(fn, *a, reps=3):
        jax.block_until_ready(fn(*a))  # compile
        t0 = time.time()
        for _ in range(reps):
            jax.block_until_ready(fn(*a))
        return (time.time() - t0) / reps

    rng = np.random.default_rng(10_000 * depth)
    rewards = tm.random_tree(rng, depth)
    r = jnp.asarray(rewards)
    n = tm.n_nodes(depth)
    theta = jnp.asarray(0.1 * rng.normal(size=n), jnp.float32)
    f = lambda t: tm.tree_loss_fn(t, r)
    out = {"depth": depth, "params": n, "positive_leaves": int((rewards > 0).sum())}
    out["loss_s"] = timed(jax.jit(f), theta)
    out["hvp_s"] = timed(jax.jit(lambda t, v: rr.hvp(f, t, v)), theta, theta)
    mis_obj = lambda t: jnp.linalg.norm(jax.grad(f)(t)) - MIS_LAMBDA * tm.policy_entropy(t)
    out["mis_step_s"] = timed(jax.jit(jax.grad(mis_obj)), theta)
    cfg = rr.replace(rr_cfg, hessian="lanczos")
    t0 = time.time()
    rr.ridge_rider(tm.tree_loss_fn, theta, rr.replace(cfg, iterations=2), args=(r,))
    out["rr_compile_s"] = time.time() - t0
    t0 = time.time()
    res = rr.ridge_rider(tm.tree_loss_fn, theta, rr.replace(cfg, iterations=iters), args=(r,))
    out["rr_iterations"] = res.iterations
    out["rr_s_per_iteration"] = (time.time() - t0) / res.iterations
    out["lanczos_iters"] = cfg.lanczos_iters
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--depths", type=int, nargs="+", default=[4, 6, 8, 10])
    ap.add_argument("--trees", type=int, default=20)
    ap.add_argument("--trees-at", default="", help="per-depth tree counts overriding --trees")
    ap.add_argument("--budget-at", default="4:2000,6:3000,8:20000,10:20000")
    ap.add_argument(
        "--time-depth",
        type=int,
        default=0,
        help="only time the matrix-free steps at this depth (e.g. 20) and exit",
    )
    ap.add_argument("--time-iters", type=int, default=20)
    ap.add_argument(
        "--summary",
        default="",
        help="summary file name (default summary-db<delta>.json; use another for other budgets)",
    )
    ap.add_argument(
        "--delta-break",
        type=float,
        default=RR_CFG.delta_break,
        help="EndRide overlap threshold (the thesis: 0.95; see docs/benchmarks.md)",
    )
    args = ap.parse_args()
    cfg = rr.replace(
        RR_CFG,
        delta_break=args.delta_break,
        degenerate_tol=RR_CFG.degenerate_tol if args.delta_break < 0.95 else 0.0,
    )
    if args.time_depth:
        row = time_depth(args.time_depth, args.time_iters, cfg)
        OUT.mkdir(parents=True, exist_ok=True)
        path = OUT / f"timing-d{args.time_depth}.json"
        atomic_write_text(path, json.dumps({**row, "machine": machine_info()}, indent=2) + "\n")
        print(json.dumps(row, indent=2))
        return
    tag = f"db{args.delta_break:g}"
    trees_at = {int(k): int(v) for k, v in (x.split(":") for x in args.trees_at.split(",") if x)}
    budget_at = {int(k): int(v) for k, v in (x.split(":") for x in args.budget_at.split(","))}
    OUT.mkdir(parents=True, exist_ok=True)
    summary_path = OUT / (args.summary or f"summary-{tag}.json")
    # Depths not rerun keep their earlier summary (runs are built up depth by depth).
    summary = {}
    if summary_path.exists():
        summary = {int(k): v for k, v in json.loads(summary_path.read_text())["summary"].items()}
    for depth in args.depths:
        budget = budget_at.get(depth, 2000)
        # Matrix-free results get their own files (depth <= 6 keeps the exact ones).
        mode = rr.resolve_hessian(cfg, tm.n_nodes(depth))
        dtag = tag if mode == "exact" else f"{tag}-lz{cfg.lanczos_iters}"
        rows = []
        for tree in range(trees_at.get(depth, args.trees)):
            path = OUT / f"d{depth}-t{tree}-b{budget}-{dtag}.json"
            if not path.exists():
                row = run_tree(depth, tree, budget, cfg)
                atomic_write_text(path, json.dumps(row) + "\n")
                print(
                    f"depth {depth} tree {tree}: "
                    + " ".join(f"{m} {row[m]['fraction']:.2f}" for m in METHODS)
                    + f" (rr {row['rr']['iterations']} it, {row['rr']['s']:.0f}s)",
                    flush=True,
                )
            rows.append(json.loads(path.read_text()))
        summary[depth] = {
            m: {
                "mean": float(np.mean([x[m]["fraction"] for x in rows])),
                "se": float(np.std([x[m]["fraction"] for x in rows], ddof=1) / np.sqrt(len(rows)))
                if len(rows) > 1
                else 0.0,
            }
            for m in METHODS
        }
        summary[depth]["trees"] = len(rows)
        summary[depth]["budget"] = budget
        summary[depth]["hessian"] = mode
    summary = dict(sorted(summary.items()))
    atomic_write_text(
        summary_path,
        json.dumps(
            {"summary": summary, "config": dataclasses.asdict(cfg), "machine": machine_info()},
            indent=2,
        )
        + "\n",
    )
    print(f"\n{'depth':>5s} {'trees':>5s} " + " ".join(f"{m:>14s}" for m in METHODS))
    for depth, s in summary.items():
        cells = " ".join(f"{s[m]['mean']:.2f} ± {s[m]['se']:.2f}".rjust(14) for m in METHODS)
        print(f"{depth:5d} {s['trees']:5d} {cells}")


if __name__ == "__main__":
    main()
