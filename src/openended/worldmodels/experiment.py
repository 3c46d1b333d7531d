"""Offline runs (MOPO, AugWM) end to end: run directory, model, training, resume, evaluation.

A run directory holds ``config.json``, ``model.msgpack`` (the ensemble, trained once and kept),
``model.json`` (its training log), ``metrics.jsonl`` (one line per logged epoch),
``checkpoints/`` (the offline state), ``eval.json`` (returns over the mass x damping grid and,
for the mid-episode change, per-step rewards and contexts) and ``plots/``.

An ensemble can be shared between runs (``model_from``): MOPO and AugWM trained on the same
dataset and seed then differ only in the augmentation, which is what the benchmark compares.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np

from openended import driver
from openended.atomic import atomic_write_bytes
from openended.envs.pendulum import Pendulum, make_params, pendulum_termination
from openended.rl.sac import SACConfig
from openended.runs import RunDirError, latest_checkpoint, load_checkpoint, restore_tree, write_json
from openended.worldmodels.data import load_dataset
from openended.worldmodels.ensemble import (
    EnsembleConfig,
    EnsembleModel,
    ensemble_template,
    train_ensemble,
)
from openended.worldmodels.evaluate import (
    ContextConfig,
    evaluate_change,
    evaluate_grid,
)
from openended.worldmodels.offline import (
    OfflineConfig,
    dataset_arrays,
    make_epoch_fn,
    offline_init,
)

JAX_ENVS = ("pendulum",)
PENDULUM_GRID = (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75)


@dataclass(frozen=True)
class EvalConfig:
    mass_scales: tuple[float, ...] = PENDULUM_GRID
    damping_scales: tuple[float, ...] = PENDULUM_GRID
    episodes: int = 5
    """Evaluation episodes per grid cell (thesis table D.5: 5)."""
    horizon: int = 200
    change_mass: float = 0.75
    change_damping: float = 0.5
    """Figure 6.8's mid-episode change: mass x0.75 and damping x0.5."""
    change_episodes: int = 20
    change_horizon: int = 400
    context: ContextConfig = field(default_factory=lambda: ContextConfig(min_steps=50))


@dataclass(frozen=True)
class OfflineRunConfig:
    """One offline run: a dataset, an ensemble, MOPO or AugWM, and its evaluation."""

    dataset: Path = Path("datasets/pendulum/medium.npz")
    seed: int = 0
    ensemble: EnsembleConfig = field(
        default_factory=lambda: EnsembleConfig(hidden=(200, 200, 200), max_epochs=30)
    )
    offline: OfflineConfig = field(
        default_factory=lambda: OfflineConfig(sac=SACConfig(hidden=(128, 128)))
    )
    eval: EvalConfig = field(default_factory=EvalConfig)
    log_every: int = 10
    checkpoint_every: int = 20
    model_from: Path | None = None
    """Reuse ``model.msgpack`` of this run directory instead of training a new ensemble."""


def _env(name: str):
    if name != "pendulum":
        raise ValueError(
            f"offline runs evaluate in JAX environments {JAX_ENVS}; dataset env {name!r} has no "
            "JAX simulator here (MuJoCo datasets are evaluated by benchmarks/bench_augwm.py)"
        )
    return Pendulum(), pendulum_termination


def _env_params(meta: dict[str, Any]):
    dyn = dict(meta.get("dynamics", {}))
    return make_params(**dyn)


def save_model(path: Path, model: EnsembleModel) -> None:
    atomic_write_bytes(path, flax.serialization.to_bytes(jax.device_get(model)))


def load_model(path: Path, obs_dim: int, act_dim: int, cfg: EnsembleConfig) -> EnsembleModel:
    return restore_tree(path, ensemble_template(obs_dim, act_dim, cfg))


def get_model(
    run_dir: Path, cfg: OfflineRunConfig, data: dict, meta: dict, log=print
) -> EnsembleModel:
    od, ad = meta["obs_dim"], meta["act_dim"]
    src = (Path(cfg.model_from) if cfg.model_from else run_dir) / "model.msgpack"
    if src.exists():
        return load_model(src, od, ad, cfg.ensemble)
    if cfg.model_from:
        raise RunDirError(f"--model-from {cfg.model_from} holds no model.msgpack")
    t0 = time.perf_counter()
    model, info = train_ensemble(
        jax.random.fold_in(jax.random.key(cfg.seed), 1),
        data["obs"],
        data["action"],
        data["reward"],
        data["next_obs"],
        cfg.ensemble,
    )
    info["seconds"] = time.perf_counter() - t0
    log(f"ensemble: {info['epochs']} epochs, holdout MSE {np.round(info['holdout_mse'], 5)}")
    save_model(src, model)
    write_json(run_dir / "model.json", info)
    return model


def _config_dict(cfg: OfflineRunConfig) -> dict[str, Any]:
    return json_ready(asdict(cfg))


