"""`openended dvd` and `openended ridge-rider`: run directories, resume, refusal to overwrite."""

import json

import numpy as np
import pytest

from openended import runs
from openended.cli import main
from openended.driver import without_timings

TINY = ["--num-agents", "3", "--num-pairs", "2", "--hidden", "4", "--num-embed-states", "4"]


def test_dvd_run_dir_and_resume_match_uninterrupted(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["dvd", "--out", str(a), "--iterations", "4", "--log-every", "2", *TINY]) == 0
    for f in (
        "config.json",
        "metrics.jsonl",
        "eval.json",
        "plots/trajectories.png",
        "plots/curves.png",
    ):
        assert (a / f).exists(), f
    assert main(["dvd", "--out", str(a), "--iterations", "6", "--resume"]) == 0
    assert main(["dvd", "--out", str(b), "--iterations", "6", "--log-every", "2", *TINY]) == 0
    rows_a = runs.MetricsLog(a).read()
    rows_b = runs.MetricsLog(b).read()
    assert [r["iteration"] for r in rows_a] == [2, 4, 6]
    assert without_timings(rows_a) == without_timings(rows_b)  # resumed == uninterrupted
    ea, eb = (json.loads((d / "eval.json").read_text()) for d in (a, b))
    np.testing.assert_array_equal(ea["final_positions"], eb["final_positions"])
    cfg = json.loads((a / "config.json").read_text())
    assert cfg["config"]["es"]["num_agents"] == 3 and "versions" in cfg
    # Never overwrite.
    assert main(["dvd", "--out", str(a), "--iterations", "2", *TINY]) == 2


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


def test_dvd_td3_run_dir_and_resume(tmp_path):
    out = tmp_path / "td3"
    flags = [
        "--num-agents",
        "2",
        "--num-embed-states",
        "4",
        "--warmup-steps",
        "40",
        "--td3.hidden",
        "8",
        "--td3.batch-size",
        "16",
        "--buffer-size",
        "500",
    ]
    assert (
        main(["dvd-td3", "--out", str(out), "--total-steps", "80", "--log-every", "40", *flags])
        == 0
    )
    assert main(["dvd-td3", "--out", str(out), "--total-steps", "120", "--resume"]) == 0
    rows = runs.MetricsLog(out).read()
    assert [r["iteration"] for r in rows] == [40, 80, 120]
    assert np.isfinite(rows[-1]["critic_loss"]) and (out / "plots" / "trajectories.png").exists()
    saved = json.loads((out / "config.json").read_text())["config"]["dvd_td3"]
    assert saved["num_agents"] == 2 and saved["td3"]["hidden"] == [8]
