"""``openended dvd`` (DvD-ES / ES / novelty search on the point maze), ``openended dvd td3``
(DvD-TD3 / TD3) and ``openended ridge-rider`` (Ridge Rider on the tree MDP or the 2-D
surfaces). Each writes a run directory: config.json (config, seed, versions), metrics.jsonl,
and pictures under plots/."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import jax
import jax.numpy as jnp
import numpy as np
import tyro

from openended import runs
from openended.diversity import dvd_es as de
from openended.diversity import dvd_td3 as dt
from openended.diversity import plots
from openended.diversity import ridge_rider as rr
from openended.diversity import ridge_rider_io as rr_io
from openended.diversity import tree_mdp as tm


@dataclass
class DvdCommand:
    """Train a population on the deceptive point maze with DvD-ES, ES or novelty search."""

    out: Path
    """Run directory (must not exist unless --resume)."""
    config: Annotated[de.DvDESConfig, tyro.conf.arg(name="")] = dataclasses.field(
        default_factory=de.DvDESConfig
    )
    iterations: int = 300
    log_every: int = 10
    """Iterations per jitted chunk; one metrics line and one checkpoint per chunk."""
    resume: bool = False
    """Continue the run in --out from its last checkpoint (only --iterations may change)."""


def _finite(tree) -> bool:
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree))


@dataclass
class DvdTD3Command:
    """Train DvD-TD3 (lam > 0) or TD3 with the same number of actors (lam = 0) on the maze."""

    out: Path
    config: Annotated[dt.DvDTD3Config, tyro.conf.arg(name="")] = dataclasses.field(
        default_factory=dt.DvDTD3Config
    )
    log_every: int = 1000
    """Environment steps per jitted chunk; one evaluation, metrics line and checkpoint each."""
    resume: bool = False


def dvd_td3_main(argv: list[str]) -> int:
    cmd = tyro.cli(DvdTD3Command, args=argv, prog="openended dvd td3")
    if cmd.log_every < 1:
        raise ValueError(f"--log-every must be >= 1, got {cmd.log_every}")
    run_dir = runs.prepare_run_dir(cmd.out, cmd.resume)
    cfg = cmd.config
    if cmd.resume:
        saved = runs.read_json(run_dir / "config.json")["config"]
        td3_cfg = dt.TD3Config(
            **{**saved["dvd_td3"]["td3"], "hidden": tuple(saved["dvd_td3"]["td3"]["hidden"])}
        )
        cfg = dt.DvDTD3Config(
            **{**saved["dvd_td3"], "td3": td3_cfg, "total_steps": cfg.total_steps}
        )
        cmd.log_every = saved["log_every"]
    else:
        runs.write_config(
            run_dir, {"dvd_td3": dataclasses.asdict(cfg), "log_every": cmd.log_every}, cfg.seed
        )
    algo = dt.DvDTD3(cfg)
    state = algo.init(jax.random.PRNGKey(cfg.seed))
    probe = dt.probe_states(jax.random.PRNGKey(12345))
    log = runs.MetricsLog(run_dir)
    ckpt = runs.latest_checkpoint(run_dir) if cmd.resume else None
    if ckpt is not None:
        state = runs.load_checkpoint(ckpt, state)
        log.truncate_after(int(state.step))
        print(f"resuming {run_dir} at step {int(state.step)}")
    while int(state.step) < cfg.total_steps:
        n = min(cmd.log_every, cfg.total_steps - int(state.step))
        state, m = algo.run(state, n)
        if not _finite(state.agents.actor) or not _finite(state.agents.critic):
            raise ValueError(f"non-finite network weights at step {int(state.step)}; stopping")
        ev = algo.evaluate(state, probe)
        row = {
            "iteration": int(state.step),
            "return_mean": float(ev["return_mean"]),
            "return_max": float(ev["return_max"]),
            "diversity": float(ev["diversity"]),
            "reached_any": bool(ev["reached_any"]),
            "critic_loss": float(jnp.nanmean(m["critic_loss"])),
        }
        log.append(row)
        runs.save_checkpoint(run_dir, int(state.step), state)
        print(
            f"[lam {cfg.lam}] step {row['iteration']:6d}  return mean {row['return_mean']:.1f}"
            f"  max {row['return_max']:.1f}  det K {row['diversity']:.3f}  "
            f"goal {'yes' if row['reached_any'] else 'no'}"
        )
    ev = algo.evaluate(state, probe)
    runs.write_json(
        run_dir / "eval.json",
        {
            "steps": int(state.step),
            "returns": np.asarray(ev["returns"]),
            "reached_any": bool(ev["reached_any"]),
            "diversity": float(ev["diversity"]),
        },
    )
    plots.plot_maze_trajectories(
        algo.env,
        np.asarray(ev["positions"]),
        run_dir / "plots" / "trajectories.png",
        title=f"TD3 actors, lam {cfg.lam}, seed {cfg.seed}, step {int(state.step)}",
    )
    print(f"run directory: {run_dir}")
    return 0


def dvd_main(argv: list[str]) -> int:
    if argv[:1] == ["td3"]:
        return dvd_td3_main(argv[1:])
    cmd = tyro.cli(DvdCommand, args=argv, prog="openended dvd")
    if cmd.iterations < 1 or cmd.log_every < 1:
        raise ValueError(
            f"--iterations and --log-every must be >= 1, got {cmd.iterations}, {cmd.log_every}"
        )
    run_dir = runs.prepare_run_dir(cmd.out, cmd.resume)
    cfg = cmd.config
    if cmd.resume:
        saved = runs.read_json(run_dir / "config.json")["config"]
        cfg = de.DvDESConfig(**saved["es"])
        cmd.log_every = saved["log_every"]
    else:
        runs.write_config(
            run_dir,
            {
                "es": dataclasses.asdict(cfg),
                "iterations": cmd.iterations,
                "log_every": cmd.log_every,
            },
            cfg.seed,
        )
    algo = de.PopulationES(cfg)
    state = algo.init(jax.random.PRNGKey(cfg.seed))
    log = runs.MetricsLog(run_dir)
    done = 0
    ckpt = runs.latest_checkpoint(run_dir) if cmd.resume else None
    if ckpt is not None:
        state = runs.load_checkpoint(ckpt, state)
        done = int(state.iteration)
        log.truncate_after(done)
        print(f"resuming {run_dir} at iteration {done}")
    while done < cmd.iterations:
        n = min(cmd.log_every, cmd.iterations - done)
        state, m = algo.run(state, n)
        if not _finite(state.params):
            raise ValueError(f"non-finite parameters at iteration {done + n}; stopping the run")
        done += n
        row = {
            "iteration": done,
            "reward_max": float(m["reward_max"][-1]),
            "reward_mean": float(m["reward_mean"][-1]),
            "diversity": float(m["diversity"][-1]),
            "lambda": float(jnp.mean(m["lambda"])),
            "reached_any": bool(jnp.any(m["reached_any"])),
        }
        log.append(row)
        runs.save_checkpoint(run_dir, done, state)
        print(
            f"[{cfg.method}] it {done:5d}  best {row['reward_max']:+.3f}  "
            f"mean {row['reward_mean']:+.3f}  det K {row['diversity']:.3f}  "
            f"lambda {row['lambda']:.2f}  goal {'yes' if row['reached_any'] else 'no'}"
        )
    ev = algo.evaluate(state)
    rows = log.read()
    result = {
        "iterations": done,
        "reached_final": bool(ev["reached_any"]),
        "reached_ever": any(r["reached_any"] for r in rows),
        "reward_max": float(ev["reward_max"]),
        "reward_mean": float(ev["reward_mean"]),
        "diversity": float(ev["diversity"]),
        "final_positions": np.asarray(ev["positions"][:, -1]),
    }
    runs.write_json(run_dir / "eval.json", result)
    plots.plot_maze_trajectories(
        algo.env,
        np.asarray(ev["positions"]),
        run_dir / "plots" / "trajectories.png",
        title=f"{cfg.method}, seed {cfg.seed}, iteration {done}",
    )
    plots.plot_es_curves(rows, run_dir / "plots" / "curves.png")
    print(
        f"run directory: {run_dir}\n  goal reached: ever {result['reached_ever']}, "
        f"final {result['reached_final']}; det K {result['diversity']:.3f}"
    )
    return 0


@dataclass
class RidgeRiderCommand:
    """Ridge Rider (exact, Algorithm 7) on the tree MDP of fig. 5.4 or a 2-D surface."""

    out: Path
    problem: Literal["tree", "surface", "quartic"] = "tree"
    """tree: fig. 5.4 binary tree; surface: fig. 5.3 2-D loss; quartic: (x^2-1)^2 + (y^2-1)^2."""
    depth: int = 6
    p_positive: float = 0.5
    mis_lambda: float = 2.0
    """Entropy weight of the MIS objective |grad L| - lambda H (tree only)."""
    config: Annotated[rr.RidgeRiderConfig, tyro.conf.arg(name="")] = dataclasses.field(
        default_factory=lambda: rr.RidgeRiderConfig(
            alpha_max=8.0,
            alpha_min=1e-2,
            improve_tol=1e-4,
            descent_only=False,
            budget=3000,
            delta_break=0.5,
            degenerate_tol=0.05,
        )
    )
    checkpoint_every: int = 50
    """Rides between checkpoints of the search state (one more is written at the end)."""
    resume: bool = False
    """Continue the run in --out from its last checkpoint; the config must be the saved one
    (only --checkpoint-every may change)."""


# Not part of a run's identity: may differ between the original run and its --resume.
_RESUME_FREE = ("out", "resume", "checkpoint_every")


def _quartic(theta):
    return (theta[0] ** 2 - 1) ** 2 + (theta[1] ** 2 - 1) ** 2


def _rr_config(cmd: RidgeRiderCommand) -> dict:
    mine = {k: v for k, v in dataclasses.asdict(cmd).items() if k not in ("config", "resume")}
    return {**mine, "out": str(cmd.out), "ridge_rider": dataclasses.asdict(cmd.config)}


def _check_rr_resume(run_dir: Path, cmd: RidgeRiderCommand) -> None:
    runs.refuse_changed_config(
        run_dir,
        _rr_config(cmd),
        may_change=_RESUME_FREE,
        hint="resume with the same flags (only --checkpoint-every may change)",
    )
    if (run_dir / "summary.json").exists():
        raise runs.RunDirError(f"{run_dir} is a finished run (summary.json exists)")


def ridge_rider_main(argv: list[str]) -> int:
    cmd = tyro.cli(RidgeRiderCommand, args=argv, prog="openended ridge-rider")
    if cmd.problem == "tree" and not 1 <= cmd.depth <= 12:
        raise ValueError(f"--depth must be in 1..12 for the exact Hessian, got {cmd.depth}")
    if cmd.checkpoint_every < 1:
        raise ValueError(f"--checkpoint-every must be >= 1, got {cmd.checkpoint_every}")
    run_dir = runs.prepare_run_dir(cmd.out, cmd.resume)
    cfg = cmd.config
    seed = cfg.seed  # seeds the tree's rewards and the random ridges
    if cmd.resume:
        _check_rr_resume(run_dir, cmd)
    else:
        runs.write_config(run_dir, _rr_config(cmd), seed)
    log = runs.MetricsLog(run_dir)
    rewards = None
    if cmd.problem == "tree":
        rewards = tm.random_tree(np.random.default_rng(seed), cmd.depth, cmd.p_positive)
        loss, args = tm.tree_loss_fn, (jnp.asarray(rewards),)
        start = rr.find_mis(
            tm.tree_loss(rewards),
            tm.policy_entropy,
            jnp.zeros(tm.n_nodes(cmd.depth)),
            cmd.mis_lambda,
        )
    else:
        loss, args = (tm.surface_loss if cmd.problem == "surface" else _quartic), ()
        start = jnp.zeros(2)
        cfg = dataclasses.replace(
            cfg,
            record_paths=True,
            alpha_max=min(cfg.alpha_max, 0.5),
            alpha_min=min(cfg.alpha_min, 1e-4),
        )
    state = None
    ckpts = rr_io.Checkpoints(run_dir / runs.CHECKPOINT_DIR)
    if cmd.resume:
        ckpt = ckpts.latest()
        if ckpt is None:
            print(f"{run_dir} has no checkpoint yet: starting the search from the beginning")
            log.truncate_after(-1)
        else:
            try:
                state = ckpts.load(ckpt)
            except rr_io.SearchStateError as e:
                raise runs.RunDirError(str(e)) from e
            # metrics rows are keyed by ride id: drop the rides done after the checkpoint
            log.truncate_after(len(state.rides) - 1)
            print(f"resuming {run_dir} after ride {len(state.rides)} ({state.iterations} its)")

    def on_ride(r: rr.Ride) -> None:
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
        if rewards is not None:
            row["leaf"] = int(tm.reached_leaf(jnp.asarray(r.theta_solution), cmd.depth))
            row["leaf_reward"] = float(rewards[row["leaf"]])
        else:
            row["theta_end"] = r.theta_end.tolist()
        if not math.isfinite(r.end_loss):
            raise ValueError(f"ride {r.ride_id} reached a non-finite loss; stopping")
        log.append(row)

    def after_ride(st: rr.SearchState) -> None:
        if len(st.rides) % cmd.checkpoint_every == 0:
            ckpts.save(st)

    if state is None:
        state = rr.init_search(loss, start, cfg, args)
    res = rr.ridge_rider(
        loss, start, cfg, on_ride=on_ride, args=args, state=state, after_ride=after_ride
    )
    ckpts.save(state)
    summary = {
        "rides": len(res.rides),
        "iterations": res.iterations,
        "archive_left": res.archive_left,
        "minima": len(res.minima),
        "best_loss": min((r.end_loss for r in res.rides), default=None),
    }
    if rewards is not None:
        found, total = tm.positive_leaves_found(res.solutions, rewards)
        summary.update(
            positive_leaves_found=found, positive_leaves=total, fraction_found=found / total
        )
    runs.write_json(run_dir / "summary.json", summary)
    plots.plot_ridge_tree(res.rides, run_dir / "plots" / "ridge_tree.png")
    if rewards is None:
        plots.plot_surface_rides(
            lambda t: loss(t),
            res.rides,
            run_dir / "plots" / "surface.png",
            extent=6.0 if cmd.problem == "surface" else 1.6,
        )
    print(f"run directory: {run_dir}")
    for k, v in summary.items():
        print(f"  {k}: {v}")
    return 0
