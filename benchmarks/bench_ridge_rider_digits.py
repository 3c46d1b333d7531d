"""Approximate Ridge Rider (HVP + Lanczos) on scikit-learn's digits: several distinct solutions.

From the saddle of a 64-16-10 tanh network (zero weights, output bias at the log class
frequencies), Ridge Rider follows the 6 most negative Lanczos directions (both signs, one
branching level); each ride's end point is trained by 300 steps of full-batch gradient descent.
Baseline: the same gradient descent from the saddle plus N(0, 0.01^2) noise, as many runs.
Reported: test accuracy of each solution and the pairwise test-set disagreement.

    env PYTHONPATH=src python benchmarks/bench_ridge_rider_digits.py
"""

from __future__ import annotations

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
from openended.diversity import digits as dg  # noqa: E402
from openended.diversity import ridge_rider as rr  # noqa: E402

HIDDEN = 16


def loss(t, x, y):
    return dg.loss_fn(t, x, y, HIDDEN)


def main() -> None:
    data = dg.load_digits()
    theta0 = dg.saddle(data, HIDDEN)
    cfg = rr.RidgeRiderConfig(
        hessian="lanczos",
        lanczos_iters=30,
        n_ridges=6,
        alpha_max=1.0,
        alpha_min=1e-2,
        improve_tol=1e-4,
        max_ride_steps=30,
        polish_steps=300,
        polish_lr=0.5,
        max_depth=1,
        neg_tol=1e-4,
        degenerate_tol=0.05,
        iterations=4000,
    )
    t0 = time.time()
    res = rr.ridge_rider(loss, theta0, cfg, args=(data.x_train, data.y_train))
    rr_s = time.time() - t0
    sols = np.stack(res.solutions)
    acc = lambda s: float(dg.accuracy(jnp.asarray(s), data.x_test, data.y_test, HIDDEN))
    rr_acc = [acc(s) for s in sols]
    dis = dg.disagreement(sols, data.x_test, HIDDEN)
    fps = [r.fingerprint[0] for r in res.rides]
    plus = [i for i, (_, s) in enumerate(fps) if s == 1]
    pm_pairs = [dis[i, fps.index((fps[i][0], -1))] for i in plus if (fps[i][0], -1) in fps]
    distinct = dis[np.ix_(plus, plus)][np.triu_indices(len(plus), 1)]

    rng = np.random.default_rng(0)
    n = len(plus)
    starts = theta0 + 0.01 * jnp.asarray(rng.normal(size=(n, len(theta0))), jnp.float32)
    steps = cfg.polish_steps + cfg.max_ride_steps
    gd = jax.vmap(
        lambda t: rr.gradient_descent(lambda x: loss(x, data.x_train, data.y_train), t, 0.5, steps)
    )(starts)
    gd = np.asarray(gd)
    gd_acc = [acc(s) for s in gd]
    gd_dis = dg.disagreement(gd, data.x_test, HIDDEN)[np.triu_indices(n, 1)]
    out = {
        "rides": len(res.rides),
        "iterations": res.iterations,
        "rr_seconds": rr_s,
        "rr_test_accuracy": rr_acc,
        "rr_plus_minus_disagreement": [float(x) for x in pm_pairs],
        "rr_distinct_ridge_disagreement": [float(x) for x in distinct],
        "gd_test_accuracy": gd_acc,
        "gd_disagreement": [float(x) for x in gd_dis],
        "machine": machine_info(),
    }
    atomic_write_text(RESULTS_DIR / "ridge_rider_digits.json", json.dumps(out, indent=2) + "\n")
    print(f"RR: {len(res.rides)} rides, {res.iterations} iterations, {rr_s:.0f}s")
    print(f"  test accuracy {np.mean(rr_acc):.3f} (min {min(rr_acc):.3f}, max {max(rr_acc):.3f})")
    print(f"  +e vs -e disagreement: max {max(pm_pairs):.4f} (the tanh sign symmetry)")
    print(
        f"  distinct ridges' disagreement: mean {distinct.mean():.3f}, "
        f"min {distinct.min():.3f}, max {distinct.max():.3f}"
    )
    print(
        f"GD from the saddle + noise: accuracy {np.mean(gd_acc):.3f}, disagreement mean "
        f"{gd_dis.mean():.3f}, min {gd_dis.min():.3f}, max {gd_dis.max():.3f}"
    )


if __name__ == "__main__":
    main()
