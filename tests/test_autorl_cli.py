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

    # Interrupt after two rounds, then resume: the log equals the uninterrupted run's.
    part = tmp_path / "part"
    real_save = ex.save_population
    calls = {"n": 0}

    def flaky(*a, **k):
        real_save(*a, **k)
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(ex, "save_population", flaky)
    with pytest.raises(KeyboardInterrupt):
        tune_main(["--out", str(part), *ARGS])
    monkeypatch.setattr(ex, "save_population", real_save)
    assert len(_rows(part)) == 2
    assert tune_main(["--out", str(part), "--resume"]) == 0
    strip = lambda rs: [{k: v for k, v in r.items() if k != "seconds"} for r in rs]  # noqa: E731
    assert strip(_rows(part)) == strip(rows)


def test_bad_flags_get_clear_errors(tmp_path, capsys):
    assert tune_main(["--out", str(tmp_path / "a"), "--hparams", "momentum"]) == 2
    assert "unknown hyperparameter 'momentum'" in capsys.readouterr().out
    assert tune_main(["--out", str(tmp_path / "b"), "--bounds", "lr=1e-3:1e-5:log"]) == 2
    assert "low=0.001 must be < high=1e-05" in capsys.readouterr().out
    assert tune_main(["--out", str(tmp_path / "c"), "--bounds", "lr=0:1e-3:log"]) == 2
    assert "log-scale bounds must be > 0" in capsys.readouterr().out
    assert tune_main(["--out", str(tmp_path / "d"), "--trainer", "accel"]) == 2
    assert "--env maze" in capsys.readouterr().out
