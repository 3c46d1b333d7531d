"""Maze agents the project trained for longer, shipped with the package.

A run of minutes learns its training levels but not the held-out mazes (thesis figure 4.4 needs
tens of thousands of PPO updates), so ``openended demo`` evaluates one of these beside its own
short run and says which is which.

A shipped agent is a folder ``openended/data/pretrained/<name>/`` holding the student's
parameters only (``params.msgpack``, flax msgpack: no optimizer state, no level buffer), the
run's ``config.json`` and ``eval.json`` as the run wrote them, and ``source.json`` (the run it
came from, its budget, the parameters' SHA-256). Export one from a finished run directory::

    python -m openended.ued.pretrained export RUN_DIR NAME
"""

from __future__ import annotations

import hashlib
import shutil
import sys
from pathlib import Path
from typing import Any

import flax.serialization
import jax

from openended import driver, runs
from openended.ued.config import TrainConfig

PRETRAINED_DIR = Path(__file__).resolve().parent.parent / "data" / "pretrained"
DEMO_AGENT = "maze-dr-u500-s0"
"""The agent the demo evaluates: the equal-updates comparison's DR run, seed 0, 500 updates
(``benchmarks/bench_maze_equal_updates.py``); seed 0 was taken, not the best seed."""

PARAMS_FILE = "params.msgpack"
SOURCE_FILE = "source.json"


def available(root: Path = PRETRAINED_DIR) -> list[str]:
    """Names of the shipped agents."""
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / PARAMS_FILE).is_file())


def _folder(name: str, root: Path) -> Path:
    folder = Path(root) / name
    if not (folder / PARAMS_FILE).is_file():
        have = ", ".join(available(root)) or "none"
        raise FileNotFoundError(f"no shipped agent named {name!r} in {root} (available: {have})")
    return folder


def export(run_dir: str | Path, name: str, root: Path = PRETRAINED_DIR) -> Path:
    """Write the student of ``run_dir``'s latest checkpoint as shipped agent ``name``.

    The run must be finished (``eval.json`` present) so the shipped evaluation belongs to the
    shipped parameters; an existing agent of that name is never overwritten."""
    from openended.ued.experiment import restore_run

    run_dir = Path(run_dir)
    if not (run_dir / driver.EVAL_FILE).is_file():
        raise runs.RunDirError(f"{run_dir} has no {driver.EVAL_FILE}: export a finished run")
    dest = Path(root) / name
    if dest.exists():
        raise FileExistsError(f"{dest} exists; shipped agents are never overwritten")
    cfg, _, state = restore_run(run_dir)
    evaluation = runs.read_json(run_dir / driver.EVAL_FILE)
    if evaluation.get("checkpoint_update") != int(state.grad_updates):
        raise runs.RunDirError(
            f"{run_dir}: eval.json is of update {evaluation.get('checkpoint_update')}, the latest "
            f"checkpoint of update {int(state.grad_updates)}; re-run `openended eval {run_dir}`"
        )
    blob = flax.serialization.to_bytes(jax.device_get(state.train_state.params))
    tmp = dest.with_name(dest.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    runs.atomic_write_bytes(tmp / PARAMS_FILE, blob)
    shutil.copy2(run_dir / "config.json", tmp / "config.json")
    shutil.copy2(run_dir / driver.EVAL_FILE, tmp / driver.EVAL_FILE)
    source = {
        "run": run_dir.name,
        "algo": cfg.algo,
        "preset": cfg.preset,
        "seed": cfg.seed,
        "grad_updates": int(state.grad_updates),
        "env_steps": int(state.iteration) * cfg.steps_per_iteration,
        "params_sha256": hashlib.sha256(blob).hexdigest(),
        "versions": runs.versions(),
    }
    runs.write_json(tmp / SOURCE_FILE, source)
    tmp.rename(dest)  # the folder appears complete or not at all
    return dest


def load(name: str, root: Path = PRETRAINED_DIR) -> tuple[TrainConfig, Any, Any]:
    """The config, trainer and student parameters of a shipped agent (checksum verified)."""
    from openended.ued.experiment import load_run_config, make_trainer

    folder = _folder(name, root)
    cfg = load_run_config(folder)
    blob = (folder / PARAMS_FILE).read_bytes()
    want = runs.read_json(folder / SOURCE_FILE)["params_sha256"]
    if hashlib.sha256(blob).hexdigest() != want:
        raise ValueError(f"{folder / PARAMS_FILE} does not match its checksum in {SOURCE_FILE}")
    trainer = make_trainer(cfg)
    # The parameters' tree from a trace of the trainer's init: building the whole UED state
    # (buffer, levels, optimizer) only to read its structure took seconds.
    template = jax.eval_shape(
        lambda k: trainer.init(k).train_state.params, jax.random.PRNGKey(cfg.seed)
    )
    params = flax.serialization.from_bytes(template, blob)
    return cfg, trainer, jax.device_put(params)  # as TrainJob.restore: no compile per leaf


def describe(name: str, root: Path = PRETRAINED_DIR) -> str:
    """One line saying what a shipped agent is, e.g. for the demo's table."""
    s = runs.read_json(_folder(name, root) / SOURCE_FILE)
    return (
        f"{s['algo']} ({s['preset']} preset), seed {s['seed']}, {s['grad_updates']:,} PPO updates"
        f" / {s['env_steps'] / 1e6:.1f}M env steps"
    )


def evaluate(
    name: str,
    names: list[str] | None = None,
    episodes: int | None = None,
    root: Path = PRETRAINED_DIR,
) -> dict[str, dict[str, float]]:
    """Zero-shot results per held-out level, with the key and episode count of the run's own
    evaluation (so the first level listed reproduces the shipped ``eval.json``)."""
    from openended.ued.experiment import EVAL_KEY_SALT

    cfg, trainer, params = load(name, root)
    key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), EVAL_KEY_SALT)
    names = names or list(cfg.eval_suite) or None
    return trainer.domain.evaluate(trainer.net, params, key, names, episodes or cfg.eval_episodes)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 3 or argv[0] != "export":
        print("usage: python -m openended.ued.pretrained export RUN_DIR NAME", file=sys.stderr)
        return 2
    print(export(argv[1], argv[2]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
