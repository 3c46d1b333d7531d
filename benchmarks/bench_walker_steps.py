"""Steps/s of the BipedalWalker terrains (Box2D on the host), per level kind.

    .venv/bin/python benchmarks/bench_walker_steps.py --steps 5000

Random actions, one environment, resets included (each reset rebuilds the terrain from the
level); also the reset alone, and gymnasium's SyncVectorEnv over 8 environments, which is the
form a host-side UED loop steps them in. Writes ``benchmarks/results/walker_steps.json``.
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
from openended.envs import walker as W


def _steps_per_s(env, steps: int, seed: int) -> tuple[float, int]:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    resets = 0
    t = time.perf_counter()
    for _ in range(steps):
        a = rng.uniform(-1, 1, 4).astype(np.float32)
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
            resets += 1
    return steps / (time.perf_counter() - t), resets


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/walker_steps.json"))
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    kinds = {
        "Basic (gymnasium)": W.make_env(None),
        "Hardcore (gymnasium)": W.make_env(None, hardcore=True),
        "flat level (ours)": W.make_env(W.WalkerLevel()),
        "DR level": W.make_env(W.sample_dr(rng)),
        "ExtremelyChallenging": W.make_env(W.sample_extremely_challenging(rng)),
    }
    results: dict[str, dict[str, float]] = {}
    for name, env in kinds.items():
        sps, resets = _steps_per_s(env, args.steps, 0)
        t = time.perf_counter()
        for i in range(50):
            env.reset(seed=i)
        reset_ms = (time.perf_counter() - t) / 50 * 1e3
        results[name] = {"steps_per_s": sps, "episodes_ended": resets, "reset_ms": reset_ms}
        print(f"{name:<24} {sps:8.0f} steps/s  reset {reset_ms:5.2f} ms", flush=True)

    import gymnasium as gym

    def make(i: int):
        return lambda: W.make_env(W.sample_dr(np.random.default_rng(i)))

    venv = gym.vector.SyncVectorEnv([make(i) for i in range(8)])
    venv.reset(seed=0)
    n = args.steps // 8
    t = time.perf_counter()
    for _ in range(n):
        venv.step(rng.uniform(-1, 1, (8, 4)).astype(np.float32))
    vsps = n * 8 / (time.perf_counter() - t)
    results["SyncVectorEnv x8 (DR levels)"] = {"steps_per_s": vsps}
    print(f"{'SyncVectorEnv x8 (DR)':<24} {vsps:8.0f} steps/s", flush=True)
    out = {
        "machine": platform.processor() or platform.machine(),
        "python": sys.version.split()[0],
        "steps": args.steps,
        "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
