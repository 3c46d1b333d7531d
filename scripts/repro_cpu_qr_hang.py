"""Minimal reproducer of an XLA CPU hang seen with jax 0.10.2 (jaxlib 0.10.2, 2-core x86 Linux).

A jitted, vmapped function holding four independent QR decompositions sometimes never
finishes: the main thread waits in ``block_until_ready`` and every XLA worker is idle. Here it
hung in 4 of 4 runs, usually within the first few calls. It does not hang without ``vmap``, with
one or two QRs, or with ``XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false``
(that flag costs 10-20% on our PPO loop, so the package does not set it). A flax network with
orthogonal initialisers has exactly this shape when its ``init`` is vmapped, which is why
``openended.autorl.population`` initialises agents with ``lax.map`` instead.

    python scripts/repro_cpu_qr_hang.py      # prints OK, or a traceback after 30 s of waiting
"""

import faulthandler

import jax
import jax.numpy as jnp

faulthandler.dump_traceback_later(30, exit=True)


def four_qrs(key: jax.Array) -> list[jax.Array]:
    return [jnp.linalg.qr(jax.random.normal(k, (64, 64)))[0] for k in jax.random.split(key, 4)]


f = jax.jit(jax.vmap(four_qrs))
for i in range(300):
    jax.block_until_ready(f(jax.random.split(jax.random.key(i), 4)))
print("OK")
