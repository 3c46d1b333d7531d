"""Env steps/s of CarRacing on our track levels against gymnasium's stock CarRacing, same run.

    PYTHONPATH=src nice -n 5 .venv/bin/python benchmarks/bench_carracing_steps.py --steps 400

Random actions (steer U(-1, 1), gas U(0, 1), brake U(0, 0.2)); resets included, and timed
alone. Kinds: stock ``gymnasium.envs.box2d.car_racing.CarRacing`` (random track per reset), our
env with no level (gymnasium's generator through our subclass), a DR Bezier track and an F1
track (Monaco). Then gymnasium's AsyncVectorEnv with 2 workers (one per core), stock vs a DR
track, ``--steps`` env steps in all. Writes ``benchmarks/results/carracing_steps.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from openended.atomic import atomic_write_text
from openended.envs import carracing as C
from openended.envs import carracing_tracks as T

LOW, HIGH = np.array([-1, 0, 0], np.float32), np.array([1, 1, 0.2], np.float32)


def _stock():
    from gymnasium.envs.box2d.car_racing import CarRacing

    return CarRacing()


def _dr(seed: int):
    return lambda: C.make_env(T.sample_dr(np.random.default_rng(seed)))


def _steps_per_s(env, steps: int, seed: int) -> tuple[float, int]:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    resets = 0
    t = time.perf_counter()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(rng.uniform(LOW, HIGH))
        if term or trunc or (i + 1) % 1000 == 0:  # stock has no time limit of its own
            env.reset()
            resets += 1
    return steps / (time.perf_counter() - t), resets


def _vector_steps_per_s(make, steps: int, seed: int) -> float:
    import gymnasium as gym

    venv = gym.vector.AsyncVectorEnv([make, make])
    rng = np.random.default_rng(seed)
    venv.reset(seed=seed)
    venv.step(rng.uniform(LOW, HIGH, (2, 3)))  # workers warm
    n = steps // 2
    t = time.perf_counter()
    for _ in range(n):
        venv.step(rng.uniform(LOW, HIGH, (2, 3)))
    sps = 2 * n / (time.perf_counter() - t)
    venv.close()
    return sps


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/carracing_steps.json"))
    args = ap.parse_args()
    kinds = {
        "stock CarRacing (gymnasium)": _stock,
        "ours, no level (gymnasium's track)": lambda: C.make_env(None),
        "ours, DR Bezier track": _dr(0),
        "ours, F1 Monaco": lambda: C.make_env(T.f1_track("Monaco")),
    }
    results: dict[str, dict[str, float]] = {}
    for name, make in kinds.items():
        env = make()
        sps, resets = _steps_per_s(env, args.steps, 0)
        t = time.perf_counter()
        for i in range(5):
            env.reset(seed=i)
        reset_ms = (time.perf_counter() - t) / 5 * 1e3
        results[name] = {"steps_per_s": sps, "resets": resets, "reset_ms": reset_ms}
        print(f"{name:<36} {sps:7.1f} steps/s  reset {reset_ms:6.1f} ms", flush=True)
    for name, make in {"stock": _stock, "ours, DR Bezier track": _dr(0)}.items():
        vsps = _vector_steps_per_s(make, args.steps, 0)
        results[f"AsyncVectorEnv x2, {name}"] = {"steps_per_s": vsps}
        print(f"{'AsyncVectorEnv x2, ' + name:<36} {vsps:7.1f} steps/s", flush=True)
    import gymnasium

    out = {
        "machine": platform.processor() or platform.machine(),
        "python": sys.version.split()[0],
        "gymnasium": gymnasium.__version__,
        "steps": args.steps,
        "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
