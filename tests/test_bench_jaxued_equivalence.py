"""The report of benchmarks/bench_jaxued_equivalence.py from hand-made result files, no training:
the equivalence verdict's three outcomes, the second measure's difference against numpy, and
which finished runs still lack the second measure."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from _scripts import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("benchmarks/bench_jaxued_equivalence.py")


def _args(root: Path, seeds=(0, 1, 2)) -> argparse.Namespace:
    return argparse.Namespace(root=root, work=root / "work", seeds=list(seeds), updates=500)


def _write(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _finish(root: Path, side: str, algo: str, seed: int, rate: float | None) -> None:
    """A finished run's files (as the units leave them); ``rate`` None: no second measure."""
    d = root / side / f"{algo}-s{seed}"
    _write(d / "eval.json", {"levels": {}})
    if side == "jaxued":
        for name in ("curve.json", "agreement.json"):
            _write(d / name, {})
    if rate is not None:
        _write(
            d / "train_levels.json",
            {"solved_rate": rate, "solved_rate_solvable": rate / 0.99, "solvable": 990},
        )


def test_verdict_words(bench):
    assert bench.verdict(-0.05, 0.08) == "equivalent"
    assert bench.verdict(0.12, 0.3) == "different"
    assert bench.verdict(-0.3, -0.11) == "different"
    assert bench.verdict(-0.02, 0.15).startswith("undecided")
    # the margin is the fixed one unless given
    assert bench.verdict(-0.15, 0.15, margin=0.2) == "equivalent"


def test_second_measure_difference_and_verdict(bench, tmp_path):
    ours, ref = [0.91, 0.93, 0.92], [0.90, 0.89, 0.91]
    for s in range(3):
        _finish(tmp_path, "ours", "dr", s, ours[s])
        _finish(tmp_path, "jaxued", "dr", s, ref[s])
    out = bench.train_level_summary(_args(tmp_path), "dr")
    d = out["solved_rate_difference"]
    assert d["point"] == pytest.approx(np.mean(ours) - np.mean(ref))
    lo, hi = d["ci"]
    # resampling 3 runs a side: the CI lies between the extreme differences of single runs
    assert min(ours) - max(ref) - 1e-9 <= lo <= d["point"] <= hi <= max(ours) - min(ref) + 1e-9
    assert out["solved_rate_verdict"] == "equivalent"
    assert out["solvable"] == 990
    assert out["ours"]["solved_rate"] == {0: 0.91, 1: 0.93, 2: 0.92}


def test_second_measure_partial_and_missing(bench, tmp_path):
    for s in range(3):
        _finish(tmp_path, "ours", "accel", s, 0.5 + 0.01 * s)
    _finish(tmp_path, "jaxued", "accel", 0, 0.2)
    _finish(tmp_path, "jaxued", "accel", 1, 0.25)
    _finish(tmp_path, "jaxued", "accel", 2, None)  # finished before the measure existed
    args = _args(tmp_path)
    assert bench.levels_missing(args, "accel") == [("jaxued", 2)]
    out = bench.train_level_summary(args, "accel")
    assert out["solved_rate_verdict"] == "different (partial: ours 3, jaxued 2 seeds)"
    # one run a side gives no CI: no verdict at all
    one = bench.train_level_summary(_args(tmp_path, seeds=(0,)), "accel")
    assert "solved_rate_verdict" not in one
