"""Steps per second of the simulators available here for the world-model experiments.

- gymnasium MuJoCo (HalfCheetah-v5, Walker2d-v5): one env in a Python loop, random actions;
- brax HalfCheetah (the ``generalized`` and ``mjx`` backends if they build): ``jit(scan)`` of
  ``vmap(step)`` over a batch of envs, random actions, timed after compilation;
- our JAX Pendulum: the same ``jit(scan(vmap))`` shape.

Every JAX timing blocks on the result before reading the clock and counts every env step.

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_env_backends.py
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import jax  # noqa: E402
import numpy as np  # noqa: E402

from common import append_result, fmt_rate, load_avg, machine_info, print_table  # noqa: E402


def gym_rate(task: str, steps: int) -> float:
    from openended.envs.mujoco import MujocoDynamicsEnv

    env = MujocoDynamicsEnv(task, seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, env.act_dim))
    env.reset()
    t = time.perf_counter()
    for a in acts:
        _, _, term, trunc = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


def jax_rate(reset, step, act_dim: int, n_envs: int, n_steps: int) -> tuple[float, float]:
    """(steps/s, compile seconds) of jit(scan(vmap(step))) with random actions."""

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        state = jax.vmap(reset)(jax.random.split(k0, n_envs))

        def body(s, k):
            a = jax.random.uniform(k, (n_envs, act_dim), minval=-1, maxval=1)
            s = jax.vmap(step)(s, a)
            return s, ()

        s, _ = jax.lax.scan(body, state, jax.random.split(k1, n_steps))
        return s

    t = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(0)))
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(run(jax.random.key(1)))
    return n_envs * n_steps / (time.perf_counter() - t), compile_s


def pendulum(n_envs: int, n_steps: int):
    from openended.envs.pendulum import Pendulum, make_params

    env, p = Pendulum(), make_params()
    reset = lambda k: env.reset(k, p)[1]
    step = lambda s, a: env.step(jax.random.key(0), s, a, p)[1]
    return jax_rate(reset, step, 1, n_envs, n_steps)


def brax_cheetah(backend: str, n_envs: int, n_steps: int):
    from brax import envs

    env = envs.create("halfcheetah", backend=backend)
    return jax_rate(env.reset, env.step, env.action_size, n_envs, n_steps)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gym-steps", type=int, default=20000)
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 64])
    ap.add_argument("--brax-steps", type=int, default=200)
    ap.add_argument("--brax-backends", nargs="*", default=["generalized", "mjx"])
    args = ap.parse_args()
    rows, results = [], []
    for task in ("halfcheetah", "walker2d"):
        r = gym_rate(task, args.gym_steps)
        results.append({"backend": f"gymnasium {task}", "envs": 1, "steps_per_s": r})
        rows.append([f"gymnasium MuJoCo {task}", 1, fmt_rate(r), "-"])
    for n in args.envs:
        for backend in args.brax_backends:
            try:
                r, c = brax_cheetah(backend, n, args.brax_steps)
            except Exception as e:  # a backend that fails to build is reported, not fatal
                rows.append([f"brax {backend} halfcheetah", n, "failed", str(e)[:60]])
                continue
            results.append(
                {
                    "backend": f"brax {backend} halfcheetah",
                    "envs": n,
                    "steps_per_s": r,
                    "compile_s": c,
                }
            )
            rows.append([f"brax {backend} halfcheetah", n, fmt_rate(r), f"{c:.1f}"])
        r, c = pendulum(n, 1000)
        results.append({"backend": "jax pendulum", "envs": n, "steps_per_s": r, "compile_s": c})
        rows.append(["JAX Pendulum (ours)", n, fmt_rate(r), f"{c:.1f}"])
    print_table(["backend", "envs", "steps/s", "compile s"], rows)
    append_result(
        "env_backends",
        {"results": results, "machine": machine_info(), "load_avg": load_avg(), "args": vars(args)},
    )


if __name__ == "__main__":
    main()
