"""Test configuration.

JAX's persistent compilation cache is off by default here. On this CPU (jax 0.10.2) a full
suite twice died inside it on 2026-12-17: a segfault while reading an entry
(``compilation_cache.py ... get_executable_and_time``) and an abort while writing one
(``put_executable_and_time``), neither reproducible in a smaller run; JAX also writes entries in
place, so a killed run can leave a truncated one. A cache that can crash the suite is worse than
a slower suite. Set ``OPENENDED_JAX_CACHE=DIR`` to turn it on for local reruns.
"""

import os

import jax

_CACHE = os.environ.get("OPENENDED_JAX_CACHE")
if _CACHE:
    jax.config.update("jax_compilation_cache_dir", _CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
