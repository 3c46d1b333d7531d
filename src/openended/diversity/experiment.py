"""The run jobs of chapter 5 for :mod:`openended.driver`: DvD-ES (``openended dvd``), DvD-TD3
(``openended dvd-td3``) and Ridge Rider (``openended ridge-rider``).

Each job is a run config (what defines a run, saved in ``config.json``), the chunk step of
its algorithm, and its evaluation; the driver does the run directory, resume, checkpoints,
Ctrl-C and non-finite stops.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from openended import driver
from openended.diversity import dvd_es as de
from openended.diversity import dvd_td3 as dt
from openended.diversity import plots
from openended.diversity import ridge_rider as rr
from openended.diversity import ridge_rider_io as rr_io
from openended.diversity import tree_mdp as tm


def _nonfinite(tree: Any) -> bool:
    return not all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree))


# -- DvD-ES / ES / novelty search on the point maze ------------------------------------------


@dataclass(frozen=True)
class DvdRunConfig:
    """A population on the deceptive point maze: DvD-ES, ES or novelty search."""

    iterations: int = 300
    """The budget: ES iterations (one population update each)."""
    log_every: int = 10
    """Iterations per jitted chunk; one metrics line and one checkpoint per chunk."""
    es: Annotated[de.DvDESConfig, tyro.conf.arg(name="")] = field(default_factory=de.DvDESConfig)

    def __post_init__(self) -> None:
        for name in ("iterations", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')}={getattr(self, name)} must be >= 1")


class DvdJob(driver.Job):
    spec = driver.RunSpec(
        "dvd", "iterations", "iterations", "reward_max", ("log_every",), seed="es.seed"
    )
    watch = ("reward_",)

    def __init__(self, cfg: DvdRunConfig):
        self.cfg, self.chunk = cfg, cfg.log_every
        self.algo = de.PopulationES(cfg.es)

    def init(self):
        return self.algo.init(jax.random.PRNGKey(self.seed))

    def progress(self, state) -> int:
        return int(state.iteration)

    def advance(self, state, limit):
        state, m = self.algo.run(state, limit)
        if _nonfinite(state.params):
            raise driver.NonFiniteError(
                f"non-finite policy parameters at iteration {int(state.iteration)}; the run "
                "stops here and its last checkpoint is kept"
            )
        row = {
            "iteration": int(state.iteration),
            "reward_max": float(m["reward_max"][-1]),
            "reward_mean": float(m["reward_mean"][-1]),
            "diversity": float(m["diversity"][-1]),
            "lambda": float(jnp.mean(m["lambda"])),
            "reached_any": bool(jnp.any(m["reached_any"])),
        }
        return state, row

    def postfix(self, row):
        return {"best": f"{row['reward_max']:+.3f}", "detK": f"{row['diversity']:.3f}"}

    def finish(self, run_dir: Path, state) -> dict[str, Any]:
        ev = self.algo.evaluate(state)
        rows = driver.runs.MetricsLog(run_dir).read()
        done = int(state.iteration)
        plots.plot_maze_trajectories(
            self.algo.env,
            np.asarray(ev["positions"]),
            run_dir / "plots" / "trajectories.png",
            title=f"{self.cfg.es.method}, seed {self.cfg.es.seed}, iteration {done}",
        )
        plots.plot_es_curves(rows, run_dir / "plots" / "curves.png")
        return {
            "iterations": done,
            "reached_final": bool(ev["reached_any"]),
            "reached_ever": any(r["reached_any"] for r in rows),
            "reward_max": float(ev["reward_max"]),
            "reward_mean": float(ev["reward_mean"]),
            "diversity": float(ev["diversity"]),
            "final_positions": np.asarray(ev["positions"][:, -1]),
        }

    def summary(self, result):
        return (
            f"goal reached: ever {result['reached_ever']}, final {result['reached_final']}; "
            f"det K {result['diversity']:.3f}"
        )


# -- DvD-TD3 / TD3 ------------------------------------------------------------------------------


@dataclass(frozen=True)
class DvdTD3RunConfig:
    """DvD-TD3 (lam > 0) or TD3 with the same number of actors (lam = 0) on the point maze."""

    log_every: int = 1000
    """Environment steps per jitted chunk; one evaluation, metrics line and checkpoint each."""
    dvd_td3: Annotated[dt.DvDTD3Config, tyro.conf.arg(name="")] = field(
        default_factory=dt.DvDTD3Config
    )

    def __post_init__(self) -> None:
        if self.log_every < 1:
            raise ValueError(f"--log-every={self.log_every} must be >= 1")


class DvdTD3Job(driver.Job):
    spec = driver.RunSpec(
        "dvd-td3",
        "dvd_td3.total_steps",
        "env steps",
        "return_max",
        ("log_every",),
        seed="dvd_td3.seed",
    )
    watch = ()  # the critic loss is NaN until the warm-up ends; the weights are checked instead

    def __init__(self, cfg: DvdTD3RunConfig):
        self.cfg, self.chunk = cfg, cfg.log_every
        self.algo = dt.DvDTD3(cfg.dvd_td3)
        self.probe = dt.probe_states(jax.random.PRNGKey(12345))

    def init(self):
        return self.algo.init(jax.random.PRNGKey(self.seed))

    def progress(self, state) -> int:
        return int(state.step)

    def advance(self, state, limit):
        state, m = self.algo.run(state, limit)
        if _nonfinite(state.agents.actor) or _nonfinite(state.agents.critic):
            raise driver.NonFiniteError(
                f"non-finite network weights at env step {int(state.step)}; the run stops here "
                "and its last checkpoint is kept"
            )
        ev = self.algo.evaluate(state, self.probe)
        row = {
            "iteration": int(state.step),
            "return_mean": float(ev["return_mean"]),
            "return_max": float(ev["return_max"]),
            "diversity": float(ev["diversity"]),
            "reached_any": bool(ev["reached_any"]),
            "critic_loss": float(jnp.nanmean(m["critic_loss"])),
        }
        return state, row

    def postfix(self, row):
        return {"max": f"{row['return_max']:.1f}", "detK": f"{row['diversity']:.3f}"}

    def finish(self, run_dir: Path, state) -> dict[str, Any]:
        ev = self.algo.evaluate(state, self.probe)
        plots.plot_maze_trajectories(
            self.algo.env,
            np.asarray(ev["positions"]),
            run_dir / "plots" / "trajectories.png",
            title=f"TD3 actors, lam {self.cfg.dvd_td3.lam}, seed {self.seed}, "
            f"step {int(state.step)}",
        )
        return {
            "steps": int(state.step),
            "return_max": float(ev["return_max"]),
            "return_mean": float(ev["return_mean"]),
            "returns": np.asarray(ev["returns"]),
            "reached_any": bool(ev["reached_any"]),
            "diversity": float(ev["diversity"]),
        }


# -- Ridge Rider -------------------------------------------------------------------------------


def _quartic(theta):
    return (theta[0] ** 2 - 1) ** 2 + (theta[1] ** 2 - 1) ** 2


@dataclass(frozen=True)
class RidgeRiderRunConfig:
    """Ridge Rider (exact, Algorithm 7) on the tree MDP of fig. 5.4 or a 2-D surface."""

    problem: Literal["tree", "surface", "quartic"] = "tree"
    """tree: fig. 5.4 binary tree; surface: fig. 5.3 2-D loss; quartic: (x^2-1)^2 + (y^2-1)^2."""
    depth: int = 6
    p_positive: float = 0.5
    mis_lambda: float = 2.0
    """Entropy weight of the MIS objective |grad L| - lambda H (tree only)."""
    checkpoint_every: int = 50
    """Rides per chunk: one checkpoint of the whole search per chunk (and one at the end)."""
    found_threshold: float = tm.FOUND_THRESHOLD
    """A positive leaf counts as found when a ride's solution reaches it with at least this
    probability (tree only; in [0.5, 1]). The summary also reports 0.9."""
    ridge_rider: Annotated[rr.RidgeRiderConfig, tyro.conf.arg(name="")] = field(
        default_factory=lambda: rr.RidgeRiderConfig(
            # the thesis' setting (sec. 5.4.2): T = 10^5, delta_break 0.95, N = 6, step
            # halving, EndRide on a lost ridge or no improvement. The project's earlier
            # variant, reported as an ablation: --delta-break 0.5 --degenerate-tol 0.05.
            alpha_max=8.0,
            alpha_min=1e-2,
            improve_tol=1e-4,
            descent_only=False,
            iterations=100_000,
            delta_break=0.95,
            degenerate_tol=0.0,
        )
    )
    """The budget is --iterations (one per tried step and per GetRidges); --seed seeds the
    tree's rewards, the random ridges and the matrix-free GetRidges."""

    def __post_init__(self) -> None:
        if self.problem == "tree" and not 1 <= self.depth <= 12:
            raise ValueError(f"--depth must be in 1..12 for the exact Hessian, got {self.depth}")
        if self.checkpoint_every < 1:
            raise ValueError(f"--checkpoint-every must be >= 1, got {self.checkpoint_every}")
        if not 0.5 <= self.found_threshold <= 1.0:
            raise ValueError(
                f"--found-threshold must be in [0.5, 1] (a policy reaching the leaf with at "
                f"least that probability), got {self.found_threshold}"
            )


