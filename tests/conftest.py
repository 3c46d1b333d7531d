"""Test configuration: a persistent JAX compilation cache keeps the suite fast on 2 cores.

JAX writes a cache entry in place, so a run killed while writing one, or two suites run at once,
can leave a truncated entry that a later run crashes on. Run one suite at a time; if a run dies
inside ``jax/_src/compilation_cache.py``, delete the cache folder below. ``make test`` runs each
third of the suite on two pytest-xdist workers; each worker gets its own folder, so the two never
write one entry at once.
"""

import os

import jax

_CACHE = os.environ.get(
    "OPENENDED_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "openended-jax")
)
_WORKER = os.environ.get("PYTEST_XDIST_WORKER")  # "gw0", "gw1" under xdist, else unset
if _WORKER:
    _CACHE = os.path.join(_CACHE, _WORKER)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
