"""Ridge Rider resume: a search continued from a saved state (library and `openended
ridge-rider --resume`) gives exactly the rides of an uninterrupted one; a changed config, a
corrupt or a missing checkpoint is refused with a clear error."""

import json

import flax.serialization
import jax.numpy as jnp
import numpy as np
import pytest

from openended import runs
from openended.cli import main
from openended.diversity import ridge_rider as rr
from openended.diversity import ridge_rider_io as rr_io
from openended.diversity import tree_mdp as tm
from openended.driver import without_timings

DEPTH = 5
CFG = rr.RidgeRiderConfig(
    alpha_max=8.0,
    alpha_min=1e-2,
    improve_tol=1e-4,
    descent_only=False,
    delta_break=0.5,
    degenerate_tol=0.05,
    hessian="exact",
    iterations=400,
)


class Killed(RuntimeError):
    """Stands in for the process being killed mid-run."""


@pytest.fixture(scope="module")
def tree():
    rewards = tm.random_tree(np.random.default_rng(3), DEPTH)
    mis = rr.find_mis(tm.tree_loss(rewards), tm.policy_entropy, jnp.zeros(tm.n_nodes(DEPTH)), 2.0)
    return (jnp.asarray(rewards),), mis


def _assert_same_rides(a: list[rr.Ride], b: list[rr.Ride]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.ride_id, x.parent, x.fingerprint, x.steps, x.iterations, x.reason) == (
            y.ride_id,
            y.parent,
            y.fingerprint,
            y.steps,
            y.iterations,
            y.reason,
        )
        assert (x.start_loss, x.end_loss, x.is_minimum) == (y.start_loss, y.end_loss, y.is_minimum)
        np.testing.assert_array_equal(x.eigenvalue, y.eigenvalue)  # NaN for random ridges
        np.testing.assert_array_equal(x.theta_end, y.theta_end)
        np.testing.assert_array_equal(x.theta_solution, y.theta_solution)


@pytest.mark.parametrize(
    "cfg",
    [CFG, rr.replace(CFG, archive="best", ridges="random", polish_steps=5, iterations=150)],
    ids=["bfs-hessian", "best-random-polish"],
)
def test_resumed_search_equals_uninterrupted(tree, cfg):
    args, mis = tree
    full = rr.ridge_rider(tm.tree_loss_fn, mis, cfg, args=args)
    assert len(full.rides) > 8 and full.iterations >= cfg.iterations  # the budget ends it

    saved = {}

    def kill_after_ride_6(state):
        if len(state.rides) == 2:
            saved["blob"] = rr_io.state_to_bytes(state)
        if len(state.rides) == 6:
            raise Killed

    with pytest.raises(Killed):
        rr.ridge_rider(tm.tree_loss_fn, mis, cfg, args=args, after_ride=kill_after_ride_6)
    state = rr_io.state_from_bytes(saved["blob"])
    assert len(state.rides) == 2
    # Serialisation is lossless: the restored state writes the same bytes.
    assert rr_io.state_to_bytes(state) == saved["blob"]
    seen = []
    resumed = rr.ridge_rider(
        tm.tree_loss_fn, mis, cfg, args=args, state=state, on_ride=lambda r: seen.append(r)
    )
    assert [r.ride_id for r in seen] == list(range(2, len(full.rides)))
    _assert_same_rides(resumed.rides, full.rides)
    assert (resumed.iterations, resumed.archive_left) == (full.iterations, full.archive_left)
    leaves = lambda res: [int(tm.reached_leaf(jnp.asarray(s), DEPTH)) for s in res.solutions]
    assert leaves(resumed) == leaves(full)


def test_incremental_checkpoints_write_each_ridge_once_and_restore_exactly(tree, tmp_path):
    args, mis = tree
    cfg = rr.replace(CFG, iterations=250)
    ckpts = rr_io.Checkpoints(tmp_path / "ck", keep=2)
    snapshots, kill_at = {}, [8]

    def save_every_3(state):
        if len(state.rides) % 3 == 0:
            ckpts.save(state)
            snapshots[len(state.rides)] = rr_io.state_to_bytes(state)
        if len(state.rides) in kill_at:
            kill_at.clear()
            raise Killed

    with pytest.raises(Killed):
        rr.ridge_rider(tm.tree_loss_fn, mis, cfg, args=args, after_ride=save_every_3)
    assert [p.name for p in ckpts.list()] == ["ckpt_000000003.msgpack", "ckpt_000000006.msgpack"]
    # A fresh process: restore from the newest index and keep checkpointing into the same place.
    ckpts = rr_io.Checkpoints(tmp_path / "ck", keep=2)
    state = ckpts.load()
    assert rr_io.state_to_bytes(state) == snapshots[6]  # the same state as a full snapshot
    res = rr.ridge_rider(tm.tree_loss_fn, mis, cfg, args=args, state=state, after_ride=save_every_3)
    final = ckpts.save(state)
    _assert_same_rides(res.rides, rr.ridge_rider(tm.tree_loss_fn, mis, cfg, args=args).rides)
    assert rr_io.state_to_bytes(rr_io.Checkpoints(tmp_path / "ck").load(final)) == (
        rr_io.state_to_bytes(state)
    )
    # Every ride and every archived ridge is in exactly one chunk.
    chunks = sorted((tmp_path / "ck" / "chunks").glob("rides_*.msgpack"))
    blobs = [flax.serialization.msgpack_restore(c.read_bytes()) for c in chunks]
    assert sum(len(b["theta_end"]) for b in blobs) == len(res.rides)
    pushes = np.concatenate([b["push_ids"] for b in blobs])
    assert len(pushes) == len(set(pushes.tolist())) and len(state.archive) <= len(pushes)
    assert len(pushes) < state.archive.pushed  # popped-before-saving ridges are never written
    # A missing chunk is named.
    chunks[1].unlink()
    with pytest.raises(rr_io.SearchStateError, match=f"{chunks[1].name} does not exist"):
        rr_io.Checkpoints(tmp_path / "ck").load()


