"""Saving and restoring a Ridge Rider search (`ridge_rider.SearchState`), without pickle.

Two forms, both flax msgpack (arrays plus a JSON header):

* `state_to_bytes` / `state_from_bytes`: the whole state in one blob (small searches, tests).
* `Checkpoints`: incremental checkpoints in a directory, for long searches. The archive is
  the bulk of a search (each ride archives up to 2N ridges of dimension dim, and BFS pops far
  fewer than it pushes: ~11 live ridges per ride on the depth-8 tree), and rides and archived
  ridges never change once made. So every ride and every archived ridge is written exactly
  once, in the chunk of the first checkpoint that sees it, and a checkpoint proper is a small
  index: the live archive entries by push number, the RNG, counters, and the chunks it needs.
  Snapshots of the whole state every K rides would write O(rides^2 / K) bytes; this writes
  O(rides). Chunks are written before the index that names them, all atomically, so a kill at
  any moment leaves the previous checkpoint readable.

An archived ridge that is live at a later checkpoint was live at every checkpoint since it was
pushed (entries only ever leave the archive), so the chunk of its push range holds it.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import flax.serialization
import numpy as np

from openended.atomic import atomic_write_bytes
from openended.diversity.ridge_rider import Ride, RidgeRiderConfig, SearchState, _Archive

FORMAT = 2


class SearchStateError(RuntimeError):
    """A saved search cannot be read (missing, truncated, or not a Ridge Rider state)."""


# -- pieces: a chunk (rides + archived ridges) and an index (everything else) ----------------


def _chunk(rides: list[Ride], first_ride: int, ridges: dict[int, np.ndarray], cfg, dim: int):
    rows = lambda xs: np.stack(xs).astype(np.float32) if xs else np.zeros((0, dim), np.float32)
    push_ids = sorted(ridges)
    return {
        "first_ride": first_ride,
        "rides": json.dumps(
            [
                [r.parent, r.fingerprint, r.steps, r.iterations, r.reason, r.is_minimum]
                for r in rides
            ]
        ),
        "ride_losses": np.asarray(
            [(r.start_loss, r.end_loss, r.eigenvalue) for r in rides], np.float64
        ).reshape(-1, 3),
        "theta_end": rows([r.theta_end for r in rides]),
        # without polishing a ride's solution is its end point: not stored twice
        "theta_solution": rows([r.theta_solution for r in rides] if cfg.polish_steps else []),
        # paths (recorded for 2-D pictures only) are concatenated; `steps` splits them again
        "paths": np.concatenate([rows([]), *(r.path for r in rides if r.path is not None)]),
        "push_ids": np.asarray(push_ids, np.int64),
        "ridges": rows([ridges[i] for i in push_ids]),
    }


def _read_chunk(chunk: dict, cfg: RidgeRiderConfig) -> tuple[list[Ride], dict[int, np.ndarray]]:
    rides, offset = [], 0
    for j, (parent, fp, steps, iters, reason, is_min) in enumerate(json.loads(chunk["rides"])):
        path = None
        if cfg.record_paths:
            path = np.asarray(chunk["paths"][offset : offset + steps])
            offset += steps
        start_loss, end_loss, eig = (float(x) for x in chunk["ride_losses"][j])
        theta_end = np.asarray(chunk["theta_end"][j])
        rides.append(
            Ride(
                ride_id=int(chunk["first_ride"]) + j,
                parent=parent,
                fingerprint=_fingerprint(fp),
                start_loss=start_loss,
                end_loss=end_loss,
                eigenvalue=eig,
                steps=steps,
                iterations=iters,
                reason=reason,
                theta_end=theta_end,
                theta_solution=np.asarray(chunk["theta_solution"][j])
                if cfg.polish_steps
                else theta_end,
                is_minimum=is_min,
                path=path,
            )
        )
    ridges = {
        int(i): np.asarray(e) for i, e in zip(chunk["push_ids"], chunk["ridges"], strict=True)
    }
    return rides, ridges


def _index(state: SearchState, chunks: list[str]) -> dict:
    entries = state.archive.entries()  # (loss, push number, (ridge, eigenvalue, fp, parent))
    meta = {
        "format": FORMAT,
        "config": dataclasses.asdict(state.config),
        "start_loss": state.start_loss,
        "iterations": state.iterations,
        "rides": len(state.rides),
        "rng": state.rng.bit_generator.state,
        "curvature_tol": state.curvature_tol,
        "dropped": state.dropped,
        "archive_kind": state.archive.kind,
        "archive_pushed": state.archive.pushed,
        "chunks": chunks,
    }
    # The live archive as arrays (it can hold ~10^5 entries); an entry's fingerprint is its
    # parent ride's plus its own last (rank, sign), so only that last pair is stored.
    return {
        "meta": json.dumps(meta),
        "theta_start": state.theta_start,
        "archive_loss": np.asarray([x[0] for x in entries], np.float64),
        "archive_push": np.asarray([x[1] for x in entries], np.int64),
        "archive_lam": np.asarray([x[2][1] for x in entries], np.float64),
        "archive_last": np.asarray([x[2][2][-1] for x in entries], np.int64).reshape(-1, 2),
        "archive_parent": np.asarray(
            [-1 if x[2][3] is None else x[2][3] for x in entries], np.int64
        ),
    }


def _restore(index: dict, chunks: list[dict]) -> SearchState:
    meta = json.loads(index["meta"])
    if meta.get("format") != FORMAT:
        raise ValueError(f"unknown Ridge Rider state format {meta.get('format')!r}")
    cfg = RidgeRiderConfig(**meta["config"])
    rides, ridges = [], {}
    for c in chunks:
        r, e = _read_chunk(c, cfg)
        if r and r[0].ride_id != len(rides):
            raise ValueError(f"chunks out of order: ride {r[0].ride_id} after {len(rides)}")
        rides += r
        ridges.update(e)
    if len(rides) != meta["rides"]:
        raise ValueError(f"the chunks hold {len(rides)} rides, the index {meta['rides']}")
    entries = []
    for loss, n, lam, (rank, sign), parent in zip(
        index["archive_loss"],
        index["archive_push"],
        index["archive_lam"],
        index["archive_last"],
        index["archive_parent"],
        strict=True,
    ):
        parent = None if parent < 0 else int(parent)
        fp = (() if parent is None else rides[parent].fingerprint) + ((int(rank), int(sign)),)
        entries.append((float(loss), int(n), (ridges[int(n)], float(lam), fp, parent)))
    rng = np.random.default_rng()
    rng.bit_generator.state = meta["rng"]
    return SearchState(
        config=cfg,
        theta_start=np.asarray(index["theta_start"]),
        start_loss=meta["start_loss"],
        archive=_Archive(meta["archive_kind"], entries, meta["archive_pushed"]),
        rides=rides,
        iterations=meta["iterations"],
        rng=rng,
        # states saved before these existed: the absolute tolerance, nothing dropped
        curvature_tol=meta.get("curvature_tol", cfg.neg_tol),
        dropped=meta.get("dropped", 0),
    )


def _fingerprint(fp: list) -> tuple[tuple[int, int], ...]:
    return tuple((int(rank), int(sign)) for rank, sign in fp)


def _live_ridges(state: SearchState, since: int = 0) -> dict[int, np.ndarray]:
    return {n: item[0] for _, n, item in state.archive.entries() if n >= since}


# -- the whole state in one blob ------------------------------------------------------------


def state_to_bytes(state: SearchState) -> bytes:
    dim = state.theta_start.shape[0]
    chunk = _chunk(state.rides, 0, _live_ridges(state), state.config, dim)
    return flax.serialization.msgpack_serialize({"index": _index(state, []), "chunk": chunk})


def state_from_bytes(data: bytes) -> SearchState:
    blob = flax.serialization.msgpack_restore(data)
    return _restore(blob["index"], [blob["chunk"]])


def save_state(path: str | os.PathLike, state: SearchState) -> Path:
    """Write the state atomically: a search killed while saving keeps the previous file."""
    return atomic_write_bytes(path, state_to_bytes(state))


def load_state(path: str | os.PathLike) -> SearchState:
    path = Path(path)
    return _guarded(path, lambda: state_from_bytes(_read(path)))


def _read(path: Path) -> bytes:
    if not path.is_file():
        raise SearchStateError(f"Ridge Rider checkpoint {path} does not exist")
    return path.read_bytes()


def _guarded(path: Path, load):
    try:
        return load()
    except SearchStateError:
        raise
    except Exception as e:  # msgpack, JSON or structure errors: name the file and why
        raise SearchStateError(
            f"Ridge Rider checkpoint {path} cannot be read ({type(e).__name__}: {e}); "
            "it may be truncated or not come from `ridge_rider`"
        ) from e


# -- incremental checkpoints in a directory -------------------------------------------------


class ChunkStore:
    """The append-only part of incremental checkpoints: every ride and archived ridge written
    once, in ``directory/chunks/``. :meth:`add` writes what is new since the last call and
    returns the index (a small dict of arrays and JSON) that restores the state together with
    the chunks it names; :meth:`load` reads a state back from such an index."""

    def __init__(self, directory: str | os.PathLike):
        self.dir = Path(directory)
        self._chunks: list[str] = []
        self._rides = 0  # rides and push numbers already in chunks
        self._pushed = 0

    def add(self, state: SearchState) -> dict:
        n, pushed = len(state.rides), state.archive.pushed
        if not self._chunks or (n, pushed) != (self._rides, self._pushed):
            dim = state.theta_start.shape[0]
            name = f"chunks/rides_{self._rides:09d}_{n:09d}.msgpack"
            chunk = _chunk(
                state.rides[self._rides :],
                self._rides,
                _live_ridges(state, since=self._pushed),
                state.config,
                dim,
            )
            atomic_write_bytes(self.dir / name, flax.serialization.msgpack_serialize(chunk))
            self._chunks, self._rides, self._pushed = [*self._chunks, name], n, pushed
        return _index(state, self._chunks)

    def load(self, index: dict, where: Path) -> SearchState:
        """The state of ``index`` (read from ``where``, named in errors); later adds go on."""

        def load() -> SearchState:
            names = json.loads(index["meta"])["chunks"]
            chunks = []
            for name in names:
                cpath = self.dir / name
                chunks.append(_guarded(cpath, lambda p=cpath: _read_chunk_file(p)))
            state = _restore(index, chunks)
            self._chunks, self._rides = names, len(state.rides)
            self._pushed = state.archive.pushed
            return state

        return _guarded(Path(where), load)


def _read_chunk_file(path: Path) -> dict[str, Any]:
    return flax.serialization.msgpack_restore(_read(path))


class Checkpoints:
    """Incremental checkpoints of one search under `directory`: `ckpt_<rides>.msgpack` indexes
    (the newest `keep` are kept) and `chunks/` holding each ride and archived ridge once."""

    def __init__(self, directory: str | os.PathLike, keep: int = 2):
        self.dir = Path(directory)
        self.keep = keep
        self.store = ChunkStore(directory)

    def index_path(self, rides: int) -> Path:
        return self.dir / f"ckpt_{rides:09d}.msgpack"

    def list(self) -> list[Path]:
        return sorted(self.dir.glob("ckpt_*.msgpack")) if self.dir.exists() else []

    def latest(self) -> Path | None:
        found = self.list()
        return found[-1] if found else None

    def save(self, state: SearchState) -> Path:
        path = self.index_path(len(state.rides))
        index = self.store.add(state)  # the chunks first, then the index that names them
        atomic_write_bytes(path, flax.serialization.msgpack_serialize(index))
        self._prune()
        return path

    def load(self, path: str | os.PathLike | None = None) -> SearchState:
        """Restore the search from an index (default: the newest); later saves continue it."""
        path = Path(path) if path is not None else self.latest()
        if path is None:
            raise SearchStateError(f"no Ridge Rider checkpoint in {self.dir}")
        index = _guarded(path, lambda: flax.serialization.msgpack_restore(_read(path)))
        return self.store.load(index, path)

    def _prune(self) -> None:
        # Only indexes are pruned: every chunk the newest index names is still needed (a
        # search's chunk list only grows). A chunk left by a save killed before its index was
        # written is rewritten, identically, when the resumed search reaches the same ride.
        for old in self.list()[: -self.keep]:
            old.unlink()
