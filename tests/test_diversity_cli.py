"""`openended dvd` and `openended ridge-rider` specifics (their run contract is tested in
test_all_commands.py)."""

import json

import numpy as np
import pytest

from openended import runs
from openended.cli import main

TINY = ["--num-agents", "3", "--num-pairs", "2", "--hidden", "4", "--num-embed-states", "4"]


def test_dvd_rejects_bad_config(tmp_path, capsys):
    assert main(["dvd", "--out", str(tmp_path / "x"), "--method", "cma"]) == 2
    assert "method must be one of" in capsys.readouterr().err


def test_ridge_rider_quartic_run_dir(tmp_path):
    out = tmp_path / "rr"
    assert main(["ridge-rider", "--out", str(out), "--problem", "quartic"]) == 0
    summary = json.loads((out / "eval.json").read_text())
    # Each of the four minima is reached from both of its neighbouring saddles.
    assert summary["minima"] == 8 and summary["best_loss"] == pytest.approx(0.0, abs=1e-4)
    rides = runs.MetricsLog(out).read()
    ends = {tuple(np.round(r["theta_end"], 2)) for r in rides if r["is_minimum"]}
    assert ends == {(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)}
    assert len(rides) == summary["rides"] and (out / "plots" / "ridge_tree.png").exists()
    assert (out / "plots" / "surface.png").exists()
