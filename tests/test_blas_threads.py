"""``import openended`` caps the OpenBLAS that JAX's CPU LAPACK calls use at one thread (its
busy-waiting workers made a PB2 decision cost seconds on a loaded machine), unless the user
chose a number. Each case runs in a fresh interpreter: OpenBLAS reads the setting when it loads."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("threadpoolctl")

PROBE = """
import json
import numpy  # loaded first, as a user's script would: its own OpenBLAS is not ours to set
import openended
import jax.numpy as jnp
jnp.linalg.cholesky(jnp.eye(3)).block_until_ready()  # a LAPACK call through JAX
from threadpoolctl import threadpool_info
print(json.dumps([[i["filepath"], i["num_threads"]] for i in threadpool_info()]))
"""


def _scipy_openblas_threads(env: dict[str, str]) -> list[int]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    libs = json.loads(out.stdout.strip().splitlines()[-1])
    # scipy's OpenBLAS (the one jaxlib's LAPACK kernels call); numpy's is the "openblas64_"
    threads = [n for path, n in libs if "openblas" in path and "openblas64_" not in path]
    if not threads:
        pytest.skip(f"no scipy OpenBLAS among the loaded BLAS libraries: {libs}")
    return threads


def test_openblas_defaults_to_one_thread_and_a_user_value_wins():
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    env["JAX_PLATFORMS"] = "cpu"
    assert _scipy_openblas_threads(env) == [1]
    # the package sets only a default (importing it alone loads no OpenBLAS, so this is cheap)
    probe = "import os, openended; print(os.environ['OPENBLAS_NUM_THREADS'])"
    for given, expect in ((None, "1"), ("3", "3")):
        e = env if given is None else {**env, "OPENBLAS_NUM_THREADS": given}
        out = subprocess.run([sys.executable, "-c", probe], env=e, capture_output=True, text=True)
        assert out.stdout.strip() == expect, out.stderr
