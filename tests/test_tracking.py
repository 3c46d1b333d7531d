"""Experiment tracking through the driver (``--log tensorboard`` / ``--log wandb``): what the
trackers hold is read back with each tracker's own reader (TensorBoard's event accumulator;
W&B's offline transaction log decoded with wandb's own record protobuf) and compared with
``metrics.jsonl``, for a fresh run, a run stopped and resumed, a crashed and resumed one, and
``openended train`` itself."""

from __future__ import annotations

import builtins
import json
import struct
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from openended import driver, runs, tracking
from openended.cli import main

pytest.importorskip("tensorboardX")
pytest.importorskip("tensorboard")


@pytest.fixture(autouse=True)
def _offline_wandb(monkeypatch, tmp_path):
    # never the network: W&B offline, its settings and cache inside the test's folder
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path))
    monkeypatch.setenv("WANDB_CONFIG_DIR", str(tmp_path / "wandb-config"))
    monkeypatch.setenv("WANDB_CACHE_DIR", str(tmp_path / "wandb-cache"))
    monkeypatch.setenv("WANDB_DATA_DIR", str(tmp_path / "wandb-data"))
    monkeypatch.delenv("WANDB_API_KEY", raising=False)


@dataclass(frozen=True)
class WalkConfig:
    seed: int = 0
    total_steps: int = 10
    chunk: int = 2
    checkpoint_every: int = 1
    lr: float = 0.1


class WalkJob(driver.Job):
    """A seeded random walk; ``crash_at`` raises in the chunk that would reach it."""

    spec = driver.RunSpec("walk", "total_steps", "steps", primary="x")

    def __init__(self, cfg: WalkConfig, crash_at: int | None = None):
        self.cfg, self.chunk, self.checkpoint_every = cfg, cfg.chunk, cfg.checkpoint_every
        self.crash_at = crash_at

    def init(self):
        return {"x": np.zeros(()), "t": np.int32(0)}

    def progress(self, state):
        return int(state["t"])

    def advance(self, state, limit):
        t = int(state["t"]) + limit
        if self.crash_at is not None and t >= self.crash_at:
            raise RuntimeError("crash")
        x = float(state["x"]) + float(np.random.default_rng([self.cfg.seed, t]).normal())
        row = {"loss": x * x, "stats": {"x": x, "t2": t * 2}, "name": "walk", "flag": t > 4}
        return {"x": np.asarray(x), "t": np.int32(t)}, row

    def finish(self, run_dir, state):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        (run_dir / "plots").mkdir(exist_ok=True)
        fig = plt.figure(figsize=(1, 1), dpi=20)
        fig.savefig(run_dir / "plots" / "curve.png")
        plt.close(fig)
        return {"x": float(state["x"])}


def expected(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """metrics.jsonl as tag -> [(progress, value)], the way a tracker should hold it."""
    out: dict[str, list[tuple[int, float]]] = {}
    for row in runs.MetricsLog(run_dir).read():
        for k, v in tracking.scalars(row).items():
            out.setdefault(k, []).append((row["progress"], v))
    return out


def tensorboard_scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / tracking.TB_DIR), size_guidance={"scalars": 0})
    acc.Reload()
    return {t: [(e.step, e.value) for e in acc.Scalars(t)] for t in acc.Tags()["scalars"]}


