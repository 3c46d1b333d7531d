"""``openended tune``: bad flags get clear errors (its run directory, report and resume are
tested in test_all_commands.py)."""

from __future__ import annotations

from openended.autorl.cli import tune_main


def test_bad_flags_get_clear_errors(tmp_path, capsys):
    assert tune_main(["--out", str(tmp_path / "a"), "--hparams", "momentum"]) == 2
    assert "unknown hyperparameter 'momentum'" in capsys.readouterr().err
    assert tune_main(["--out", str(tmp_path / "b"), "--bounds", "lr=1e-3:1e-5:log"]) == 2
    assert "low=0.001 must be < high=1e-05" in capsys.readouterr().err
    assert tune_main(["--out", str(tmp_path / "c"), "--bounds", "lr=0:1e-3:log"]) == 2
    assert "log-scale bounds must be > 0" in capsys.readouterr().err
    assert tune_main(["--out", str(tmp_path / "d"), "--trainer", "accel"]) == 2
    assert "--env maze" in capsys.readouterr().err
