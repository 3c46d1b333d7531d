"""PB2 against Ray Tune's PB2 on Ray's ``pbt_function`` toy objective, and decision latency.

The objective (after Ray's ``tune/examples/pbt_function.py``, re-implemented here): an agent's
accuracy grows fastest when its learning rate tracks an optimum that depends on the accuracy
itself (a triangle wave from 0.001 up to 0.01 at accuracy 100 and back down), with a penalty
for a learning rate above 3x the optimum and Gaussian noise. Each step:
``q = max(lr, opt) / min(lr, opt)``; ``acc += U/q`` if ``q < 3``, ``acc -= (q - 3) U`` if
``lr > opt`` (else nothing), then ``acc += 2 N(0, 1)``, clipped at 0. Bounds: lr in
[1e-4, 2e-2] (Ray's example), population 4, ready every 5 steps, quantile 25%, budget 200 steps.
Score = the best agent's final accuracy.

Both sides run in the same synchronous loop with the same initial learning rates, the same
objective noise and the same truncation selection (``Scheduler.exploit``); they differ only
in the explore step:

ray     Ray Tune's PB2 numerics, ``ray.tune.schedulers.pb2._select_config`` (scikit-learn GP
        with Ray's time-varying kernel, its data window selection, its UCB optimiser), fed the
        data the way Ray's ``_explore`` builds it: X = [time, reward before, lr], y = reward
        change per step, the new point = the clone's last [time, reward before], ``current`` =
        the points already chosen in this round.
ours    ``Scheduler(method="pb2")``: our GP (round index, autodiff LML fit), batch UCB with the
        standard deviation, the clone's current score as context. Also with log-scale bounds.

Decision latency: one explore step for 8 agents (2 explorers at 25%) with 500 data points;
Ray's numerics are called twice (once per explorer, the second with ``current``), ours once
for both; median of repeated calls after a warm-up (our jit compile is reported separately).

    flock /tmp/oe-heavy.lock .venv/bin/python benchmarks/bench_pb2_toy.py [--seeds 5]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import jax
import numpy as np

from openended.autorl.schedulers import Scheduler, SchedulerConfig
from openended.autorl.space import SearchSpace

OUT = Path(__file__).resolve().parent / "results" / "pb2_toy.json"
LO, HI = 1e-4, 2e-2
POP, INTERVAL, STEPS = 4, 5, 200


def optimal_lr(acc: np.ndarray) -> np.ndarray:
    mid = 100.0
    opt = np.where(acc < mid, 0.01 * acc / mid, 0.01 - 0.01 * (acc - mid) / mid)
    return np.clip(opt, 0.001, 0.01)


def step(acc: np.ndarray, lr: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    opt = optimal_lr(acc)
    q = np.maximum(lr, opt) / np.minimum(lr, opt)
    u = rng.uniform(size=acc.shape)
    acc = np.where(q < 3, acc + u / q, np.where(lr > opt, acc - (q - 3) * u, acc))
    acc = acc + 2.0 * rng.normal(size=acc.shape)
    return np.maximum(acc, 0.0)


class RayPB2Explorer:
    """Ray's PB2 explore numerics over the same records (see the module docstring)."""

    def __init__(self) -> None:
        from ray.tune.schedulers.pb2 import _select_config

        self.select = _select_config
        self.rows: list[list[float]] = []  # [time, reward_before, lr, y_per_step, agent]
        self.last: dict[int, list[float]] = {}

    def record(self, t: int, before: np.ndarray, after: np.ndarray, lr: np.ndarray) -> None:
        for b in range(len(after)):
            if np.isfinite(before[b]):
                row = [t, before[b], lr[b], (after[b] - before[b]) / INTERVAL, b]
                self.rows.append(row)
                self.last[b] = row

    def explore(self, parents: list[int]) -> list[float]:
        data = np.array(self.rows[-1000:])
        x, y = data[:, :3], data[:, 3]
        out, current = [], None
        for j in parents:
            newpoint = np.array(self.last[j][:2])
            new = self.select(x, y, current, newpoint, {"lr": [LO, HI]}, num_f=2)
            lr = float(np.clip(new[0], LO, HI))
            out.append(lr)
            cur = np.array([[lr]])
            current = cur if current is None else np.vstack([current, cur])
        return out


