"""``openended cascade``: reward-free, deployment-efficient exploration (thesis 6.2.3).

One chunk of the driver is one deployment:

    collect   the frozen explorers (uniform random actions in deployment 0 and for Random) act
              in ``num_envs`` copies of the real environment, filtering their observations
              through the RSSM, for ``deployment_size`` transitions split evenly across the
              explorers; every episode is a fresh procedurally generated level
    coverage  the same frozen policies on each held-out level, ``coverage_episodes`` episodes
              per level shared by the explorers (the same number for every method)
    model     ``model_steps`` updates of the RSSM and the ensemble on all deployments' data
    explore   ``explorer_steps`` updates of the B explorers in imagination (eq. 6.9); none for
              Random

so a deployment's explorers are the ones trained after the previous deployment and nothing is
updated while they collect. The checkpoint after each deployment holds the model, the
explorers and the data, so ``--resume`` continues at the next deployment; a copy of the world
model goes to ``deployments/<d>/world_model.msgpack``.

The job is environment-blind: each environment's program (a
:class:`~openended.worldmodels.cascade_program.CascadeProgram`, :func:`program`) collects, measures
and tests. The grids (MiniGrid FourRooms and MultiRoom-N4-S5, the thesis' "Exploring Worlds",
and the UED maze) are :class:`openended.ued.domain.Domain` instances explored by
:class:`~openended.worldmodels.cascade_grid.GridProgram`; the walker has
:class:`~openended.worldmodels.cascade_walker.WalkerProgram`.
Data layout: streams ``[num_envs * deployments, T]`` (T = deployment_size / num_envs) in
DreamerV2's step convention (see :mod:`openended.worldmodels.rssm`); observations of the grids
are stored as uint8 (each grid's observation vector is binary).
"""

from __future__ import annotations

import dataclasses
import functools
import io
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from openended import driver, runs
from openended.atomic import atomic_write_bytes
from openended.worldmodels.cascade_grid import GRIDS, GridProgram, make_domain
from openended.worldmodels.cascade_program import (
    DATA_KEYS,
    ENVS,
    TABLE_D3,
    CascadeConfig,
    CascadeProgram,
)

__all__ = [
    "DATA_KEYS", "ENVS", "GRIDS", "TABLE_D3", "CascadeConfig", "CascadeJob", "CascadeProgram",
    "CascadeState", "GridProgram", "cascade_main", "make_domain", "program",
]  # fmt: skip

# -- the job -----------------------------------------------------------------------------------


@dataclass
class CascadeState:
    train: dict[str, Any]
    """Pytree: ``wm`` (RSSM, ensemble, optimisers) and ``explorers``."""
    data: dict[str, np.ndarray]
    """Host arrays ``[streams, T, ...]``; the first ``deployment * num_envs`` streams are filled."""
    deployment: int
    found: int
    """Rewarding episodes found so far, over all deployments."""


@functools.lru_cache(maxsize=8)
def program(cfg: CascadeConfig) -> CascadeProgram:
    """The environment's program for ``cfg`` (cached: one compilation per config)."""
    if cfg.env == "walker":
        from openended.worldmodels.cascade_walker import WalkerProgram  # dm_control: on demand

        return WalkerProgram(cfg)
    return GridProgram(cfg)


