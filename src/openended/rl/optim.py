"""An optimizer whose choice is an array: switch between optax optimizers inside jit.

``switchable([adam, rmsprop, sgd])`` keeps the state of every candidate and an integer index in
its own state; ``update`` runs the indexed one through ``lax.switch`` and leaves the others'
states untouched. A population scheduler can thus treat "which optimizer" as a categorical
hyperparameter of a vmapped agent (under ``vmap`` the switch evaluates every branch and
selects, which is cheap next to the rollout for the small networks where it matters).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax


class SwitchableState(NamedTuple):
    index: jax.Array  # int32 scalar: the optimizer in use
    inner: tuple[Any, ...]  # one state per candidate


def switchable(txs: Sequence[optax.GradientTransformation]) -> optax.GradientTransformation:
    txs = tuple(txs)
    if not txs:
        raise ValueError("switchable() needs at least one optimizer")

    def init(params: Any) -> SwitchableState:
        return SwitchableState(jnp.zeros((), jnp.int32), tuple(t.init(params) for t in txs))

    def update(updates: Any, state: SwitchableState, params: Any = None):
        def branch(i: int):
            def run(operand):
                upd, inner = operand
                new_upd, new_i = txs[i].update(upd, inner[i], params)
                return new_upd, inner[:i] + (new_i,) + inner[i + 1 :]

            return run

        index = jnp.clip(state.index, 0, len(txs) - 1)
        new_upd, inner = jax.lax.switch(
            index, [branch(i) for i in range(len(txs))], (updates, state.inner)
        )
        return new_upd, SwitchableState(state.index, inner)

    return optax.GradientTransformation(init, update)


def set_index(state: SwitchableState, index: jax.Array) -> SwitchableState:
    return state._replace(index=jnp.asarray(index, jnp.int32))


def set_hyperparam(state: SwitchableState, name: str, value: jax.Array) -> SwitchableState:
    """Set ``name`` in every candidate built with ``optax.inject_hyperparams``."""

    def visit(s: Any) -> Any:
        if hasattr(s, "hyperparams") and hasattr(s, "inner_state"):  # inject_hyperparams
            if name in s.hyperparams:
                hp = dict(s.hyperparams)
                hp[name] = jnp.asarray(value, jnp.asarray(hp[name]).dtype)
                return s._replace(hyperparams=hp)
            return s
        if isinstance(s, tuple) and not hasattr(s, "_fields"):
            return tuple(visit(x) for x in s)
        if isinstance(s, tuple):  # other NamedTuple states, e.g. from optax.chain
            return type(s)(*(visit(x) for x in s))
        return s

    return state._replace(inner=tuple(visit(s) for s in state.inner))
