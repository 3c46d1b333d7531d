"""Several seeds of one ``train`` config in one jitted program (``openended train --seeds``).

The jitted trainer's step (:mod:`openended.ued.train`, or PAIRED's) is ``jax.vmap``-ed over a
leading seed axis of the whole train state (parameters, optimiser, level buffer, RNG key,
counters), so the seeds share one compile, one loop and one progress bar, and every matmul is
as many times wider as there are seeds. Each seed keeps its own numbers: its initial state is
``trainer.init(PRNGKey(seed))`` exactly as a single run's, its key stream, replay decisions and
budget are its own, and a run budgeted in PPO updates stops each seed at exactly that many
(a seed that is done idles through the group's later chunks, as in
:func:`~openended.ued.train.chunk_to_updates`).

On disk a group is one driver run directory (``config.json`` with ``seeds``, the group's
checkpoints, ``run.lock``, a ``metrics.jsonl`` whose lines hold every seed's line under
``seeds``) holding one complete run directory per seed, ``seed-<N>/`` (its own config.json with
its seed, metrics.jsonl, eval.json, a final checkpoint, report and plots: ``openended eval`` and
``report`` work on it, and it resumes alone as a single run), plus ``summary/``, the seeds
compared as ``openended compare`` does (IQM with bootstrap CIs, curves with a band). The group's
checkpoint is the truth: the seeds' metrics files are rewritten from the group's metrics at
every checkpoint and at the end, so an interrupted and resumed group equals the uninterrupted one.

On a CPU the group's step is :func:`unrolled_step`, every seed's own step written out in the
program (bit-identical to the single runs; XLA runs the seeds side by side). Elsewhere it is
vmapped, and the cost of ``vmap`` is the replay decision: it is per seed, so under ``vmap`` the
single run's ``lax.switch`` between NEW, REPLAY and EDIT would run every branch and select; the
vmapped step is therefore :func:`merged_group_step` (one rollout per seed and step, the PPO
update batched and skipped where no seed trains) wherever the trainer has a merged step.
``SeedGroupTrainer(shared_schedule=True)`` offers the seeds one shared kind of step instead,
for throughput studies (``benchmarks/bench_seeds_in_one.py`` measures them all).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended import driver, runs
from openended.atomic import atomic_write_text
from openended.ued.config import TrainConfig
from openended.ued.domain import Domain
from openended.ued.experiment import (
    SPEC,
    NonFiniteLossError,
    StalledCurriculumError,
    TrainJob,
    _buffer_fill,
)
from openended.ued.train import REPLAY, chunk_to_updates

SUMMARY_DIR = "summary"


def seed_dir(group_dir: str | Path, seed: int) -> Path:
    """The run directory of ``seed`` inside a group's directory."""
    return Path(group_dir) / f"seed-{seed}"


def stack(states: list[Any]) -> Any:
    """Per-seed states as one state with a leading seed axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states)


def unstack(states: Any, i: int) -> Any:
    """Seed ``i``'s state out of a stacked one."""
    return jax.tree.map(lambda x: x[i], states)


# The job's host side builds the group from its seeds' states and takes each seed's state out
# of it every chunk: as one compiled program each (the seed index an argument), not op by op,
# which compiled a stack, dynamic_slice and squeeze per leaf shape (~60 small programs for a
# maze trainer's state). The same arrays.
_stack_seeds = jax.jit(lambda *states: stack(list(states)))
_seed_state = jax.jit(unstack)


