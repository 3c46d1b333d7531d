"""Parts shared by the UED trainers whose environments run on the host (BipedalWalker,
CarRacing): their run-driver job and the host copy of their jitted state.

Such a trainer holds its student and level buffer as pytrees (``trainer.state``,
``trainer.buffer``) next to host-side streams, and checkpoints everything as host values (a
Box2D world cannot be saved, so rollouts restart their levels). One driver chunk is one rollout
and its PPO update.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from flax.training.train_state import TrainState

from openended import driver
from openended.checks import check_integers
from openended.rl.ppo import flat_batch, flat_ppo_update, make_optimizer
from openended.ued.buffer import PRIORITIZATIONS
from openended.ued.host_curator import check_curation


@dataclass(frozen=True)
class HostRunConfig:
    """The run settings every host-side domain has (:func:`check_host_config` checks them);
    each domain's config subclasses it, narrowing ``algo`` and ``env`` to its own and giving
    the defaults that differ to :func:`host_config`. The curriculum's settings are the ``ued``
    group (:class:`~openended.ued.host_curator.HostCurriculumConfig`)."""

    algo: str = "dr"
    env: str = ""
    """The host-side domain this run trains (``openended train --env``)."""
    total_steps: int = 1_000_000
    """The budget, in the domain's steps (the unit is named in the description above)."""
    seed: int = 0
    num_envs: int = 8
    num_steps: int = 256
    """Steps per environment per rollout (one PPO update per rollout)."""
    hidden: int = 64
    """Width of the student's hidden layers."""
    eval_episodes: int = 3
    """Zero-shot episodes per held-out level at the end of the run."""
    checkpoint_every: int = 10
    """PPO updates between checkpoints (one is also written at the end and on Ctrl-C)."""


def host_config(**defaults: Any) -> Callable[[type], type]:
    """The decorator of a domain's run config, a subclass of :class:`HostRunConfig`: the class
    body declares the domain's own fields (and narrows ``algo`` and ``env``), ``defaults`` the
    domain's values of :class:`HostRunConfig`'s fields, whose types, order and documentation stay
    in the base class (so the fields every host loop shares are declared once)."""
    inherited = {f.name: f.type for f in dataclasses.fields(HostRunConfig)}
    unknown = sorted(set(defaults) - set(inherited))
    if unknown:
        raise TypeError(f"{unknown} are not HostRunConfig fields: {sorted(inherited)}")

    def wrap(cls: type) -> type:
        own = dict(cls.__dict__.get("__annotations__", {}))
        clash = sorted(set(own) & set(defaults))
        if clash:
            raise TypeError(f"{cls.__name__} declares {clash} and gives them as defaults")
        # dataclass reads a class's own annotations: the re-declared fields keep their place
        cls.__annotations__ = {**own, **{name: inherited[name] for name in defaults}}
        for name, value in defaults.items():
            setattr(cls, name, value)
        return dataclass(frozen=True)(cls)

    return wrap


def check_host_config(
    cfg: Any, env: str, algos: tuple[str, ...], counts: tuple[tuple[str, Any], ...] = ()
) -> None:
    """A host loop's config: its ``env`` and ``algo``, the counts every host loop has plus
    ``counts`` (each an integer >= 1), the curriculum's probabilities, temperature,
    prioritisation and curation (``cfg.ued``), the PPO batch of one rollout (``num_envs x
    num_steps``, split into ``ppo.minibatches``), then ``cfg.ppo``; a ValueError names the first
    bad one."""
    if cfg.env != env:
        raise ValueError(f"env={cfg.env!r} is invalid: allowed {env}")
    if cfg.algo not in algos:
        raise ValueError(f"algo={cfg.algo!r} is invalid: allowed {' | '.join(algos)}")
    ued = cfg.ued
    shared = ("total_steps", "num_envs", "num_steps", "hidden", "eval_episodes", "checkpoint_every")
    check_integers(
        (
            *((name, getattr(cfg, name)) for name in shared),
            ("ued.buffer_size", ued.buffer_size),
            ("ued.num_edits", ued.num_edits),
            *counts,
        ),
        1,
    )
    if ued.prioritization not in PRIORITIZATIONS:
        raise ValueError(
            f"ued.prioritization={ued.prioritization!r} is invalid: allowed "
            f"{' | '.join(PRIORITIZATIONS)}"
        )
    for name in ("replay_prob", "min_fill", "staleness_coef"):
        if not 0.0 <= getattr(ued, name) <= 1.0:
            raise ValueError(f"ued.{name}={getattr(ued, name)!r} is invalid: allowed [0, 1]")
    if not ued.temperature > 0:
        raise ValueError(f"ued.temperature={ued.temperature!r} is invalid: allowed > 0")
    check_curation(ued, cfg.algo)
    if (cfg.num_envs * cfg.num_steps) % cfg.ppo.minibatches:
        raise ValueError(
            f"ppo.minibatches={cfg.ppo.minibatches} must divide num_envs x num_steps "
            f"= {cfg.num_envs * cfg.num_steps}"
        )
    cfg.ppo.validate()


