"""A gymnax view of a jittable domain: gymnax's ``Environment`` interface over its levels.

Our environments are *underspecified*: ``reset_to_level(key, level, params)`` plays a given
level. gymnax's wrappers (``LogWrapper``, ``FlattenObservationWrapper``, ...) and a
purejaxrl-style training loop expect ``reset(key, params)``, ``step`` with auto-reset,
``action_space``, ``observation_space`` and ``default_params``. :class:`GymnaxView` supplies them
for any :class:`~openended.ued.domain.Domain` (maze, lava, MiniGrid, or a user's)::

    from gymnax.wrappers.purerl import LogWrapper
    from openended.envs.gymnax_view import gymnax_view

    env = LogWrapper(gymnax_view("maze"))
    obs, state = env.reset(key, env.default_params)

Keys, exactly (so an episode of the view can be replayed with ``reset_to_level`` + ``step``):
``reset(key)`` splits ``key`` into ``(k_level, k_reset)``, draws the level as
``domain.sample(k_level, 1)[0]`` and returns ``env.reset_to_level(k_reset, level, params)``;
``step(key, ...)`` is gymnax's: it splits ``key`` into ``(k_step, k_next)``, steps with
``env.step(k_step, ...)`` and, where the step ends the episode, returns ``reset(k_next)``'s
observation and state instead (a fresh level from the generator).

With ``flat=True`` (the default) the observation is one ``float32`` vector, every leaf of the
environment's observation raveled and concatenated in pytree order, so array-only code
(``FlattenObservationWrapper``, an MLP policy) runs unchanged; ``flat=False`` keeps the
environment's own observation (a pytree) with a ``spaces.Dict`` observation space.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
from gymnax.environments import environment, spaces


def _flatten(obs: Any) -> jax.Array:
    return jnp.concatenate([jnp.ravel(x).astype(jnp.float32) for x in jax.tree.leaves(obs)])


def _box(shape: tuple[int, ...], dtype: Any) -> spaces.Box:
    if jnp.issubdtype(dtype, jnp.bool_):
        return spaces.Box(0, 1, shape, dtype)
    if jnp.issubdtype(dtype, jnp.integer):
        info = jnp.iinfo(dtype)
        return spaces.Box(int(info.min), int(info.max), shape, dtype)
    return spaces.Box(-jnp.inf, jnp.inf, shape, dtype)


class GymnaxView(environment.Environment):
    """gymnax's ``Environment`` over a jittable domain; see the module docstring for the keys.

    ``params`` are the domain's environment parameters (``domain.env_params``, also
    ``default_params``). The state is the environment's own state, so ``reset_to_level`` and
    ``step`` of ``domain.env`` can continue any episode the view started.
    """

    def __init__(self, domain: Any, flat: bool = True):
        if getattr(domain, "host_side", False):
            raise ValueError(
                f"domain {getattr(domain, 'name', domain)!r} is host-side (a Python simulator): "
                "allowed a jittable Domain"
            )
        for member in ("env", "sample", "num_actions"):
            if getattr(domain, member, None) is None:
                raise ValueError(f"domain {domain!r} has no {member!r}: allowed a Domain")
        if not isinstance(flat, bool):
            raise ValueError(f"flat={flat!r} is invalid: allowed True | False")
        self.domain = domain
        self.flat = flat

    # -- gymnax's interface -----------------------------------------------------------------

    @property
    def default_params(self) -> Any:
        return self.domain.env_params

    @property
    def name(self) -> str:
        return f"{self.domain.name}-gymnax"

    @property
    def num_actions(self) -> int:
        return int(self.domain.num_actions)

    def sample_level(self, key: jax.Array) -> Any:
        """One level of the domain's generator (what ``reset`` plays)."""
        return jax.tree.map(lambda x: x[0], self.domain.sample(key, 1))

    def reset_env(self, key: jax.Array, params: Any) -> tuple[Any, Any]:
        k_level, k_reset = jax.random.split(key)
        obs, state = self.domain.env.reset_to_level(k_reset, self.sample_level(k_level), params)
        return self._obs(obs), state

    def step_env(
        self, key: jax.Array, state: Any, action: Any, params: Any
    ) -> tuple[Any, Any, jax.Array, jax.Array, dict]:
        obs, state, reward, done, info = self.domain.env.step(key, state, action, params)
        return self._obs(obs), state, reward, done, info

    def step(
        self, key: jax.Array, state: Any, action: Any, params: Any = None
    ) -> tuple[Any, Any, jax.Array, jax.Array, dict]:
        """gymnax's auto-resetting step, written over pytrees (gymnax's own selects the
        observation as one array, which a structured observation is not)."""
        return _step(self, key, state, action, self.default_params if params is None else params)

    def reset(self, key: jax.Array, params: Any = None) -> tuple[Any, Any]:
        return _reset(self, key, self.default_params if params is None else params)

    def action_space(self, params: Any = None) -> spaces.Discrete:
        return spaces.Discrete(self.num_actions)

    def observation_space(self, params: Any = None) -> spaces.Space:
        params = self.default_params if params is None else params
        shapes = jax.eval_shape(lambda k: self.reset_env(k, params)[0], jax.random.PRNGKey(0))
        if self.flat:
            return spaces.Box(-jnp.inf, jnp.inf, shapes.shape, jnp.float32)
        if hasattr(shapes, "__dataclass_fields__"):
            fields = {k: getattr(shapes, k) for k in shapes.__dataclass_fields__}
            return spaces.Dict({k: _box(s.shape, s.dtype) for k, s in fields.items()})
        return _box(shapes.shape, shapes.dtype)

    def is_terminal(self, state: Any, params: Any) -> jax.Array:
        return jnp.asarray(state.done)

    def _obs(self, obs: Any) -> Any:
        return _flatten(obs) if self.flat else obs


