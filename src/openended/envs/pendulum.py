"""Pendulum swing-up with explicit physical parameters, as a functional JAX environment.

The dynamics are gymnasium's Pendulum-v1 (a uniform rod of mass ``m`` and length ``l`` on a
frictionless pivot, ``theta = 0`` upright) plus viscous damping ``b`` at the pivot:

    theta_ddot = 3 g / (2 l) sin(theta) + 3 / (m l^2) (u - b theta_dot)

integrated with semi-implicit Euler at ``dt``. Mass, length and damping are traced parameters,
so one compiled rollout serves every setting (for example a whole mass x damping grid under
``vmap``). Actions are normalised to ``[-1, 1]`` and scaled by ``max_torque``; the observation
is ``(cos theta, sin theta, theta_dot)``; the reward is gymnasium's
``-(angle^2 + 0.1 theta_dot^2 + 0.001 torque^2)``. Episodes time out after ``max_steps``.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class PendulumParams:
    mass: jax.Array | float = 1.0
    length: jax.Array | float = 1.0
    damping: jax.Array | float = 0.05
    """Viscous pivot friction (N m s); non-zero so that a damping scale means something."""
    gravity: jax.Array | float = 10.0
    max_speed: float = struct.field(pytree_node=False, default=8.0)
    max_torque: float = struct.field(pytree_node=False, default=2.0)
    dt: float = struct.field(pytree_node=False, default=0.05)
    max_steps: int = struct.field(pytree_node=False, default=200)


@struct.dataclass
class PendulumState:
    theta: jax.Array
    theta_dot: jax.Array
    time: jax.Array


def make_params(**kw: Any) -> PendulumParams:
    """Validated parameters (Python numbers); raises ``ValueError`` naming any bad value."""
    params = PendulumParams(**kw)
    rules = {
        "mass": (lambda v: v > 0, "> 0"),
        "length": (lambda v: v > 0, "> 0"),
        "damping": (lambda v: v >= 0, ">= 0"),
        "gravity": (lambda v: v >= 0, ">= 0"),
        "max_speed": (lambda v: v > 0, "> 0"),
        "max_torque": (lambda v: v > 0, "> 0"),
        "dt": (lambda v: v > 0, "> 0"),
        "max_steps": (lambda v: v >= 1, ">= 1"),
    }
    for name, (ok, allowed) in rules.items():
        v = getattr(params, name)
        try:
            fv = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"pendulum {name}={v!r} is not a number") from None
        if not math.isfinite(fv) or not ok(fv):
            raise ValueError(f"pendulum {name}={v!r} is invalid: must be finite and {allowed}")
    return params


def scaled_params(base: PendulumParams, mass_scale: float, damping_scale: float) -> PendulumParams:
    """The thesis' dynamics shift: multiply mass and damping by the given factors."""
    if not (mass_scale > 0 and damping_scale >= 0):
        raise ValueError(
            f"mass_scale={mass_scale!r} must be > 0 and damping_scale={damping_scale!r} >= 0"
        )
    return base.replace(mass=base.mass * mass_scale, damping=base.damping * damping_scale)


def _angle_normalize(x: jax.Array) -> jax.Array:
    return ((x + jnp.pi) % (2 * jnp.pi)) - jnp.pi


class Pendulum:
    """Stateless; ``reset`` and ``step`` are jittable and vmappable (gymnax-style)."""

    obs_dim: int = 3
    act_dim: int = 1

    # Every instance is the same environment (all of it is in ``params``), so equal ones: jitted
    # evaluations that take the environment as a static argument compile once for all of them,
    # not once per run that builds its own.
    def __eq__(self, other: object) -> bool:
        return type(other) is type(self)

    def __hash__(self) -> int:
        return hash(type(self))

    def default_params(self, **overrides: Any) -> PendulumParams:
        return make_params(**overrides)

    def reset(self, key: jax.Array, params: PendulumParams) -> tuple[jax.Array, PendulumState]:
        del params
        k1, k2 = jax.random.split(key)
        state = PendulumState(
            theta=jax.random.uniform(k1, (), minval=-jnp.pi, maxval=jnp.pi),
            theta_dot=jax.random.uniform(k2, (), minval=-1.0, maxval=1.0),
            time=jnp.zeros((), jnp.int32),
        )
        return self.get_obs(state), state

    def step(
        self, key: jax.Array, state: PendulumState, action: jax.Array, params: PendulumParams
    ) -> tuple[jax.Array, PendulumState, jax.Array, jax.Array, dict]:
        del key
        u = jnp.clip(jnp.reshape(action, ()), -1.0, 1.0) * params.max_torque
        th, thdot = state.theta, state.theta_dot
        cost = _angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2
        m, ln, g, b = params.mass, params.length, params.gravity, params.damping
        acc = 3 * g / (2 * ln) * jnp.sin(th) + 3.0 / (m * ln**2) * (u - b * thdot)
        new_thdot = jnp.clip(thdot + acc * params.dt, -params.max_speed, params.max_speed)
        new_th = th + new_thdot * params.dt
        time = state.time + 1
        state = PendulumState(theta=new_th, theta_dot=new_thdot, time=time)
        done = time >= params.max_steps
        # Time-outs are not terminal: value bootstrapping should continue through them.
        return self.get_obs(state), state, -cost, done, {"terminal": jnp.zeros((), bool)}

    def get_obs(self, state: PendulumState) -> jax.Array:
        return jnp.stack([jnp.cos(state.theta), jnp.sin(state.theta), state.theta_dot]).astype(
            jnp.float32
        )


def pendulum_termination(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
    """Pendulum never terminates (only times out)."""
    del action, next_obs
    return jnp.zeros(obs.shape[0], bool)
