"""A JaxUED user's environment under our curricula: :func:`jaxued_domain`.

JaxUED's environments subclass its ``UnderspecifiedEnv``: ``reset_to_level(rng, level, params)``
and ``step(rng, state, action, params)`` (no auto-reset; both call the subclass's
``reset_env_to_level`` and ``step_env``), ``action_space(params).n`` actions and
``default_params``; a level generator ``sample_level(rng) -> level`` draws one level, and a
mutator ``mutate_level(rng, level, num_edits) -> level`` edits one. :func:`jaxued_domain` turns
the three into a :class:`~openended.ued.domain.Domain`, so DR, PLR, Robust PLR and ACCEL train
on it unchanged::

    from openended.ued.jaxued_adapter import jaxued_domain

    domain = jaxued_domain(env, sample_level, mutate_level, encoder="maze")
    UEDTrainer(TrainConfig(algo="accel", env=domain.name), domain=domain)

The adapter only calls that interface (it does not import ``jaxued``), so any class written to
it works. Our trainer reads ``info["solved"]``; JaxUED's environments return an empty ``info``,
so by default an episode counts as solved when it ends with a positive reward (pass
``solved`` to say otherwise).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp

from openended.ued.domain import Domain, HeldOutSuite

ENCODERS = ("maze", "grid", "flat")


def _default_solved(reward: jax.Array, done: jax.Array, info: Mapping) -> jax.Array:
    return jnp.asarray(done) & (jnp.asarray(reward) > 0)


class JaxUEDEnv:
    """A JaxUED ``UnderspecifiedEnv`` with our step contract: ``info["solved"]`` (a bool) is
    always present. Observations, states and params are the wrapped environment's own."""

    def __init__(self, env: Any, solved: Callable[..., jax.Array] = _default_solved):
        self.env, self.solved = env, solved
        self.num_actions = int(env.action_space(env.default_params).n)

    def reset_to_level(self, key: jax.Array, level: Any, params: Any) -> tuple[Any, Any]:
        return self.env.reset_to_level(key, level, params)

    def step(
        self, key: jax.Array, state: Any, action: jax.Array, params: Any
    ) -> tuple[Any, Any, jax.Array, jax.Array, dict]:
        obs, state, reward, done, info = self.env.step(key, state, action, params)
        info = dict(info)
        if "solved" not in info:
            info["solved"] = self.solved(reward, done, info)
        return obs, state, jnp.asarray(reward, jnp.float32), jnp.asarray(done, bool), info


class JaxUEDDomain(Domain):
    """The :class:`~openended.ued.domain.Domain` :func:`jaxued_domain` builds."""

    generators = ("dr",)

    def __init__(
        self,
        env: JaxUEDEnv,
        env_params: Any,
        sample_level: Callable[[jax.Array], Any],
        mutate_level: Callable[[jax.Array, Any, int], Any] | None,
        name: str,
        encoder: str,
        heldout: HeldOutSuite | None,
    ):
        super().__init__(None)
        self.env, self.env_params = env, env_params
        self.num_actions = env.num_actions
        self.name, self.encoder, self.heldout = name, encoder, heldout
        self.sample_level, self.mutate_level = sample_level, mutate_level

    def sample(self, key: jax.Array, n: int) -> Any:
        return jax.vmap(self.sample_level)(jax.random.split(key, n))

    def mutate(self, key: jax.Array, levels: Any, num_edits: int) -> Any:
        if self.mutate_level is None:
            return Domain.mutate(self, key, levels, num_edits)
        n = jax.tree.leaves(levels)[0].shape[0]
        keys = jax.random.split(key, n)
        return jax.vmap(lambda k, lv: self.mutate_level(k, lv, num_edits))(keys, levels)

    def provides(self, member: str) -> bool:  # type: ignore[override]  # per instance
        if member == "mutate":
            return self.mutate_level is not None
        return super().provides(member)

    def empty_levels(self, n: int) -> Any:
        # A placeholder batch of real levels: a JaxUED environment need not accept all zeros.
        return self.sample(jax.random.PRNGKey(0), n)


def jaxued_domain(
    env: Any,
    sample_level: Callable[[jax.Array], Any],
    mutate_level: Callable[[jax.Array, Any, int], Any] | None = None,
    *,
    name: str = "jaxued",
    env_params: Any = None,
    encoder: str = "flat",
    solved: Callable[..., jax.Array] | None = None,
    heldout: HeldOutSuite | None = None,
) -> JaxUEDDomain:
    """A :class:`~openended.ued.domain.Domain` over a JaxUED-interface environment.

    ``env`` has ``reset_to_level``, ``step``, ``action_space`` and ``default_params`` (used
    when ``env_params`` is None); ``sample_level(rng)`` draws one level (DR) and
    ``mutate_level(rng, level, num_edits)`` (optional: without it, no ACCEL with the random
    editor) edits one. ``encoder`` is the student's observation encoder: ``"maze"`` for an
    ``image`` + ``agent_dir`` observation (JaxUED's maze), ``"grid"`` for ``image`` + ``aux``,
    ``"flat"`` for a vector. ``solved(reward, done, info)`` says which steps solve the level
    (default: the episode ends with a positive reward). ``heldout`` is an optional zero-shot
    suite. Pass the result to ``UEDTrainer(cfg, domain=...)`` or ``register_domain``.
    """
    for method in ("reset_to_level", "step", "action_space"):
        if not callable(getattr(env, method, None)):
            raise ValueError(
                f"env={env!r} has no {method}(): allowed a JaxUED UnderspecifiedEnv "
                "(reset_to_level, step, action_space)"
            )
    if not callable(sample_level):
        raise ValueError(f"sample_level={sample_level!r} is invalid: allowed a callable(rng)")
    if mutate_level is not None and not callable(mutate_level):
        raise ValueError(
            f"mutate_level={mutate_level!r} is invalid: allowed None or a callable"
            "(rng, level, num_edits)"
        )
    if encoder not in ENCODERS:
        raise ValueError(f"encoder={encoder!r} is invalid: allowed {' | '.join(ENCODERS)}")
    if not isinstance(name, str) or not name:
        raise ValueError(f"name={name!r} is invalid: allowed a non-empty string")
    params = env.default_params if env_params is None else env_params
    wrapped = JaxUEDEnv(env, solved or _default_solved)
    return JaxUEDDomain(wrapped, params, sample_level, mutate_level, name, encoder, heldout)
