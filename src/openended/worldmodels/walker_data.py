"""The walker's initial datasets for CASCADE's Exploring Behaviors: random, medium, expert.

The thesis (6.2.3) starts the walker experiments from "an initial dataset of 200k transitions",
**random**, **medium** or **expert**, "commonly used in the offline RL literature". Random is
deployment 0's uniform actions. For the other two we follow D4RL's recipe (appendix D.3.2's
description of it): train SAC on the task, then roll out a partially trained policy (medium)
or the fully trained one (expert).

- :func:`train_sac` trains :mod:`openended.rl.sac` on the walker's **walk** task from states, on
  the host (``num_envs`` walkers stepped in turn; one jitted call per env step adds the new
  transitions and makes ``updates_per_step`` SAC updates), evaluates the deterministic policy
  every ``eval_every`` agent steps and keeps every evaluated actor as a snapshot, so the
  training resumes from its last snapshot.
- :func:`pick_snapshots`: expert is the best evaluated snapshot; medium the one whose return is
  nearest half of the expert's.
- :func:`collect_dataset` rolls a snapshot's stochastic policy out in the cascade data layout
  (``num_envs`` streams, the four task labels), saved with :func:`save_dataset` and given to
  ``openended cascade --env walker --initial-data FILE`` as deployment 0.
"""

from __future__ import annotations

import functools
import io
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from openended.atomic import atomic_write_bytes, atomic_write_text
from openended.envs import dmc
from openended.rl.replay import replay_add, replay_init, replay_sample, transition_example
from openended.rl.sac import SACConfig, sac_act, sac_init, sac_update

TRAIN_TASK = "walk"


@dataclass(frozen=True)
class WalkerSACConfig:
    steps: int = 100_000
    """Agent steps of training over all walkers (action repeat 2: twice the env steps)."""
    num_envs: int = 4
    updates_per_step: int = 1
    """SAC updates per agent step of one walker (so ``num_envs`` per batch of steps)."""
    random_steps: int = 5_000
    """Agent steps of uniform actions before the policy acts."""
    buffer: int = 100_000
    """Replay capacity in transitions (the whole run at the default steps)."""
    eval_every: int = 10_000
    eval_episodes: int = 2
    seed: int = 0
    sac: SACConfig = field(default_factory=SACConfig)

    def validate(self) -> None:
        for name in ("steps", "num_envs", "updates_per_step", "buffer", "eval_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)}: must be at least 1")
        if self.eval_episodes < 1 or self.random_steps < 0:
            raise ValueError(
                f"eval_episodes={self.eval_episodes} (>= 1), random_steps={self.random_steps} "
                "(>= 0): out of range"
            )
        self.sac.validate()


@functools.lru_cache(maxsize=4)  # one compilation per actor network, not per evaluation
def _act_fn(apply_fn):
    @jax.jit
    def act(params, obs, key, deterministic):
        mode = sac_act(params, apply_fn, obs, key, True)
        return jnp.where(deterministic, mode, sac_act(params, apply_fn, obs, key))

    return act


def evaluate(params, apply_fn, episodes: int, seed: int, task: str = TRAIN_TASK) -> float:
    """Mean return of the deterministic policy over ``episodes`` walkers run side by side."""
    act, k = _act_fn(apply_fn), dmc.TASKS.index(task)
    walkers = dmc.WalkerBatch(episodes, seed)
    try:
        rec = dmc.rollout(
            walkers,
            lambda obs, prev, first, t: act(params, obs, jax.random.key(0), True),
            walkers.agent_steps + 1,  # o_0 .. o_500: one whole episode
        )
    finally:
        walkers.close()
    return float(rec["labels"][:, :, k].sum(1).mean())


