"""Run directories: config, versions, metrics, checkpoints. Nothing is ever overwritten in place.

Every file is written atomically (a temporary file in the same folder, then ``os.replace``), so
a run killed at any moment leaves either the old file or the new one, never half of one.
Checkpoints are flax msgpack for pytrees, and for host-side state (Python schedulers, level
buffers with Python objects, random generators) an ``.npz`` of arrays plus a JSON tree
(:func:`save_host_state`); never pickle, so loading a checkpoint cannot run code.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import importlib.metadata
import io
import json
import os
import platform
from pathlib import Path
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from openended.atomic import atomic_write_bytes, atomic_write_text

CHECKPOINT_DIR = "checkpoints"
_PACKAGES = ("openended", "jax", "jaxlib", "flax", "optax", "numpy", "tyro", "rliable")


class RunDirError(RuntimeError):
    """The run directory cannot be used as asked (exists without --resume, or nothing to resume)."""


def json_default(x: Any) -> Any:
    if isinstance(x, (np.generic, jax.Array)):
        return np.asarray(x).tolist()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"cannot serialise {type(x).__name__} to JSON")


def write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=json_default) + "\n")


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


def write_config(
    run_dir: Path, config: dict[str, Any], seed: int, command: str | None = None
) -> None:
    """``config.json``: the full config, the seed, the command that made the run (``openended
    <command>``), versions and the creation time."""
    write_json(
        run_dir / "config.json",
        {
            "command": command,
            "config": config,
            "seed": seed,
            "versions": versions(),
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(),
        },
    )


# -- checkpoints: one format for every command -----------------------------------------------
# A checkpoint is ``checkpoints/ckpt_<progress>.json`` (the manifest: progress in budget units,
# time, which parts exist) plus its parts: ``.msgpack`` for the pytree part (flax msgpack,
# restored into a template) and ``.npz`` for host-side state (:func:`save_host_state`). The
# manifest is written last and deleted first, so a checkpoint exists only with all its parts.


def checkpoint_stem(run_dir: Path, progress: int) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR / f"ckpt_{progress:012d}"


def list_checkpoints(run_dir: Path) -> list[Path]:
    """Manifests of the complete checkpoints, oldest first."""
    d = Path(run_dir) / CHECKPOINT_DIR
    return sorted(d.glob("ckpt_*.json")) if d.exists() else []


def latest_checkpoint(run_dir: Path) -> Path | None:
    found = list_checkpoints(run_dir)
    return found[-1] if found else None


def save_checkpoint(
    run_dir: Path, progress: int, tree: Any, host: Any, meta: dict[str, Any], keep: int = 3
) -> Path:
    """Write one checkpoint (pytree, host state, then the manifest); keep the last ``keep``."""
    stem = checkpoint_stem(run_dir, progress)
    parts = []
    if tree is not None:
        atomic_write_bytes(
            stem.with_suffix(".msgpack"), flax.serialization.to_bytes(jax.device_get(tree))
        )
        parts.append("msgpack")
    if host is not None:
        save_host_state(stem.with_suffix(".npz"), host)
        parts.append("npz")
    manifest = stem.with_suffix(".json")
    write_json(manifest, {"progress": progress, "parts": parts, **meta})
    for old in list_checkpoints(run_dir)[:-keep]:
        for suffix in (".json", ".msgpack", ".npz"):
            old.with_suffix(suffix).unlink(missing_ok=True)
    return manifest


def load_checkpoint(
    manifest: Path, tree_template: Any = None, host_types: tuple[type, ...] = ()
) -> tuple[dict[str, Any], Any, Any]:
    """``(meta, tree, host)`` of a checkpoint; a missing or mismatched part names its file."""
    manifest = Path(manifest)
    try:
        meta = read_json(manifest)
        parts = list(meta["parts"])
    except (OSError, ValueError, KeyError) as e:
        raise RunDirError(f"checkpoint manifest {manifest} cannot be read: {e}") from e
    tree = host = None
    for part in parts:
        path = manifest.with_suffix(f".{part}")
        if not path.exists():
            raise RunDirError(
                f"checkpoint part {path} is missing (its manifest {manifest.name} names it); "
                "delete that manifest to fall back to the previous checkpoint"
            )
        if part == "msgpack" and tree_template is None:  # no template: the raw state dict
            tree = flax.serialization.msgpack_restore(path.read_bytes())
        elif part == "msgpack":
            tree = restore_tree(path, tree_template)
        else:
            host = load_host_state(path, host_types)
    return meta, tree, host


def restore_tree(path: Path, template: Any) -> Any:
    """Restore a msgpack pytree with the structure of ``template``; a mismatch is a clear error."""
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


# -- host-side state: arrays in an npz, structure in JSON, no pickle ---------------------------

_INT64 = (-(2**63), 2**63 - 1)


def is_prng_key(x: Any) -> bool:
    """A typed JAX PRNG key array (saved as its key data, not as a plain array)."""
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _encode(x: Any, arrays: list[np.ndarray]) -> Any:
    def arr(a: np.ndarray, **tag: Any) -> dict[str, Any]:
        arrays.append(np.asarray(a))
        return {"__array__": len(arrays) - 1, **tag}

    if x is None or isinstance(x, (bool, str, float)):
        return x
    if isinstance(x, int):  # numpy's PCG64 state holds 128-bit integers
        return x if _INT64[0] <= x <= _INT64[1] else {"__bigint__": str(x)}
    if isinstance(x, jax.Array):
        if is_prng_key(x):
            return arr(jax.random.key_data(x), key=str(jax.random.key_impl(x)))
        return arr(np.asarray(x), jax=True)
    if isinstance(x, (np.ndarray, np.generic)):
        return arr(x, scalar=isinstance(x, np.generic))
    if isinstance(x, tuple) and hasattr(x, "_fields"):  # NamedTuple
        fields = {f: _encode(getattr(x, f), arrays) for f in x._fields}
        return {"__obj__": _type_name(type(x)), "fields": fields}
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        fields = {f.name: _encode(getattr(x, f.name), arrays) for f in dataclasses.fields(x)}
        return {"__obj__": _type_name(type(x)), "fields": fields}
    if isinstance(x, tuple):
        return {"__tuple__": [_encode(v, arrays) for v in x]}
    if isinstance(x, list):
        return [_encode(v, arrays) for v in x]
    if isinstance(x, dict):
        return {"__dict__": [[_encode(k, arrays), _encode(v, arrays)] for k, v in x.items()]}
    raise TypeError(
        f"cannot checkpoint a {type(x).__name__}: allowed None, bool, int, float, str, arrays, "
        "lists, tuples, dicts, NamedTuples and dataclasses"
    )


def _type_name(t: type) -> str:
    return f"{t.__module__}:{t.__qualname__}"


def _decode(x: Any, arrays: Any, types: dict[str, type]) -> Any:
    if isinstance(x, list):
        return [_decode(v, arrays, types) for v in x]
    if not isinstance(x, dict):
        return x
    if "__array__" in x:
        a = arrays[f"a{x['__array__']}"]
        if "key" in x:
            return jax.random.wrap_key_data(jax.device_put(a), impl=x["key"])
        if x.get("jax"):  # device_put, not jnp.asarray: no compiled program per leaf shape
            return jax.device_put(a)
        return a[()] if x.get("scalar") else a
    if "__bigint__" in x:
        return int(x["__bigint__"])
    if "__tuple__" in x:
        return tuple(_decode(v, arrays, types) for v in x["__tuple__"])
    if "__dict__" in x:
        return {_decode(k, arrays, types): _decode(v, arrays, types) for k, v in x["__dict__"]}
    if "__obj__" in x:
        cls = types.get(x["__obj__"])
        if cls is None:
            raise RunDirError(
                f"checkpoint holds a {x['__obj__']}, which this loader does not accept "
                f"(allowed: {sorted(types) or 'none'})"
            )
        return cls(**{k: _decode(v, arrays, types) for k, v in x["fields"].items()})
    raise RunDirError(f"checkpoint has an unknown entry {sorted(x)[:5]}")


def save_host_state(path: str | os.PathLike, obj: Any) -> Path:
    """Write nested host state (dicts, lists, tuples, arrays, scalars, big ints, NamedTuples,
    dataclasses) atomically as one ``.npz``: the arrays plus a JSON description of the tree."""
    arrays: list[np.ndarray] = []
    tree = json.dumps(_encode(obj, arrays))
    buf = io.BytesIO()
    np.savez(buf, __tree__=np.array(tree), **{f"a{i}": a for i, a in enumerate(arrays)})
    return atomic_write_bytes(path, buf.getvalue())


def load_host_state(path: str | os.PathLike, types: tuple[type, ...] = ()) -> Any:
    """Read :func:`save_host_state`. Only the classes in ``types`` are rebuilt; any other class
    named in the file is an error (a checkpoint is data, never code)."""
    allowed = {_type_name(t): t for t in types}
    try:
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
        tree = json.loads(str(arrays.pop("__tree__")))
    except Exception as e:
        raise RunDirError(
            f"checkpoint {path} cannot be read: {e}. It may be truncated or not a checkpoint"
        ) from e
    return _decode(tree, arrays, allowed)


# -- metrics -------------------------------------------------------------------------------


class MetricsLog:
    """Append-only ``metrics.jsonl``. On resume, lines past the checkpoint are dropped, so an
    interrupted run's log matches an uninterrupted one."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / "metrics.jsonl"

    def truncate_after(self, iteration: int, key: str = "iteration") -> None:
        if not self.path.exists():
            return
        keep = []
        for line in self.path.read_text().splitlines():
            if line.strip() and json.loads(line).get(key, 0) <= iteration:
                keep.append(line)
        atomic_write_text(self.path, "".join(k + "\n" for k in keep))

    def append(self, row: dict[str, Any]) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps(row, default=json_default) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def read(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        return [json.loads(ln) for ln in self.path.read_text().splitlines() if ln.strip()]