class SeedGroupTrainer:
    """``trainer``'s chunk functions over the seeds' stacked states, in one program.

    ``train_chunk(states, n)`` and ``train_chunk_to(states, n, targets)`` (one PPO-update target
    per seed) are the single trainer's, with a leading seed axis on the state, the targets and
    the metrics. The step is one of: every seed's own step written out (``unrolled``, the
    default on a CPU), the merged step vmapped (``merged``, the default elsewhere), the single
    run's step vmapped whole (``merged=False``), or one kind for all (``shared_schedule``)."""

    def __init__(
        self,
        trainer: Any,
        seeds: tuple[int, ...],
        merged: bool | None = None,
        shared_schedule: bool = False,
        unrolled: bool | None = None,
    ):
        self.trainer = trainer
        self.seeds = tuple(seeds)
        if unrolled is None:  # the default on a CPU, unless another formulation is asked for
            unrolled = merged is None and not shared_schedule and jax.default_backend() == "cpu"
        self.unrolled = unrolled
        """Whether the seeds' steps are written out one per seed inside the one program (no
        ``vmap``: each seed's own ``train_step``, its ``lax.switch`` a real branch, its matmuls
        unbatched but free for XLA to run side by side), at a compile that grows with the
        seeds; see :func:`unrolled_step`. The default on a CPU, where it is faster than the
        vmapped step (docs/architecture.md) and bit-identical to the single runs; elsewhere the
        vmapped merged step, whose batched matmuls an accelerator runs well."""
        can_merge = getattr(trainer, "can_merge", False)
        if merged and not can_merge:
            raise ValueError(f"merged=True is invalid for {type(trainer).__name__}: no merged_step")
        if shared_schedule and not hasattr(trainer, "branches"):
            raise ValueError(
                f"shared_schedule=True is invalid for {type(trainer).__name__}: its step has no "
                "kinds to share"
            )
        if merged is None:
            merged = can_merge and not shared_schedule and not unrolled
        self.merged = merged
        """Whether the step is the trainer's ``merged_step`` (one rollout and one update per
        step whatever each seed's kind) rather than its ``train_step`` (a ``lax.switch``, which
        under ``vmap`` runs every kind)."""
        self.shared_schedule = shared_schedule
        """Whether the seeds take one kind of step together (:func:`shared_schedule_step`):
        not each seed's own decisions, so not a seed's single run; for throughput studies."""
        # a group-level step, (states, which seeds still train) -> (states, metrics), or None
        # for the single run's train_step vmapped whole
        group_step = None
        if unrolled:

            def group_step(states: Any, active: jax.Array) -> tuple[Any, dict]:
                return unrolled_step(trainer, states, len(self.seeds))
        elif shared_schedule:
            # the first seed still training decides (a seed that is done keeps its key)
            def group_step(states: Any, active: jax.Array) -> tuple[Any, dict]:
                return shared_schedule_step(trainer, states, jnp.argmax(active))
        elif self.merged:

            def group_step(states: Any, active: jax.Array) -> tuple[Any, dict]:
                return merged_group_step(trainer, states, active)

        def chunk(states: Any, n: int) -> tuple[Any, dict[str, jax.Array]]:
            if group_step is not None:
                every = jnp.ones(len(self.seeds), bool)
                body = lambda c, _: group_step(c, every)  # noqa: E731
                return _seed_major(jax.lax.scan(body, states, None, length=n))

            def one(s: Any) -> tuple[Any, dict[str, jax.Array]]:
                return jax.lax.scan(lambda c, _: trainer.train_step(c), s, None, length=n)

            return jax.vmap(one)(states)

        def chunk_to(states: Any, n: int, targets: jax.Array) -> tuple[Any, dict]:
            if group_step is not None:
                return _seed_major(_group_chunk_to(group_step, states, n, targets))
            step = trainer.train_step
            return jax.vmap(lambda s, t: chunk_to_updates(step, s, n, t))(states, targets)

        self.train_chunk = jax.jit(chunk, static_argnums=1, donate_argnums=0)
        self.train_chunk_to = jax.jit(chunk_to, static_argnums=1, donate_argnums=0)

    def init(self) -> Any:
        # one seed at a time, as a single run initialises (a vmapped flax init with orthogonal
        # initialisers can hang XLA on CPU: README, "Known problem")
        return _stack_seeds(*[self.trainer.init(jax.random.PRNGKey(s)) for s in self.seeds])