def train_sac(cfg: WalkerSACConfig, out: str | Path, log=print) -> list[dict[str, Any]]:
    """Train (or resume) SAC on the walk task; returns the evaluations, one per snapshot
    ``out/snapshot_<steps>.msgpack``, also listed in ``out/snapshots.json``."""
    cfg.validate()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    index = out / "snapshots.json"
    want = json.loads(json.dumps(asdict(cfg)))
    saved = json.loads(index.read_text()) if index.exists() else {"config": want, "evals": []}
    if saved["config"] != want:
        raise ValueError(f"{out} holds snapshots of another config; give a new directory")
    k_init, k_run = jax.random.split(jax.random.key(cfg.seed))
    state = sac_init(k_init, dmc.OBS_DIM, dmc.ACT_DIM, cfg.sac)
    done_steps = saved["evals"][-1]["steps"] if saved["evals"] else 0
    if done_steps >= cfg.steps:
        return saved["evals"]
    example = transition_example(dmc.OBS_DIM, dmc.ACT_DIM)
    buffer = replay_init(example, cfg.buffer)
    if done_steps:
        # the snapshot holds the learner; the replay buffer restarts empty and refills from the
        # resumed policy's steps (so a resumed run is not bit-equal to an uninterrupted one)
        blob = (out / f"snapshot_{done_steps}.msgpack").read_bytes()
        state = flax.serialization.from_bytes(state, blob)
    n, k_task = cfg.num_envs, dmc.TASKS.index(TRAIN_TASK)
    act = _act_fn(state.actor.apply_fn)

    # the buffer is donated: without it every step would copy all of it
    add = jax.jit(replay_add, donate_argnums=0)

    @functools.partial(jax.jit, donate_argnums=(0, 1))
    def learn(state, buffer, trans, key):
        buffer = replay_add(buffer, trans)

        def one(s, kk):
            k_s, k_u = jax.random.split(kk)
            return sac_update(k_u, s, replay_sample(k_s, buffer, cfg.sac.batch_size), cfg.sac)

        keys = jax.random.split(key, n * cfg.updates_per_step)
        state, m = jax.lax.scan(one, state, keys)
        return state, buffer, jax.tree.map(jnp.mean, m)

    walkers = dmc.WalkerBatch(n, seed=cfg.seed * 1000 + done_steps)
    rng = np.random.default_rng([cfg.seed, done_steps])
    try:
        obs, steps = walkers.reset(), done_steps
        while steps < cfg.steps:
            key = jax.random.fold_in(k_run, steps)
            if steps < cfg.random_steps:
                a = rng.uniform(-1, 1, (n, dmc.ACT_DIM)).astype(np.float32)
            else:
                a = np.asarray(act(state.actor.params, obs, key, False))
            nxt, r, timeout = walkers.step(a)
            trans = {"obs": obs, "action": a, "reward": r[:, k_task], "next_obs": nxt,
                     "done": np.zeros(n, bool)}  # fmt: skip  # time-outs are not terminal
            if steps + n > cfg.random_steps // 2:  # a few random steps fill the buffer first
                state, buffer, _ = learn(state, buffer, trans, jax.random.fold_in(key, 1))
            else:
                buffer = add(buffer, trans)
            steps += n
            obs = walkers.reset() if timeout.all() else nxt
            if steps // cfg.eval_every > (steps - n) // cfg.eval_every or steps >= cfg.steps:
                ret = evaluate(state.actor.params, state.actor.apply_fn, cfg.eval_episodes,
                               seed=dmc_eval_seed(cfg.seed))  # fmt: skip
                path = out / f"snapshot_{steps}.msgpack"
                atomic_write_bytes(path, flax.serialization.to_bytes(jax.device_get(state)))
                saved["evals"].append({"steps": steps, "return": ret, "snapshot": path.name})
                atomic_write_text(index, json.dumps(saved, indent=1))
                log(f"walker SAC: {steps} agent steps, walk return {ret:.1f}")
    finally:
        walkers.close()
    return saved["evals"]


def dmc_eval_seed(seed: int) -> int:
    return 2**21 + seed


def pick_snapshots(evals: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Expert: the best evaluated snapshot; medium: the one nearest half its return."""
    if not evals:
        raise ValueError("no evaluated snapshot to pick from: train first")
    expert = max(evals, key=lambda e: e["return"])
    medium = min(evals, key=lambda e: abs(e["return"] - expert["return"] / 2))
    return {"medium": medium, "expert": expert}


def load_actor(out: str | Path, snapshot: str, cfg: WalkerSACConfig):
    """``(params, apply_fn)`` of a saved snapshot's actor."""
    state = sac_init(jax.random.key(0), dmc.OBS_DIM, dmc.ACT_DIM, cfg.sac)
    state = flax.serialization.from_bytes(state, (Path(out) / snapshot).read_bytes())
    return state.actor.params, state.actor.apply_fn


def collect_dataset(
    params, apply_fn, num_envs: int, steps: int, seed: int
) -> dict[str, np.ndarray]:
    """``num_envs`` streams of ``steps`` records of the policy's sampled actions, in the cascade
    walker layout (DreamerV2's convention; task labels; reward-free ``reward`` zeros)."""
    act = _act_fn(apply_fn)
    walkers = dmc.WalkerBatch(num_envs, seed)
    key = jax.random.key(seed)
    try:

        def policy(obs, prev, first, t):
            return np.asarray(act(params, obs, jax.random.fold_in(key, t), False))

        rec = dmc.rollout(walkers, policy, steps)
    finally:
        walkers.close()
    rec["reward"] = np.zeros(rec["is_first"].shape, np.float32)
    rec["terminal"] = np.zeros(rec["is_first"].shape, bool)
    return rec


def save_dataset(path: str | Path, data: dict[str, np.ndarray], meta: dict[str, Any]) -> Path:
    buf = io.BytesIO()
    np.savez_compressed(buf, meta=json.dumps(meta), **data)
    return atomic_write_bytes(Path(path), buf.getvalue())


def load_dataset(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    with np.load(Path(path)) as f:
        meta = json.loads(str(f["meta"]))
        return {k: f[k] for k in f.files if k != "meta"}, meta
