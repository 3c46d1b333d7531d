"""A missing optional extra ends a command with one line naming the package and the
``pip install 'openended[...]'`` that brings it, exit code 2, before any run directory exists
(each package is blocked from importing here, as in a venv with only the base install)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from openended import extras
from openended.cli import main

ROOT = Path(__file__).resolve().parents[1]

# (command line, the module blocked, the extra the line must name)
CASES = [
    (["walker"], "Box2D", "ued"),
    (["walker"], "gymnasium", "ued"),
    (["walker", "--algo", "alp-gmm"], "sklearn", "ued"),
    (["carracing"], "Box2D", "ued"),
    (["rp1", "--task", "halfcheetah"], "mujoco", "mujoco"),
    (["rp1", "--task=hopper"], "gymnasium", "mujoco"),
    (["cascade", "--env", "walker"], "dm_control", "mujoco"),
    (["cascade", "--env", "walker"], "mujoco", "mujoco"),
    (["recipe", "--preset", "benchmark"], "mujoco", "mujoco"),
    (["recipe", "--task", "halfcheetah"], "gymnasium", "mujoco"),
]


@pytest.mark.parametrize(("argv", "module", "extra"), CASES)
def test_missing_extra_is_one_line_and_exit_2(argv, module, extra, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, module, None)  # find_spec and import now fail
    out = tmp_path / "run"
    assert main([*argv, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and captured.out == "", captured.err
    assert lines[0].startswith(f"openended {argv[0]}: error: ")
    assert f"module {module})" in lines[0]
    assert lines[0].endswith(f"pip install 'openended[{extra}]'")
    assert not out.exists()


def test_resume_reads_the_saved_option(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.json").write_text('{"config": {"task": "walker2d"}}')
    monkeypatch.setitem(sys.modules, "mujoco", None)
    assert main(["rp1", "--out", str(out), "--resume"]) == 2
    assert "openended[mujoco]" in capsys.readouterr().err


def test_commands_that_need_nothing_pass_and_help_is_never_blocked(monkeypatch):
    assert extras.missing("rp1", ["--task", "pendulum"]) is None
    assert extras.missing("cascade", ["--env", "fourrooms"]) is None
    assert extras.missing("tune", []) is None
    assert extras.missing("recipe", []) is None  # the tiny preset is the JAX Pendulum
    monkeypatch.setitem(sys.modules, "Box2D", None)
    assert extras.missing("walker", ["--help"]) is None


def test_each_package_is_in_the_extra_named():
    """The table agrees with pyproject.toml: each package is declared in its extra."""
    tomllib = pytest.importorskip("tomllib")
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    optional = declared["optional-dependencies"]
    for command, needs in extras.NEEDS.items():
        for module, extra in needs(["--algo", "alp-gmm", "--task", "hopper", "--env", "walker"]):
            # box2d and mujoco come through gymnasium's own extras: gymnasium[box2d], [mujoco]
            package = extras.PACKAGES[module]
            assert package in " ".join(optional[extra]).lower(), (command, module, extra)


def test_gymnasium_dependency_error_is_one_line(monkeypatch, capsys):
    """gymnasium's own DependencyNotInstalled (not an ImportError) is one line too."""
    from gymnasium.error import DependencyNotInstalled

    from openended.ued import host_cli as walker_cli

    def raise_it(argv):
        raise DependencyNotInstalled('Box2D is not installed, run `pip install "gymnasium[box2d]"`')

    monkeypatch.setattr(walker_cli, "walker_main", raise_it)
    assert main(["walker", "--out", "x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("openended walker: error: Box2D is not installed")
