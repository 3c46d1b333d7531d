"""The long maze groups' record in git (benchmarks/bench_maze_equal_updates.py): the partial
copies made while a group trains, the finished copy that replaces them, the progress report
over both, and the milestones it accepts. No training: a stand-in for the group's job writes
the seeds' files as a group does (the real group was interrupted and resumed by hand, see
docs/benchmarks.md)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from _scripts import load_script

LEVELS = ("SixteenRooms", "FourRooms")


@pytest.fixture(scope="module")
def bench():
    return load_script("benchmarks/bench_maze_equal_updates.py")


class FakeGroup:
    """What copy_partial reads of a SeedGroupJob: its seeds, their directories and the
    metrics each seed's file holds once ``write_seed_metrics`` has run."""

    def __init__(self, work: Path, seeds: tuple[int, ...], algo: str = "accel"):
        self.run_dir, self.seeds, self.algo = work, seeds, algo
        self.seed_dirs = [work / f"seed-{s}" for s in seeds]
        self.updates = 0
        self.synced = 0

    def train_to(self, updates: int) -> None:
        self.updates = updates

    def write_seed_metrics(self) -> None:
        self.synced += 1
        for s, d in zip(self.seeds, self.seed_dirs, strict=True):
            d.mkdir(parents=True, exist_ok=True)
            (d / "config.json").write_text(json.dumps({"config": {"algo": self.algo, "seed": s}}))
            rows = []
            for u in range(0, self.updates + 1, 10):
                rows.append(
                    {
                        "progress": u,
                        "grad_updates": u,
                        "buffer/size": 4.0,
                        "complexity/buffer_walls": 1.0 + u / 10,
                    }
                )
                if u % 20 == 0:  # a curve point every 20 updates, seed 1 solving one more
                    rate = min(1.0, u / 100 + 0.1 * s)
                    rates = {f"curve/{n}": rate for n in (*LEVELS, "mean")}
                    rows.append({"progress": u, "curve/update": u, **rates})
            (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def _args(bench, root: Path, *extra: str):
    argv = [
        "--root",
        str(root),
        "--work",
        str(root / "work"),
        "--algos",
        "accel",
        "--seeds",
        "0",
        "1",
        "--total-updates",
        "100",
        "--curve-every",
        "20",
        *extra,
    ]
    return bench.parse_args(argv)


def test_partial_copies_move_forward_and_the_finished_copy_replaces_them(bench, tmp_path):
    root = tmp_path / "results"
    group = FakeGroup(tmp_path / "work" / "accel-g0-1-u100", (0, 1))
    group.train_to(40)
    bench.copy_partial(group, root, "accel", 100, "training")
    part = bench.partial_dir(root, "accel", 1, 100)
    assert part.name == "accel-s1-u100.partial" and group.synced == 1
    note = json.loads((part / "partial.json").read_text())
    assert (note["grad_updates"], note["curve_updates"]) == (40, [0, 20, 40])
    assert sorted(p.name for p in part.iterdir()) == [
        "config.json",
        "metrics.jsonl",
        "partial.json",
    ]
    copied = (part / "metrics.jsonl").read_text()
    assert copied == (group.seed_dirs[1] / "metrics.jsonl").read_text()

    # a group started again from scratch (lost work tree) does not overwrite a copy ahead of it
    group.train_to(20)
    bench.copy_partial(group, root, "accel", 100, "training")
    assert (part / "metrics.jsonl").read_text() == copied
    group.train_to(60)
    bench.copy_partial(group, root, "accel", 100, "stopped")
    note = json.loads((part / "partial.json").read_text())
    assert (note["status"], note["grad_updates"]) == ("stopped", 60)

    # DR's group, not in this sitting's --algos, has a partial copy too: the report keeps it
    dr = FakeGroup(tmp_path / "work" / "dr-g0-u100", (0,), "dr")
    dr.train_to(40)
    bench.copy_partial(dr, root, "dr", 100, "stopped")

    # the progress report reads the partial copies: 20 (a fifth) is there, 50 and 100 not yet
    args = _args(bench, root)
    assert args.milestones == [20, 100]  # half of 100 is no curve point at --curve-every 20
    bench.report(args)
    progress = json.loads((root / "progress-u100" / "milestones.json").read_text())
    at20 = progress["at"]["20"]
    assert at20["runs"] == {"accel": 2, "dr": 1}
    # the two seeds' rates at update 20: 0.2 and 0.3 on both levels -> IQM of (.2 .2 .3 .3)
    assert at20["aggregate"]["accel"]["iqm"]["point"] == pytest.approx(0.25)
    # DR's one seed 0.2: per level ACCEL ties (.2) and beats it (.3) -> P(ACCEL > DR) 0.75
    (poi,) = at20["probability_of_improvement"]
    assert (poi["x"], poi["y"], poi["point"]) == ("accel", "dr", pytest.approx(0.75))
    assert at20["complexity"]["accel"]["complexity/buffer_walls"] == pytest.approx(3.0)
    missing = progress["at"]["100"]["missing"]
    assert [g["last_curve_update"] for g in missing["accel"]] == [60, 60]
    assert [g["last_curve_update"] for g in missing["dr"]] == [40]
    assert (root / "progress-u100" / "plots" / "complexity.png").is_file()

    # the finished seed: its directory without checkpoints, and the partial copy gone
    src = group.seed_dirs[1]
    (src / "eval.json").write_text("{}")
    (src / "checkpoints").mkdir()
    (src / "checkpoints" / "ckpt.msgpack").write_bytes(b"x" * 10)
    done = bench.copy_finished(src, bench.run_dir(root, "accel", 1, 100))
    assert done.name == "accel-s1-u100" and (done / "eval.json").is_file()
    assert not (done / "checkpoints").exists() and not part.exists()
    assert not done.with_name(done.name + ".tmp").exists()


def test_milestones_must_be_curve_points(bench, tmp_path, capsys):
    assert _args(bench, tmp_path, "--milestones", "40", "100").milestones == [40, 100]
    with pytest.raises(SystemExit):
        _args(bench, tmp_path, "--milestones", "50", "120")
    err = capsys.readouterr().err
    assert "--milestones [50, 120] are not curve points" in err and "--curve-every 20" in err
    five_k = bench.parse_args(["--total-updates", "5000", "--curve-every", "100"])
    assert five_k.milestones == [1000, 2500, 5000]


def test_each_budget_has_its_own_comparison(bench, tmp_path):
    # the committed 500-update comparison keeps its folder; another budget gets its own
    root = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "maze_equal_updates"
    assert bench.comparison_dir(root, 500) == root / "comparison"
    assert bench.comparison_dir(root, 5000) == root / "comparison-u5000"
    assert bench.comparison_dir(tmp_path, 500) == tmp_path / "comparison-u500"