class CascadeJob(driver.Job):
    spec = driver.RunSpec("cascade", budget="deployments", unit="deployments", primary="coverage")
    watch = ("model_loss", "recon", "kl", "ensemble_loss", "actor_loss", "critic_loss")

    def __init__(self, cfg: CascadeConfig):
        self.cfg = cfg = cfg.resolved()
        self.chunk = 1
        # the compiled programs do not depend on the budget or the seed: a resumed run in the
        # same process (tests, sweeps) reuses them
        self.prog = program(dataclasses.replace(cfg, deployments=1, seed=0, zero_shot_every=1))
        self.steps_per_env = self.prog.steps_per_env

    @property
    def label(self) -> str:
        return self.cfg.method  # "p2e seed 2", not "cascade seed 2"

    # -- state ----------------------------------------------------------------------------

    def init(self) -> CascadeState:
        k_wm, k_ex = jax.random.split(jax.random.key(self.cfg.seed))
        return CascadeState(self.prog.init(k_wm, k_ex), self._empty_data(self.budget), 0, 0)

    def _empty_data(self, deployments: int) -> dict[str, np.ndarray]:
        return self.prog.empty_data(deployments * self.cfg.num_envs, self.steps_per_env)

    def progress(self, state: CascadeState) -> int:
        return state.deployment

    def checkpoint(self, state: CascadeState):
        filled = state.deployment * self.cfg.num_envs
        host = {
            "data": {k: v[:filled] for k, v in state.data.items()},
            "deployment": state.deployment,
            "found": state.found,
        }
        return state.train, host

    def restore(self, template: CascadeState, tree, host) -> CascadeState:
        data = self._empty_data(max(self.budget, int(host["deployment"])))
        for k in data:
            saved = np.asarray(host["data"][k])
            data[k][: len(saved)] = saved
        return CascadeState(tree, data, int(host["deployment"]), int(host["found"]))

    def extend(self, state: CascadeState, budget: int) -> CascadeState:
        need = budget * self.cfg.num_envs
        if len(state.data["obs"]) < need:  # a raised budget: room for the new deployments
            data = self._empty_data(budget)
            for k in data:
                data[k][: len(state.data[k])] = state.data[k]
            state = dataclasses.replace(state, data=data)
        return state

    # -- one deployment -------------------------------------------------------------------

    def advance(self, state: CascadeState, limit: int):
        cfg, d = self.cfg, state.deployment
        k_col, k_cov, k_model, k_expl, k_zero = self.prog.keys(cfg.seed, d)
        random = d == 0 or cfg.method == "random"
        train = state.train
        model, actors = train["wm"]["model"], train["explorers"]["actor"]

        t0 = time.perf_counter()
        if d == 0 and cfg.initial_data is not None:
            new, kind = self.prog.initial_dataset(cfg.initial_data)
        else:
            new, kind = self.prog.collect_deployment(model, actors, k_col, random), None
        seconds = {"collect": time.perf_counter() - t0}
        lo, hi = d * cfg.num_envs, (d + 1) * cfg.num_envs
        for k in state.data:
            state.data[k][lo:hi] = new[k]
        cov, heat = self.prog.coverage(model, actors, k_cov, random)
        found = self.prog.data_metrics(new)
        rewarding = found.get("rewarding_episodes", 0)
        row: dict[str, Any] = {
            "deployment": d,
            "policy": f"dataset: {kind}" if kind else ("random" if random else cfg.method),
            "transitions": (d + 1) * cfg.deployment_size,
            **found,
            "rewarding_total": state.found + rewarding,
            **cov,
        }

        data = {k: jnp.asarray(v) for k, v in state.data.items()}
        filled = jnp.int32(hi)
        wm = train["wm"]
        if cfg.model_steps:
            t0 = time.perf_counter()
            wm, m = self.prog.train_model(wm, data, filled, k_model, n=cfg.model_steps)
            m = jax.device_get(m)
            seconds["model"] = time.perf_counter() - t0
            row.update({k: float(v) for k, v in m.items()})
        explorers = train["explorers"]
        if cfg.explorer_steps and cfg.method != "random":
            t0 = time.perf_counter()
            explorers, m = self.prog.train_explorers(
                wm, explorers, data, filled, k_expl, n=cfg.explorer_steps
            )
            m = jax.device_get(m)
            seconds["explorers"] = time.perf_counter() - t0
            for k, v in m.items():
                row[k] = float(np.mean(v))
                if k in ("infogain", "popdiv"):
                    row[f"{k}_per_explorer"] = [float(x) for x in v]
        last = d + 1 == self.budget
        if cfg.zero_shot_task_steps and ((d + 1) % cfg.zero_shot_every == 0 or last):
            t0 = time.perf_counter()
            zs = self.prog.zero_shot_eval(
                wm, data, filled, k_zero, cfg.zero_shot_reward_steps, cfg.zero_shot_task_steps
            )
            row.update(zs)
            seconds["zero_shot"] = time.perf_counter() - t0
        # wall-clock numbers under a timing key, so resumed and uninterrupted logs compare
        row["phase_seconds"] = seconds
        train = {"wm": wm, "explorers": explorers}
        self._save_world_model(d, wm)
        if heat is not None:
            _save_heatmaps(Path(self.run_dir) / "deployments" / f"{d}", heat, row["policy"])
        state = CascadeState(train, state.data, d + 1, state.found + rewarding)
        return state, row

    def _save_world_model(self, d: int, wm: dict[str, Any]) -> None:
        path = Path(self.run_dir) / "deployments" / f"{d}" / "world_model.msgpack"
        path.parent.mkdir(parents=True, exist_ok=True)
        tree = {"model": wm["model"], "ensemble": wm["ensemble"]}
        atomic_write_bytes(path, flax.serialization.to_bytes(jax.device_get(tree)))

    # -- the end --------------------------------------------------------------------------

    def finish(self, run_dir: Path, state: CascadeState) -> dict[str, Any]:
        rows = [r for r in runs.MetricsLog(run_dir).read() if "deployment" in r]
        keys = ["coverage", "coverage_per_explorer", "rewarding_episodes", "rewarding_total"]
        keys += sorted({k for r in rows for k in r if k.startswith(("zero_shot_", "data_"))})
        curve = {k: [r.get(k) for r in rows] for k in keys}
        last = rows[-1] if rows else {}
        return {
            "method": self.cfg.method,
            "env": self.cfg.env,
            "population": self.cfg.population,
            "lam": self.cfg.lam,
            "coverage": last.get("coverage"),
            "rewarding_total": state.found,
            "zero_shot_success": last.get("zero_shot_success"),
            "zero_shot_score": last.get("zero_shot_score"),
            "per_deployment": curve,
        }

    def after_eval(self, run_dir: Path, state: CascadeState, result: dict[str, Any]) -> None:
        from openended.worldmodels.cascade_report import write_cascade_report

        write_cascade_report(run_dir)

    def postfix(self, row):
        out = {}
        if "coverage" in row:
            out["cov"] = f"{row['coverage']:.3f}"
        if "model_loss" in row:
            out["model"] = f"{row['model_loss']:.3g}"
        return out

    def summary(self, result):
        score = result.get("zero_shot_score")
        if isinstance(score, float):  # the walker
            return f"zero-shot score {score:.3f} (mean over stand, walk, run, flip)"
        cov = result.get("coverage")
        cov_s = f"coverage {cov:.3f}, " if isinstance(cov, float) else ""
        return f"{cov_s}rewarding episodes {result.get('rewarding_total')}"


