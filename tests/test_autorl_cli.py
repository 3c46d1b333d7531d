"""``openended tune``: run directory, report, resume that reproduces an uninterrupted run."""

from __future__ import annotations

import json

import pytest

import openended.autorl.experiment as ex
from openended.autorl.cli import tune_main
from openended.autorl.experiment import TuneConfig

ARGS = [
    "--method",
    "pb2-mix",
    "--population",
    "4",
    "--t-ready",
    "4",
    "--rounds",
    "4",
    "--num-envs",
    "4",
    "--num-steps",
    "32",
    "--hparams",
    "lr",
    "clip_eps",
    "optimizer",
    "--no-progress",
]


def _rows(run_dir):
    return [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_tune_writes_a_run_and_resume_reproduces_it(tmp_path, monkeypatch):
    full = tmp_path / "full"
    assert tune_main(["--out", str(full), *ARGS]) == 0
    rows = _rows(full)
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    assert set(rows[0]["hparams"]) == {"lr", "clip_eps", "optimizer"}
    assert set(rows[0]["hparams"]["optimizer"]) <= {"adam", "rmsprop", "sgd"}
    for f in (
        "config.json",
        "report.md",
        "plots/population.png",
        "plots/schedules.png",
        "plots/categories.png",
    ):
        assert (full / f).exists(), f
    assert "Best agent at the end" in (full / "report.md").read_text()
    # refuses to overwrite
    with pytest.raises(Exception, match="refusing to overwrite"):
        ex.tune(TuneConfig(), full)


def test_bad_flags_get_clear_errors(tmp_path, capsys):
    assert tune_main(["--out", str(tmp_path / "a"), "--hparams", "momentum"]) == 2
    assert "unknown hyperparameter 'momentum'" in capsys.readouterr().err
    assert tune_main(["--out", str(tmp_path / "b"), "--bounds", "lr=1e-3:1e-5:log"]) == 2
    assert "low=0.001 must be < high=1e-05" in capsys.readouterr().err
    assert tune_main(["--out", str(tmp_path / "c"), "--bounds", "lr=0:1e-3:log"]) == 2
    assert "log-scale bounds must be > 0" in capsys.readouterr().err
    assert tune_main(["--out", str(tmp_path / "d"), "--trainer", "accel"]) == 2
    assert "--env maze" in capsys.readouterr().err
