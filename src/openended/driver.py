"""The one run driver every command goes through.

A chapter supplies a :class:`Job`: its config, how to build the initial state, how to advance
the state by one chunk of the budget, what of the state to checkpoint, and how to evaluate the
finished state. The driver owns everything around that, identically for every command:

- the **run directory**: created fresh (never overwritten), or resumed; ``config.json`` holds
  the full config, seed and versions; a lock (``run.lock``) refuses a second process;
- the **resume policy**: the saved config is the config; the budget may be raised (never below
  what is done); any other field that differs is refused, naming each one; a finished run
  resumed with the same budget says so and exits 0, with a larger one it continues;
- the **loop**: chunks of at most ``chunk`` budget units, one ``metrics.jsonl`` line per chunk
  (with ``progress``, the budget units done, and ``time_s``, summed over resumed invocations), a
  progress bar, checkpoints every ``checkpoint_every`` chunks and at the end;
- **stops**: a non-finite value in a watched metric stops the run with one line naming the
  quantity and the step (the last good checkpoint is kept); Ctrl-C finishes the current chunk,
  writes a checkpoint and prints where it stopped and the command that resumes it (a second
  Ctrl-C abandons the chunk and keeps the last checkpoint);
- the **end**: the job's evaluation goes to ``eval.json`` (with its primary metric named), its
  pictures and report next to it, and one summary line is printed.

Checkpoints (``checkpoints/ckpt_<progress>.*``) are one format for every command: the pytree
part as flax msgpack (``.msgpack``), restored into a template built from the config; host-side
state (numpy arrays, Python scalars, random-generator states) as ``.npz`` plus a JSON tree
(:func:`openended.runs.save_host_state`); and a manifest (``.json``) written last, so a
checkpoint exists only once all its parts do. Every file is written atomically; no pickle.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import math
import os
import signal
import sys
import time
import types
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from openended import runs, tracking
from openended.runs import RunDirError

S = TypeVar("S")

LOCK_FILE = "run.lock"
EVAL_FILE = "eval.json"
KEEP_CHECKPOINTS = 3


TIMING_KEYS = ("time_s", "chunk_s", "seconds", "steps_per_s", "rollout_s", "phase_seconds")


def without_timings(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Metrics lines without wall-clock fields: what must match between a resumed run and an
    uninterrupted one."""
    return [{k: v for k, v in r.items() if k not in TIMING_KEYS} for r in rows]


class NonFiniteError(FloatingPointError):
    """A watched quantity became NaN or infinite; the run stops before checkpointing it."""


class Interrupted(Exception):
    """Raised by the second Ctrl-C to abandon the chunk in progress."""


# -- configs as JSON ---------------------------------------------------------------------------


def config_to_json(cfg: Any) -> dict[str, Any]:
    """A config dataclass as the plain JSON of ``config.json`` (tuples as lists, paths as str)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=runs.json_default))


def config_from_json(cls: type, d: dict[str, Any], where: str = "") -> Any:
    """Rebuild a (nested) config dataclass from :func:`config_to_json`.

    Unknown keys are an error that names them; missing keys take their defaults, so a run
    saved before a field existed still loads; where the field's default is not what such a run
    ran with, the class says so in a ``SAVED_WITHOUT`` dict (field -> value), which wins.
    """
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - set(fields))
    if unknown:
        raise RunDirError(
            f"config.json{where}: unknown keys {unknown}; known: {sorted(fields)} "
            "(the run was written by another version)"
        )
    kwargs = {k: _from_json(hints[k], v, f"{where}.{k}") for k, v in d.items()}
    return cls(**{**getattr(cls, "SAVED_WITHOUT", {}), **kwargs})


def _from_json(tp: Any, v: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return _from_json(typing.get_args(tp)[0], v, where)
    if v is None:
        return None
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            if arg is type(None):
                continue
            with contextlib.suppress(Exception):
                return _from_json(arg, v, where)
        return v
    if dataclasses.is_dataclass(tp) and isinstance(v, dict):
        return config_from_json(tp, v, where)
    if origin is tuple and isinstance(v, list):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_from_json(args[0], x, where) for x in v)
        if args:
            return tuple(_from_json(a, x, where) for a, x in zip(args, v, strict=True))
        return tuple(v)
    if tp is Path or (isinstance(tp, type) and issubclass(tp, os.PathLike)):
        return Path(v)
    if tp is float and isinstance(v, int):
        return float(v)
    return v


def get_field(d: dict[str, Any], dotted: str) -> Any:
    for k in dotted.split("."):
        d = d[k]
    return d


def _drop(d: dict[str, Any], dotted: str) -> None:
    *parents, last = dotted.split(".")
    for k in parents:
        d = d.get(k) if isinstance(d.get(k), dict) else {}
    d.pop(last, None)


# -- the job: what a chapter supplies ----------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """What the driver needs to know of a command."""

    command: str
    """The CLI command, for messages (``openended <command>``)."""
    budget: str
    """Dotted name of the one budget field in the config, e.g. ``"total_steps"``."""
    unit: str
    """What the budget counts, e.g. ``"env steps"`` or ``"rounds"``."""
    primary: str
    """The key of ``eval.json`` that holds the chapter's primary metric."""
    resume_free: tuple[str, ...] = ()
    """Config fields besides the budget that may change on resume (how often to log, ...)."""
    seed: str = "seed"
    """Dotted name of the seed field in the config."""