@functools.cache
def _student_fns(net: Any, ppo: Any, act_fn: Any, loss_fn: Any) -> tuple[Any, Any, Any]:
    """The jitted policy (sampled, deterministic) and PPO update of a student, shared by every
    trainer of the same network and PPO settings (a resumed or repeated run compiles nothing)."""
    act = jax.jit(lambda p, o, k: act_fn(net.apply, p, o, k))
    act_det = jax.jit(lambda p, o, k: act_fn(net.apply, p, o, k, deterministic=True))
    update = jax.jit(lambda k, s, b: flat_ppo_update(k, s, b, ppo, loss_fn))
    return act, act_det, update


@functools.cache
def _student_init(net: Any, ppo: Any) -> Any:
    """``init(key, example_obs) -> TrainState``: one compiled program, not op-by-op compiles of
    the initialisers (the same bits), shared by every trainer of the same network and PPO
    settings. The step is an int32 array, not flax's Python 0: the update compiled for the
    weakly typed step of a fresh run compiled again for the strong one of a resumed run."""
    tx = make_optimizer(ppo)

    @jax.jit
    def init_state(k: jax.Array, example_obs: jax.Array) -> TrainState:
        ts = TrainState.create(apply_fn=net.apply, params=net.init(k, example_obs), tx=tx)
        return ts.replace(step=jnp.zeros((), jnp.int32))

    return init_state