def run(method: str, seed: int, log: bool = False) -> dict:
    space = SearchSpace.from_dict({"lr": (LO, HI, "log") if log else (LO, HI)})
    lin = SearchSpace.from_dict({"lr": (LO, HI)})
    rng0 = np.random.default_rng(seed)
    lr = lin.sample(rng0, POP)["lr"].astype(np.float64)  # same start for every method
    core_method = "pb2" if method in ("ours", "ray") else method
    sch = Scheduler(
        space, SchedulerConfig(method=core_method, population=POP, num_rounds=STEPS // INTERVAL)
    )
    state, _ = sch.init(jax.random.key(seed), {"lr": lr.astype(np.float32)})
    ray_ex = RayPB2Explorer() if method == "ray" else None
    noise = np.random.default_rng(1000 + seed)
    acc = np.zeros(POP)
    before = np.full(POP, np.nan)
    explore_s = 0.0
    for r in range(STEPS // INTERVAL):
        start_acc = acc.copy()
        for _ in range(INTERVAL):
            acc = step(acc, lr, noise)
        key = jax.random.key(seed * 1000 + r)
        t0 = time.perf_counter()
        if ray_ex is not None:
            ray_ex.record((r + 1) * INTERVAL, before, acc, lr)
            parents = sch.exploit(acc, key)
            replaced = np.flatnonzero(parents != np.arange(POP))
            if len(replaced) and len(ray_ex.rows) >= 2:
                new = ray_ex.explore([int(parents[b]) for b in replaced])
            else:
                new = []
            acc, lr_next = acc[parents], lr[parents].copy()
            for b, v in zip(replaced, new):
                lr_next[b] = v
            before = acc.copy()
            lr = lr_next
        else:
            state, dec = sch.step(state, key, acc)
            acc = acc[dec.parents]
            lr = dec.hparams["lr"].astype(np.float64)
        explore_s += time.perf_counter() - t0
        del start_acc
    return {
        "method": method + ("-log" if log else ""),
        "seed": seed,
        "best_final": float(acc.max()),
        "mean_final": float(acc.mean()),
        "decide_s": explore_s,
    }


def latency(reps: int = 3) -> dict:
    rng = np.random.default_rng(0)
    n, pop = 500, 8
    t = np.repeat(np.arange(1, n // pop + 2), pop)[:n].astype(float)
    lr = rng.uniform(LO, HI, n)
    before = np.cumsum(rng.uniform(size=n)) / 5
    y = 1 - np.abs(np.log10(lr / 0.005)) + 0.1 * rng.normal(size=n)
    ray_ex = RayPB2Explorer()
    ray_ex.rows = [[t[i] * INTERVAL, before[i], lr[i], y[i], i % pop] for i in range(n)]
    ray_ex.last = {b: ray_ex.rows[-pop + b] for b in range(pop)}
    ray_times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        ray_ex.explore([6, 7])
        ray_times.append(time.perf_counter() - t0)

    space = SearchSpace.from_dict({"lr": (LO, HI)})
    sch = Scheduler(space, SchedulerConfig(method="pb2", population=pop, max_data=n))
    state, _ = sch.init(jax.random.key(0))
    state = state.replace(
        round=int(t.max()),
        scores=before[-pop:] + 1,
        data_u=space.to_unit({"lr": lr}),
        data_ctx=before,
        data_c=np.zeros((n, 0), np.int32),
        data_t=t,
        data_y=y,
    )
    ours = []
    for i in range(reps + 1):
        t0 = time.perf_counter()
        sch._gp_continuous(state, jax.random.key(i), np.array([6, 7]), np.zeros((2, 0), np.int32))
        ours.append(time.perf_counter() - t0)
    return {
        "points": n,
        "agents": pop,
        "explorers": 2,
        "ray_s": float(np.median(ray_times)),
        "ours_first_call_s": ours[0],
        "ours_s": float(np.median(ours[1:])),
        "ratio_ours_over_ray": float(np.median(ours[1:]) / np.median(ray_times)),
    }


def main() -> None:
    # The same persistent compilation cache as the tests: GP fits compile once per data size.
    jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "openended-jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--skip-latency", action="store_true")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    res = json.loads(OUT.read_text()) if OUT.exists() else {"runs": []}
    done = {(r["method"], r["seed"]) for r in res["runs"]}
    if not args.skip_latency and "latency" not in res:
        res["latency"] = latency()
        print(json.dumps(res["latency"]), flush=True)
        OUT.parent.mkdir(parents=True, exist_ok=True)
        tmp = OUT.with_suffix(".tmp")
        tmp.write_text(json.dumps(res, indent=1))
        tmp.replace(OUT)
    todo = [("ray", False), ("ours", False), ("ours", True), ("pbt", False), ("random", False)]
    for seed in range(args.seeds):
        for m, log in todo:
            name = m + ("-log" if log else "")
            if (name, seed) in done:
                continue
            r = run(m, seed, log)
            res["runs"].append(r)
            print(json.dumps(r), flush=True)
            OUT.parent.mkdir(parents=True, exist_ok=True)
            tmp = OUT.with_suffix(".tmp")
            tmp.write_text(json.dumps(res, indent=1))
            tmp.replace(OUT)
    by: dict[str, list[float]] = {}
    for r in res["runs"]:
        by.setdefault(r["method"], []).append(r["best_final"])
    for m, v in by.items():
        v = np.asarray(v)
        print(
            f"{m:10s} n={len(v)} best-agent final accuracy {v.mean():.1f} +- "
            f"{v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else 0:.1f} (sem)"
        )
    if "ray" in by and "ours" in by:
        print(f"ratio ours/ray (mean final) = {np.mean(by['ours']) / np.mean(by['ray']):.3f}")
    if "latency" in res:
        print("latency", res["latency"])


if __name__ == "__main__":
    main()
