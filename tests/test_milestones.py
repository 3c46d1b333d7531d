"""The long maze runs' report at given PPO updates (``report.write_milestone_report``), on
hand-made learning curves whose IQM and probability of improvement are worked out below."""

from __future__ import annotations

import json

import pytest

from openended.ued.report import write_milestone_report

LEVELS = ("A", "B", "C", "D")
# algo -> seed -> update -> solved rate per level; DR seed 1 stops before 2,500 updates; ACCEL
# seed 1's chunk passed 1,000 at 1,004 (its chunks end where its updates have got to)
CURVES = {
    "dr": {
        0: {0: [0, 0, 0, 0], 1000: [0.1, 0.2, 0.3, 0.9], 2500: [0, 0, 1, 1]},
        1: {0: [0, 0, 0, 0], 1000: [0.0, 0.4, 0.5, 0.6]},
    },
    "accel": {
        0: {0: [0, 0, 0, 0], 1000: [0.5, 0.5, 0.5, 0.5], 2500: [1, 1, 1, 0]},
        1: {0: [0, 0, 0, 0], 1004: [1.0, 1.0, 0.0, 0.0], 2500: [1, 1, 1, 1]},
    },
}
WALLS = {"accel": {0: 4.0, 1: 6.0}}  # the buffer's mean wall count, logged at every chunk


def _write_run(path, algo, seed, points):
    lines = []
    for u, rates in points.items():
        curve = {f"curve/{n}": r for n, r in zip(LEVELS, rates, strict=True)}
        curve["curve/mean"] = sum(rates) / len(rates)
        lines.append({"progress": u, "grad_updates": u, "curve/update": u, **curve})
        if algo in WALLS:  # a chunk line: walls grow by 1 per 1,000 updates from WALLS
            walls = WALLS[algo][seed] + u / 1000
            lines.append(
                {
                    "progress": u,
                    "grad_updates": u,
                    "buffer/size": 8.0,
                    "complexity/buffer_walls": walls,
                }
            )
    path.mkdir(parents=True)
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    (path / "config.json").write_text(json.dumps({"config": {"algo": algo, "seed": seed}}))
    return path


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("milestones")
    runs = {
        a: [_write_run(root / f"{a}-s{s}", a, s, pts) for s, pts in seeds.items()]
        for a, seeds in CURVES.items()
    }
    out = root / "out"
    write_milestone_report(runs, out, [1000, 2500, 5000], reps=50, figures=False, tolerance=99)
    exact = root / "exact"
    write_milestone_report(runs, exact, [1000], reps=50, figures=False)
    exact = json.loads((exact / "milestones.json").read_text())["at"]["1000"]
    return json.loads((out / "milestones.json").read_text()), out, exact


def test_iqm_at_each_update_is_the_middle_half_of_runs_by_levels(report):
    at = report[0]["at"]
    # 1,000: DR's 8 scores sorted 0 .1 .2 .3 .4 .5 .6 .9, the middle four average 0.35;
    # ACCEL's 0 0 .5 .5 .5 .5 1 1 -> 0.5
    assert at["1000"]["aggregate"]["dr"]["iqm"]["point"] == pytest.approx(0.35)
    assert at["1000"]["aggregate"]["accel"]["iqm"]["point"] == pytest.approx(0.5)
    # 2,500: DR has one run (0 0 1 1 -> 0.5), ACCEL two (1 1 1 0 1 1 1 1 -> 1)
    assert at["2500"]["aggregate"]["dr"]["iqm"]["point"] == pytest.approx(0.5)
    assert at["2500"]["aggregate"]["accel"]["iqm"]["point"] == pytest.approx(1.0)
    assert at["2500"]["runs"] == {"dr": 1, "accel": 2}
    assert at["1000"]["read_at"] == {"dr": [1000, 1000], "accel": [1000, 1004]}
    exact = report[2]  # without the tolerance ACCEL seed 1 has no point at 1,000
    assert exact["runs"] == {"dr": 2, "accel": 1}
    assert exact["missing"]["accel"][0]["seed"] == 1
    for m in ("1000", "2500"):
        for est in at[m]["aggregate"].values():
            lo, hi = est["iqm"]["ci"]
            assert lo <= est["iqm"]["point"] <= hi


def test_probability_of_improvement_is_accel_over_dr_per_level(report):
    (poi,) = report[0]["at"]["1000"]["probability_of_improvement"]
    assert (poi["x"], poi["y"]) == ("accel", "dr")
    # per level, over the 2 x 2 pairs of runs (a tie counts a half): A 1, B 1,
    # C (.5 > .3, .5 = .5, 0 < .3, 0 < .5) 1.5 / 4, D 0; their mean
    assert poi["point"] == pytest.approx((1 + 1 + 0.375 + 0) / 4)
    assert poi["ci"][0] <= poi["point"] <= poi["ci"][1]


def test_missing_points_are_named_and_walls_read_at_the_update(report):
    result, out, _ = report
    at = result["at"]
    (gone,) = at["2500"]["missing"]["dr"]
    assert (gone["seed"], gone["last_curve_update"]) == (1, 1000)
    assert at["5000"]["runs"] == {} and len(at["5000"]["missing"]["accel"]) == 2
    walls = at["2500"]["complexity"]["accel"]["complexity/buffer_walls"]
    assert walls == pytest.approx((4 + 2.5 + 6 + 2.5) / 2)
    text = (out / "milestones.md").read_text()
    assert "No run has a curve point here yet" in text
    assert "missing: dr seed 1 (last curve point 1,000" in text


def test_bad_milestones_and_other_suites_are_refused(tmp_path):
    a = _write_run(tmp_path / "a", "dr", 0, {1000: [0, 0, 0, 0]})
    with pytest.raises(ValueError, match=r"milestones=\[-5\] is invalid"):
        write_milestone_report({"dr": [a]}, tmp_path / "o", [-5], figures=False)
    with pytest.raises(ValueError, match=r"tolerance=-1 is invalid"):
        write_milestone_report({"dr": [a]}, tmp_path / "o", [1000], figures=False, tolerance=-1)
    b = tmp_path / "b"
    b.mkdir()
    (b / "metrics.jsonl").write_text(json.dumps({"curve/update": 1000, "curve/Z": 0.5}) + "\n")
    with pytest.raises(ValueError, match="another suite"):
        write_milestone_report({"dr": [a], "accel": [b]}, tmp_path / "o", [1000], figures=False)
