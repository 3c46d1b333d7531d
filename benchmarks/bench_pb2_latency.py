"""Decision latency of one PB2 explore, ours (openended.autorl.ray_tune.PB2) against Ray's PB2,
in the same process and on the same data: 4 continuous hyperparameters, 7 pending points (the
configs already chosen in this round), at 100, 200 and 500 data rows.

- Ray: ``ray.tune.schedulers.pb2._select_config`` (what Ray's ``PB2._get_new_config`` calls per
  explore: its GP fits, the second one with the pending points, and its UCB search), given the
  data as its ``_explore`` lays them out (time, score before, hyperparameters; change per time).
- Ours: the explore step of our drop-in ``PB2`` (``_explore_batch``: refit the GP, batch UCB
  with the pending points), the scheduler made as a user would, with its default background
  warm-up; the first decision waits for the warm-up and is reported on its own.

Every decision of ours is timed, in order: 100 rows, then 200, then 500, ``--reps`` each, then
``--full-reps`` decisions forced to make a full refit (4 starts x 60 steps, which the default
schedule makes only when the fitted rows have grown by half) at each size; the issue's target
is a median at most 0.2x Ray's at each size and no decision over 1 s after the first.
Results go to ``benchmarks/results/pb2_latency.json``.

    flock /tmp/oe-heavy.lock env PYTHONPATH=src .venv/bin/python benchmarks/bench_pb2_latency.py
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "pb2_latency.json"
SIZES = (100, 200, 500)
DIM, PENDING, POP, INTERVAL = 4, 7, 8, 5
BOUNDS = {"lr": [1e-4, 1e-2], "clip": [0.1, 0.5], "ent": [0.0, 0.05], "lam": [0.9, 0.99]}


def data(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """``n`` rows of a population of 8 reporting every 5 iterations (oldest first)."""
    rng = np.random.default_rng(seed)
    lo = np.array([b[0] for b in BOUNDS.values()])
    hi = np.array([b[1] for b in BOUNDS.values()])
    u = rng.uniform(size=(n, DIM))
    x = lo + u * (hi - lo)
    rounds = np.repeat(np.arange(1, n // POP + 2), POP)[:n].astype(float)
    before = np.cumsum(rng.uniform(size=n)) / 5
    y = 1 - np.sum((u - 0.6) ** 2, 1) + 0.1 * rng.normal(size=n)
    pend_u = rng.uniform(size=(PENDING, DIM))
    return {
        "u": u,
        "x": x,
        "rounds": rounds,
        "before": before,
        "y": y,
        "pending_u": pend_u,
        "pending_x": lo + pend_u * (hi - lo),
    }


def ray_decision(d: dict[str, np.ndarray]) -> float:
    from ray.tune.schedulers.pb2 import _select_config

    n = len(d["y"])
    xraw = np.concatenate([(d["rounds"] * INTERVAL)[:, None], d["before"][:, None], d["x"]], 1)
    newpoint = np.array([d["rounds"][-1] * INTERVAL, d["before"][-1]])
    t0 = time.perf_counter()
    _select_config(xraw, d["y"], d["pending_x"], newpoint, BOUNDS, num_f=2)
    assert n == xraw.shape[0]
    return time.perf_counter() - t0


def ours_scheduler():  # noqa: ANN201
    from openended.autorl.ray_tune import PB2

    return PB2(
        time_attr="training_iteration",
        metric="score",
        mode="max",
        perturbation_interval=INTERVAL,
        hyperparam_bounds=BOUNDS,
        population=POP,
    )


def ours_decision(sched, d: dict[str, np.ndarray], i: int) -> float:  # noqa: ANN001
    n = len(d["y"])
    sched._rows = [
        (d["u"][j], np.zeros(0, np.int32), d["before"][j], d["rounds"][j], d["y"][j])
        for j in range(n)
    ]
    round_ = int(d["rounds"][-1])
    chosen = [(d["pending_u"][j], d["before"][-1], np.zeros(0, np.int32)) for j in range(PENDING)]
    cats = np.zeros((1, 0), np.int32)
    t0 = time.perf_counter()
    sched._wait_for_warmup()
    sched._round_batch = (round_, chosen)
    st = sched._state(d["before"][-1], round_)
    _, unit = sched._explore_batch(st, jax.random.key(i), cats, round_)
    elapsed = time.perf_counter() - t0
    assert unit.shape == (1, DIM) and np.all((unit >= 0) & (unit <= 1))
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reps", type=int, default=5, help="our decisions per size")
    ap.add_argument("--ray-reps", type=int, default=2, help="Ray's decisions per size")
    ap.add_argument("--full-reps", type=int, default=2, help="our full-refit decisions per size")
    ap.add_argument("--out", type=Path, default=OUT, help="results file")
    args = ap.parse_args()
    import ray
    import sklearn

    t0 = time.perf_counter()
    sched = ours_scheduler()
    made_s = time.perf_counter() - t0
    ours: dict[int, list[float]] = {}
    rays: dict[int, list[float]] = {}
    full: dict[int, list[float]] = {}
    k = 0
    for n in SIZES:
        d = data(n)
        ours[n] = []
        for _ in range(args.reps):
            ours[n].append(ours_decision(sched, d, k))
            k += 1
        rays[n] = [ray_decision(d) for _ in range(args.ray_reps)]
        # A full refit (the schedule's occasional one, when the fitted rows grew by half),
        # forced by marking the last full fit as made at one row.
        full[n] = []
        for _ in range(args.full_reps):
            sched._full_rows = {k: 1 for k in sched._full_rows}
            full[n].append(ours_decision(sched, d, k))
            k += 1
        print(
            f"{n} rows: ours {[round(v, 3) for v in ours[n]]} s, full refits "
            f"{[round(v, 3) for v in full[n]]} s, ray "
            f"{[round(v, 2) for v in rays[n]]} s",
            flush=True,
        )
    first = ours[SIZES[0]][0]
    later = [v for n in SIZES for v in ours[n]][1:] + [v for n in SIZES for v in full[n]]
    rows = []
    for n in SIZES:
        o = ours[n][1:] if n == SIZES[0] else ours[n]
        med_o, med_r = float(np.median(o)), float(np.median(rays[n]))
        med_f = float(np.median(full[n])) if full[n] else float("nan")
        rows.append(
            {
                "rows": n,
                "ours_s": med_o,
                "ours_full_refit_s": med_f,
                "ray_s": med_r,
                "ratio": med_o / med_r,
            }
        )
        print(
            f"{n} rows: ours median {med_o:.3f} s (full refit {med_f:.3f} s), Ray {med_r:.2f} s, "
            f"ratio {med_o / med_r:.3f}"
        )
    print(
        f"scheduler made in {made_s:.2f} s (warm-up in the background); first decision "
        f"{first:.2f} s (waits for the warm-up); slowest later decision {max(later):.3f} s"
    )
    res = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": platform.processor() or platform.machine(),
        "versions": {
            "jax": jax.__version__,
            "ray": ray.__version__,
            "sklearn": sklearn.__version__,
        },
        "dim": DIM,
        "pending": PENDING,
        "sizes": rows,
        "ours_all_s": {str(n): v for n, v in ours.items()},
        "ray_all_s": {str(n): v for n, v in rays.items()},
        "ours_full_refit_all_s": {str(n): v for n, v in full.items()},
        "first_decision_s": first,
        "max_later_decision_s": max(later),
    }
    args.out.parent.mkdir(exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