class Job(Generic[S]):
    """The chapter-specific part of a run. Subclasses set ``spec`` and ``cfg`` and implement
    :meth:`init`, :meth:`progress`, :meth:`advance` and :meth:`finish`."""

    spec: RunSpec
    cfg: Any
    chunk: int = 1
    """Budget units per chunk (one metrics line each)."""
    checkpoint_every: int = 1
    """Chunks between checkpoints (one is always written at the end and on Ctrl-C)."""
    watch: tuple[str, ...] = ("loss",)
    """Prefixes of metric keys that must stay finite."""
    host_types: tuple[type, ...] = ()
    """Classes the host part of a checkpoint may rebuild (NamedTuples, dataclasses)."""
    run_dir: Path
    """Set by the driver before :meth:`init`, for jobs that keep files of their own there."""

    @property
    def seed(self) -> int:
        return int(get_field(dataclasses.asdict(self.cfg), self.spec.seed))

    @property
    def budget(self) -> int:
        return int(get_field(dataclasses.asdict(self.cfg), self.spec.budget))

    @property
    def label(self) -> str:
        """What the progress bar calls the run (a command with several methods names it)."""
        return self.spec.command

    def init(self) -> S:
        """The state before the first chunk; also the template checkpoints restore into."""
        raise NotImplementedError

    def progress(self, state: S) -> int:
        """Budget units done in ``state``."""
        raise NotImplementedError

    def advance(self, state: S, limit: int) -> tuple[S, dict[str, Any] | list[dict[str, Any]]]:
        """One chunk of at most ``limit`` budget units: the new state and its metrics line (or
        lines: a list, all recorded at the chunk's progress)."""
        raise NotImplementedError

    def checkpoint(self, state: S) -> tuple[Any, Any]:
        """``(pytree part, host part)`` to save; either may be None."""
        return state, None

    def template(self, state: S) -> Any:
        """The pytree a checkpoint's ``.msgpack`` part is restored into (default: the pytree
        part of ``state``, the initial state)."""
        return self.checkpoint(state)[0]

    def restore(self, template: S, tree: Any, host: Any) -> S:
        """Rebuild a state from :meth:`checkpoint`'s parts (``tree`` is already restored into
        the template's pytree part)."""
        return tree

    def check_resume(self, saved: dict[str, Any]) -> None:
        """Refuse a resume this job cannot do (``saved``: the saved config as JSON)."""

    def extend(self, state: S, budget: int) -> S:
        """Called on resume when the budget changed (for states that carry their budget)."""
        return state

    def finish(self, run_dir: Path, state: S) -> dict[str, Any]:
        """Evaluate the final state; return ``eval.json``'s content. Pictures and reports may
        be written here too; ``eval.json`` itself is written by the driver afterwards."""
        raise NotImplementedError

    def after_eval(self, run_dir: Path, state: S, result: dict[str, Any]) -> None:
        """Anything that reads ``eval.json`` (a report)."""

    def postfix(self, row: dict[str, Any]) -> dict[str, str]:
        """A few numbers for the progress bar."""
        return {}

    def summary(self, result: dict[str, Any]) -> str:
        """One line printed at the end."""
        try:
            v = get_field(result, self.spec.primary)
        except (KeyError, TypeError):
            return ""
        return f"{self.spec.primary} {v:.4g}" if isinstance(v, (int, float)) else ""


