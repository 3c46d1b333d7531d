"""Test configuration: a persistent JAX compilation cache keeps the suite fast on 2 cores."""

import os

import jax

_CACHE = os.environ.get(
    "OPENENDED_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "openended-jax")
)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