def shared_schedule_step(
    trainer: Any, states: Any, lead: jax.Array | int = 0
) -> tuple[Any, dict[str, jax.Array]]:
    """One step of every seed, all of one kind: seed ``lead``'s replay coin decides, a replay
    only where every seed's buffer can replay, and only that kind's branch runs (batched over
    the seeds), as in a single run; each seed keeps its own keys, levels and buffer."""
    keys = jax.vmap(lambda k: jax.random.split(k, 3))(states.key)
    key, k_branch, k_step = keys[:, 0], keys[:, 1], keys[:, 2]
    cur = trainer.curriculum
    branch = cur.next_kind(
        states.last_branch[lead] == REPLAY,
        jnp.all(jax.vmap(cur.can_replay)(states.buffer)),
        lambda: jax.random.uniform(k_branch[lead]) < trainer.cfg.ued.replay_prob,
    )
    kinds = [jax.vmap(b) for b in trainer.branches(trainer.cfg.ppo)]
    new_states, m = jax.lax.switch(branch, kinds, states, k_step)
    tail = jax.vmap(trainer._step_tail, in_axes=(0, 0, None, 0, 0))
    return tail(states, new_states, branch, key, m)


def unrolled_step(trainer: Any, states: Any, n: int) -> tuple[Any, dict[str, jax.Array]]:
    """Every seed's own ``train_step``, one after the other in the program: the single run's
    operations on each seed's state, so XLA may run the seeds' independent work concurrently."""
    outs = [trainer.train_step(unstack(states, i)) for i in range(n)]
    return stack([o[0] for o in outs]), stack([o[1] for o in outs])


def merged_group_step(
    trainer: Any, states: Any, active: jax.Array
) -> tuple[Any, dict[str, jax.Array]]:
    """The trainer's ``merged_step`` for every seed, whose PPO update (batched over the seeds)
    runs only when one of the ``active`` seeds trains on this step: ACCEL's and Robust PLR's new
    and edit steps take none, and with a few seeds often none of them trains."""
    plan = jax.vmap(trainer.merged_plan)(states)
    ppo = trainer.cfg.ppo

    def update() -> tuple[Any, dict]:
        def one(s: Any, k: jax.Array, batch: tuple) -> tuple[Any, dict]:
            return trainer._update(s, k, batch, ppo)

        return jax.vmap(one)(states, plan["k_upd"], plan["batch"])

    def skip() -> tuple[Any, dict]:
        losses = jax.eval_shape(update)[1]
        return states.train_state, jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), losses)

    trained = jax.lax.cond(jnp.any(plan["train"] & active), update, skip)
    return jax.vmap(trainer.merged_finish)(states, plan, trained)


def _group_chunk_to(group_step: Any, states: Any, n: int, targets: jax.Array) -> tuple[Any, dict]:
    """:func:`~openended.ued.train.chunk_to_updates` for a group-level step: a seed past its
    target keeps its state (the step runs for the others)."""

    def body(s: Any, _: Any) -> tuple[Any, dict[str, jax.Array]]:
        active = s.grad_updates < targets
        new, m = group_step(s, active)

        def keep(a: jax.Array, b: jax.Array) -> jax.Array:
            return jnp.where(active.reshape(active.shape + (1,) * (a.ndim - 1)), a, b)

        new = jax.tree.map(keep, new, s)
        m = jax.tree.map(lambda v: keep(v, jnp.zeros_like(v)), m)
        return new, {**m, "active": active.astype(jnp.float32)}

    return jax.lax.scan(body, states, None, length=n)


def _seed_major(out: tuple[Any, dict]) -> tuple[Any, dict]:
    """A scan's metrics [steps, seeds] as the vmapped chunks' [seeds, steps]."""
    state, m = out
    return state, jax.tree.map(lambda v: jnp.swapaxes(v, 0, 1), m)