# -- the run-directory lock ----------------------------------------------------------------------


class RunLock:
    """An exclusive ``flock`` on ``run_dir/run.lock``, holding the owner's pid.

    The kernel releases the lock when its process ends however it ends, so a lock file left by
    a dead process is stale and simply taken over; a live holder makes :meth:`acquire` fail with
    its pid.
    """

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / LOCK_FILE
        self.fd: int | None = None

    def acquire(self) -> RunLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise RunDirError(
                f"{self.path.parent} is in use by another process (pid {holder}); wait for it "
                "to finish or stop it, then --resume"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self.fd, 0)
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> RunLock:
        return self.acquire() if self.fd is None else self

    def __exit__(self, *exc: Any) -> None:
        self.release()


# -- checkpoints: see openended.runs (one format for every command) ---------------------------

latest_checkpoint = runs.latest_checkpoint
load_checkpoint = runs.load_checkpoint
save_checkpoint = runs.save_checkpoint


def strong_types(state: S) -> S:
    """``state`` with every weakly typed JAX array made a strongly typed one of the same dtype,
    values and placement (other leaves as they are).

    A jitted function compiles once per input signature, and weak typing is part of it. A state
    built under ``jit`` holds weak arrays where it was made from Python numbers (flax's
    ``TrainState.step`` starts as ``0``), a state restored from a checkpoint holds strong ones,
    and a chunk's output may hold either: a run and its resume then compiled their chunk
    program twice (the maze trainer's chunk twice per train command; a group of seeds twice in
    one run). Weakness only changes how a value's dtype combines with Python numbers and lower
    precision arrays; the resumed runs, strong from their checkpoint, match the uninterrupted
    ones bit for bit (test_all_commands.py). The arrays are copied through the host (a device
    put, not a compiled program) and keep whether they were committed to their devices, which
    is also part of the signature (a committed copy of an uncommitted leaf compiled the group's
    chunk a third time)."""
    import jax

    def strong(x: Any) -> Any:
        if not (isinstance(x, jax.Array) and jax.typeof(x).weak_type):
            return x
        # a numpy array is strongly typed; device_put without a target leaves it uncommitted
        return jax.device_put(np.asarray(x), x.sharding if x.committed else None)

    return jax.tree.map(strong, state)


# -- Ctrl-C ----------------------------------------------------------------------------------


class _StopFlag:
    def __init__(self) -> None:
        self.requested = False


@contextlib.contextmanager
def _interruptible() -> Iterator[_StopFlag]:
    """First SIGINT: ask the loop to stop after the chunk; second: abandon the chunk."""
    flag = _StopFlag()

    def handler(signum: int, frame: Any) -> None:
        if flag.requested:
            raise Interrupted
        flag.requested = True
        print(
            "\nCtrl-C: stopping after the current chunk (press again to abandon it)",
            file=sys.stderr,
            flush=True,
        )

    try:
        old = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread: no handler, Ctrl-C behaves as usual
        yield flag
        return
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, old)


# -- the driver --------------------------------------------------------------------------------


@dataclass
class RunResult:
    run_dir: Path
    status: str
    """"finished", "complete" (nothing left to do), "interrupted" or "paused" (max_seconds)."""
    progress: int
    budget: int
    result: dict[str, Any] | None = None

    @property
    def exit_code(self) -> int:
        return 130 if self.status == "interrupted" else 0


def _check_finite(row: dict[str, Any], watch: tuple[str, ...], where: str) -> None:
    for k, v in row.items():
        if not k.startswith(watch) or not isinstance(v, (int, float, np.floating)):
            continue
        if not math.isfinite(float(v)):
            raise NonFiniteError(
                f"{k} is {v} {where}; the run stops here and its last checkpoint is kept"
            )


