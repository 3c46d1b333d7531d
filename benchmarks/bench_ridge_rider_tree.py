"""Thesis fig. 5.5: Ridge Rider vs gradient descent on random binary-tree MDPs (issue 18).

Protocol (the thesis, sec. 5.4.2): for each depth, random trees (leaf rewards -1 or +10, each +10
with probability 1/2); Ridge Rider from the MIS (|grad L| - 2 H) with BFS, N = 6 ridges, step
halving from alpha 8 down to 0.01, EndRide when the overlap drops below delta_break or the loss
stops improving (by 1e-4), a budget of T = 10^5 iterations; exact Hessian up to 128 parameters
(depths 4, 6), matrix-free Lanczos above (8, 10). Baselines get the iterations RR used on that
tree:
  * gd_random: gradient descent restarts from N(0, 1) logits (100 steps each, lr 1),
  * gd_mis: gradient descent restarts from the MIS plus N(0, 0.1^2) noise,
  * random_mis: the RR search with random unit vectors (kept fixed) instead of eigenvectors.

A solution is a policy that solves the task: a positive leaf counts as found when some
candidate policy reaches it with probability >= 0.5 (and, side by side, >= 0.9). Candidates are
scored twice: where they stand when the method stops with them (a ride's end point, the last
step of a GD restart), and after `--polish` gradient steps (lr 1) applied to every candidate of
every method, which count against the same budget (RR's polishing comes out of its 10^5; a GD
restart is 100 + polish steps). The old "most probable leaf" rule (lenient) is recorded too,
for comparison with the earlier tables only.

Variants: `--variant thesis` (delta_break 0.95, no degenerate-eigenspace rule; the default) and
`--variant project` (delta_break 0.5, degenerate_tol 0.05: the project's earlier setting,
reported as an ablation).

Resumable at the (variant, depth, tree, method) cell: each finished cell is one small JSON
under benchmarks/results/ridge_rider_tree_strict/<variant>-b<budget>-p<polish>/d<depth>/,
written atomically, and skipped when present. Trees run round-robin over depths (tree 0 at every
depth, then tree 1, ...), so a run stopped early still has every depth. Tree seeds are
500_000 + 1000 * depth + tree, which no test uses.

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_ridge_rider_tree.py

`--time-depth 20` only times the matrix-free steps at that depth (see docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import collections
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

OUT = Path(__import__("os").environ.get("RR_BENCH_OUT", RESULTS_DIR / "ridge_rider_tree_strict"))
METHODS = ("rr", "gd_random", "gd_mis", "random_mis")
TREE_SEED0 = 500_000
THRESHOLDS = (0.5, 0.9)
BUDGET_MARKS = (1_000, 3_000, 10_000, 30_000, 100_000)
"""Found-so-far is recorded at these iteration counts (the budget's effect, from one run)."""
BASE_CFG = rr.RidgeRiderConfig(
    n_ridges=6,
    alpha_max=8.0,
    alpha_min=1e-2,
    improve_tol=1e-4,
    descent_only=False,
    archive="bfs",
    hessian="auto",
    exact_max_dim=128,
    iterations=100_000,
    polish_lr=1.0,
)
VARIANTS = {
    "thesis": {"delta_break": 0.95, "degenerate_tol": 0.0},
    "project": {"delta_break": 0.5, "degenerate_tol": 0.05},
}
GD_STEPS, GD_LR = 100, 1.0
MIS_LAMBDA, MIS_STEPS = 2.0, 1000


def tree_rewards(depth: int, tree: int) -> np.ndarray:
    return tm.random_tree(np.random.default_rng(TREE_SEED0 + 1000 * depth + tree), depth)


_probs = jax.jit(jax.vmap(tm.leaf_probs, in_axes=(0, None)), static_argnums=1)


def _leaf_probs(points: np.ndarray, depth: int) -> np.ndarray:
    if len(points) == 0:
        return np.zeros((0, 2**depth), np.float32)
    return np.asarray(_probs(jnp.asarray(np.asarray(points, np.float32)), depth))


def score(points: np.ndarray, rewards: np.ndarray, cost: np.ndarray | None = None) -> dict:
    """Positive leaves found by candidate policies [n, dim], strictly and leniently.

    `cost`: cumulative iterations spent when each candidate was made, for the found-so-far
    curve at BUDGET_MARKS (strict, threshold 0.5)."""
    depth = int(np.log2(rewards.shape[0]))
    probs = _leaf_probs(points, depth)
    pos = rewards > 0
    out: dict = {}
    for t in THRESHOLDS:
        # the same rule as tm.positive_leaves_found (tested there), on precomputed probs
        hit = (probs >= t) & pos[None, :]
        out[f"found_{t:g}"] = int(hit.any(axis=0).sum())
    top = probs.argmax(axis=1) if len(probs) else np.zeros(0, int)
    out["found_argmax"] = len({int(i) for i in top if pos[int(i)]})
    out["top_prob_q10_50_90"] = (
        [float(q) for q in np.quantile(probs.max(axis=1), [0.1, 0.5, 0.9])] if len(probs) else []
    )
    if cost is not None:
        first = np.full(len(rewards), np.inf)
        for c, row in zip(cost, (probs >= THRESHOLDS[0]) & pos[None, :], strict=True):
            first[row] = np.minimum(first[row], c)
        out["found_0.5_at"] = {str(b): int((first <= b).sum()) for b in BUDGET_MARKS}
    return out


def _gd_restarts(starts: jax.Array, rewards: jax.Array, steps: int) -> jax.Array:
    return jax.vmap(
        lambda t: rr.gradient_descent(lambda x: tm.tree_loss_fn(x, rewards), t, GD_LR, steps)
    )(starts)


_gd = jax.jit(_gd_restarts, static_argnums=2)


def _search_cell(res: rr.RidgeRiderResult, rewards: np.ndarray, cfg: rr.RidgeRiderConfig):
    ends = np.stack([r.theta_end for r in res.rides]) if res.rides else np.zeros((0, 1))
    sols = np.stack([r.theta_solution for r in res.rides]) if res.rides else ends
    # iterations spent by the time each ride's solution existed (ride + its polishing)
    cost = np.cumsum([r.iterations + cfg.polish_steps + 1 for r in res.rides])
    steps = np.array([r.steps for r in res.rides]) if res.rides else np.zeros(1)
    its = np.array([r.iterations for r in res.rides]) if res.rides else np.zeros(1)
    eig = np.array([r.eigenvalue for r in res.rides]) if res.rides else np.zeros(1)
    return {
        "iterations": res.iterations,
        "rides": len(res.rides),
        "end": score(ends, rewards),
        "polished": score(sols, rewards, cost),
        "reasons": dict(collections.Counter(r.reason for r in res.rides)),
        "ride_steps_mean_median": [float(steps.mean()), float(np.median(steps))],
        "iterations_per_ride": float(its.mean()),
        "bfs_levels": dict(
            sorted(collections.Counter(len(r.fingerprint) for r in res.rides).items())
        ),
        "end_eigenvalue_q10_50_90": [float(q) for q in np.nanquantile(eig, [0.1, 0.5, 0.9])]
        if np.isfinite(eig).any()
        else [],
        "minima": len(res.minima),
        "archive_left": res.archive_left,
        "archive_dropped": res.archive_dropped,
    }


def run_cell(
    method: str, depth: int, tree: int, cfg: rr.RidgeRiderConfig, rr_iterations: int | None
) -> dict:
    rewards = tree_rewards(depth, tree)
    r = jnp.asarray(rewards)
    n = tm.n_nodes(depth)
    out = {"method": method, "depth": depth, "tree": tree, "positive_leaves": int(sum(rewards > 0))}
    t0 = time.time()
    mis = None
    if method != "gd_random":
        mis = rr.find_mis(
            tm.tree_loss(rewards), tm.policy_entropy, jnp.zeros(n), MIS_LAMBDA, MIS_STEPS
        )
    if method in ("rr", "random_mis"):
        c = cfg if method == "rr" else rr.replace(cfg, iterations=rr_iterations, ridges="random")
        c = rr.replace(c, seed=tree)
        out["hessian"] = rr.resolve_hessian(c, n)
        res = rr.ridge_rider(tm.tree_loss_fn, mis, c, args=(r,))
        out.update(_search_cell(res, rewards, c))
    else:
        per = GD_STEPS + cfg.polish_steps
        restarts = max(1, rr_iterations // per)
        # one stream per (tree, method): the two GD baselines do not share their noise
        rng = np.random.default_rng([TREE_SEED0 + 1000 * depth + tree, METHODS.index(method)])
        noise = jnp.asarray(rng.normal(size=(restarts, n)), jnp.float32)
        starts = noise if method == "gd_random" else mis + 0.1 * noise
        ends = _gd(starts, r, GD_STEPS)
        sols = _gd(ends, r, cfg.polish_steps) if cfg.polish_steps else ends
        out["iterations"] = restarts * per
        out["restarts"] = restarts
        out["end"] = score(np.asarray(ends), rewards)
        out["polished"] = score(np.asarray(sols), rewards, per * np.arange(1, restarts + 1))
    out["s"] = time.time() - t0
    return out


def cell_dir(variant: str, budget: int, polish: int, depth: int, overrides: dict) -> Path:
    extra = "".join(
        f"-{k}{v:g}" if isinstance(v, float) else f"-{k}{v}" for k, v in overrides.items()
    )
    return OUT / f"{variant}-b{budget}-p{polish}{extra}" / f"d{depth}"


def parse_overrides(items: list[str]) -> dict:
    """KEY=VALUE pairs for RidgeRiderConfig fields (ablations), typed like the field."""
    fields = {f.name: f for f in dataclasses.fields(rr.RidgeRiderConfig)}
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in fields:
            raise SystemExit(
                f"--set takes FIELD=VALUE with FIELD one of {sorted(fields)}, got {item!r}"
            )
        kind = type(getattr(BASE_CFG, key))
        out[key] = (value.lower() in ("1", "true")) if kind is bool else kind(value)
    return out


def run_tree(
    depth: int, tree: int, cfg: rr.RidgeRiderConfig, d: Path, methods=METHODS
) -> dict[str, dict]:
    d.mkdir(parents=True, exist_ok=True)
    cells: dict[str, dict] = {}
    for method in methods:
        path = d / f"t{tree:02d}-{method}.json"
        if not path.exists():
            used = cells["rr"]["iterations"] if method != "rr" else None
            row = run_cell(method, depth, tree, cfg, used)
            atomic_write_text(path, json.dumps(row) + "\n")
            p = row["polished"]
            print(
                f"depth {depth} tree {tree} {method}: found {p['found_0.5']}/"
                f"{row['positive_leaves']} (0.5), {p['found_0.9']} (0.9), end "
                f"{row['end']['found_0.5']}, argmax {p['found_argmax']}; "
                f"{row['iterations']} it, {row['s']:.0f}s",
                flush=True,
            )
        cells[method] = json.loads(path.read_text())
    return cells


def _mean_se(x: list[float]) -> dict:
    a = np.asarray(x, float)
    se = float(a.std(ddof=1) / np.sqrt(len(a))) if len(a) > 1 else float("nan")
    return {"mean": float(a.mean()), "se": se}


def summarise(d: Path) -> dict:
    """Mean and standard error over the trees whose four cells are all finished."""
    by_tree: dict[int, dict] = collections.defaultdict(dict)
    for p in sorted(d.glob("t*-*.json")):
        row = json.loads(p.read_text())
        by_tree[row["tree"]][row["method"]] = row
    methods = [m for m in METHODS if any(m in c for c in by_tree.values())]
    done = [t for t, c in sorted(by_tree.items()) if len(c) == len(methods)]
    out: dict = {"trees": len(done), "tree_ids": done}
    if not done:
        return out
    for m in methods:
        rows = [by_tree[t][m] for t in done]
        frac = lambda stage, key: [x[stage][key] / x["positive_leaves"] for x in rows]
        out[m] = {
            f"{stage}_{key}": _mean_se(frac(stage, key))
            for stage in ("end", "polished")
            for key in ("found_0.5", "found_0.9", "found_argmax")
        }
        out[m]["polished_found_0.5_at"] = {
            str(b): _mean_se(
                [x["polished"]["found_0.5_at"][str(b)] / x["positive_leaves"] for x in rows]
            )
            for b in BUDGET_MARKS
        }
        out[m]["iterations"] = _mean_se([x["iterations"] for x in rows])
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
    cfg = rr.replace(rr_cfg, hessian="lanczos", polish_steps=0)
    t0 = time.time()
    rr.ridge_rider(tm.tree_loss_fn, theta, rr.replace(cfg, iterations=2), args=(r,))
    out["rr_compile_s"] = time.time() - t0
    t0 = time.time()
    res = rr.ridge_rider(tm.tree_loss_fn, theta, rr.replace(cfg, iterations=iters), args=(r,))
    out["rr_iterations"] = res.iterations
    out["rr_s_per_iteration"] = (time.time() - t0) / res.iterations
    out["lanczos_iters"] = cfg.lanczos_iters
    return out


def _fmt(s: dict) -> str:
    return f"{s['mean']:.2f} ± {s['se']:.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variant", choices=sorted(VARIANTS), default="thesis")
    ap.add_argument("--depths", type=int, nargs="+", default=[4, 6, 8, 10])
    ap.add_argument("--trees", type=int, default=20)
    ap.add_argument("--trees-at", default="", help="per-depth tree counts, e.g. 8:5,10:3")
    ap.add_argument("--budget", type=int, default=BASE_CFG.iterations)
    ap.add_argument("--polish", type=int, default=50, help="GD steps applied to every candidate")
    ap.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="override RidgeRiderConfig fields (ablations), e.g. archive=dfs improve_tol=0",
    )
    ap.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    ap.add_argument("--time-depth", type=int, default=0, help="only time this depth and exit")
    ap.add_argument("--time-iters", type=int, default=20)
    args = ap.parse_args()
    for name in ("trees", "budget"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.polish < 0:
        raise SystemExit(f"--polish must be >= 0, got {args.polish}")
    if bad := [d for d in args.depths if not 2 <= d <= 12]:
        raise SystemExit(f"--depths must be in 2..12, got {bad}")
    if "rr" not in args.methods:
        raise SystemExit("--methods must include rr (the baselines get RR's iterations)")
    overrides = parse_overrides(args.set)
    cfg = rr.replace(
        BASE_CFG,
        **VARIANTS[args.variant],
        iterations=args.budget,
        polish_steps=args.polish,
        **overrides,
    )
    if args.time_depth:
        row = time_depth(args.time_depth, args.time_iters, cfg)
        path = RESULTS_DIR / "ridge_rider_tree" / f"timing-d{args.time_depth}.json"
        atomic_write_text(path, json.dumps({**row, "machine": machine_info()}, indent=2) + "\n")
        print(json.dumps(row, indent=2))
        return
    trees_at = {int(k): int(v) for k, v in (x.split(":") for x in args.trees_at.split(",") if x)}
    n_trees = {d: trees_at.get(d, args.trees) for d in args.depths}
    dirs = {d: cell_dir(args.variant, args.budget, args.polish, d, overrides) for d in args.depths}
    for tree in range(max(n_trees.values())):
        for depth in args.depths:
            if tree < n_trees[depth]:
                run_tree(depth, tree, cfg, dirs[depth], args.methods)
    summary = {d: summarise(dirs[d]) for d in args.depths}
    root = dirs[args.depths[0]].parent
    prev = (
        json.loads((root / "summary.json").read_text()) if (root / "summary.json").exists() else {}
    )
    merged = {**prev.get("summary", {}), **{str(d): s for d, s in summary.items()}}
    atomic_write_text(
        root / "summary.json",
        json.dumps(
            {
                "summary": dict(sorted(merged.items(), key=lambda kv: int(kv[0]))),
                "config": dataclasses.asdict(cfg),
                "tree_seed": f"{TREE_SEED0} + 1000 * depth + tree",
                "machine": machine_info(),
            },
            indent=2,
        )
        + "\n",
    )
    cols = ("polished_found_0.5", "polished_found_0.9", "end_found_0.5", "polished_found_argmax")
    print(f"\n{args.variant}, budget {args.budget}, polish {args.polish}")
    for depth, s in summary.items():
        if not s["trees"]:
            continue
        print(f"depth {depth}, {s['trees']} trees")
        for m in METHODS:
            if m in s:
                print(f"  {m:>10s} " + "  ".join(f"{c} {_fmt(s[m][c])}" for c in cols))


if __name__ == "__main__":
    main()
