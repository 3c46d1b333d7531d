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


def test_bounds_keep_the_trainers_kind_and_reject_scale_typos(tmp_path, capsys):
    from openended.autorl.experiment import TuneConfig

    # ent_coef is continuous: a comma list used to become a categorical whose *index* (0 or 1)
    # reached the trainer as ent_coef.
    assert tune_main(["--out", str(tmp_path / "a"), "--bounds", "ent_coef=0.0,0.05"]) == 2
    assert "ent_coef is continuous" in capsys.readouterr().err
    # A scale typo used to be read as a linear range.
    assert tune_main(["--out", str(tmp_path / "b"), "--bounds", "lr=1e-4:1e-2:lgo"]) == 2
    assert "scale 'lgo' must be 'log' or 'linear'" in capsys.readouterr().err
    # A categorical given as a range is refused too.
    assert tune_main(["--out", str(tmp_path / "c"), "--bounds", "optimizer=0:1"]) == 2
    assert "optimizer is categorical" in capsys.readouterr().err
    sp = TuneConfig(bounds=("ent_coef=0.0:0.05", "lr=1e-4:1e-2:log", "clip_eps=0.1:0.3:linear"))
    sp = sp.space()
    assert (sp["ent_coef"].low, sp["ent_coef"].high, sp["ent_coef"].log) == (0.0, 0.05, False)
    assert sp["lr"].log and not sp["clip_eps"].log


def test_scheduler_flags_reach_the_scheduler(tmp_path, capsys):
    from openended.autorl.experiment import TuneConfig

    cfg = TuneConfig(gp_noise=(1e-6, 1e-4), perturb=(0.5, 2.0), resample_prob=0.1)
    sc = cfg.validate().scheduler_config()
    assert (sc.gp_noise, sc.perturb, sc.resample_prob) == ((1e-6, 1e-4), (0.5, 2.0), 0.1)
    assert tune_main(["--out", str(tmp_path / "a"), "--resample-prob", "1.5"]) == 2
    assert "resample_prob=1.5 must lie in [0, 1]" in capsys.readouterr().err
    assert tune_main(["--out", str(tmp_path / "b"), "--gp-noise", "0.5", "0.1"]) == 2
    assert "gp_noise=(0.5, 0.1)" in capsys.readouterr().err
