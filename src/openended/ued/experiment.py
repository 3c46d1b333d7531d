"""The Python API behind ``openended train`` / ``eval``: a run directory from start to report."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended import driver, runs
from openended.ued.config import TEACHER_ALGOS, TrainConfig, config_from_dict
from openended.ued.domain import Domain
from openended.ued.train import BRANCH_NAMES, UEDState, UEDTrainer


def make_trainer(cfg: TrainConfig, domain: Domain | None = None) -> Any:
    """The trainer for ``cfg.algo``: the buffer curricula (on ``domain``, default the registered
    ``cfg.env``) or a level-building teacher (mazes only)."""
    if cfg.algo in TEACHER_ALGOS:
        from openended.ued.paired import PAIREDTrainer

        if domain is not None:
            raise ValueError(f"algo={cfg.algo!r} builds mazes itself: it takes no domain")
        return PAIREDTrainer(cfg)
    return UEDTrainer(cfg, domain)


class NonFiniteLossError(driver.NonFiniteError):
    """A loss became NaN or infinite: the run stops before the bad state is checkpointed."""


class StalledCurriculumError(ValueError):
    """A run budgeted in PPO updates makes neither updates nor buffer entries: it would loop
    forever (a generator whose levels the buffer already holds never fills it to min_fill)."""


# Chunks in a row without a PPO update or a new buffer entry before a run budgeted in updates
# stops: filling the buffer always adds levels unless every one is a duplicate.
STALL_CHUNKS = 10


SPEC = driver.RunSpec(
    command="train",
    budget="total_steps",
    unit="env steps",
    primary="aggregate.iqm.point",
    resume_free=("log_every", "checkpoint_every"),
)


# Folded into the seed for the final evaluation, so its episodes differ from training's.
EVAL_KEY_SALT = 10_000_019


def load_run_config(run_dir: str | Path) -> TrainConfig:
    path = Path(run_dir) / "config.json"
    if not path.exists():
        raise runs.RunDirError(f"{run_dir} is not a run directory: {path} does not exist")
    return config_from_dict(runs.read_json(path)["config"])


def _summarize(m: dict[str, np.ndarray], iteration: int, cfg: TrainConfig) -> dict[str, Any]:
    """One metrics line per chunk: means over the chunk, losses over the steps that trained.
    Steps skipped because an update budget was reached (``active`` 0) are left out."""
    if "active" in m:
        active = m.pop("active") > 0
        m = {k: v[active] for k, v in m.items()}
    trained = m["trained"] > 0
    row: dict[str, Any] = {"iteration": iteration, "env_steps": iteration * cfg.steps_per_iteration}
    for k, v in m.items():
        if k in ("trained", "branch") or not len(v):
            continue
        if k.startswith("editor/"):  # the learned editor trains on EDIT steps only
            edit = m["branch"] == BRANCH_NAMES.index("edit")
            if edit.any():
                row[k] = float(np.mean(v[edit]))
        elif k.startswith(("loss/", "ppo/")):
            if trained.any():
                row[k] = float(np.mean(v[trained]))
        elif k.startswith(("buffer/", "complexity/buffer")) or k == "lr":
            row[k] = float(v[-1])
        else:
            row[k] = float(np.mean(v))
    for i, name in enumerate(BRANCH_NAMES):
        row[f"steps/{name}"] = int(np.sum(m["branch"] == i))
    row["steps/trained"] = int(trained.sum())
    return row


def _buffer_fill(state: Any) -> int | None:
    """How many buffer slots hold a level (None for a trainer without a buffer)."""
    buffer = getattr(state, "buffer", None)
    return None if buffer is None else int(np.sum(jax.device_get(buffer.filled)))


def _check_finite(
    m: dict[str, np.ndarray], first_iteration: int, first_update: int, steps_per_iteration: int
) -> None:
    trained = m["trained"] > 0
    for k, v in m.items():
        if not k.startswith(("loss/", "editor/loss")):
            continue
        bad = np.nonzero(~np.isfinite(v) & (trained | k.startswith("editor/")))[0]
        if bad.size:
            i = int(bad[0])
            update = first_update + int(trained[:i].sum())
            raise NonFiniteLossError(
                f"{k} is {v[i]} at PPO update {update} (training step {first_iteration + i}, "
                f"env step {(first_iteration + i) * steps_per_iteration}); the run stops here "
                "and its last checkpoint is kept. Lower ppo.lr or check the config"
            )


class TrainJob(driver.Job):
    """``openended train``: a curriculum (or a teacher) on a jittable domain (mazes, lava grids
    or a user's ``domain``)."""

    spec = SPEC

    def __init__(self, cfg: TrainConfig, domain: Domain | None = None):
        self.cfg = cfg.validate(check_env=domain is None)
        if cfg.seeds:
            raise ValueError(
                f"seeds={list(cfg.seeds)} is a seed group: it runs as "
                "openended.ued.seed_group.SeedGroupJob (make_train_job picks the job)"
            )
        self.trainer = make_trainer(cfg, domain)
        self.spi = cfg.steps_per_iteration
        # A budget in PPO updates counts progress in updates: a chunk is log_every training
        # steps, of which some may take no gradient (filling the buffer, editing).
        self.by_updates = cfg.total_updates is not None
        if self.by_updates:
            self.spec = dataclasses.replace(SPEC, budget="total_updates", unit="PPO updates")
        self.chunk = cfg.log_every if self.by_updates else cfg.log_every * self.spi
        self.checkpoint_every = cfg.checkpoint_every
        self.watch = ("loss/", "editor/loss")
        self._stalled = 0  # chunks in a row without progress (STALL_CHUNKS)

    @property
    def budget(self) -> int:  # env steps: whole training steps, the last one may pass it
        if self.by_updates:
            return int(self.cfg.total_updates)
        return self.cfg.num_iterations * self.spi

    def init(self) -> Any:  # UEDState, or PAIRED's TeacherState
        return self.trainer.init(jax.random.PRNGKey(self.cfg.seed))

    def restore(self, template: UEDState, tree: UEDState, host: Any) -> UEDState:
        # device_put, not jnp.asarray: JAX stages a numpy array through a compiled identity
        # program, one per leaf shape (~25 tiny compiles a restore); a transfer gives the same
        # arrays (dtype, weak type, placement)
        return jax.device_put(tree)

    def progress(self, state: UEDState) -> int:
        if self.by_updates:
            return int(state.grad_updates)
        return int(state.iteration) * self.spi

    def advance(self, state: UEDState, limit: int) -> tuple[UEDState, list[dict[str, Any]]]:
        it, updates_before = int(state.iteration), int(state.grad_updates)
        rows = self.first_rows(state)
        t0 = time.perf_counter()
        if self.by_updates:
            n = self.cfg.log_every
            target = jnp.asarray(updates_before + limit, jnp.int32)
            filled_before = _buffer_fill(state)
            state, m = self.trainer.train_chunk_to(state, n, target)
            self._check_stall(state, updates_before, filled_before)
        else:
            n = max(1, limit // self.spi)
            state, m = self.trainer.train_chunk(state, n)
        m = jax.device_get(m)  # blocks until the chunk has really run
        dt = time.perf_counter() - t0
        return state, [*rows, self.chunk_row(state, m, it, updates_before, dt)]

    def first_rows(self, state: UEDState) -> list[dict[str, Any]]:
        """Before the first chunk, the curve's first point: the untrained policy."""
        if self.cfg.curve_every and int(state.iteration) == 0:
            return [{"iteration": 0, "env_steps": 0, "grad_updates": 0, **self.curve(state)}]
        return []

    def chunk_row(
        self, state: UEDState, m: dict[str, np.ndarray], it: int, updates_before: int, dt: float
    ) -> dict[str, Any]:
        """The metrics line of a chunk that took ``state`` from training step ``it`` and
        ``updates_before`` PPO updates to where it is, with the chunk's host metrics ``m``."""
        _check_finite(m, it, updates_before, self.spi)
        steps = int(state.iteration) - it
        row = _summarize(m, int(state.iteration), self.cfg)
        row.update({"steps_per_s": steps * self.spi / dt, "grad_updates": int(state.grad_updates)})
        k, updates = self.cfg.curve_every, int(state.grad_updates)
        if k and (updates // k > updates_before // k or self.progress(state) >= self.budget):
            row.update(self.curve(state))
        return row

    def _check_stall(self, state: Any, updates_before: int, filled_before: int | None) -> None:
        stalled = int(state.grad_updates) == updates_before
        stalled &= filled_before is not None and _buffer_fill(state) == filled_before
        self._stalled = self._stalled + 1 if stalled else 0
        if self._stalled >= STALL_CHUNKS:
            u = self.cfg.ued
            raise StalledCurriculumError(
                f"no PPO update and no new buffer level in {STALL_CHUNKS} chunks of "
                f"{self.cfg.log_every} training steps (buffer {filled_before} of "
                f"{u.buffer_size} levels, replays start at ued.min_fill={u.min_fill}): the "
                "generator's levels are all already in the buffer. Lower --ued.min-fill, use a "
                "generator with more distinct levels, or budget the run in env steps "
                "(--total-steps)"
            )

    def curve(self, state: UEDState) -> dict[str, Any]:
        """One point of the learning curves: zero-shot solved rate per eval-suite level."""
        cfg, updates = self.cfg, int(state.grad_updates)
        key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 7_919 + updates)
        rates = self.trainer.domain.curve(
            self.trainer.net,
            state.train_state.params,
            key,
            list(cfg.eval_suite) or None,
            cfg.curve_episodes,
        )
        return {
            "curve/update": updates,
            **{f"curve/{name}": r for name, r in rates.items()},
            "curve/mean": float(np.mean(list(rates.values()))),
        }

    def postfix(self, row: dict[str, Any]) -> dict[str, str]:
        return {
            "sps": f"{row['steps_per_s']:.0f}",
            "ret": f"{row['train/return']:.2f}",
            "solved": f"{row['train/solved_rate']:.2f}",
        }

    def finish(self, run_dir: Path, state: UEDState) -> dict[str, Any]:
        result = eval_result(self.cfg, self.trainer, state)
        write_pictures(run_dir, self.cfg, self.trainer, state)
        return result

    def after_eval(self, run_dir: Path, state: UEDState, result: dict[str, Any]) -> None:
        from openended.ued.report import write_report

        write_report(run_dir)

    def summary(self, result: dict[str, Any]) -> str:
        iqm = result["aggregate"]["iqm"]
        return (
            f"zero-shot solved rate IQM {iqm['point']:.3f} [{iqm['ci'][0]:.3f}, {iqm['ci'][1]:.3f}]"
        )


def train(
    cfg: TrainConfig,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    evaluate: bool = True,
    stop_after_chunks: int | None = None,
    domain: Domain | None = None,
) -> Path:
    """Train (or resume) a run in ``out``; evaluates and writes the report when it finishes.

    ``domain`` trains on a domain instance instead of the registered ``cfg.env`` (resume it
    with the same instance). ``stop_after_chunks`` stops early after that many chunks, as
    Ctrl-C would (tests).
    """
    stop = None
    if stop_after_chunks is not None:
        stop = lambda chunks, row: chunks >= stop_after_chunks  # noqa: E731
    job = TrainJob(cfg, domain)
    return driver.run(job, out, resume, progress, evaluate, on_chunk=stop).run_dir


def restore_run(run_dir: str | Path) -> tuple[TrainConfig, UEDTrainer, UEDState]:
    """The config, trainer and latest checkpointed state of a run directory."""
    cfg = load_run_config(run_dir)
    job = TrainJob(cfg)
    ckpt = driver.latest_checkpoint(Path(run_dir))
    if ckpt is None:
        raise runs.RunDirError(f"{run_dir} has no checkpoint to evaluate yet")
    template = job.init()
    _, tree, _ = driver.load_checkpoint(ckpt, template)
    return cfg, job.trainer, job.restore(template, tree, None)


def evaluate_run(
    run_dir: str | Path, episodes: int | None = None, names: list[str] | None = None
) -> dict[str, Any]:
    """Re-evaluate a run's latest checkpoint (``openended eval``) and rewrite its eval.json
    (holding the run's lock, so a run still in progress is not raced)."""
    if load_run_config(run_dir).seeds:  # (and a clear error for a directory with no run)
        raise runs.RunDirError(
            f"{run_dir} holds a group of seeds, one run directory each: evaluate one of them "
            f"(openended eval {Path(run_dir) / 'seed-N'})"
        )
    with driver.RunLock(Path(run_dir)):
        return _evaluate_run(run_dir, episodes, names)


def _evaluate_run(run_dir, episodes, names) -> dict[str, Any]:
    cfg, trainer, state = restore_run(run_dir)
    result = eval_result(cfg, trainer, state, episodes, names)
    job = TrainJob(cfg)
    result = {
        "primary_metric": SPEC.primary,
        driver.budget_key(job.spec): job.progress(state),
        **result,
    }
    runs.write_json(Path(run_dir) / "eval.json", result)
    return result


def eval_result(
    cfg: TrainConfig,
    trainer: UEDTrainer,
    state: UEDState,
    episodes: int | None = None,
    names: list[str] | None = None,
) -> dict[str, Any]:
    from openended.evaluate.stats import summarize_run_eval

    episodes = episodes or cfg.eval_episodes
    key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), EVAL_KEY_SALT)
    levels = trainer.domain.evaluate(
        trainer.net, state.train_state.params, key, names or list(cfg.eval_suite) or None, episodes
    )
    # the suite's horizon where its levels share one (MiniGrid plays the official 100 steps
    # whatever max_episode_steps says), else the training episodes' length
    horizons = {r["horizon"] for r in levels.values()}
    return {
        "horizon": horizons.pop() if len(horizons) == 1 else cfg.max_episode_steps,
        "horizon_note": "each level's own horizon is in levels[name]['horizon']",
        "episodes_per_level": episodes,
        "checkpoint_update": int(state.grad_updates),
        "checkpoint_iteration": int(state.iteration),
        "env_steps": int(state.iteration) * cfg.steps_per_iteration,
        "levels": levels,
        "aggregate": summarize_run_eval(levels),
    }


