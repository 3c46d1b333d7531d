"""Maze agents the project trained for longer, shipped with the package.

A run of minutes learns its training levels but not the held-out mazes (thesis figure 4.4 needs
tens of thousands of PPO updates), so ``openended demo`` evaluates one of these beside its own
short run and says which is which.

A shipped agent is a folder ``openended/data/pretrained/<name>/`` holding the student's
parameters only (``params.msgpack``, flax msgpack: no optimizer state, no level buffer), the
run's ``config.json`` and ``eval.json`` as the run wrote them, and ``source.json`` (the run it
came from, its budget, the parameters' SHA-256). Export one from a finished run directory::

    python -m openended.ued.pretrained export RUN_DIR NAME

The demo plays every shipped maze agent (:func:`demo_agents`), one column each. Which run of
a group is shipped is decided by its training-level performance, never by the held-out suite
the demo and the benchmarks report (that would select on the test set)::

    python -m openended.ued.pretrained choose RUN_DIR [RUN_DIR ...]

prints each run's mean solved rate on its own training levels over the last tenth of its PPO
updates and names the best (:func:`choose_for_shipping`).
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
"""The demo's first shipped agent (its other maze agents follow, :func:`demo_agents`): the
equal-updates comparison's DR run, seed 0, 500 updates (``benchmarks/bench_maze_equal_updates.py``);
seed 0 was taken, not the best seed (it predates :func:`choose_for_shipping`)."""

PARAMS_FILE = "params.msgpack"
SOURCE_FILE = "source.json"


def available(root: Path = PRETRAINED_DIR) -> list[str]:
    """Names of the shipped agents."""
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / PARAMS_FILE).is_file())


def demo_agents(root: Path = PRETRAINED_DIR) -> list[str]:
    """The shipped agents trained on mazes, the ones the demo plays: :data:`DEMO_AGENT` first,
    then the others by name."""
    names = [n for n in available(root) if _env(Path(root) / n) == "maze"]
    return sorted(names, key=lambda n: (n != DEMO_AGENT, n))


def _env(folder: Path) -> str:
    # config.json as the run wrote it; runs saved before `env` existed were mazes
    return runs.read_json(folder / "config.json")["config"].get("env", "maze")


def training_performance(run_dir: str | Path, last: float = 0.1) -> dict[str, Any]:
    """A run's mean solved rate and return on its own training levels (``train/solved_rate``,
    ``train/return`` of metrics.jsonl) over the chunks that end in the last ``last`` fraction
    of its PPO updates: the quantity a shipped agent is chosen by."""
    if not 0 < last <= 1:
        raise ValueError(f"last={last!r} is invalid: allowed a fraction in (0, 1]")
    rows = [
        r
        for r in runs.MetricsLog(Path(run_dir)).read()
        if "train/solved_rate" in r and "grad_updates" in r
    ]
    if not rows:
        raise runs.RunDirError(f"{run_dir} has no training metrics (metrics.jsonl's train/*)")
    end = max(int(r["grad_updates"]) for r in rows)
    start = end - max(1, round(last * end))
    window = [r for r in rows if int(r["grad_updates"]) > start] or rows[-1:]
    return {
        "run": str(run_dir),
        "seed": runs.read_json(Path(run_dir) / "config.json")["config"].get("seed"),
        "updates": [start, end],
        "chunks": len(window),
        "train_solved_rate": sum(r["train/solved_rate"] for r in window) / len(window),
        "train_return": sum(r.get("train/return", 0.0) for r in window) / len(window),
    }


def choose_for_shipping(run_dirs: list[str | Path], last: float = 0.1) -> list[dict[str, Any]]:
    """The runs ranked for shipping by :func:`training_performance` (best first; a tie keeps
    the order given). The held-out suite is not looked at."""
    if not run_dirs:
        raise ValueError("run_dirs is empty: pass the finished runs to choose among")
    rated = [training_performance(d, last) for d in run_dirs]
    return sorted(rated, key=lambda r: -r["train_solved_rate"])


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


USAGE = (
    "usage: python -m openended.ued.pretrained export RUN_DIR NAME\n"
    "       python -m openended.ued.pretrained choose RUN_DIR [RUN_DIR ...]"
)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) == 3 and argv[0] == "export":
        print(export(argv[1], argv[2]))
        return 0
    if len(argv) >= 2 and argv[0] == "choose":
        ranked = choose_for_shipping(argv[1:])
        for r in ranked:
            print(
                f"{r['run']}: seed {r['seed']}, training levels solved {r['train_solved_rate']:.3f}"
                f", return {r['train_return']:.3f} (mean of {r['chunks']} chunks, PPO updates "
                f"{r['updates'][0]:,}-{r['updates'][1]:,})"
            )
        print(f"ship: {ranked[0]['run']} (by training levels; the held-out suite is not used)")
        return 0
    print(USAGE, file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
