"""The in-JAX population runner: B agents train together under ``vmap``, and every ``t_ready``
training steps a scheduler exploits (copies weights *and* optimizer state, and everything
else an agent carries, except its PRNG key) and explores (sets new hyperparameters).

One jitted function trains all B agents for an interval; the scheduler's decision is a small
host-side step between intervals (the GP fit and UCB maximisation are jitted themselves), and
the copy is one jitted gather. Hyperparameters are arrays all the way down, so changing them,
categorical ones included, never recompiles.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from openended import runs
from openended.autorl import bandits as bd
from openended.autorl import gp
from openended.autorl.schedulers import Decision, Scheduler, SchedulerState


class Trainer(Protocol):
    hparam_names: tuple[str, ...]

    def init(self, key: jax.Array, hparams: dict[str, Any]) -> Any: ...

    def train(self, state: Any, hparams: dict[str, Any], n_steps: int) -> tuple[Any, dict]: ...


def _to_jax(hp: dict[str, np.ndarray]) -> dict[str, jax.Array]:
    # Fixed dtypes: a float64 or weakly typed array here would compile a second interval.
    def cast(v: Any) -> jax.Array:
        v = np.asarray(v)
        return jnp.asarray(v, jnp.int32 if np.issubdtype(v.dtype, np.integer) else jnp.float32)

    return {k: cast(v) for k, v in hp.items()}


def _init_each(init: Callable) -> Callable:
    """``init`` over a batch of keys and hyperparameters, one agent at a time."""

    def batched(keys: jax.Array, hparams: dict[str, jax.Array]) -> Any:
        return jax.lax.map(lambda a: init(*a), (keys, hparams))

    return batched


def exploit(states: Any, parents: jax.Array) -> Any:
    """Agent b takes agent ``parents[b]``'s whole state, but keeps its own PRNG key."""
    copied = jax.tree.map(lambda a: a[parents], states)
    return copied.replace(key=states.key)


def reset_agents(states: Any, fresh: Any, reset: jax.Array) -> Any:
    """Replace the agents where ``reset`` with freshly initialised ones (ASHA restarts)."""

    def pick(a: jax.Array, b: jax.Array) -> jax.Array:
        return jnp.where(reset.reshape((-1,) + (1,) * (a.ndim - 1)), b, a)

    return jax.tree.map(pick, states, fresh)


@dataclass
class RoundRecord:
    round: int
    scores: list[float]
    hparams: dict[str, list[Any]]  # used during the round
    parents: list[int]
    explored: list[bool]
    reset: list[bool]
    metrics: dict[str, list[float]]
    seconds: float


@dataclass
class PopulationResult:
    states: Any
    scheduler_state: SchedulerState
    history: list[RoundRecord]

    @property
    def best_agent(self) -> int:
        s = np.asarray(self.history[-1].scores, np.float64)
        return int(np.argmax(np.where(np.isfinite(s), s, -np.inf)))


