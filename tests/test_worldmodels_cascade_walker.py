"""CASCADE on DeepMind Control's walker: the host collector's records and the whole run."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

pytest.importorskip("dm_control")

from openended import cli  # noqa: E402
from openended.envs import dmc  # noqa: E402
from openended.worldmodels.cascade_run import CascadeConfig, program  # noqa: E402
from openended.worldmodels.cascade_walker import WalkerProgram  # noqa: E402
from openended.worldmodels.rssm import RSSMConfig  # noqa: E402

TINY = RSSMConfig(deter=16, stoch=2, classes=4, hidden=16, embed=16, mlp=(16,), reward_scale=0.0)
FLAGS = [
    "--rssm.deter", "16", "--rssm.stoch", "2", "--rssm.classes", "4", "--rssm.hidden", "16",
    "--rssm.embed", "16", "--rssm.mlp", "16", "--disagreement.hidden", "16",
    "--explorer.hidden", "16", "--explorer.horizon", "3", "--num-envs", "2", "--population",
    "2", "--model-steps", "3", "--explorer-steps", "2", "--seq-len", "8", "--batch-size", "2",
    "--eval-levels", "1", "--zero-shot-reward-steps", "2", "--zero-shot-task-steps", "2",
    "--no-progress",
]  # fmt: skip


def test_walker_collector_keeps_dreamer_conventions_and_is_seeded():
    cfg = CascadeConfig(
        env="walker", num_envs=2, population=2, deployment_size=2 * 503, seq_len=8, rssm=TINY
    ).resolved()
    prog = program(cfg)
    assert isinstance(prog, WalkerProgram) and (cfg.model_steps, cfg.explorer_steps) == (5000, 250)
    train = prog.init(jax.random.key(0), jax.random.key(1))
    model, actors = train["wm"]["model"], train["explorers"]["actor"]
    key = jax.random.key(3)
    rec = prog.collect_deployment(model, actors, key, random=True)
    assert rec["obs"].shape == (2, 503, 24) and rec["prev_action"].shape == (2, 503, 6)
    # record 0 starts an episode; 500 agent steps later the last observation (record 500) is
    # kept and record 501 starts the next episode
    firsts = [list(np.flatnonzero(f)) for f in rec["is_first"]]
    assert firsts == [[0, 501], [0, 501]]
    for f in (0, 501):
        assert not rec["prev_action"][:, f].any() and not rec["labels"][:, f].any()
    a = rec["prev_action"][:, 1:501]
    assert np.abs(a).max() <= 1 and abs(a.mean()) < 0.05 and abs(a.var() - 1 / 3) < 0.03
    # the labels are the four task rewards, at most 2 per agent step (action repeat 2)
    assert rec["labels"].min() >= 0 and rec["labels"].max() <= 2.0 + 1e-6
    assert not rec["terminal"].any() and not rec["reward"].any()  # reward-free
    np.testing.assert_array_equal(
        rec["obs"], prog.collect_deployment(model, actors, key, True)["obs"]
    )
    m = prog.data_metrics(rec)
    assert m["episodes"] == 4 and all(0 <= m[f"data_{t}"] <= 1 for t in dmc.TASKS)
    # the frozen explorers: each walker acts with its own explorer's actor
    mine = prog.collect_deployment(model, actors, key, random=False)
    assert np.abs(mine["prev_action"][0, 1:501] - mine["prev_action"][1, 1:501]).max() > 0


@pytest.mark.slow
def test_walker_cascade_run_end_to_end(tmp_path):
    out = tmp_path / "walker"
    argv = ["cascade", "--env", "walker", "--deployments", "2", "--deployment-size", "40"]
    assert cli.main([*argv, "--out", str(out), *FLAGS]) == 0
    res = json.loads((out / "eval.json").read_text())
    assert 0 <= res["zero_shot_score"] <= 1
    scores = [res["per_deployment"][f"zero_shot_{t}"] for t in dmc.TASKS]
    assert all(len(s) == 2 and all(0 <= x <= 1 for x in s) for s in scores)
    assert "zero-shot score" in (out / "report.md").read_text()


def test_walker_datasets_sac_snapshots_pick_and_feed_deployment_zero(tmp_path):
    from openended.rl.sac import SACConfig
    from openended.worldmodels import walker_data as wd

    cfg = wd.WalkerSACConfig(
        steps=16, num_envs=2, random_steps=4, buffer=64, eval_every=8, eval_episodes=1,
        sac=SACConfig(hidden=(8,), batch_size=8),
    )  # fmt: skip
    evals = wd.train_sac(cfg, tmp_path / "sac", log=lambda s: None)
    assert [e["steps"] for e in evals] == [8, 16]
    assert all((tmp_path / "sac" / e["snapshot"]).exists() for e in evals)
    assert wd.train_sac(cfg, tmp_path / "sac") == evals  # finished: nothing to do
    with pytest.raises(ValueError, match="another config"):
        wd.train_sac(wd.WalkerSACConfig(steps=32), tmp_path / "sac")
    fake = [{"return": r, "snapshot": f"s{i}"} for i, r in enumerate([10.0, 240.0, 420.0, 900.0])]
    picked = wd.pick_snapshots(fake)
    assert picked["expert"]["snapshot"] == "s3" and picked["medium"]["snapshot"] == "s2"
    with pytest.raises(ValueError, match="train first"):
        wd.pick_snapshots([])

    params, apply_fn = wd.load_actor(tmp_path / "sac", evals[-1]["snapshot"], cfg)
    data = wd.collect_dataset(params, apply_fn, num_envs=2, steps=40, seed=0)
    path = wd.save_dataset(tmp_path / "medium.npz", data, {"kind": "medium"})
    cfg_run = CascadeConfig(
        env="walker", num_envs=2, population=2, deployment_size=80, seq_len=8, rssm=TINY,
        initial_data=str(path),
    ).resolved()  # fmt: skip
    assert cfg_run.lam == 0.3  # table D.3: medium / expert data
    loaded, kind = program(cfg_run).initial_dataset(str(path))
    assert kind == "medium" and loaded["obs"].shape == (2, 40, 24)
    np.testing.assert_array_equal(loaded["prev_action"], data["prev_action"])
    wrong = CascadeConfig(
        env="walker", num_envs=2, population=2, deployment_size=60, seq_len=8, rssm=TINY,
        initial_data=str(path),
    ).resolved()  # fmt: skip
    with pytest.raises(ValueError, match="2 streams of 40 steps, but this run collects 2 of 30"):
        program(wrong).initial_dataset(str(path))
    with pytest.raises(ValueError, match="only the walker"):
        CascadeConfig(initial_data=str(path)).resolved()
