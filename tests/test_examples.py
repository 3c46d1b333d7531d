"""Every script in ``examples/`` runs, at a tiny budget, and does what its docstring says (the
Ray Tune example runs in tests/test_autorl_ray.py, inside that file's Ray session); each
example is named by some test."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name: str):
    """An example as a module (each has ``main(argv)``; ``python examples/NAME.py`` runs it)."""
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_every_example_is_tested():
    tests = "".join(p.read_text() for p in Path(__file__).parent.glob("test_*.py"))
    for path in EXAMPLES.glob("*.py"):
        assert path.stem in tests, f"examples/{path.name} is run by no test"
        assert '__name__ == "__main__"' in path.read_text()


def test_pb2_on_your_own_trainer(capsys):
    out = load("pb2_own_trainer").main(["--rounds", "2", "--t-ready", "10"])
    hist = out["history"]
    assert len(hist) == 2 and len(out["lineage"]) == 2
    best = [max(r.scores) for r in hist]
    assert np.all(np.isfinite(best)) and best[-1] > best[0]  # the population learns
    assert any(any(r.explored) for r in hist)  # PB2 replaced someone
    text = capsys.readouterr().out
    assert "schedule of the final best agent" in text and "round   1" in text


def test_augwm_on_your_own_dataset(tmp_path, capsys):
    argv = ["--small", "--epochs", "2", "--transitions", "200", "--out", str(tmp_path)]
    out = load("augwm_own_dataset").main(argv)
    assert (tmp_path / "my_data.npz").exists()
    for name in ("mopo", "augwm"):
        grid = out[name]["grid"]
        assert np.shape(grid["returns"]) == (2, 1) and np.isfinite(grid["returns"]).all()
        assert (tmp_path / name / "eval.json").exists()
    text = capsys.readouterr().out
    assert "zero-shot return on dynamics" in text and "AugWM: mean reward per step" in text


def test_ridge_rider_on_your_own_loss(capsys):
    out = load("ridge_rider_own_loss").main(["--dim", "2"])
    # the tilted double well in 2-D has 4 minima, one per sign pattern: all are found
    assert out["distinct_minima"] == {(1, 1), (1, -1), (-1, 1), (-1, -1)}
    losses = sorted({round(r.end_loss, 4) for r in out["result"].rides if r.is_minimum})
    assert len(losses) == 4
    assert "4 distinct of the 4" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["pb2_own_trainer", "augwm_own_dataset", "ridge_rider_own_loss"])
def test_example_help_runs(name, capsys):
    with pytest.raises(SystemExit) as e:
        load(name).main(["--help"])
    assert e.value.code == 0 and "usage:" in capsys.readouterr().out