def test_resume_refuses_another_config_or_problem(tree):
    args, mis = tree
    state = rr.init_search(tm.tree_loss_fn, mis, CFG, args)
    with pytest.raises(ValueError, match="delta_break: saved 0.5, given 0.9"):
        rr.ridge_rider(
            tm.tree_loss_fn, mis, rr.replace(CFG, delta_break=0.9), args=args, state=state
        )
    with pytest.raises(ValueError, match="loss at theta_start"):
        rr.ridge_rider(tm.tree_loss_fn, mis, CFG, args=(args[0] * 2,), state=state)
    with pytest.raises(ValueError, match="another theta_start"):
        rr.ridge_rider(tm.tree_loss_fn, mis + 1e-3, CFG, args=args, state=state)


def test_missing_or_corrupt_state_file(tmp_path):
    with pytest.raises(rr_io.SearchStateError, match="nope.msgpack does not exist"):
        rr_io.load_state(tmp_path / "nope.msgpack")
    bad = tmp_path / "bad.msgpack"
    bad.write_bytes(b"\x93not a msgpack state")
    with pytest.raises(rr_io.SearchStateError, match="bad.msgpack cannot be read"):
        rr_io.load_state(bad)


CLI = [
    "ridge-rider",
    "--problem",
    "tree",
    "--depth",
    "4",
    "--iterations",
    "300",
    "--hessian",
    "exact",
]


def test_cli_resume_after_kill_matches_uninterrupted(tmp_path, monkeypatch, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main([*CLI, "--out", str(b)]) == 0
    rows_b = runs.MetricsLog(b).read()
    assert len(rows_b) > 8

    append = runs.MetricsLog.append
    calls = []

    def dies_after_seven_rows(self, row):
        append(self, row)
        calls.append(row)
        if len(calls) == 7:
            raise Killed

    monkeypatch.setattr(runs.MetricsLog, "append", dies_after_seven_rows)
    with pytest.raises(Killed):
        main([*CLI, "--out", str(a), "--checkpoint-every", "3"])
    monkeypatch.undo()
    # Killed at ride 7 with checkpoints after rides 3 and 6: ride 7's row is past the checkpoint.
    ckpts = runs.list_checkpoints(a)
    assert len(ckpts) == 2
    _, _, host = runs.load_checkpoint(ckpts[-1])
    assert len(rr_io.ChunkStore(a / "checkpoints").load(host, ckpts[-1]).rides) == 6
    assert len(runs.MetricsLog(a).read()) == 7 and not (a / "eval.json").exists()

    # A changed config is refused, naming what changed; --checkpoint-every may change.
    assert main([*CLI, "--out", str(a), "--resume", "--delta-break", "0.9"]) == 2
    assert "ridge_rider.delta_break: saved 0.95, given 0.9" in capsys.readouterr().err

    assert main([*CLI, "--out", str(a), "--resume", "--checkpoint-every", "5"]) == 0
    strip = lambda rows: [{k: v for k, v in r.items() if k != "progress"} for r in rows]  # noqa: E731
    assert strip(without_timings(runs.MetricsLog(a).read())) == strip(
        without_timings(rows_b)
    )  # no duplicated or missing rows
    sa, sb = (json.loads((d / "eval.json").read_text()) for d in (a, b))
    assert sa == sb and sa["positive_leaves_found"] >= 1
    # The final checkpoint holds the whole search.
    last = runs.latest_checkpoint(a)
    final = rr_io.ChunkStore(a / "checkpoints").load(runs.load_checkpoint(last)[2], last)
    assert len(final.rides) == len(rows_b)
    assert [r.fingerprint for r in final.rides] == [
        tuple(map(tuple, r["fingerprint"])) for r in rows_b
    ]
    assert main([*CLI, "--out", str(a), "--resume"]) == 0
    assert "is complete" in capsys.readouterr().err


def test_cli_resume_with_a_corrupt_checkpoint_is_an_error(tmp_path, capsys):
    out = tmp_path / "c"
    assert main([*CLI, "--out", str(out), "--iterations", "60"]) == 0
    (out / "eval.json").unlink()  # pretend it was interrupted
    ckpt = runs.latest_checkpoint(out).with_suffix(".npz")
    ckpt.write_bytes(ckpt.read_bytes()[:100])  # truncated on disk
    assert main([*CLI, "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert ckpt.name in err and "cannot be read" in err