class RidgeRiderJob(driver.Job):
    """One chunk is up to ``checkpoint_every`` rides; the state is the host-side search."""

    spec = driver.RunSpec(
        "ridge-rider",
        "ridge_rider.iterations",
        "iterations",
        primary="best_loss",
        resume_free=("checkpoint_every",),
        seed="ridge_rider.seed",
    )
    watch = ("end_loss",)

    def __init__(self, cfg: RidgeRiderRunConfig):
        self.cfg = cfg
        rcfg = cfg.ridge_rider
        self.rewards = None
        if cfg.problem == "tree":
            self.rewards = tm.random_tree(
                np.random.default_rng(rcfg.seed), cfg.depth, cfg.p_positive
            )
            self.loss, self.args = tm.tree_loss_fn, (jnp.asarray(self.rewards),)
        else:
            self.loss = tm.surface_loss if cfg.problem == "surface" else _quartic
            self.args = ()
            rcfg = dataclasses.replace(
                rcfg,
                record_paths=True,
                alpha_max=min(rcfg.alpha_max, 0.5),
                alpha_min=min(rcfg.alpha_min, 1e-4),
            )
        self.rcfg = rcfg
        self.chunk = rcfg.iterations  # rides, not iterations, bound a chunk: see advance

    def _start(self):
        if self.rewards is None:
            return jnp.zeros(2)
        return rr.find_mis(
            tm.tree_loss(self.rewards),
            tm.policy_entropy,
            jnp.zeros(tm.n_nodes(self.cfg.depth)),
            self.cfg.mis_lambda,
        )

    def init(self) -> rr.SearchState:
        # Rides and archived ridges never change once made: each is written once, in chunks
        # beside the checkpoints, and a checkpoint's host part is only the small index (the
        # live archive, RNG, counters and the chunks it needs), so a long search writes
        # O(rides) bytes instead of O(rides^2) (docs/benchmarks.md, Ridge Rider resume).
        self.store = rr_io.ChunkStore(self.run_dir / driver.runs.CHECKPOINT_DIR)
        return rr.init_search(self.loss, self._start(), self.rcfg, self.args)

    def checkpoint(self, state):
        return None, self.store.add(state)

    def restore(self, template, tree, host):
        manifest = driver.latest_checkpoint(self.run_dir)
        try:
            state = self.store.load(host, manifest.with_suffix(".npz"))
        except rr_io.SearchStateError as e:
            raise driver.RunDirError(str(e)) from e
        # the saved search must be this problem's (same start, loss and config but the budget)
        rr.check_resumable(
            self.loss,
            state.theta_start,
            dataclasses.replace(self.rcfg, iterations=state.config.iterations),
            self.args,
            state,
        )
        return state

    def extend(self, state, budget):
        state.config = dataclasses.replace(state.config, iterations=budget)
        return state

    def progress(self, state) -> int:
        # A finished search (empty archive) counts as the whole budget done.
        return state.config.iterations if state.finished() else state.iterations

    def advance(self, state, limit):
        rows = []
        for _ in range(self.cfg.checkpoint_every):
            if state.finished():
                break
            rows.append(self._row(rr.ride_next(self.loss, state, self.args)))
        return state, rows

    def _row(self, r: rr.Ride) -> dict[str, Any]:
        row = {
            "iteration": r.ride_id,
            "parent": r.parent,
            "fingerprint": [list(f) for f in r.fingerprint],
            "start_loss": r.start_loss,
            "end_loss": r.end_loss,
            "eigenvalue": r.eigenvalue,
            "steps": r.steps,
            "iterations": r.iterations,
            "reason": r.reason,
            "is_minimum": r.is_minimum,
        }
        if self.rewards is not None:
            probs = tm.leaf_probs(jnp.asarray(r.theta_solution), self.cfg.depth)
            row["leaf"] = int(jnp.argmax(probs))
            row["leaf_prob"] = float(probs[row["leaf"]])
            row["leaf_reward"] = float(self.rewards[row["leaf"]])
            # the leaf counts only if the solution actually reaches it (see found_threshold)
            row["found"] = row["leaf_reward"] > 0 and row["leaf_prob"] >= self.cfg.found_threshold
        else:
            row["theta_end"] = r.theta_end.tolist()
        if not math.isfinite(r.end_loss):
            raise driver.NonFiniteError(
                f"ride {r.ride_id} reached a non-finite loss; the run stops here and its last "
                "checkpoint is kept"
            )
        return row

    def postfix(self, row):
        return {"rides": str(row.get("iteration", -1) + 1)}

    def finish(self, run_dir: Path, state) -> dict[str, Any]:
        res = state.result()
        summary = {
            "rides": len(res.rides),
            "iterations": res.iterations,
            "archive_left": res.archive_left,
            "archive_dropped": res.archive_dropped,
            "minima": len(res.minima),
            "best_loss": min((r.end_loss for r in res.rides), default=None),
        }
        if self.rewards is not None:
            t = self.cfg.found_threshold
            found, total = tm.positive_leaves_found(res.solutions, self.rewards, t)
            found_09, _ = tm.positive_leaves_found(res.solutions, self.rewards, 0.9)
            summary.update(
                found_threshold=t,
                positive_leaves_found=found,
                positive_leaves=total,
                fraction_found=found / total,
                fraction_found_at_0_9=found_09 / total,
            )
        plots.plot_ridge_tree(res.rides, run_dir / "plots" / "ridge_tree.png")
        if self.rewards is None:
            plots.plot_surface_rides(
                lambda t: self.loss(t),
                res.rides,
                run_dir / "plots" / "surface.png",
                extent=6.0 if self.cfg.problem == "surface" else 1.6,
            )
        return summary

    def summary(self, result):
        return ", ".join(f"{k} {v}" for k, v in result.items() if k not in ("primary_metric",))