class PopulationRunner:
    """Holds the trainer, the scheduler and the jitted interval; state is passed in and out."""

    def __init__(self, trainer: Trainer, scheduler: Scheduler, t_ready: int):
        if t_ready < 1:
            raise ValueError(f"t_ready={t_ready} must be >= 1")
        unknown = sorted(set(scheduler.space.names) - set(trainer.hparam_names))
        if unknown:
            raise ValueError(
                f"search space names {unknown} are not hyperparameters of this trainer, which "
                f"tunes {list(trainer.hparam_names)}"
            )
        self.trainer, self.scheduler, self.t_ready = trainer, scheduler, t_ready
        self.population = scheduler.cfg.population
        # Agents are initialised one after another (lax.map), not under vmap: a vmapped network
        # init puts several batched QR decompositions (the orthogonal initialisers) into one
        # program, and XLA's CPU runtime (jax 0.10.2) then sometimes never finishes it (the
        # main thread waits forever, every worker idle; scripts/repro_cpu_qr_hang.py). Init runs
        # once per run and per ASHA restart, so its speed does not matter.
        self._init = jax.jit(_init_each(trainer.init))
        self._train = jax.jit(jax.vmap(lambda s, h: trainer.train(s, h, t_ready)), donate_argnums=0)
        self._exploit = jax.jit(exploit)
        self._reset = jax.jit(reset_agents)

    def init(self, key: jax.Array, hparams: dict[str, Any] | None = None):
        k_agents, k_sched = jax.random.split(key)
        sched_state, hp = self.scheduler.init(k_sched, hparams)
        states = self._init(jax.random.split(k_agents, self.population), _to_jax(hp))
        return states, sched_state

    def round(
        self, states: Any, sched_state: SchedulerState, key: jax.Array, index: int
    ) -> tuple[Any, SchedulerState, RoundRecord]:
        """Train one interval, then exploit and explore."""
        hp_used = sched_state.hparams
        t0 = time.perf_counter()
        states, metrics = self._train(states, _to_jax(hp_used))
        metrics = jax.tree.map(np.asarray, jax.block_until_ready(metrics))
        seconds = time.perf_counter() - t0
        scores = np.asarray(metrics["score"], np.float64)
        bad = ~np.all(
            np.isfinite(np.stack([np.asarray(v, np.float64) for v in metrics.values()])), 0
        )
        scores = np.where(bad, np.nan, scores)  # a diverged agent ranks last and gets replaced
        if np.all(bad):
            raise FloatingPointError(
                f"round {index}: every agent's metrics contain NaN/inf "
                f"({[k for k, v in metrics.items() if not np.all(np.isfinite(v))]})"
            )
        k_sched, k_reset = jax.random.split(key)
        sched_state, dec = self.scheduler.step(sched_state, k_sched, scores)
        states = self._apply(states, dec, k_reset)
        space = self.scheduler.space
        rec = RoundRecord(
            round=index,
            scores=[float(s) for s in scores],
            hparams={
                p.name: [space.describe(hp_used, b)[p.name] for b in range(self.population)]
                for p in space.params
            },
            parents=dec.parents.tolist(),
            explored=dec.explored.tolist(),
            reset=dec.reset.tolist(),
            metrics={k: np.asarray(v, np.float64).tolist() for k, v in metrics.items()},
            seconds=seconds,
        )
        return states, sched_state, rec

    def _apply(self, states: Any, dec: Decision, key: jax.Array) -> Any:
        if np.any(dec.parents != np.arange(self.population)):
            states = self._exploit(states, jnp.asarray(dec.parents))
        if dec.reset.any():
            fresh = self._init(jax.random.split(key, self.population), _to_jax(dec.hparams))
            states = self._reset(states, fresh, jnp.asarray(dec.reset))
        return states

    def run(
        self,
        key: jax.Array,
        num_rounds: int,
        hparams: dict[str, Any] | None = None,
        callback: Callable[[RoundRecord], None] | None = None,
    ) -> PopulationResult:
        k_init, k_loop = jax.random.split(key)
        states, sched_state = self.init(k_init, hparams)
        history = []
        for r in range(num_rounds):
            states, sched_state, rec = self.round(
                states, sched_state, jax.random.fold_in(k_loop, r), r
            )
            history.append(rec)
            if callback is not None:
                callback(rec)
        return PopulationResult(states, sched_state, history)


# -- checkpoints of a population run ---------------------------------------------------------


def population_to_host(states: Any, sched_state: SchedulerState, next_round: int) -> dict:
    """Agents (their leaves) and the scheduler state as host data for a checkpoint."""
    # Only the leaves: the structure (with functions such as apply_fn) comes from the template.
    host = [a if runs.is_prng_key(a) else np.asarray(a) for a in jax.tree.leaves(states)]
    return {"states": host, "scheduler": sched_state, "next_round": next_round}


# The classes a population checkpoint may contain; nothing else is rebuilt on load.
CHECKPOINT_TYPES = (SchedulerState, bd.Exp3State, gp.KernelParams)


def population_from_host(blob: dict, template: Any) -> tuple[Any, SchedulerState, int]:
    """Restore into ``template`` (agents built from the same config); mismatches are errors."""
    leaves_t, treedef = jax.tree.flatten(template)
    leaves = blob["states"]
    if len(leaves) != len(leaves_t):
        raise runs.RunDirError("the population checkpoint does not match this run's configuration")
    out = []
    for a, t in zip(leaves, leaves_t):
        a = a if runs.is_prng_key(a) else jax.device_put(a)  # no compiled program per leaf
        if a.shape != t.shape or a.dtype != t.dtype:
            raise runs.RunDirError(
                "the population checkpoint does not match this run's configuration "
                f"(array {a.shape} {a.dtype} vs {t.shape} {t.dtype})"
            )
        out.append(a)
    return jax.tree.unflatten(treedef, out), blob["scheduler"], int(blob["next_round"])


def rounds_for(total_steps: int, t_ready: int) -> int:
    return max(1, math.ceil(total_steps / t_ready))
