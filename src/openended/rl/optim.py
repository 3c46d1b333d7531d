"""Every optimizer in the project, built by :func:`build_optimizer`.

:func:`build_optimizer` returns gradient clipping (if asked) followed by adam, adamw, rmsprop or
sgd, with the hyperparameters either fixed or in the optimizer state
(``optax.inject_hyperparams``), where annealing and population schedulers set them as arrays
inside jit without recompiling. Given several names it switches between them:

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

OPTIMIZER_NAMES = ("adam", "adamw", "rmsprop", "sgd")


def build_optimizer(
    lr: float,
    name: str | Sequence[str] = "adam",
    *,
    max_grad_norm: float | None = None,
    eps: float = 1e-8,
    momentum: float = 0.9,
    weight_decay: float = 0.0,
    decay_mask: Any = None,
    lr_in_state: bool = False,
) -> optax.GradientTransformation:
    """``clip_by_global_norm(max_grad_norm)`` (if given), then the optimizer ``name``.

    ``eps`` is adam's, adamw's and rmsprop's; ``momentum`` sgd's (heavy ball);
    ``weight_decay`` and ``decay_mask`` adamw's. With ``lr_in_state`` the learning rate and
    those hyperparameters live in the optimizer state. A sequence of names gives
    :func:`switchable` over them, always with the hyperparameters in the state (a population
    sets them per agent with :func:`set_hyperparam`). With clipping the state is
    ``(clip_state, optimizer_state)``, the layout :func:`openended.rl.ppo.set_learning_rate`
    and the population trainers index into.
    """
    names = (name,) if isinstance(name, str) else tuple(name)
    unknown = [n for n in names if n not in OPTIMIZER_NAMES]
    if unknown:
        raise ValueError(f"unknown optimizers {unknown}; expected some of {list(OPTIMIZER_NAMES)}")

    def one(n: str, in_state: bool) -> optax.GradientTransformation:
        static: tuple[str, ...] = ()
        if n in ("adam", "rmsprop"):
            make, kw = getattr(optax, n), {"eps": eps}
        elif n == "adamw":
            make, kw = optax.adamw, {"eps": eps, "weight_decay": weight_decay, "mask": decay_mask}
            static = ("mask",)  # inject_hyperparams would take a callable mask for a schedule
        else:
            make, kw = optax.sgd, {"momentum": momentum}
        if in_state:
            make = optax.inject_hyperparams(make, static_args=static)
        return make(learning_rate=lr, **kw)

    if isinstance(name, str):
        tx = one(name, lr_in_state)
    else:
        tx = switchable([one(n, True) for n in names])
    if max_grad_norm is None:
        return tx
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), tx)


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
