"""UED on MiniGrid (ued/minigrid_domain.py): ``openended train --env minigrid-fourrooms --algo
accel`` runs at a tiny budget, writes its run directory, refuses a changed flag on resume, and a
run interrupted after its first chunk resumes to the uninterrupted run's numbers; the editor
keeps levels playable and the held-out suite is fixed."""

from __future__ import annotations

import os
import signal

import jax
import numpy as np
import pytest

from openended import commands, runs
from openended.cli import main
from openended.driver import TIMING_KEYS
from openended.envs import minigrid as mg
from openended.ued.config import TrainConfig
from openended.ued.minigrid_domain import FourRoomsDomain, MultiRoomDomain, empty_rooms

FLAGS = [
    *["train", "--env", "minigrid-fourrooms", "--algo", "accel", "--num-envs", "8"],
    *["--num-steps", "8", "--hidden-size", "16", "--network", "mlp", "--log-every", "1"],
    *["--checkpoint-every", "1", "--eval-episodes", "1", "--eval-suite", "FourRooms-0"],
    *["--curve-every", "0", "--total-updates", "2"],
    *["--ued.buffer-size", "16", "--ued.num-edit-parents", "4", "--ppo.epochs", "1"],
    *["--ppo.minibatches", "1", "--no-progress"],
]


def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in TIMING_KEYS}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def test_minigrid_accel_runs_resumes_and_refuses(tmp_path, monkeypatch, capfd):
    jobs: dict = {}
    real = commands.run_command

    def cached(prog, config_cls, default, doc, make_job, argv, out_default=None):
        def make(cfg):  # one compiled job per config, as in test_all_commands.py
            if repr(cfg) not in jobs:
                jobs[repr(cfg)] = make_job(cfg)
            return jobs[repr(cfg)]

        return real(prog, config_cls, default, doc, make, argv, out_default)

    monkeypatch.setattr(commands, "run_command", cached)
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert main([*FLAGS, "--out", str(full)]) == 0, capfd.readouterr().err
    for f in ["config.json", "metrics.jsonl", "eval.json", "report.md", "buffer_gallery.png"]:
        assert (full / f).exists(), f
    ev = runs.read_json(full / "eval.json")
    assert set(ev["levels"]) == {"FourRooms-0"} and ev["levels"]["FourRooms-0"]["horizon"] == 100
    # Its held-out level is the first official layout of heldout_levels' fixed seed.
    level = FourRoomsDomain.heldout.entry("FourRooms-0").sample(jax.random.PRNGKey(5))
    want = mg.index_level(mg.heldout_levels("fourrooms", 1), 0)
    assert np.array_equal(np.asarray(level.wall_map), np.asarray(want.wall_map))
    rows = runs.MetricsLog(full).read()
    assert rows[-1]["grad_updates"] == 2 and "complexity/buffer_walls" in rows[-1]

    append = runs.MetricsLog.append

    def ctrl_c_after_first(self, row):
        append(self, row)
        if not hasattr(ctrl_c_after_first, "sent"):
            ctrl_c_after_first.sent = True
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(runs.MetricsLog, "append", ctrl_c_after_first)
    assert main([*FLAGS, "--out", str(cut)]) == 130
    monkeypatch.setattr(runs.MetricsLog, "append", append)
    capfd.readouterr()
    assert main(["train", "--out", str(cut), "--resume", "--ued.num-edits", "3"]) == 2
    assert "ued.num_edits: saved 5, given 3" in capfd.readouterr().err
    assert main(["train", "--out", str(cut), "--resume", "--no-progress"]) == 0
    assert _strip(runs.MetricsLog(cut).read()) == _strip(rows)
    assert _strip(runs.read_json(cut / "eval.json")) == _strip(ev)


def test_editor_keeps_multiroom_levels_playable():
    """The editor on MultiRoom layouts (doors, rooms in open space), taken from the official
    package (drawing them with our jitted sampler would compile it: the sampler has its own
    tests in test_minigrid.py)."""
    envs = pytest.importorskip("minigrid.envs")
    official = envs.MultiRoomEnv(minNumRooms=4, maxNumRooms=4, maxRoomSize=5)
    batch = []
    for seed in range(4):
        official.reset(seed=seed)
        batch.append(mg.from_minigrid(official, max_doors=3))
    levels = mg.stack_levels(batch)
    dom = MultiRoomDomain(TrainConfig(env=MultiRoomDomain.name))
    edited = dom.mutate(jax.random.PRNGKey(1), levels, 20)
    wall, before = np.asarray(edited.wall_map), np.asarray(levels.wall_map)
    for i in range(4):
        a, g = np.asarray(edited.agent_pos[i]), np.asarray(edited.goal_pos[i])
        assert not wall[i, a[0], a[1]] and not wall[i, g[0], g[1]] and (a != g).any()
        doors = np.asarray(edited.door_pos[i])[np.asarray(edited.door_mask[i])]
        assert len(doors) == 3 and not wall[i, doors[:, 0], doors[:, 1]].any()
    assert (wall[:, [0, -1]] == before[:, [0, -1]]).all(), "the border is never edited"
    assert (wall[:, :, [0, -1]] == before[:, :, [0, -1]]).all()
    assert (wall != before).any()
    assert (np.asarray(edited.goal_pos) != np.asarray(levels.goal_pos)).any()
    empty = empty_rooms(levels)
    assert int(np.asarray(dom.measures(empty)["walls"]).max()) == 0
    assert not np.asarray(empty.door_mask).any()
