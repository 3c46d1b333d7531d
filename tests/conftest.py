"""Test configuration: a persistent JAX compilation cache keeps the suite fast on 2 cores."""

import os

# XLA's multithreaded Eigen pool on CPU can wedge (every worker parked, the caller blocked in
# block_until_ready forever) on vmapped programs; seen here once in a pytest run and once in
# benchmarks/bench_pb2_ppo.py with jax 0.10.2, and reported publicly (PyAutoFit #1528/#1530:
# the flag below avoided it). A hung test would stall CI, so tests run single-threaded Eigen.
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false"
    ).strip()

import jax  # noqa: E402

_CACHE = os.environ.get(
    "OPENENDED_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "openended-jax")
)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