def _reraise_for(seed: int, e: Exception) -> None:
    """The error ``e`` of one seed's chunk, its message naming the seed."""
    if isinstance(e, (NonFiniteLossError, StalledCurriculumError)):
        raise type(e)(f"seed {seed}: {e}") from None
    raise e


class SeedGroupJob(driver.Job):
    """``openended train --seeds ...``: the seeds of ``cfg.seeds`` as one driver run."""

    spec = SPEC

    def __init__(self, cfg: TrainConfig, domain: Domain | None = None):
        cfg = cfg.validate(check_env=domain is None)
        if not cfg.seeds:
            raise ValueError("seeds=() is invalid for a seed group: allowed one or more seeds")
        # the group's own seed field is its first seed, so that config.json reads the same
        # whether --seed was left at its default or given as that seed
        self.cfg = dataclasses.replace(cfg, seed=cfg.seeds[0])
        self.seeds = tuple(cfg.seeds)
        solo = dataclasses.replace(self.cfg, seeds=())
        self.base = TrainJob(solo, domain)
        # one view per seed: the single run's job (its rows, curves, evaluation) on the shared
        # trainer, with that seed's config
        self.views = []
        for s in self.seeds:
            view = copy.copy(self.base)
            view.cfg = dataclasses.replace(solo, seed=s)
            self.views.append(view)
        self.spec = self.base.spec
        self.chunk = self.base.chunk
        self.checkpoint_every = self.base.checkpoint_every
        self.watch = self.base.watch
        self.group = SeedGroupTrainer(self.base.trainer, self.seeds)
        self._synced = False

    @property
    def trainer(self) -> Any:
        return self.base.trainer

    @property
    def seed(self) -> Any:  # config.json's "seed" and the progress bar: every seed
        return list(self.seeds)

    @property
    def budget(self) -> int:
        return self.base.budget

    @property
    def seed_dirs(self) -> list[Path]:
        return [seed_dir(self.run_dir, s) for s in self.seeds]

    def init(self) -> Any:
        return self.group.init()

    def template(self, state: Any) -> Any:
        return state

    def restore(self, template: Any, tree: Any, host: Any) -> Any:
        return jax.device_put(tree)  # as TrainJob.restore: no compiled program per leaf

    def seed_progress(self, state: Any) -> np.ndarray:
        """Budget units done by each seed."""
        if self.base.by_updates:
            return np.asarray(jax.device_get(state.grad_updates), np.int64)
        return np.asarray(jax.device_get(state.iteration), np.int64) * self.base.spi

    def progress(self, state: Any) -> int:  # the group is as far as its last seed
        return int(self.seed_progress(state).min())

    def advance(self, state: Any, limit: int) -> tuple[Any, list[dict[str, Any]]]:
        if not self._synced:  # after the driver has cut the group's metrics to the checkpoint
            self._sync_seed_dirs(state)
            self._synced = True
        budget = self.budget
        its, ups = (np.asarray(a) for a in jax.device_get((state.iteration, state.grad_updates)))
        before = self.seed_progress(state)
        active = [i for i in range(len(self.seeds)) if before[i] < budget]
        # the curves' first points read the states before the chunk (which donates them)
        first = {i: self.views[i].first_rows(_seed_state(state, i)) for i in active}
        filled = {}
        t0 = time.perf_counter()
        if self.base.by_updates:
            filled = {i: _buffer_fill(_seed_state(state, i)) for i in active}
            targets = [int(u) + min(self.chunk, budget - int(u)) for u in ups]
            targets = jnp.asarray([max(t, int(u)) for t, u in zip(targets, ups)], jnp.int32)
            state, m = self.group.train_chunk_to(state, self.cfg.log_every, targets)
        else:
            n = max(1, limit // self.base.spi)
            state, m = self.group.train_chunk(state, n)
        m = jax.device_get(m)  # blocks until the chunk has really run
        dt = time.perf_counter() - t0
        after = self.seed_progress(state)
        lines: list[dict[str, Any]] = [{"seeds": {}}] if any(first.values()) else []
        chunk_rows: dict[str, Any] = {}
        for i in active:
            s, view, st = self.seeds[i], self.views[i], _seed_state(state, i)
            try:
                if self.base.by_updates:
                    view._check_stall(st, int(ups[i]), filled.get(i))
                m_i = {k: v[i] for k, v in m.items()}
                row = view.chunk_row(st, m_i, int(its[i]), int(ups[i]), dt)
            except (NonFiniteLossError, StalledCurriculumError) as e:
                _reraise_for(s, e)
            for r in first[i]:
                lines[0]["seeds"][str(s)] = {"progress": int(after[i]), **r}
            chunk_rows[str(s)] = {"progress": int(after[i]), **row}
        rows = list(chunk_rows.values())
        steps = int(np.sum(np.asarray(jax.device_get(state.iteration)) - its))
        group_row = {
            "seeds": chunk_rows,
            "seeds_done": int(np.sum(after >= budget)),
            "steps_per_s": steps * self.cfg.steps_per_iteration / dt,
            **{
                k: float(np.mean([r[k] for r in rows]))
                for k in ("train/return", "train/solved_rate")
                if rows and all(k in r for r in rows)
            },
        }
        return state, [*lines, group_row]

    def checkpoint(self, state: Any) -> tuple[Any, Any]:
        # the driver has appended this chunk's lines: the seeds' files follow the group's
        self.write_seed_metrics()
        return state, None

    def postfix(self, row: dict[str, Any]) -> dict[str, str]:
        out = {"sps": f"{row['steps_per_s']:.0f}", "done": str(row["seeds_done"])}
        if "train/return" in row:
            out["ret"] = f"{row['train/return']:.2f}"
        return out

    def finish(self, run_dir: Path, state: Any) -> dict[str, Any]:
        from openended.ued.report import write_comparison_report

        self.write_seed_metrics()
        per_seed = {}
        for i, (s, view, d) in enumerate(zip(self.seeds, self.views, self.seed_dirs)):
            st = _seed_state(state, i)
            done = view.progress(st)
            res = view.finish(d, st)
            res = {"primary_metric": SPEC.primary, driver.budget_key(view.spec): done, **res}
            runs.write_json(d / driver.EVAL_FILE, res)
            # the seed's own final checkpoint: eval and report work on its directory alone
            runs.save_checkpoint(d, done, st, None, {"group": "..", "seed": s}, keep=1)
            view.after_eval(d, st, res)
            per_seed[str(s)] = res["aggregate"]
        algo = self.cfg.algo
        write_comparison_report({algo: self.seed_dirs}, run_dir / SUMMARY_DIR)
        comparison = runs.read_json(run_dir / SUMMARY_DIR / "comparison.json")
        return {
            "seeds": list(self.seeds),
            "runs": {str(s): d.name for s, d in zip(self.seeds, self.seed_dirs)},
            "summary": f"{SUMMARY_DIR}/comparison.md",
            "per_seed": per_seed,
            "aggregate": comparison["aggregate"][algo],
        }

    def summary(self, result: dict[str, Any]) -> str:
        return f"{self.base.summary(result)} over {len(self.seeds)} seeds (runs x levels)"

    # -- the seeds' run directories -----------------------------------------------------------

    def _sync_seed_dirs(self, state: Any) -> None:
        """Each seed's config.json (new, or its budget raised as the group's was) and its
        metrics as far as the group's checkpoint."""
        done = self.seed_progress(state)
        for i, (s, view, d) in enumerate(zip(self.seeds, self.views, self.seed_dirs)):
            d.mkdir(parents=True, exist_ok=True)
            given = driver.config_to_json(view.cfg)
            path = d / "config.json"
            if not path.exists():
                runs.write_config(d, given, s, self.spec.command)
                doc = runs.read_json(path)
                doc["group"] = {"dir": "..", "seeds": list(self.seeds)}
                runs.write_json(path, doc)
            else:
                doc = runs.read_json(path)
                if doc["config"] != given:
                    doc["config"] = given
                    entry = {"progress": int(done[i]), driver.budget_key(view.spec): self.budget}
                    doc.setdefault("resumed", []).append(entry)
                    runs.write_json(path, doc)
        self.write_seed_metrics()

    def write_seed_metrics(self) -> None:
        """Every seed's metrics.jsonl, as a single run of it writes it, from the group's (at
        every checkpoint and at the end; a caller copying the seeds' files mid-run calls it
        first, as ``benchmarks/bench_maze_equal_updates.py`` does at each curve point)."""
        lines = runs.MetricsLog(self.run_dir).read()
        for s, d in zip(self.seeds, self.seed_dirs):
            out = []
            for line in lines:
                row = line.get("seeds", {}).get(str(s))
                if row is not None:
                    out.append({**row, "time_s": line["time_s"], "chunk_s": line["chunk_s"]})
            text = "".join(json.dumps(r, default=runs.json_default) + "\n" for r in out)
            d.mkdir(parents=True, exist_ok=True)
            atomic_write_text(d / "metrics.jsonl", text)


def is_seed_group(run_dir: str | Path) -> bool:
    """Whether ``run_dir`` holds a seed group (its config names ``seeds``)."""
    path = Path(run_dir) / "config.json"
    return path.is_file() and bool(runs.read_json(path).get("config", {}).get("seeds"))


def write_group_report(group_dir: str | Path) -> Path:
    """Rewrite every evaluated seed's report and the group's summary (``openended report``
    on a group); returns the summary's ``comparison.md``."""
    from openended.ued.report import write_comparison_report, write_report

    group_dir = Path(group_dir)
    cfg = runs.read_json(group_dir / "config.json")["config"]
    dirs = [seed_dir(group_dir, s) for s in cfg["seeds"]]
    done = [d for d in dirs if (d / driver.EVAL_FILE).is_file()]
    if not done:
        raise runs.RunDirError(
            f"{group_dir} is a group of seeds none of which is evaluated yet (no "
            f"{dirs[0].name}/{driver.EVAL_FILE}); finish the run first"
        )
    for d in done:
        write_report(d)
    return write_comparison_report({cfg["algo"]: done}, group_dir / SUMMARY_DIR)


def make_train_job(cfg: TrainConfig, domain: Domain | None = None) -> driver.Job:
    """The job of ``openended train``: a seed group when ``cfg.seeds`` is given, else one run."""
    return SeedGroupJob(cfg, domain) if cfg.seeds else TrainJob(cfg, domain)


def train_seeds(
    cfg: TrainConfig,
    seeds: tuple[int, ...] | list[int],
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    domain: Domain | None = None,
    max_seconds: float | None = None,
) -> Path:
    """Train (or resume) ``seeds`` of ``cfg`` in one program into ``out`` (``out/seed-<N>/``
    per seed, ``out/summary/``), evaluating each seed when the budget is reached; see the
    module docstring. ``max_seconds`` pauses, checkpointed, after the first chunk that ends past
    it (a long group spread over sittings: call again with ``resume=True``). For the driver's
    other options (``evaluate``, ``on_chunk``), run a :class:`SeedGroupJob` with
    :func:`openended.driver.run`."""
    job = SeedGroupJob(dataclasses.replace(cfg, seeds=tuple(seeds)), domain)
    return driver.run(job, out, resume, progress, max_seconds=max_seconds).run_dir


__all__ = [
    "SeedGroupJob",
    "SeedGroupTrainer",
    "make_train_job",
    "train_seeds",
    "seed_dir",
    "is_seed_group",
    "write_group_report",
]