def _select(done: jax.Array, a: Any, b: Any) -> Any:
    return jax.tree.map(lambda x, y: jax.lax.select(done, x, y), a, b)


@partial(jax.jit, static_argnums=0)
def _reset(view: GymnaxView, key: jax.Array, params: Any) -> tuple[Any, Any]:
    return view.reset_env(key, params)


@partial(jax.jit, static_argnums=0)
def _step(
    view: GymnaxView, key: jax.Array, state: Any, action: Any, params: Any
) -> tuple[Any, Any, jax.Array, jax.Array, dict]:
    k_step, k_next = jax.random.split(key)
    obs_st, state_st, reward, done, info = view.step_env(k_step, state, action, params)
    obs_re, state_re = view.reset_env(k_next, params)
    done = jnp.asarray(done)
    return _select(done, obs_re, obs_st), _select(done, state_re, state_st), reward, done, info


def gymnax_view(domain: Any, flat: bool = True, cfg: Any = None) -> GymnaxView:
    """The gymnax view of ``domain``: a :class:`~openended.ued.domain.Domain` instance, or the
    name of a registered jittable domain, built for ``cfg`` (a
    :class:`~openended.ued.config.TrainConfig`, whose ``env`` is replaced by the name; default:
    ``TrainConfig()``'s settings, e.g. a 13x13 maze of 250 steps)."""
    if isinstance(domain, str):
        import dataclasses

        from openended.ued.config import TrainConfig
        from openended.ued.domain import make_domain

        base = TrainConfig() if cfg is None else cfg
        if not isinstance(base, TrainConfig):
            raise ValueError(f"cfg={cfg!r} is invalid: allowed None or a TrainConfig")
        domain = make_domain(dataclasses.replace(base, env=domain))
    elif cfg is not None:
        raise ValueError("cfg is only for a domain given by name (an instance has its own)")
    return GymnaxView(domain, flat=flat)