class HostLearner:
    """The student side every host loop shares: the numpy and JAX random streams (seeded by
    ``cfg.seed``), a flat-batch PPO student with its jitted policy and update, the curator's
    buffer, the env-step and update counters, and their checkpoint. A loop calls
    :meth:`_init_student` first, then builds its curator (``self.curator``) and simulators."""

    curator: Any

    def _init_student(
        self, cfg: Any, net: Any, example_obs: jax.Array, act_fn: Any, loss_fn: Any
    ) -> None:
        self.rng = np.random.default_rng(cfg.seed)
        self.key = jax.random.PRNGKey(cfg.seed)
        self.net = net
        self.key, k = jax.random.split(self.key)
        self.state = _student_init(net, cfg.ppo)(k, example_obs)
        self._act, self._act_det, self._update = _student_fns(net, cfg.ppo, act_fn, loss_fn)
        self.env_steps = 0
        self.updates = 0

    @property
    def buffer(self) -> Any:
        return self.curator.buffer

    @buffer.setter
    def buffer(self, value: Any) -> None:
        self.curator.buffer = value

    def _next_key(self) -> jax.Array:
        self.key, k = jax.random.split(self.key)
        return k

    def _policy(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(action, log prob, value) of the current policy, sampled with a fresh key."""
        return jax.device_get(self._act(self.state.params, obs, self._next_key()))

    def act_deterministic(self, obs: np.ndarray) -> np.ndarray:
        """The current policy's deterministic action for one observation (the batch is tiled
        to ``num_envs`` so the compiled policy of training is reused)."""
        batch = np.repeat(np.asarray(obs)[None], self.cfg.num_envs, axis=0)
        action, _, _ = jax.device_get(
            self._act_det(self.state.params, batch, jax.random.PRNGKey(0))
        )
        return action[0]

    def _train(self, *rollout: Any) -> dict[str, float]:
        """One PPO update on a rollout's ``[T, N]`` (obs, action, log prob, value, advantage,
        target); returns its losses."""
        self.state, losses = self._update(self._next_key(), self.state, flat_batch(*rollout))
        return {k: float(v) for k, v in jax.device_get(losses).items()}

    def _base_state_dict(self) -> dict[str, Any]:
        return {
            "leaves": host_leaves((self.state, self.buffer)),
            "key": np.asarray(self.key),
            "rng": self.rng.bit_generator.state,
            "env_steps": self.env_steps,
            "updates": self.updates,
        }

    def _load_base_state(self, d: dict[str, Any], name: str) -> None:
        self.state, self.buffer = restore_leaves((self.state, self.buffer), d["leaves"], name)
        self.key = jnp.asarray(d["key"])
        self.rng.bit_generator.state = d["rng"]
        self.env_steps = int(d["env_steps"])
        self.updates = int(d["updates"])


def host_leaves(tree: Any) -> list[np.ndarray]:
    """The leaves of a pytree as host arrays (for a host-side checkpoint)."""
    return [np.asarray(x) for x in jax.device_get(jax.tree.leaves(tree))]


def restore_leaves(template: Any, leaves: list[Any], name: str) -> Any:
    """``template``'s pytree rebuilt from saved ``leaves`` with ``template``'s dtypes; a count or
    shape that differs (another network or buffer size) is a ValueError naming ``name``."""
    ours = jax.tree.leaves(template)
    if len(leaves) != len(ours) or any(np.shape(a) != np.shape(b) for a, b in zip(leaves, ours)):
        raise ValueError(f"checkpoint does not match this {name} config (network or buffer)")
    cast = [jnp.asarray(a, dtype=getattr(b, "dtype", None)) for a, b in zip(leaves, ours)]
    return jax.tree.unflatten(jax.tree.structure(template), cast)


def host_run_spec(env: str, unit: str) -> driver.RunSpec:
    """A host domain's run: ``openended train --env ENV``, budgeted in ``total_steps`` counted
    in ``unit``, scored by its evaluation's IQM, checkpointed every ``checkpoint_every``."""
    return driver.RunSpec(
        f"train --env {env}", "total_steps", unit, "aggregate.iqm.point", ("checkpoint_every",)
    )


class HostUEDJob(driver.Job):
    """The driver job of a host-environment UED trainer: progress in env steps counted by whole
    rollouts, a host-only checkpoint (``trainer.state_dict()``), and a clear error when a
    checkpoint belongs to another config. Subclasses give ``spec``, ``trainer_cls`` and
    ``advance`` / ``finish``."""

    trainer_cls: ClassVar[type]
    watch = ("loss/",)
    postfix_digits: ClassVar[tuple[int, int]] = (0, 1)
    """Decimals of the progress bar's steps per second and return."""
    score_name: ClassVar[str] = "solved rate"
    """What ``eval.json``'s aggregate is (the summary line names it)."""

    def __init__(self, cfg: Any):
        self.cfg = cfg.validate()
        self.chunk = cfg.num_envs * cfg.num_steps
        self.checkpoint_every = cfg.checkpoint_every

    @property
    def budget(self) -> int:  # whole rollouts: the last one may pass total_steps
        return -(-self.cfg.total_steps // self.chunk) * self.chunk

    def init(self) -> Any:
        return self.trainer_cls(self.cfg)

    def progress(self, tr: Any) -> int:
        return tr.env_steps

    def checkpoint(self, tr: Any) -> tuple[None, dict[str, Any]]:
        return None, tr.state_dict()

    def postfix(self, row: dict[str, Any]) -> dict[str, str]:
        sps, ret = self.postfix_digits
        return {
            "sps": f"{row['steps_per_s']:.{sps}f}",
            "ret": f"{row.get('train/return', float('nan')):.{ret}f}",
        }

    def summary(self, result: dict[str, Any]) -> str:
        iqm = result["aggregate"]["iqm"]
        point, (low, high) = iqm["point"], iqm["ci"]
        return f"{self.score_name} IQM {point:.3f} [{low:.3f}, {high:.3f}]"

    def restore(self, tr: Any, tree: Any, host: Any) -> Any:
        try:
            tr.load_state_dict(host)
        except (KeyError, ValueError) as e:
            raise driver.RunDirError(
                f"the {self.spec.command} checkpoint does not match this config: {e}"
            ) from e
        return tr
