"""Offline datasets made locally (D4RL cannot be downloaded here), saved as ``.npz``.

The kinds follow D4RL's recipes (thesis appendix D.3.2), with our own SAC agent:

- ``random``: a uniformly random policy;
- ``medium``: the first SAC snapshot whose evaluation return reaches ``medium_fraction`` of the
  way from the random policy's return to the final (expert) agent's, rolled out stochastically;
- ``mixed``: SAC's replay buffer up to that snapshot (everything seen while learning);
- ``medium-expert``: half medium rollouts, half expert rollouts.

A file holds ``obs, action, reward, next_obs [n, ...], terminal, timeout [n]`` and a JSON
``metadata`` string (env, dynamics, policy, seed, kind, sizes, returns). :func:`load_dataset`
checks keys, dtypes, shapes and values and names the file and the field in every error.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.atomic import atomic_write_bytes
from openended.rl.replay import replay_init, transition_example
from openended.rl.sac import SACConfig, online_chunk, online_init, sac_act, sac_init

KINDS = ("random", "medium", "mixed", "medium-expert")
FIELDS = ("obs", "action", "reward", "next_obs", "terminal", "timeout")
FORMAT_VERSION = 1


class DatasetError(ValueError):
    """A dataset file is missing, unreadable or malformed."""


# -- file format ------------------------------------------------------------------------------


def save_dataset(path: str | os.PathLike, data: dict[str, Any], metadata: dict[str, Any]) -> Path:
    """Write ``data`` (the :data:`FIELDS`) and ``metadata`` atomically; validates first."""
    arrays = {k: np.asarray(data[k]) for k in FIELDS}
    meta = {**metadata, "format_version": FORMAT_VERSION, "size": int(arrays["obs"].shape[0])}
    for name, key in (("obs_dim", "obs"), ("act_dim", "action")):
        if arrays[key].ndim != 2:
            raise DatasetError(f"dataset {path}: {key} has shape {arrays[key].shape}, need [n, d]")
        meta.setdefault(name, int(arrays[key].shape[1]))
    _validate(arrays, meta, str(path))
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays, metadata=np.asarray(json.dumps(meta)))
    return atomic_write_bytes(path, buf.getvalue())


def load_dataset(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read and validate a dataset; raises :class:`DatasetError` naming what is wrong."""
    path = str(path)
    if not os.path.exists(path):
        raise DatasetError(f"dataset {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as f:
            contents = {k: f[k] for k in f.files}
    except Exception as e:
        raise DatasetError(f"dataset {path} is not a readable .npz file: {e}") from e
    missing = [k for k in (*FIELDS, "metadata") if k not in contents]
    if missing:
        raise DatasetError(
            f"dataset {path} lacks the fields {missing}; a dataset holds {[*FIELDS, 'metadata']}"
        )
    try:
        meta = json.loads(str(contents.pop("metadata")))
    except json.JSONDecodeError as e:
        raise DatasetError(f"dataset {path}: metadata is not valid JSON ({e})") from e
    if not isinstance(meta, dict):
        raise DatasetError(f"dataset {path}: metadata must be a JSON object")
    data = {k: contents[k] for k in FIELDS}
    _validate(data, meta, path)
    return data, meta


def _validate(data: dict[str, np.ndarray], meta: dict[str, Any], path: str) -> None:
    for key in ("env", "kind", "seed", "obs_dim", "act_dim"):
        if key not in meta:
            raise DatasetError(f"dataset {path}: metadata lacks {key!r}")
    if meta.get("format_version", FORMAT_VERSION) != FORMAT_VERSION:
        raise DatasetError(
            f"dataset {path}: format_version {meta['format_version']} is not {FORMAT_VERSION}"
        )
    n = data["obs"].shape[0] if data["obs"].ndim >= 1 else -1
    od, ad = int(meta["obs_dim"]), int(meta["act_dim"])
    expect = {
        "obs": (n, od),
        "next_obs": (n, od),
        "action": (n, ad),
        "reward": (n,),
        "terminal": (n,),
        "timeout": (n,),
    }
    for k, shape in expect.items():
        if data[k].shape != shape:
            raise DatasetError(
                f"dataset {path}: {k} has shape {data[k].shape}, expected {shape} "
                f"(n={n}, obs_dim={od}, act_dim={ad})"
            )
    if n < 1:
        raise DatasetError(f"dataset {path} holds no transitions")
    for k in ("obs", "next_obs", "action", "reward"):
        if not np.issubdtype(data[k].dtype, np.floating):
            raise DatasetError(f"dataset {path}: {k} has dtype {data[k].dtype}, expected float")
        if not np.isfinite(data[k]).all():
            bad = int((~np.isfinite(data[k])).sum())
            raise DatasetError(f"dataset {path}: {k} holds {bad} NaN or inf values")
    for k in ("terminal", "timeout"):
        if data[k].dtype != np.bool_:
            raise DatasetError(f"dataset {path}: {k} has dtype {data[k].dtype}, expected bool")


# -- collection -------------------------------------------------------------------------------


@dataclass(frozen=True)
class CollectConfig:
    """One SAC training run on the source dynamics yields every kind of dataset."""

    size: int = 20_000
    """Transitions per dataset (medium-expert: half medium, half expert)."""
    total_steps: int = 30_000
    """The budget: environment steps of SAC training (the expert is the agent at the end)."""
    num_envs: int = 4
    random_steps: int = 2_000
    updates_per_step: int = 1
    snapshot_every: int = 1_000
    """Environment steps between policy snapshots (candidates for the medium agent)."""
    eval_episodes: int = 10
    medium_fraction: float = 0.5
    sac: SACConfig = field(default_factory=lambda: SACConfig(hidden=(128, 128)))

    def validate(self) -> None:
        checks = [
            ("size", self.size >= 2, ">= 2"),
            ("total_steps", self.total_steps >= self.snapshot_every, ">= snapshot_every"),
            ("num_envs", self.num_envs >= 1, ">= 1"),
            (
                "snapshot_every",
                self.snapshot_every >= self.num_envs and self.snapshot_every % self.num_envs == 0,
                "a multiple of num_envs",
            ),
            ("eval_episodes", self.eval_episodes >= 1, ">= 1"),
            ("medium_fraction", 0 < self.medium_fraction < 1, "in (0, 1)"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"collect.{name}={getattr(self, name)!r} is invalid: {allowed}")
        self.sac.validate()


def rollout_dataset(
    key: jax.Array,
    env: Any,
    params: Any,
    policy: Any,
    policy_params: Any,
    size: int,
    num_envs: int,
) -> dict[str, np.ndarray]:
    """``size`` transitions of ``policy(policy_params, key, obs) -> action`` in ``num_envs``
    parallel episodes (auto-reset), stored env-major so each episode is contiguous.

    ``timeout`` marks the last step of an episode that timed out, and the last step of each
    environment's segment (a truncation: the episode goes on beyond the file).
    """
    steps = -(-size // num_envs)
    out = jax.device_get(_rollout_fn(env, policy, steps, num_envs)(key, params, policy_params))
    return {k: np.asarray(v[:size]) for k, v in out.items()}


_ROLLOUT_CACHE: dict = {}


def _rollout_fn(env, policy, steps: int, num_envs: int):
    cache_key = (id(env), policy, steps, num_envs)
    if cache_key in _ROLLOUT_CACHE:
        return _ROLLOUT_CACHE[cache_key]

    @jax.jit
    def run(key, params, policy_params):
        k_reset, k_scan = jax.random.split(key)
        obs, state = jax.vmap(env.reset, (0, None))(jax.random.split(k_reset, num_envs), params)

        def step(c, inp):
            obs, state = c
            t, k = inp
            k_a, k_env, k_reset = jax.random.split(k, 3)
            action = policy(policy_params, k_a, obs)
            next_obs, state, reward, done, info = jax.vmap(env.step, (0, 0, 0, None))(
                jax.random.split(k_env, num_envs), state, action, params
            )
            r_obs, r_state = jax.vmap(env.reset, (0, None))(
                jax.random.split(k_reset, num_envs), params
            )
            pick = lambda a, b: jnp.where(done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
            out = {
                "obs": obs,
                "action": action,
                "reward": reward,
                "next_obs": next_obs,
                "terminal": info["terminal"],
                "timeout": (done | (t == steps - 1)) & ~info["terminal"],
            }
            return (pick(r_obs, next_obs), jax.tree.map(pick, r_state, state)), out

        xs = (jnp.arange(steps), jax.random.split(k_scan, steps))
        _, traj = jax.lax.scan(step, (obs, state), xs)
        return jax.tree.map(lambda x: x.swapaxes(0, 1).reshape((-1,) + x.shape[2:]), traj)

    _ROLLOUT_CACHE[cache_key] = run
    return run


def _make_eval(env, params, policy, episodes: int):
    horizon = params.max_steps

    @jax.jit
    def run(key, policy_params):
        def one(k):
            k0, ks = jax.random.split(k)
            obs, state = env.reset(k0, params)

            def step(c, kk):
                obs, state = c
                a = policy(policy_params, kk, obs[None])[0]
                obs, state, r, _, _ = env.step(kk, state, a, params)
                return (obs, state), r

            _, rs = jax.lax.scan(step, (obs, state), jax.random.split(ks, horizon))
            return rs.sum()

        return jax.vmap(one)(jax.random.split(key, episodes)).mean()

    return lambda key, p: float(run(key, p))


@dataclass
class CollectState:
    """SAC training so far: the online carry (agent, replay buffer, envs) and the snapshots."""

    carry: Any
    snapshots: list[Any]
    returns: list[float]
    sizes: list[int]


class SACCollector:
    """The pieces of dataset collection: SAC trained in chunks of ``snapshot_every`` env steps
    (one policy snapshot and evaluation each), then the datasets built from the snapshots."""

    def __init__(self, key: jax.Array, env: Any, params: Any, cfg: CollectConfig):
        cfg.validate()
        self.env, self.params, self.cfg = env, params, cfg
        self.k_sac, self.k_init, self.k_train, self.k_eval, self.k_data = jax.random.split(key, 5)
        self.n_chunks = cfg.total_steps // cfg.snapshot_every
        self._evals: dict[Any, Any] = {}  # policy -> its compiled evaluation (see _eval_of)
        self.stochastic: Any = None
        per_chunk = cfg.snapshot_every // cfg.num_envs
        self._chunk = jax.jit(
            lambda k, c: online_chunk(
                k,
                c,
                env,
                params,
                cfg.sac,
                per_chunk,
                cfg.random_steps,
                cfg.updates_per_step,
                learn_after=min(1000, cfg.random_steps),
            )
        )

    def init(self) -> CollectState:
        env, cfg = self.env, self.cfg
        sac = sac_init(self.k_sac, env.obs_dim, env.act_dim, cfg.sac)
        example = transition_example(env.obs_dim, env.act_dim)
        buffer = replay_init(example, cfg.total_steps + cfg.num_envs)
        self.apply_fn = sac.actor.apply_fn
        # the first init's policy for every later init of this collector (a resumed or repeated
        # run): the new actor's apply_fn computes the same, but is a new key to the caches of
        # compiled rollouts and evaluations
        if self.stochastic is None:
            self.stochastic = _sac_policy(self.apply_fn)
        self.evaluate = self._eval_of(self.stochastic)
        carry = online_init(self.k_init, env, self.params, sac, buffer, cfg.num_envs)
        return CollectState(carry, [], [], [])

    def _eval_of(self, policy: Any) -> Any:
        """The compiled evaluation of ``policy`` (a cached policy function: _sac_policy,
        _uniform_policy), built once per collector: each init and each datasets call built and
        compiled it again (the data collect command's run, its resume and its NaN run)."""
        if policy not in self._evals:
            self._evals[policy] = _make_eval(self.env, self.params, policy, self.cfg.eval_episodes)
        return self._evals[policy]

    def advance(self, st: CollectState) -> tuple[CollectState, dict[str, Any]]:
        """One chunk: ``snapshot_every`` env steps of SAC, then a snapshot and its return."""
        i = len(st.snapshots)
        carry, _ = self._chunk(jax.random.fold_in(self.k_train, i), st.carry)
        p = carry.sac.actor.params
        ret = self.evaluate(jax.random.fold_in(self.k_eval, i), p)
        size = int(carry.buffer.size)
        st = CollectState(
            carry, [*st.snapshots, jax.device_get(p)], [*st.returns, ret], [*st.sizes, size]
        )
        return st, {"env_steps": int(carry.env_steps), "eval_return": ret, "buffer_size": size}

    def datasets(
        self, st: CollectState, kinds: tuple[str, ...] = KINDS
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
        env, params, cfg = self.env, self.params, self.cfg
        bad = [k for k in kinds if k not in KINDS]
        if bad:
            raise ValueError(f"dataset kinds {bad} are unknown; allowed: {', '.join(KINDS)}")
        snapshots, returns, sizes, carry = st.snapshots, st.returns, st.sizes, st.carry
        uniform = _uniform_policy(env.act_dim)
        random_ret = self._eval_of(uniform)(self.k_eval, None)
        expert_ret = returns[-1]
        threshold = random_ret + cfg.medium_fraction * (expert_ret - random_ret)
        medium_i = next(i for i, r in enumerate(returns) if r >= threshold)
        info = {
            "random_return": random_ret,
            "expert_return": expert_ret,
            "medium_threshold": threshold,
            "medium_snapshot": medium_i,
            "medium_return": returns[medium_i],
            "medium_env_steps": (medium_i + 1) * cfg.snapshot_every,
            "snapshot_returns": returns,
            "collect_config": asdict(cfg),
        }
        medium_p, expert_p = snapshots[medium_i], snapshots[-1]
        stochastic = self.stochastic
        ro = lambda k, pol, pp, n: rollout_dataset(k, env, params, pol, pp, n, cfg.num_envs)
        out: dict[str, dict[str, np.ndarray]] = {}
        keys = dict(zip(KINDS, jax.random.split(self.k_data, len(KINDS)), strict=True))
        for kind in kinds:
            k = keys[kind]
            if kind == "random":
                out[kind] = ro(k, uniform, None, cfg.size)
            elif kind == "medium":
                out[kind] = ro(k, stochastic, medium_p, cfg.size)
            elif kind == "medium-expert":
                k1, k2 = jax.random.split(k)
                half = cfg.size // 2
                a = ro(k1, stochastic, medium_p, cfg.size - half)
                b = ro(k2, stochastic, expert_p, half)
                out[kind] = {f: np.concatenate([a[f], b[f]]) for f in FIELDS}
            else:  # mixed: the replay buffer as it was when the medium snapshot was taken
                n = sizes[medium_i]
                d = jax.device_get(carry.buffer.data)
                out[kind] = {
                    "obs": d["obs"][:n],
                    "action": d["action"][:n],
                    "reward": d["reward"][:n],
                    "next_obs": d["next_obs"][:n],
                    "terminal": d["done"][:n].astype(bool),
                    "timeout": np.zeros(n, bool),
                }
        info["policy_returns"] = {
            "random": random_ret,
            "medium": returns[medium_i],
            "expert": expert_ret,
        }
        info["_snapshots"] = {"medium": snapshots[medium_i], "expert": snapshots[-1]}
        return out, info


def collect_all(
    key: jax.Array,
    env: Any,
    params: Any,
    cfg: CollectConfig,
    kinds: tuple[str, ...] = KINDS,
    log: Any = print,
) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, Any]]:
    """Train SAC once, then build the requested kinds. Returns datasets and a shared info dict."""
    col = SACCollector(key, env, params, cfg)
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        raise ValueError(f"dataset kinds {bad} are unknown; allowed: {', '.join(KINDS)}")
    st = col.init()
    for _ in range(col.n_chunks):
        st, row = col.advance(st)
        log(f"  sac: {row['env_steps']} env steps, eval return {row['eval_return']:.1f}")
    return col.datasets(st, kinds)


_POLICIES: dict = {}


def _sac_policy(apply_fn):
    """A hashable, cached ``policy(params, key, obs)`` so compiled rollouts are reused."""
    key = ("sac", apply_fn)
    if key not in _POLICIES:
        _POLICIES[key] = lambda p, k, o: sac_act(p, apply_fn, o, k)
    return _POLICIES[key]


def _uniform_policy(act_dim: int):
    key = ("uniform", act_dim)
    if key not in _POLICIES:
        _POLICIES[key] = lambda p, k, o: jax.random.uniform(
            k, (o.shape[0], act_dim), minval=-1.0, maxval=1.0
        )
    return _POLICIES[key]