def _approx(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        assert [s for s, _ in a[k]] == [s for s, _ in b[k]], k
        np.testing.assert_allclose([v for _, v in a[k]], [v for _, v in b[k]], rtol=1e-6)


def _untimed(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in driver.TIMING_KEYS}


def _metric_tags(d: dict) -> dict:
    return {k: v for k, v in d.items() if not k.startswith("eval/")}


def test_tensorboard_holds_the_metrics_config_and_pictures(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    res = driver.run(WalkJob(WalkConfig()), tmp_path / "r", progress=False, track=("tensorboard",))
    assert res.status == "finished"
    got = tensorboard_scalars(tmp_path / "r")
    want = expected(tmp_path / "r")
    assert {"loss", "stats/x", "stats/t2", "flag", "time_s"} <= set(want)
    _approx(_metric_tags(got), want)
    assert got["eval/x"] == [(10, pytest.approx(res.result["x"]))]
    acc = EventAccumulator(str(tmp_path / "r" / tracking.TB_DIR))
    acc.Reload()
    assert acc.Tags()["images"] == ["plots/curve"]
    text = acc.Tensors("config/text_summary")[0].tensor_proto.string_val[0].decode()
    assert '"lr": 0.1' in text
    assert json.loads((tmp_path / "r" / tracking.STATE_FILE).read_text()) == {
        "tensorboard": {"logdir": "tensorboard"}
    }


def test_tensorboard_resumed_after_stop_and_after_crash_matches_metrics(tmp_path):
    full = tmp_path / "full"
    driver.run(WalkJob(WalkConfig()), full, progress=False, track=("tensorboard",))
    # stopped after chunk 2 (as Ctrl-C stops), resumed without --log: the saved tracker goes on
    cut = tmp_path / "cut"
    r = driver.run(
        WalkJob(WalkConfig()),
        cut,
        progress=False,
        track=("tensorboard",),
        on_chunk=lambda c, row: c == 2,
    )
    assert r.status == "interrupted" and r.progress == 4
    driver.run(WalkJob(WalkConfig()), cut, resume=True, progress=False)
    assert len(list((cut / tracking.TB_DIR).iterdir())) == 2  # one folder, two event files
    _approx(_untimed(tensorboard_scalars(cut)), _untimed(tensorboard_scalars(full)))
    _approx(_metric_tags(tensorboard_scalars(cut)), expected(cut))
    # a crash after a row past the last checkpoint: the resumed run purges it in TensorBoard
    crash, cfg = tmp_path / "crash", WalkConfig(checkpoint_every=3)
    with pytest.raises(RuntimeError):
        driver.run(WalkJob(cfg, crash_at=10), crash, progress=False, track=("tensorboard",))
    assert [r["progress"] for r in runs.MetricsLog(crash).read()] == [2, 4, 6, 8]  # ckpt at 6
    assert [s for s, _ in tensorboard_scalars(crash)["loss"]] == [2, 4, 6, 8]
    driver.run(WalkJob(cfg), crash, resume=True, progress=False)
    assert [r["progress"] for r in runs.MetricsLog(crash).read()] == [2, 4, 6, 8, 10]
    _approx(_metric_tags(tensorboard_scalars(crash)), expected(crash))
    got, want = tensorboard_scalars(crash), tensorboard_scalars(full)
    _approx({k: got[k] for k in ("loss", "stats/x")}, {k: want[k] for k in ("loss", "stats/x")})


# -- W&B offline --------------------------------------------------------------------------------


def wandb_records(path: Path):
    """The records of a W&B transaction log (``run-ID.wandb``), decoded with wandb's own record
    protobuf. The file is a 7-byte header (``:W&B``, magic, version) and LevelDB log framing:
    32 KiB blocks of records, each a 7-byte header (crc32c, length, type: 1 full, 2 first,
    3 middle, 4 last)."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    pos, block, pending = 7, 32768, b""
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:
            pos += left
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        chunk = data[pos + 7 : pos + 7 + length]
        pos += 7 + length
        if kind == 0 and length == 0:
            continue
        pending = chunk if kind in (1, 2) else pending + chunk
        if kind in (1, 4):
            rec = pb.Record()
            rec.ParseFromString(pending)
            yield rec
            pending = b""


def wandb_run(run_dir: Path) -> tuple[set[str], dict, dict, dict]:
    """(run ids, config, history as tag -> [(progress, value)], media as key -> type) over the
    run's offline folders."""
    ids, config, hist, media = set(), {}, {}, {}
    files = sorted((run_dir / "wandb").glob("offline-run-*/run-*.wandb"))
    assert files
    for f in files:
        for rec in wandb_records(f):
            kind = rec.WhichOneof("record_type")
            if kind == "run":
                ids.add(rec.run.run_id)
                config.update({i.key: json.loads(i.value_json) for i in rec.run.config.update})
            elif kind == "config":
                config.update({i.key: json.loads(i.value_json) for i in rec.config.update})
            elif kind == "history":
                items = {tuple(i.nested_key or [i.key]): i.value_json for i in rec.history.item}
                step = json.loads(items.pop(("progress",)))
                for k, v in items.items():
                    if len(k) > 1:  # a media item's fields, e.g. ("plots/curve", "_type")
                        if k[1] == "_type":
                            media[k[0]] = json.loads(v)
                    elif not k[0].startswith("_"):
                        hist.setdefault(k[0], []).append((step, float(json.loads(v))))
    return ids, config, hist, media


def test_wandb_offline_run_holds_the_rows_and_a_resume_continues_it(tmp_path):
    pytest.importorskip("wandb")
    cut = tmp_path / "cut"
    r = driver.run(
        WalkJob(WalkConfig()),
        cut,
        progress=False,
        track=("wandb",),
        on_chunk=lambda c, row: c == 2,
    )
    assert r.status == "interrupted"
    state = json.loads((cut / tracking.STATE_FILE).read_text())["wandb"]
    assert state["mode"] == "offline"
    driver.run(WalkJob(WalkConfig()), cut, resume=True, progress=False, track=("wandb",))
    ids, config, hist, media = wandb_run(cut)
    assert ids == {state["id"]}  # one W&B run over both invocations
    assert len(list((cut / "wandb").glob("offline-run-*"))) == 2
    assert config["lr"] == 0.1 and config["total_steps"] == 10
    _approx(_metric_tags(hist), expected(cut))
    assert hist["eval/x"][0][0] == 10
    assert media == {"plots/curve": "image-file"}


def test_missing_tracker_is_one_line_and_the_run_goes_on(tmp_path, monkeypatch):
    real = builtins.__import__

    def blocked(name, *a, **k):
        if name.split(".")[0] in ("tensorboardX", "wandb"):
            raise ModuleNotFoundError(f"No module named '{name}'", name=name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", blocked)
    for m in [m for m in sys.modules if m.split(".")[0] in ("tensorboardX", "wandb")]:
        monkeypatch.delitem(sys.modules, m)
    msgs: list[str] = []
    res = driver.run(
        WalkJob(WalkConfig()),
        tmp_path / "r",
        progress=False,
        track=("tensorboard", "wandb"),
        log=msgs.append,
    )
    assert res.status == "finished"
    assert msgs == [
        "openended walk: --log tensorboard: tensorboardX is not installed (tensorboardX); "
        "pip install 'openended[tensorboard]'. The run goes on without it",
        "openended walk: --log wandb: wandb is not installed (wandb); "
        "pip install 'openended[wandb]'. The run goes on without it",
    ]


def test_failing_tracker_is_dropped_with_one_line(tmp_path, monkeypatch):
    def broken(self, step, values):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(tracking.TensorBoard, "log", broken)
    msgs: list[str] = []
    res = driver.run(
        WalkJob(WalkConfig()),
        tmp_path / "r",
        progress=False,
        track=("tensorboard",),
        log=msgs.append,
    )
    assert res.status == "finished" and len(runs.MetricsLog(tmp_path / "r").read()) == 5
    assert msgs == [
        "openended walk: --log tensorboard: logging failed (OSError: [Errno 28] No space left "
        "on device); the run goes on without it"
    ]


def test_train_command_logs_to_tensorboard_and_wandb(tmp_path, capsys):
    """The acceptance command, ``openended train --algo dr --total-updates 3 --log ...``, on a
    tiny maze config (without the final evaluation: the pictures are checked on the toy job)."""
    pytest.importorskip("wandb")
    out = tmp_path / "D"
    argv = [
        *["train", "--algo", "dr", "--total-updates", "3", "--out", str(out)],
        *["--num-envs", "4", "--num-steps", "4", "--maze-size", "5", "--ued.max-walls", "3"],
        *["--max-episode-steps", "10", "--hidden-size", "8", "--network", "mlp"],
        *["--log-every", "1", "--eval-episodes", "1", "--eval-suite", "SixteenRooms"],
        *["--curve-every", "0", "--no-progress", "--no-evaluate", "--log", "tensorboard"],
        "wandb",
    ]
    assert main(argv) == 0
    want = expected(out)
    assert len(runs.MetricsLog(out).read()) == 3 and "loss/total" in want
    _approx(_metric_tags(tensorboard_scalars(out)), want)
    ids, config, hist, media = wandb_run(out)
    assert len(ids) == 1 and config["algo"] == "dr"
    _approx(_metric_tags(hist), want)
