"""PB2 decisions and JAX's CPU LAPACK calls with OpenBLAS at one thread and at its default.

JAX's CPU Cholesky, triangular solves and their gradients call LAPACK through scipy's OpenBLAS,
whose worker threads busy-wait; ``import openended`` caps them at one (``OPENBLAS_NUM_THREADS``
unless the user set it). Each setting runs in its own interpreter, since OpenBLAS reads it at
load: ``--threads 1`` (the package's default) against the core count (OpenBLAS' own default).
Timed: a 64 x 64 triangular solve with a 64-column right-hand side, the gradient of a 64 x 64
Cholesky (the PB2 GP fit's inner step), and a PB2 decision (population 4, lr and one more
continuous hyperparameter, as the recipe tunes; the median of decisions 4-12, after compiles).

    nice -n 10 .venv/bin/python benchmarks/bench_blas_threads.py
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import JSON_TAG, REPO, load_avg, machine_info  # noqa: E402

CHILD = r"""
import json, time
import numpy as np
import openended
import jax, jax.numpy as jnp
from openended.autorl.schedulers import Scheduler, SchedulerConfig
from openended.autorl.space import Continuous, SearchSpace

def cpu_ms(f, *a, reps=50):
    f = jax.jit(f)
    jax.block_until_ready(f(*a))
    t = time.process_time(), time.perf_counter()
    for _ in range(reps):
        jax.block_until_ready(f(*a))
    return [(time.process_time() - t[0]) / reps * 1e3, (time.perf_counter() - t[1]) / reps * 1e3]

rng = np.random.default_rng(0)
a = rng.normal(size=(64, 64)).astype(np.float32)
k = jnp.asarray(a @ a.T + 64 * np.eye(64, dtype=np.float32))
chol = jnp.linalg.cholesky(k)
out = {
    "trisolve_64x64_ms": cpu_ms(
        lambda l, b: jax.lax.linalg.triangular_solve(l, b, left_side=True, lower=True), chol, k),
    "cholesky_grad_64_ms": cpu_ms(jax.grad(lambda m: jnp.linalg.cholesky(m).sum()), k),
}
sp = SearchSpace([Continuous("lr", 1e-4, 3e-3, log=True), Continuous("penalty", 0.0, 2.0)])
s = Scheduler(sp, SchedulerConfig(method="pb2", population=4, quantile=0.25, num_rounds=30))
st, _ = s.init(jax.random.key(0))
wall, cpu = [], []
for i in range(12):
    t = time.process_time(), time.perf_counter()
    st, _ = s.step(st, jax.random.fold_in(jax.random.key(1), i), rng.normal(size=4) - 50)
    cpu.append(time.process_time() - t[0]); wall.append(time.perf_counter() - t[1])
out["pb2_decision_s"] = [float(np.median(cpu[3:])), float(np.median(wall[3:]))]
print("BENCH_JSON " + json.dumps(out))
"""


def run(threads: int) -> dict:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": str(threads), "PYTHONPATH": str(REPO / "src")}
    out = subprocess.run(
        [sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, check=True
    )
    line = [x for x in out.stdout.splitlines() if x.startswith(JSON_TAG)][-1]
    return json.loads(line[len(JSON_TAG) :])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks/results/blas_threads.json")
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    res = {"load_before": load_avg(), "machine": machine_info()}
    for n in sorted({1, cores}):
        res[f"threads_{n}"] = run(n)
        print(f"OPENBLAS_NUM_THREADS={n}: (cpu, wall) {res[f'threads_{n}']}", flush=True)
    res["load_after"] = load_avg()
    args.out.write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