def _refuse_changed(job: Job, saved: dict[str, Any], given: dict[str, Any], run_dir: Path) -> None:
    # through the loader: fields added since the run was saved compare at their defaults,
    # which is what a resumed run gets
    saved = config_to_json(config_from_json(type(job.cfg), saved))
    given = json.loads(json.dumps(given))
    for key in (job.spec.budget, *job.spec.resume_free):
        _drop(saved, key)
        _drop(given, key)
    diff = runs.config_diff(saved, given)
    if diff:
        free = ", ".join(
            "--" + k.replace("_", "-") for k in (job.spec.budget, *job.spec.resume_free)
        )
        raise RunDirError(
            f"--resume: these options differ from the run saved in {run_dir}: {'; '.join(diff)}. "
            f"A resumed run keeps its config; only {free} may change"
        )


def run(
    job: Job[S],
    out: str | os.PathLike,
    resume: bool = False,
    progress: bool = True,
    evaluate: bool = True,
    max_seconds: float | None = None,
    on_chunk: Callable[[int, dict[str, Any]], None] | None = None,
    log: Callable[[str], None] | None = None,
    track: tuple[str, ...] = (),
) -> RunResult:
    """Run ``job`` in ``out`` (or resume it) to its budget; see the module docstring.

    ``max_seconds`` pauses after the first chunk that ends past it (checkpointed, resumable).
    ``on_chunk(chunks, row)`` is called after each metrics line; returning True stops the run
    after that chunk as Ctrl-C would (tests, external schedulers). ``track`` names experiment
    trackers (``"tensorboard"``, ``"wandb"``) that get every metrics line, the config and the
    pictures (:mod:`openended.tracking`); a resumed run keeps those it was started with.
    """
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    run_dir = Path(out)
    budget = job.budget
    given = config_to_json(job.cfg)
    if resume:
        if not (run_dir / "config.json").exists():
            raise RunDirError(
                f"--resume given but {run_dir} holds no run (no config.json); "
                "start a new run without --resume"
            )
        lock = RunLock(run_dir).acquire()
    else:
        if run_dir.exists() and any(run_dir.iterdir()):
            raise RunDirError(
                f"run directory {run_dir} already exists and is not empty; refusing to overwrite "
                "it. Pass --resume to continue that run, or choose another --out"
            )
        run_dir.mkdir(parents=True, exist_ok=True)
        lock = RunLock(run_dir).acquire()
    try:
        with _interruptible() as stop:
            try:
                return _run_locked(
                    job,
                    run_dir,
                    resume,
                    given,
                    budget,
                    progress,
                    evaluate,
                    max_seconds,
                    on_chunk,
                    log,
                    stop,
                    track,
                )
            except Interrupted:
                return _stopped(job, run_dir, budget, "interrupted", log)
    finally:
        lock.release()


def _stopped(job: Job, run_dir: Path, budget: int, status: str, log: Callable) -> RunResult:
    spec = job.spec
    last = latest_checkpoint(run_dir)
    at = runs.read_json(last)["progress"] if last else 0
    saved = "the last checkpoint is kept" if last else "no checkpoint yet"
    log(
        f"openended {spec.command}: {status} at {at:,} / {budget:,} {spec.unit} ({saved}). "
        f"Resume with: openended {spec.command} --out {run_dir} --resume"
    )
    return RunResult(run_dir, status, at, budget)