def _save_heatmaps(folder: Path, heat: dict[str, np.ndarray], policy: str) -> None:
    """``coverage.npz`` (visit counts per explorer on held-out level 0, walls) and
    ``coverage.png``, one panel per explorer (figure 6.2 right)."""
    from openended.evaluate.plots import new_figure, save_figure

    folder.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, **heat)
    atomic_write_bytes(folder / "coverage.npz", buf.getvalue())
    visits, walls = heat["visits"], heat["walls"]
    n = len(visits)
    fig = new_figure(1.6 * n + 0.6, 2.0)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for i, ax in enumerate(axes):
        img = np.ma.masked_where(walls | (visits[i] == 0), np.log1p(visits[i]))  # white: unvisited
        ax.imshow(np.where(walls, 1.0, np.nan), cmap="Greys", vmin=0, vmax=1)
        ax.imshow(img, cmap="viridis")
        ax.set_title(f"{policy} {i + 1}", fontsize=7)
        ax.set_xticks([])
        ax.set_yticks([])
    save_figure(fig, folder / "coverage.png")


def cascade_main(argv: list[str]) -> int:
    """``openended cascade``: CASCADE | P2E | PP2E | Random reward-free deployments."""
    from openended.commands import run_command

    doc = (
        "Reward-free, deployment-efficient exploration (thesis 6.2.3): a population of explorers "
        "trained in a DreamerV2-style world model on lam * PopDiv + (1 - lam) * InfoGain "
        "(cascade), InfoGain alone (p2e: one explorer; pp2e: independent explorers), or "
        "uniform random actions (random). The budget is --deployments."
    )
    return run_command("openended cascade", CascadeConfig, CascadeConfig(), doc, CascadeJob, argv)
