"""The run driver's contract on a toy job (no compilation): resume policy, lock, Ctrl-C,
non-finite stops, checkpoint format and config round trips."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from openended import driver, runs


@dataclass(frozen=True)
class Inner:
    scale: float = 1.0
    sizes: tuple[int, ...] = (4, 4)


@dataclass(frozen=True)
class ToyConfig:
    seed: int = 0
    total_steps: int = 10
    chunk: int = 2
    checkpoint_every: int = 1
    data: Path | None = None
    inner: Inner = field(default_factory=Inner)


class ToyJob(driver.Job):
    """A random walk: the pytree part is the position, the host part a numpy generator."""

    spec = driver.RunSpec("toy", "total_steps", "env steps", primary="position")

    def __init__(self, cfg: ToyConfig, poison_at: int | None = None, on_advance=None):
        self.cfg, self.chunk, self.checkpoint_every = cfg, cfg.chunk, cfg.checkpoint_every
        self.poison_at, self.on_advance = poison_at, on_advance

    def init(self):
        return {"x": jnp.zeros(3), "t": jnp.int32(0)}, np.random.default_rng(self.cfg.seed)

    def progress(self, state):
        return int(state[0]["t"])

    def checkpoint(self, state):
        return state[0], {"rng": state[1].bit_generator.state}

    def restore(self, template, tree, host):
        rng = np.random.default_rng()
        rng.bit_generator.state = host["rng"]
        return tree, rng

    def advance(self, state, limit):
        tree, rng = state
        x = tree["x"] + self.cfg.inner.scale * jnp.asarray(rng.normal(size=(limit, 3))).sum(0)
        t = tree["t"] + limit
        if self.on_advance is not None:
            self.on_advance(int(t))
        loss = float("nan") if self.poison_at is not None and int(t) >= self.poison_at else 1.0
        return ({"x": x, "t": t}, rng), {"loss/total": loss, "x0": float(x[0])}

    def finish(self, run_dir, state):
        return {"position": np.asarray(state[0]["x"]).tolist()}


def _rows(d):
    return driver.without_timings(runs.MetricsLog(d).read())


def _quiet(msgs):
    return msgs.append


def test_fresh_run_then_resume_policy(tmp_path):
    msgs: list[str] = []
    full = driver.run(ToyJob(ToyConfig()), tmp_path / "full", progress=False, log=_quiet(msgs))
    assert full.status == "finished" and full.progress == 10
    assert full.result["primary_metric"] == "position" and full.result["total_steps"] == 10
    assert [p.name for p in runs.list_checkpoints(tmp_path / "full")] == [
        f"ckpt_{n:012d}.json" for n in (6, 8, 10)
    ]
    # a second run into the same directory is refused and nothing is touched
    before = (tmp_path / "full" / "metrics.jsonl").read_bytes()
    with pytest.raises(runs.RunDirError, match="refusing to overwrite"):
        driver.run(ToyJob(ToyConfig()), tmp_path / "full", progress=False, log=_quiet(msgs))
    assert (tmp_path / "full" / "metrics.jsonl").read_bytes() == before
    # the same budget: complete, nothing to do
    res = driver.run(ToyJob(ToyConfig()), tmp_path / "full", True, False, log=_quiet(msgs))
    assert res.status == "complete" and "is complete (10 / 10 env steps)" in msgs[-1]
    # a changed non-budget field is refused, naming each difference with old and new values
    other = ToyConfig(inner=Inner(scale=2.0, sizes=(4, 8)))
    with pytest.raises(runs.RunDirError) as e:
        driver.run(ToyJob(other), tmp_path / "full", True, False, log=_quiet(msgs))
    assert "inner.scale: saved 1.0, given 2.0" in str(e.value)
    assert "inner.sizes: saved [4, 4], given [4, 8]" in str(e.value)
    # a budget below what is done is refused; a raised one continues
    with pytest.raises(runs.RunDirError, match="--total-steps 6 is below the 10 env steps"):
        driver.run(ToyJob(ToyConfig(total_steps=6)), tmp_path / "full", True, False)
    res = driver.run(
        ToyJob(ToyConfig(total_steps=14)), tmp_path / "full", True, False, log=_quiet(msgs)
    )
    assert res.status == "finished" and res.progress == 14
    straight = driver.run(ToyJob(ToyConfig(total_steps=14)), tmp_path / "s", progress=False)
    assert _rows(tmp_path / "full") == _rows(tmp_path / "s")
    assert res.result == straight.result
    saved = runs.read_json(tmp_path / "full" / "config.json")
    assert saved["config"]["total_steps"] == 14 and saved["resumed"][0]["progress"] == 10
    with pytest.raises(runs.RunDirError, match="no config.json"):
        driver.run(ToyJob(ToyConfig()), tmp_path / "nothing", resume=True, progress=False)


def test_ctrl_c_finishes_the_chunk_checkpoints_and_resume_is_identical(tmp_path):
    msgs: list[str] = []

    def press_ctrl_c(t):
        if t == 4:
            os.kill(os.getpid(), signal.SIGINT)

    cfg = ToyConfig(checkpoint_every=3)  # no scheduled checkpoint at 4: Ctrl-C writes one
    # whatever the process had before (a shell without job control starts it ignoring SIGINT)
    before = signal.getsignal(signal.SIGINT)
    res = driver.run(
        ToyJob(cfg, on_advance=press_ctrl_c), tmp_path / "cut", False, False, log=_quiet(msgs)
    )
    assert res.status == "interrupted" and res.exit_code == 130 and res.progress == 4
    assert msgs[-1] == (
        f"openended toy: interrupted at 4 / 10 env steps (the last checkpoint is kept). "
        f"Resume with: openended toy --out {tmp_path / 'cut'} --resume"
    )
    assert runs.latest_checkpoint(tmp_path / "cut").name == f"ckpt_{4:012d}.json"
    assert not (tmp_path / "cut" / "eval.json").exists()
    assert signal.getsignal(signal.SIGINT) is before  # handler restored
    res = driver.run(ToyJob(cfg), tmp_path / "cut", True, False, log=_quiet(msgs))
    full = driver.run(ToyJob(cfg), tmp_path / "full", progress=False)
    assert res.result == full.result
    assert _rows(tmp_path / "cut") == _rows(tmp_path / "full")


def test_second_ctrl_c_abandons_the_chunk_and_keeps_the_last_checkpoint(tmp_path):
    def press_twice(t):
        if t == 6:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)

    res = driver.run(
        ToyJob(ToyConfig(), on_advance=press_twice),
        tmp_path / "r",
        False,
        False,
        log=lambda s: None,
    )
    assert res.status == "interrupted" and res.progress == 4  # the chunk ending at 6 is lost
    assert [r["progress"] for r in runs.MetricsLog(tmp_path / "r").read()] == [2, 4]


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path):
    with pytest.raises(driver.NonFiniteError, match="loss/total is nan in the chunk ending at 6"):
        driver.run(ToyJob(ToyConfig(), poison_at=6), tmp_path / "n", progress=False)
    assert runs.latest_checkpoint(tmp_path / "n").name == f"ckpt_{4:012d}.json"
    assert [r["progress"] for r in runs.MetricsLog(tmp_path / "n").read()] == [2, 4]


def test_a_live_process_holding_the_run_is_refused_and_a_dead_ones_lock_is_taken(tmp_path):
    d = tmp_path / "run"
    driver.run(ToyJob(ToyConfig(total_steps=4)), d, progress=False)
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""
                import sys, time
                from openended.driver import RunLock
                RunLock({str(d)!r}).acquire()
                print("held", flush=True)
                time.sleep(60)
            """),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(
            runs.RunDirError, match=rf"in use by another process \(pid {holder.pid}\)"
        ):
            driver.run(ToyJob(ToyConfig(total_steps=6)), d, True, False)
    finally:
        holder.kill()
        holder.wait()
    # the holder died without cleaning up: its pid is still in run.lock, but the lock is free
    assert (d / driver.LOCK_FILE).read_text().strip() == str(holder.pid)
    assert driver.run(ToyJob(ToyConfig(total_steps=6)), d, True, False).progress == 6