def _run_locked(
    job, run_dir, resume, given, budget, progress, evaluate, max_seconds, on_chunk, log, stop, track
) -> RunResult:
    import jax
    from tqdm.auto import tqdm

    spec = job.spec
    if resume:
        saved_doc = runs.read_json(run_dir / "config.json")
        _refuse_changed(job, saved_doc["config"], given, run_dir)
        job.check_resume(saved_doc["config"])
    else:
        runs.write_config(run_dir, given, job.seed, job.spec.command)

    job.run_dir = run_dir
    state = strong_types(job.init())
    metrics = runs.MetricsLog(run_dir)
    done, elapsed, chunks = 0, 0.0, 0
    manifest = latest_checkpoint(run_dir) if resume else None
    if manifest is not None:
        meta, tree, host = load_checkpoint(manifest, job.template(state), job.host_types)
        state = strong_types(job.restore(state, tree, host))
        elapsed, chunks = float(meta.get("time_s", 0.0)), int(meta.get("chunks", 0))
    done = job.progress(state)
    if resume:
        if budget < done:
            raise RunDirError(
                f"{_flag(spec.budget)} {budget} is below the {done} {spec.unit} this "
                f"run has done; a budget can be raised, not lowered below what is done"
            )
        if saved_doc["config"] != given:  # the budget (or a free field) changed: record it
            saved_doc["config"] = given
            saved_doc.setdefault("resumed", []).append({"progress": done, budget_key(spec): budget})
            runs.write_json(run_dir / "config.json", saved_doc)
        state = strong_types(job.extend(state, budget))
        if manifest is not None:
            log(f"resuming {run_dir} at {done:,} / {budget:,} {spec.unit}")
    metrics.truncate_after(done, key="progress")
    if done >= budget and (run_dir / EVAL_FILE).exists():
        log(
            f"{run_dir} is complete ({done:,} / {budget:,} {spec.unit}); nothing to do. "
            f"Raise {_flag(spec.budget)} to continue it"
        )
        return RunResult(run_dir, "complete", done, budget, runs.read_json(run_dir / EVAL_FILE))

    trackers = None
    if track or (run_dir / tracking.STATE_FILE).exists():
        at = done if resume else None
        trackers = tracking.open_trackers(track, run_dir, spec.command, given, at, log)

    def save() -> None:
        tree, host = job.checkpoint(state)
        save_checkpoint(
            run_dir, done, tree, host, {"time_s": elapsed, "chunks": chunks}, keep=KEEP_CHECKPOINTS
        )

    bar = tqdm(
        total=budget,
        initial=done,
        unit=spec.unit.split()[-1].rstrip("s") or "unit",
        unit_scale=True,
        dynamic_ncols=True,
        disable=not progress,
        desc=f"{job.label} seed {job.seed}",
    )
    t_start = time.perf_counter()
    status = "finished"
    try:
        while done < budget:
            t0 = time.perf_counter()
            new_state, rows = job.advance(state, min(job.chunk, budget - done))
            rows = jax.device_get(rows if isinstance(rows, list) else [rows])
            new_done = job.progress(new_state)
            for row in rows:
                _check_finite(row, job.watch, f"in the chunk ending at {new_done:,} {spec.unit}")
            dt = time.perf_counter() - t0
            state, elapsed, chunks = new_state, elapsed + dt, chunks + 1
            bar.update(new_done - done)
            done = new_done
            for row in rows:
                line = {"progress": done, **row, "time_s": elapsed, "chunk_s": dt}
                metrics.append(line)
                if trackers is not None:
                    trackers.log(done, line)
            row = rows[-1] if rows else {}
            if progress and (pf := job.postfix(row)):
                bar.set_postfix(pf)
            if on_chunk is not None and on_chunk(chunks, row):
                stop.requested = True
            paused = max_seconds is not None and time.perf_counter() - t_start > max_seconds
            if chunks % job.checkpoint_every == 0 or done >= budget:
                save()
            elif stop.requested or paused:
                save()
            if done < budget and (stop.requested or paused):
                status = "interrupted" if stop.requested else "paused"
                break
        bar.close()
        if status != "finished":
            return _stopped(job, run_dir, budget, status, log)
        result = None
        if evaluate:
            result = job.finish(run_dir, state)
            result = {"primary_metric": spec.primary, budget_key(spec): done, **result}
            runs.write_json(run_dir / EVAL_FILE, result)
            job.after_eval(run_dir, state, result)
            if trackers is not None:
                trackers.log(done, {"eval": tracking.scalars(result)})
                trackers.media(done, run_dir)
        return RunResult(run_dir, "finished", done, budget, result)
    finally:
        bar.close()
        if trackers is not None:
            trackers.close()


def budget_key(spec: RunSpec) -> str:
    return spec.budget.rsplit(".", 1)[-1]


def _flag(dotted: str) -> str:
    # the config groups that hold budgets are flattened on the command line (name="")
    return "--" + dotted.rsplit(".", 1)[-1].replace("_", "-")
