"""Run directories: config, versions, metrics, checkpoints. Nothing is ever overwritten in place.

Every file is written atomically (a temporary file in the same folder, then ``os.replace``), so
a run killed at any moment leaves either the old file or the new one, never half of one.
Checkpoints are flax msgpack (no pickle).
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata
import json
import os
import platform
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import numpy as np

from openended.atomic import atomic_write_bytes, atomic_write_text

CHECKPOINT_DIR = "checkpoints"
_PACKAGES = ("openended", "jax", "jaxlib", "flax", "optax", "numpy", "tyro", "rliable")


class RunDirError(RuntimeError):
    """The run directory cannot be used as asked (exists without --resume, or nothing to resume)."""


def _json_default(x: Any) -> Any:
    if isinstance(x, (np.generic, jax.Array)):
        return np.asarray(x).tolist()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"cannot serialise {type(x).__name__} to JSON")


def write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    with open(path) as f:
        return json.load(f)


def versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    out["jax_backend"] = jax.default_backend()
    return out


def prepare_run_dir(out: str | os.PathLike, resume: bool) -> Path:
    """Create a fresh run directory, or check that an existing one can be resumed."""
    out = Path(out)
    if resume:
        if not (out / "config.json").exists():
            raise RunDirError(
                f"--resume given but {out} holds no run (no config.json); "
                "start a new run without --resume"
            )
        return out
    if out.exists() and any(out.iterdir()):
        raise RunDirError(
            f"run directory {out} already exists and is not empty; refusing to overwrite it. "
            "Pass --resume to continue that run, or choose another --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    return out


def config_diff(saved: dict[str, Any], given: dict[str, Any], prefix: str = "") -> list[str]:
    """Where two config dicts (as in config.json) differ: ``"key.sub: saved X, given Y"``.

    Used to refuse a ``--resume`` whose config is not the saved one, naming every difference.
    """
    out = []
    for k in sorted(set(saved) | set(given)):
        a, b = saved.get(k), given.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_diff(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: saved {a!r}, given {b!r}")
    return out


def write_config(run_dir: Path, config: dict[str, Any], seed: int) -> None:
    write_json(
        run_dir / "config.json",
        {
            "config": config,
            "seed": seed,
            "versions": versions(),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(),
        },
    )


# -- checkpoints ---------------------------------------------------------------------------


def checkpoint_path(run_dir: Path, iteration: int) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR / f"ckpt_{iteration:09d}.msgpack"


def save_checkpoint(run_dir: Path, iteration: int, state: Any, keep: int = 3) -> Path:
    path = checkpoint_path(run_dir, iteration)
    atomic_write_bytes(path, flax.serialization.to_bytes(jax.device_get(state)))
    for old in list_checkpoints(run_dir)[:-keep]:
        old.unlink()
    return path


def list_checkpoints(run_dir: Path) -> list[Path]:
    d = Path(run_dir) / CHECKPOINT_DIR
    return sorted(d.glob("ckpt_*.msgpack")) if d.exists() else []


def latest_checkpoint(run_dir: Path) -> Path | None:
    ckpts = list_checkpoints(run_dir)
    return ckpts[-1] if ckpts else None


def load_checkpoint(path: Path, template: Any) -> Any:
    """Restore a state with the structure of ``template``; a mismatch is a clear error."""
    try:
        data = Path(path).read_bytes()
        restored = flax.serialization.from_bytes(template, data)
    except Exception as e:  # msgpack or structure errors: say which file and why
        raise RunDirError(
            f"checkpoint {path} cannot be restored into this run's state: {e}. "
            "It may be truncated or come from a different config"
        ) from e
    mismatched = [
        (jax.tree_util.keystr(p), np.shape(a), np.shape(b))
        for (p, a), b in zip(
            jax.tree_util.tree_leaves_with_path(template), jax.tree.leaves(restored), strict=True
        )
        if np.shape(a) != np.shape(b)
    ]
    if mismatched:
        raise RunDirError(f"checkpoint {path} has arrays of other shapes: {mismatched[:5]}")
    return restored


# -- metrics -------------------------------------------------------------------------------


class MetricsLog:
    """Append-only ``metrics.jsonl``. On resume, lines past the checkpoint are dropped, so an
    interrupted run's log matches an uninterrupted one."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / "metrics.jsonl"

    def truncate_after(self, iteration: int) -> None:
        if not self.path.exists():
            return
        keep = []
        for line in self.path.read_text().splitlines():
            if line.strip() and json.loads(line).get("iteration", 0) <= iteration:
                keep.append(line)
        atomic_write_text(self.path, "".join(k + "\n" for k in keep))

    def append(self, row: dict[str, Any]) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps(row, default=_json_default) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def read(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        return [json.loads(ln) for ln in self.path.read_text().splitlines() if ln.strip()]