def json_ready(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_ready(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    return x


class OfflineJob(driver.Job):
    """``openended mopo`` / ``augwm``: one chunk is ``log_every`` epochs of SAC in the model.

    The ensemble is trained once, on the first start, and kept as ``model.msgpack`` (or taken
    from ``model_from``); the checkpointed state is the offline SAC state.
    """

    spec = driver.RunSpec(
        "mopo",
        "offline.epochs",
        "epochs",
        primary="mean_return",
        resume_free=("log_every", "checkpoint_every"),
    )
    watch = ("",)  # every logged number

    def __init__(self, cfg: OfflineRunConfig, command: str = "mopo", log=print):
        cfg.offline.validate()
        cfg.ensemble.validate()
        for name in ("log_every", "checkpoint_every"):
            if getattr(cfg, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')}={getattr(cfg, name)} must be >= 1")
        self.cfg, self.log = cfg, log
        self.spec = dataclasses.replace(self.spec, command=command)
        self.chunk = cfg.log_every
        self.checkpoint_every = max(1, cfg.checkpoint_every // cfg.log_every)
        self.data, self.meta = load_dataset(cfg.dataset)
        self.env, self.term = _env(self.meta["env"])
        self.dataset = dataset_arrays(self.data)
        self.epoch_fn = make_epoch_fn(cfg.offline, self.term)

    def init(self):
        self.model = get_model(self.run_dir, self.cfg, self.data, self.meta, self.log)
        od, ad = self.meta["obs_dim"], self.meta["act_dim"]
        key = jax.random.fold_in(jax.random.key(self.cfg.seed), 2)
        return offline_init(key, od, ad, self.cfg.offline)

    def progress(self, state) -> int:
        return int(state.epoch)

    def advance(self, state, limit):
        for _ in range(limit):
            state, m = self.epoch_fn(state, self.model, self.dataset)
        row = {k: float(v) for k, v in jax.device_get(m).items()}
        return state, {"iteration": int(state.epoch), **row}

    def postfix(self, row):
        return {"q": f"{row['sac/q']:.1f}", "penalty": f"{row['imagine/penalty']:.3f}"}

    def finish(self, run_dir: Path, state) -> dict[str, Any]:
        cfg = self.cfg
        results = evaluate_offline(state, self.model, self.env, _env_params(self.meta), cfg)
        from openended.worldmodels.plots import plot_change, plot_context, plot_grid

        plots = run_dir / "plots"
        plot_grid(plots / "grid.png", {_label(cfg): results["grid"]})
        plot_change(plots / "change.png", {_label(cfg): results["change"]})
        if cfg.offline.uses_context:
            ch = results["change"]
            plot_context(
                plots / "context.png", np.asarray(ch["mean_context"]), None, ch["change_at"]
            )
        return results

    def summary(self, result) -> str:
        ev = self.cfg.eval
        return (
            f"mean return over the {len(ev.mass_scales)}x{len(ev.damping_scales)} grid: "
            f"{result['mean_return']:.1f}"
        )


def train_offline(
    cfg: OfflineRunConfig, out: Path, resume: bool = False, log=print
) -> tuple[Path, dict[str, Any]]:
    """Train (or resume) an offline run and evaluate it; returns the run dir and eval results."""
    res = driver.run(OfflineJob(cfg, log=log), out, resume, progress=False)
    if res.result is None:
        raise RunDirError(f"{out} stopped at {res.progress} epochs ({res.status})")
    return res.run_dir, res.result


def _label(cfg: OfflineRunConfig) -> str:
    a = cfg.offline.augmentation
    return "MOPO" if a == "none" else f"AugWM ({a.upper()})"


def evaluate_offline(state, model, env, base, cfg: OfflineRunConfig) -> dict[str, Any]:
    ev = cfg.eval
    ctx = ev.context if cfg.offline.uses_context else None
    actor = state.sac.actor
    key = jax.random.fold_in(jax.random.key(cfg.seed), 3)
    grid = evaluate_grid(
        key,
        env,
        base,
        ev.mass_scales,
        ev.damping_scales,
        ev.episodes,
        ev.horizon,
        actor.params,
        actor.apply_fn,
        model if ctx else None,
        ctx,
    )
    after = base.replace(mass=base.mass * ev.change_mass, damping=base.damping * ev.change_damping)
    ep = evaluate_change(
        jax.random.fold_in(key, 1),
        env,
        base,
        after,
        ev.change_horizon // 2,
        ev.change_horizon,
        ev.change_episodes,
        actor.params,
        actor.apply_fn,
        model if ctx else None,
        ctx,
    )
    rewards = np.asarray(ep.rewards)
    return {
        "mean_return": float(grid.mean()),
        "grid": {
            "mass_scales": list(ev.mass_scales),
            "damping_scales": list(ev.damping_scales),
            "returns": grid.tolist(),
        },
        "change": {
            "change_at": ev.change_horizon // 2,
            "mass": ev.change_mass,
            "damping": ev.change_damping,
            "mean_reward": rewards.mean(0).tolist(),
            "sem_reward": (rewards.std(0) / math.sqrt(len(rewards))).tolist(),
            "mean_context": np.asarray(ep.contexts).mean(0).tolist(),
        },
    }


def replace(cfg: Any, **kw: Any) -> Any:
    return dataclasses.replace(cfg, **kw)


def restore_offline(run_dir: Path, cfg: OfflineRunConfig):
    """The trained state, ensemble, env and base dynamics of a finished run directory."""
    data_meta = load_dataset(cfg.dataset)[1]
    od, ad = data_meta["obs_dim"], data_meta["act_dim"]
    src = (Path(cfg.model_from) if cfg.model_from else Path(run_dir)) / "model.msgpack"
    model = load_model(src, od, ad, cfg.ensemble)
    template = offline_init(jax.random.key(0), od, ad, cfg.offline)
    ckpt = latest_checkpoint(Path(run_dir))
    if ckpt is None:
        raise RunDirError(f"{run_dir} has no checkpoint to restore")
    _, state, _ = load_checkpoint(ckpt, template)
    env, _ = _env(data_meta["env"])
    return state, model, env, _env_params(data_meta)
