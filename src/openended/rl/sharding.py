"""Data parallelism over local devices: the environment batch is split across them.

With several devices (GPUs, or CPU devices forced by
``--xla_force_host_platform_device_count``), :func:`shard_envs` constrains a batch of levels to
be split along its first axis over a one-axis mesh. Everything computed from the levels inside
the same ``jit`` (resets, rollouts, advantages, the loss) follows that layout, and XLA's
partitioner inserts the all-reduce that sums the gradient over devices; parameters and the
level buffer stay replicated. With one device, or a batch the devices do not divide, the
constraint is skipped and the program is the single-device one.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


@cache
def env_mesh() -> Mesh | None:
    """A one-axis mesh ("envs") over the local devices, or None with a single device."""
    devices = jax.local_devices()
    if len(devices) < 2:
        return None
    return Mesh(np.asarray(devices), ("envs",))


def shard_envs(tree: Any) -> Any:
    """``tree``'s arrays split along axis 0 across :func:`env_mesh` (inside ``jit``)."""
    mesh = env_mesh()
    if mesh is None:
        return tree
    n = mesh.devices.size

    def constrain(x: jax.Array) -> jax.Array:
        if x.ndim == 0 or x.shape[0] % n:
            return x
        return jax.lax.with_sharding_constraint(x, NamedSharding(mesh, PartitionSpec("envs")))

    return jax.tree.map(constrain, tree)
