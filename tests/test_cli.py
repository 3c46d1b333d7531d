"""Bad input to the command line gets one clear line (the run contract of every command is
tested end to end in test_all_commands.py)."""

import pytest

from openended.cli import main


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "--out", "X", "--num-envs", "0"], "num_envs=0 is invalid"),
        (["train", "--out", "X", "--ued.temperature", "-1"], "ued.temperature=-1.0 is invalid"),
        (["eval", "/nonexistent/run"], "is not a run directory"),
        (["frobnicate"], "unknown command 'frobnicate'"),
        (["carracing", "--out", "X", "--ued.num-points", "20"], "ued.num_points=20 is invalid"),
    ],
)
def test_cli_errors_are_clear(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "X").exists()