def test_missing_or_damaged_checkpoint_parts_are_named(tmp_path):
    d = tmp_path / "r"
    cfg = ToyConfig(total_steps=4)
    driver.run(ToyJob(cfg), d, progress=False, evaluate=False)
    last = runs.latest_checkpoint(d)
    last.with_suffix(".npz").unlink()
    with pytest.raises(runs.RunDirError, match=rf"{last.stem}\.npz is missing"):
        driver.run(ToyJob(ToyConfig(total_steps=6)), d, True, False)
    last.unlink()  # fall back to the previous checkpoint, as the message says
    prev = runs.latest_checkpoint(d)
    prev.with_suffix(".msgpack").write_bytes(b"\x00garbage")
    with pytest.raises(runs.RunDirError, match=rf"{prev.stem}\.msgpack cannot be restored"):
        driver.run(ToyJob(ToyConfig(total_steps=6)), d, True, False)


def test_config_json_round_trip_and_unknown_keys():
    cfg = ToyConfig(seed=3, data=Path("a/b.npz"), inner=Inner(scale=2.5, sizes=(1, 2, 3)))
    back = driver.config_from_json(ToyConfig, driver.config_to_json(cfg))
    assert back == cfg and isinstance(back.inner.sizes, tuple) and isinstance(back.data, Path)
    assert driver.config_from_json(ToyConfig, {"inner": {"scale": 2}}).inner.scale == 2.0
    with pytest.raises(runs.RunDirError, match=r"config.json.inner: unknown keys \['colour'\]"):
        driver.config_from_json(ToyConfig, {"inner": {"colour": 1}})


def test_a_field_added_since_the_run_was_saved_compares_at_its_default(tmp_path):
    """A run saved by an older version lacks the new field: resuming with the field at its
    default goes on; resuming with it changed is refused like any other change."""
    run = tmp_path / "old"
    driver.run(ToyJob(ToyConfig(total_steps=4)), run, progress=False, log=_quiet([]))
    doc = runs.read_json(run / "config.json")
    del doc["config"]["inner"]["scale"]  # as if saved before ``scale`` existed
    runs.write_json(run / "config.json", doc)
    res = driver.run(ToyJob(ToyConfig(total_steps=6)), run, True, False, log=_quiet([]))
    assert res.status == "finished" and res.progress == 6
    doc = runs.read_json(run / "config.json")
    del doc["config"]["inner"]["scale"]
    runs.write_json(run / "config.json", doc)
    changed = ToyConfig(total_steps=8, inner=Inner(scale=3.0))
    with pytest.raises(runs.RunDirError, match="inner.scale: saved 1.0, given 3.0"):
        driver.run(ToyJob(changed), run, True, False, log=_quiet([]))