def write_pictures(run_dir: Path, cfg: TrainConfig, trainer: UEDTrainer, state: UEDState) -> None:
    """The buffer gallery (highest-scoring levels, where the domain renders levels) and, on
    mazes and lava grids, a GIF of the agent on a held-out level."""
    from openended.envs.maze_render import save_level_gallery

    domain = trainer.domain
    if hasattr(state, "last_levels"):  # a teacher: its latest designs, by its return
        from openended.envs import maze as mz

        last, scores = jax.device_get((state.last_levels, state.last_scores))
        top = np.argsort(-scores)[:16]
        levels = [mz.index_level(last, int(i)) for i in top]
        titles = [
            f"teacher return {scores[i]:.3f}\nwalls {int(last.wall_map[i].sum())}" for i in top
        ]
        save_level_gallery(levels, titles, run_dir / "buffer_gallery.png", ncols=8)
    elif domain.provides("render"):
        from openended.ued.pictures import save_buffer_gallery

        gallery = run_dir / "buffer_gallery.png"
        save_buffer_gallery(state.buffer, domain.render, gallery, domain.counts)
    if domain.name in ("maze", "lava"):
        _write_episode_gif(run_dir, cfg, trainer, state)


def _write_episode_gif(run_dir: Path, cfg: TrainConfig, trainer: Any, state: Any) -> None:
    from openended.envs.maze_render import render_episode, save_gif
    from openended.ued.zeroshot import record_episode

    suite = trainer.domain.heldout
    if trainer.domain.name == "lava":
        name = "LavaCrossingS9N2"
    else:
        name = "SixteenRooms" if "SixteenRooms" in suite.levels else sorted(suite.levels)[0]
    entry = suite.levels[name]
    key = jax.random.PRNGKey(cfg.seed)
    level = entry.sample(key)
    states, info = record_episode(
        trainer.net, state.train_state.params, level, entry.max_steps, key, suite
    )
    if trainer.domain.name == "lava":
        from openended.envs import lava

        frames = [
            lava.render_level(level, agent_pos=np.asarray(p))
            for p in jax.device_get(states.agent_pos)
        ]
    else:
        frames = render_episode(states)
    save_gif(frames, run_dir / "episode.gif")
    runs.write_json(run_dir / "episode.json", {"level": name, **info})


def finish_run(run_dir: Path, trainer: UEDTrainer, state: UEDState) -> None:
    """Evaluation, pictures and report of a state, as at the end of a run."""
    from openended.ued.report import write_report

    job = TrainJob(trainer.cfg)
    result = job.finish(run_dir, state)
    result = {
        "primary_metric": SPEC.primary,
        driver.budget_key(job.spec): job.progress(state),
        **result,
    }
    runs.write_json(run_dir / "eval.json", result)
    write_report(run_dir)


__all__ = [
    "TrainJob",
    "train",
    "evaluate_run",
    "restore_run",
    "finish_run",
    "NonFiniteLossError",
    "StalledCurriculumError",
]
