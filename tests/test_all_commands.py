"""Every run command of the CLI through the one run contract, with a tiny budget of two chunks:

run; run again into the same directory (refused); Ctrl-C partway (a real SIGINT: a checkpoint,
one line, exit 130, no traceback); ``--resume`` to the end and the same metrics and eval.json as
the uninterrupted run of the same seed; a resume with a changed non-budget flag (refused, naming
it); a resume while another holder has the run's lock (refused); a NaN in a watched loss (one
line, exit 1, the last good checkpoint kept).

Bit-identical everywhere except ``walker``: Box2D worlds cannot be saved, so the episodes in
flight at the checkpoint restart their levels and the resumed run's later numbers differ; there
the test checks the resumed run's shape (rows, budget, eval.json) instead.

A command's job is built once per config and reused (a job holds compiled functions only; all
run state goes through the state it returns), so each command compiles once.
"""

from __future__ import annotations

import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from _shared_trainers import shared_trainers
from openended import commands, driver, runs
from openended.cli import main
from openended.driver import TIMING_KEYS

MAZE = [
    *["--num-envs", "16", "--num-steps", "8", "--maze-size", "5", "--ued.max-walls", "4"],
    *["--max-episode-steps", "16", "--hidden-size", "16", "--network", "mlp"],
    *["--log-every", "1", "--checkpoint-every", "1", "--eval-episodes", "1"],
    *["--eval-suite", "SixteenRooms", "--curve-every", "1", "--curve-episodes", "2"],
]
OFFLINE = [
    *["--ensemble.num-members", "2", "--ensemble.num-elites", "2", "--ensemble.hidden", "8"],
    *["--ensemble.max-epochs", "2", "--offline.sac.hidden", "8", "--offline.rollout-batch", "8"],
    *[
        "--offline.horizon",
        "2",
        "--offline.sac.batch-size",
        "16",
        "--offline.updates-per-epoch",
        "2",
    ],
    *["--eval.mass-scales", "1.0", "--eval.damping-scales", "1.0", "--eval.episodes", "1"],
    *["--eval.horizon", "10", "--eval.change-episodes", "1", "--eval.change-horizon", "10"],
    *["--eval.context.min-steps", "2", "--log-every", "1", "--checkpoint-every", "1"],
    *["--offline.epochs", "2"],
]
RP1 = [
    *["--total-steps", "60", "--init-samples", "20", "--max-samples", "20", "--alpha", "1.000001"],
    *["--model-horizon", "3", "--model-envs", "4", "--policy-hidden", "8"],
    *["--min-policy-updates", "1", "--max-policy-updates", "1", "--val-envs", "2"],
    *["--eval-episodes", "1", "--ppo.epochs", "1", "--ppo.minibatches", "1"],
    *["--ensemble.num-members", "2", "--ensemble.num-elites", "2", "--ensemble.hidden", "8"],
    *["--ensemble.max-epochs", "2"],
]

# name -> (argv after the command, a non-budget flag change that --resume must refuse)
COMMANDS: dict[str, tuple[list[str], list[str], str]] = {
    "train": (
        ["--algo", "dr", *MAZE, "--total-steps", "256"],
        ["--ppo.lr", "0.5"],
        "ppo.lr: saved 0.0001, given 0.5",
    ),
    # two seeds in one program (openended.ued.seed_group): the group's directory holds one run
    # directory per seed and a summary (DR: the cheapest program; ACCEL's kinds of step in a
    # group are test_seed_group.py's)
    "train --seeds 0 1": (
        ["--algo", "dr", *MAZE, "--total-updates", "3"],
        ["--ued.replay-prob", "0.5"],
        "ued.replay_prob: saved 0.8, given 0.5",
    ),
    "demo": (
        [*MAZE, "--total-updates", "2", "--ued.buffer-size", "32", "--ued.num-edit-parents", "4"],
        ["--algo", "plr"],
        "algo: saved 'accel', given 'plr'",
    ),
    "train --env bipedalwalker": (
        [
            *["--algo", "accel", "--total-steps", "64", "--num-envs", "2", "--num-steps", "16"],
            *["--max-episode-steps", "20", "--hidden", "8", "--eval-episodes", "1"],
            *["--eval-levels", "Basic", "--checkpoint-every", "1", "--ued.buffer-size", "8"],
            *["--ppo.minibatches", "2", "--ppo.epochs", "1"],
        ],
        ["--ued.replay-prob", "0.5"],
        "ued.replay_prob: saved 0.9, given 0.5",
    ),
    "train --env carracing": (
        [
            *["--algo", "robust-plr", "--total-steps", "16", "--num-envs", "2", "--num-steps", "4"],
            *["--ppo.minibatches", "2", "--ppo.epochs", "1", "--ued.buffer-size", "4"],
            *["--eval-tracks", "CarRacing", "--eval-episodes", "1", "--eval-max-frames", "8"],
            # the last frame of each repeat only: the run contract is the same, at half the time
            *["--checkpoint-every", "1", "--no-render-every-frame"],
        ],
        ["--ued.temperature", "0.5"],
        "ued.temperature: saved 1.0, given 0.5",
    ),
    "train --env minigrid-fourrooms": (
        [
            *["--algo", "accel", "--num-envs", "8", "--num-steps", "8", "--hidden-size", "16"],
            *["--network", "mlp", "--log-every", "1", "--checkpoint-every", "1"],
            *["--eval-episodes", "1", "--eval-suite", "FourRooms-0", "--curve-every", "0"],
            *["--total-updates", "2", "--ued.buffer-size", "16", "--ued.num-edit-parents", "4"],
            *["--ppo.epochs", "1", "--ppo.minibatches", "1"],
        ],
        ["--ued.num-edits", "3"],
        "ued.num_edits: saved 5, given 3",
    ),
    "tune": (
        [
            *["--method", "pbt", "--population", "2", "--t-ready", "2", "--rounds", "2"],
            *["--num-envs", "2", "--num-steps", "16", "--hidden-size", "8", "--hparams", "lr"],
        ],
        ["--quantile", "0.5"],
        "quantile: saved 0.25, given 0.5",
    ),
    "dvd": (
        [
            *["--iterations", "2", "--log-every", "1", "--num-agents", "2", "--num-pairs", "2"],
            *["--hidden", "4", "--num-embed-states", "4"],
        ],
        ["--method", "es"],
        "es.method: saved 'dvd', given 'es'",
    ),
    "dvd-td3": (
        [
            *["--total-steps", "40", "--log-every", "20", "--num-agents", "2"],
            *["--num-embed-states", "4", "--warmup-steps", "20", "--td3.hidden", "8"],
            *["--td3.batch-size", "16", "--buffer-size", "200"],
        ],
        ["--lam", "0.0"],
        "dvd_td3.lam: saved 0.5, given 0.0",
    ),
    "ridge-rider": (
        [
            *["--problem", "tree", "--depth", "3", "--iterations", "120", "--hessian", "exact"],
            *["--checkpoint-every", "2"],
        ],
        ["--delta-break", "0.9"],
        "ridge_rider.delta_break: saved 0.95, given 0.9",
    ),
    "data collect": (
        [
            *["--total-steps", "400", "--snapshot-every", "200", "--random-steps", "100"],
            *["--size", "100", "--eval-episodes", "1", "--max-steps", "20", "--num-envs", "2"],
            *["--sac.hidden", "8", "--sac.batch-size", "16"],
        ],
        ["--mass", "2.0"],
        "mass: saved 1.0, given 2.0",
    ),
    "mopo": (OFFLINE, ["--offline.penalty", "5.0"], "offline.penalty: saved 1.0, given 5.0"),
    "augwm": (OFFLINE, ["--eval.episodes", "2"], "eval.episodes: saved 1, given 2"),
    "rp1": (RP1, ["--eta", "0.5"], "eta: saved 0.1, given 0.5"),
}
COMMANDS["cascade"] = (
    [
        *["--deployments", "2", "--deployment-size", "64", "--num-envs", "2"],
        *["--population", "2", "--model-steps", "2", "--explorer-steps", "2", "--seq-len", "8"],
        *["--batch-size", "2", "--eval-levels", "1", "--max-steps", "8"],
        *["--zero-shot-reward-steps", "2", "--zero-shot-task-steps", "2"],
        *["--rssm.deter", "8", "--rssm.stoch", "2", "--rssm.classes", "2", "--rssm.hidden", "8"],
        *["--rssm.embed", "8", "--rssm.mlp", "8", "--disagreement.members", "2"],
        *["--disagreement.hidden", "8", "--explorer.hidden", "8", "--explorer.horizon", "2"],
    ],
    ["--lam", "0.5"],
    "lam: saved 0.1, given 0.5",
)
# test_recipe.py's spied run (ACCEL over contexts, two agents) with PBT for PB2 (whose GP costs
# seconds a decision under the suite's XLA flags): the same population program, cached there
COMMANDS["recipe"] = (
    [
        *["--rounds", "2", "--collect-steps", "20", "--explorers", "2", "--max-steps", "10"],
        *["--epochs-per-round", "2", "--t-ready", "2", "--horizon", "2", "--real-pool", "32"],
        *["--worlds-per-epoch", "2", "--episodes-per-world", "2", "--updates-per-epoch", "2"],
        *["--sac.hidden", "8", "--sac.batch-size", "8", "--ensemble.num-members", "2"],
        *["--ensemble.num-elites", "2", "--ensemble.hidden", "8", "--ensemble.max-epochs", "2"],
        *["--ued.buffer-size", "4", "--ued.min-fill", "0.5", "--tuning.val-contexts", "2"],
        *["--tuning.val-starts", "2", "--tuning.val-horizon", "3", "--eval.episodes", "1"],
        *["--eval.mass-scales", "0.5", "1.5", "--eval.damping-scales", "1.0"],
        *["--eval.horizon", "10", "--eval.heldout-steps", "10"],
        *["--curriculum", "accel", "--tune", "pbt", "--population", "2"],
        *["--tuning.params", "lr", "penalty", "entropy", "horizon"],
    ],
    ["--penalty", "2.0"],
    "penalty: saved 1.0, given 2.0",
)
NOT_IDENTICAL = {"train --env bipedalwalker"}


def _check_tune(run: Path) -> None:
    rows = runs.MetricsLog(run).read()
    assert [r["iteration"] for r in rows] == [1, 2]
    assert set(rows[0]["hparams"]) == {"lr"} and len(rows[0]["hparams"]["lr"]) == 2
    assert "Best agent at the end" in (run / "report.md").read_text()


def _check_train(run: Path) -> None:
    """``eval``, ``report`` and ``compare`` on a finished train run."""
    import shutil

    curve = [r for r in runs.MetricsLog(run).read() if "curve/update" in r]
    # a point before training, one per update (curve_every 1), each with the level and mean
    assert [r["curve/update"] for r in curve] == [0, 1, 2]
    assert all(0 <= r["curve/SixteenRooms"] <= 1 and "curve/mean" in r for r in curve)
    ev = runs.read_json(run / "eval.json")
    assert ev["levels"]["SixteenRooms"]["horizon"] == 250 and "iqm" in ev["aggregate"]
    other = run.with_name("other")
    shutil.copytree(run, other)  # a second "seed" for compare, without another compilation
    out = run.with_name("cmp")
    assert main(["compare", "--runs", f"dr={run}", f"dr={other}", "--out", str(out)]) == 0
    assert (out / "comparison.md").exists() and (out / "plots" / "learning_curves.png").exists()
    assert main(["eval", str(run)]) == 0
    assert runs.read_json(run / "eval.json")["levels"] == ev["levels"]
    assert main(["eval", str(run), "--episodes", "3", "--levels", "SmallCorridor"]) == 0
    ev = runs.read_json(run / "eval.json")
    corridor = ev["levels"]["SmallCorridor"]
    assert list(ev["levels"]) == ["SmallCorridor"] and corridor["episodes"] == 3
    assert corridor["horizon"] == 250
    assert (
        main(["report", str(run)]) == 0 and "| SmallCorridor |" in (run / "report.md").read_text()
    )


def _check_minigrid(run: Path) -> None:
    """ACCEL on FourRooms: its buffer's measures are logged, and its held-out level is an
    official FourRooms layout played at the official 100 steps."""
    import jax

    from openended.ued.minigrid_domain import FourRoomsDomain

    rows = runs.MetricsLog(run).read()
    assert rows[-1]["grad_updates"] == 2 and "complexity/buffer_walls" in rows[-1]
    ev = runs.read_json(run / "eval.json")
    assert set(ev["levels"]) == {"FourRooms-0"} and ev["levels"]["FourRooms-0"]["horizon"] == 100
    assert ev["horizon"] == 100  # the suite's, not the unused max_episode_steps (250)
    assert "episode horizon 100 steps" in (run / "report.md").read_text()
    # minigrid's FourRoomsEnv layout: the outer wall and the walls through row and column 9,
    # one opening in each of their four halves (17 + 17 - 1 - 4 = 29 inner wall cells)
    level = FourRoomsDomain.heldout.entry("FourRooms-0").sample(jax.random.PRNGKey(5))
    walls = np.asarray(level.wall_map)
    assert walls.shape == (19, 19) and walls[[0, -1]].all() and walls[:, [0, -1]].all()
    r, c = np.nonzero(walls[1:-1, 1:-1])
    assert len(r) == 29 and np.all((r == 8) | (c == 8)) and walls[9, 9]
    for half in (walls[1:9, 9], walls[10:18, 9], walls[9, 1:9], walls[9, 10:18]):
        assert (~half).sum() == 1


GROUP = "train --seeds 0 1"


def _check_group(run: Path) -> None:
    """Each seed's directory is a complete run of that seed: its config, its lines of the
    group's metrics, its evaluation and its own checkpoint; the group's eval.json and summary
    aggregate the seeds."""
    import jax

    group_rows = runs.MetricsLog(run).read()
    for s in (0, 1):
        d = run / f"seed-{s}"
        saved = runs.read_json(d / "config.json")
        assert saved["seed"] == saved["config"]["seed"] == s and saved["config"]["seeds"] == []
        rows = runs.MetricsLog(d).read()
        assert rows == [
            {**r["seeds"][str(s)], "time_s": r["time_s"], "chunk_s": r["chunk_s"]}
            for r in group_rows
            if str(s) in r["seeds"]
        ]
        assert rows[-1]["grad_updates"] == rows[-1]["progress"] == 3
        assert [r["curve/update"] for r in rows if "curve/update" in r] == [0, 1, 2, 3]
        ev = runs.read_json(d / "eval.json")
        assert ev["total_updates"] == 3 and ev["checkpoint_update"] == 3
    ev = runs.read_json(run / "eval.json")
    assert ev["seeds"] == [0, 1] and set(ev["per_seed"]) == {"0", "1"}
    comparison = runs.read_json(run / "summary" / "comparison.json")
    assert len(comparison["scores"]["dr"]) == 2
    assert ev["aggregate"] == comparison["aggregate"]["dr"]
    # the seed's own final checkpoint restores as a single run's (eval and report use it)
    from openended.ued import experiment

    _, _, alone = experiment.restore_run(run / "seed-1")
    group = runs.load_checkpoint(runs.latest_checkpoint(run))[1]  # the group's stacked state
    assert int(alone.grad_updates) == 3
    for a, b in zip(
        jax.tree.leaves(alone.train_state.params),
        jax.tree.leaves(group["train_state"]["params"]),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[1])
    assert main(["eval", str(run)]) == 2  # a group names its seeds' directories
    # report on a group rewrites each seed's report and the summary (drawn above already)
    from openended.ued import report

    drawn = []
    mp = pytest.MonkeyPatch()
    mp.setattr(report, "write_report", lambda d: drawn.append(Path(d)) or Path(d))
    mp.setattr(report, "write_comparison_report", lambda g, out: drawn.append(g) or Path(out))
    try:
        assert main(["report", str(run)]) == 0
    finally:
        mp.undo()
    assert drawn == [run / "seed-0", run / "seed-1", {"dr": [run / "seed-0", run / "seed-1"]}]


def _cascade_rows(run: Path) -> list[dict]:
    return driver.without_timings(runs.MetricsLog(run).read())


def _check_cascade_cut(cut: Path) -> None:
    """A run under way can be reported on: one of two deployments, its row in the table."""
    assert main(["report", str(cut)]) == 0
    text = (cut / "report.md").read_text()
    assert "1 of 2 deployments" in text and "(under way)" in text
    assert "| 0 | random |" in text and "| 1 |" not in text


def _check_cascade(full: Path) -> None:
    """Zero-shot tests skipped, the report, the coverage maps, and the explorers frozen while
    they collect: deployment 1's data is exactly what the explorers saved after deployment 0
    produce."""
    import jax
    import jax.numpy as jnp

    from openended.worldmodels.cascade_run import CascadeConfig, CascadeJob

    flags = COMMANDS["cascade"][0]
    size, envs = (int(flags[flags.index(f) + 1]) for f in ("--deployment-size", "--num-envs"))
    r0, r1 = rows = _cascade_rows(full)
    # zero-shot only after the last deployment (the same compiled programs): the exploration and
    # the last test are unchanged
    sparse = full.with_name("sparse")
    assert main(_argv("cascade", sparse, [*flags, "--zero-shot-every", "2"])) == 0
    s0, s1 = _cascade_rows(sparse)
    zs = ("zero_shot_", "reward_head_loss", "task_return_imagined")
    assert not any(k.startswith(zs) for k in s0) and s1 == r1
    assert s0 == {k: v for k, v in r0.items() if not k.startswith(zs)}
    assert runs.read_json(sparse / "eval.json")["per_deployment"]["zero_shot_success"] == [
        None,
        s1["zero_shot_success"],
    ]
    res = runs.read_json(full / "eval.json")
    assert res["deployments"] == 2 and res["method"] == "cascade" and 0 < res["coverage"] <= 1
    assert res["per_deployment"]["zero_shot_success"] == [r["zero_shot_success"] for r in rows]
    # the report is rewritten at the end, from metrics.jsonl
    text = (full / "report.md").read_text()
    assert "2 of 2 deployments" in text and "(finished)" in text
    assert f"| 1 | cascade | {2 * size} | {r1['coverage']:.3f} |" in text
    assert (full / "plots" / "deployments.png").stat().st_size > 0
    assert "deployments/1/coverage.png" in text
    for name in ("world_model.msgpack", "coverage.npz", "coverage.png"):
        assert (full / "deployments" / "1" / name).exists(), name
    heat = np.load(full / "deployments" / "1" / "coverage.npz")
    assert heat["visits"].shape == (2, *heat["walls"].shape) and heat["visits"].sum() > 0
    assert not np.any(heat["visits"][:, heat["walls"]])  # nobody walks through walls
    assert [r["deployment"] for r in rows] == [0, 1]
    assert r0["policy"] == "random" and r1["policy"] == "cascade"
    assert r1["transitions"] == 2 * size and r1["popdiv_per_explorer"][0] == 0.0
    assert 0 <= r1["zero_shot_success"] <= 1 and np.isfinite(r1["reward_head_loss"])

    cfg = driver.config_from_json(CascadeConfig, runs.read_json(full / "config.json")["config"])
    job = CascadeJob(cfg)
    job.run_dir = full
    state0 = job.init()

    def load(d):
        manifest = runs.checkpoint_stem(full, d).with_suffix(".json")
        return job.restore(state0, *runs.load_checkpoint(manifest, job.template(state0))[1:])

    after0, final = load(1), load(2)
    train = after0.train
    redo = job.prog.collect(
        train["wm"]["model"], train["explorers"]["actor"], job.prog.keys(cfg.seed, 1)[0],
        jnp.bool_(False),
        steps=job.steps_per_env, per_level=0,
    )  # fmt: skip
    for k in ("obs", "prev_action", "is_first"):
        np.testing.assert_array_equal(np.asarray(redo[k]), final.data[k][envs : 2 * envs])
    np.testing.assert_array_equal(final.data["obs"][:envs], after0.data["obs"][:envs])
    # and the explorers did change between deployments (they were trained after collecting)
    a0 = jax.tree.leaves(after0.train["explorers"]["actor"])[0]
    a1 = jax.tree.leaves(final.train["explorers"]["actor"])[0]
    assert not np.array_equal(np.asarray(a0), np.asarray(a1))


def _check_recipe(run: Path) -> None:
    rows = runs.MetricsLog(run).read()
    assert [r["real_steps"] for r in rows] == [20, 40]
    # one PBT decision a round (2 epochs, t_ready 2), two agents
    assert all(len(r["tune/lr"]) == 1 and len(r["tune/lr"][0]) == 2 for r in rows)
    text = (run / "report.md").read_text()
    assert "2 of 2 rounds (finished)" in text and "| 2 | 40 |" in text
    (run / "report.md").unlink()
    assert main(["report", str(run)]) == 0 and (run / "report.md").read_text() == text


EXTRA_CHECKS = {
    "recipe": _check_recipe,
    "tune": _check_tune,
    "train": _check_train,
    "train --env minigrid-fourrooms": _check_minigrid,
    GROUP: _check_group,
    "cascade": _check_cascade,
}
# checks on the run stopped partway, before it is resumed
CUT_CHECKS = {"cascade": _check_cascade_cut}
# what each command leaves beside config.json, metrics.jsonl, checkpoints/ and eval.json
ARTEFACTS = {
    "train": ["report.md", "episode.gif", "plots/zero_shot.png", "plots/learning_curves.png"],
    "demo": [
        *["report.md", "buffer_gallery.png", "episode.gif", "plots/training_curves.png"],
        *["plots/complexity.png", "plots/zero_shot.png"],
    ],
    "train --env bipedalwalker": ["plots/training.png"],
    GROUP: [
        *["summary/comparison.md", "summary/plots/learning_curves.png"],
        *[f"seed-{s}/{f}" for s in (0, 1) for f in ("config.json", "metrics.jsonl")],
        *[f"seed-{s}/{f}" for s in (0, 1) for f in ("eval.json", "report.md", "episode.gif")],
        "seed-0/checkpoints",
    ],
    "train --env carracing": ["plots/training.png", "plots/episode.gif", "buffer_gallery.png"],
    "train --env minigrid-fourrooms": ["report.md", "buffer_gallery.png"],
    "tune": ["report.md", "plots/population.png", "plots/schedules.png"],
    "dvd": ["plots/trajectories.png", "plots/curves.png"],
    "dvd-td3": ["plots/trajectories.png"],
    "ridge-rider": ["plots/ridge_tree.png"],
    "data collect": [
        *["random.npz", "medium.npz", "mixed.npz", "medium-expert.npz", "collect.json"],
        "agents.msgpack",
    ],
    "mopo": ["model.msgpack", "model.json", "plots/grid.png", "plots/change.png"],
    "augwm": ["model.msgpack", "plots/grid.png", "plots/context.png"],
    "rp1": ["plots/lambdas.png"],
    "cascade": ["deployments/0/world_model.msgpack", "deployments/1/world_model.msgpack"],
    "recipe": ["report.md", "plots/rounds.png"],
}


def _strip(x):
    """A result without wall-clock numbers (recursively)."""
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in TIMING_KEYS}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from openended.worldmodels.data import save_dataset

    rng = np.random.default_rng(0)
    n = 120
    obs = rng.normal(size=(n, 3)).astype(np.float32)
    data = {
        "obs": obs,
        "action": rng.uniform(-1, 1, (n, 1)).astype(np.float32),
        "reward": rng.normal(size=n).astype(np.float32),
        "next_obs": (obs + 0.1 * rng.normal(size=(n, 3))).astype(np.float32),
        "terminal": np.zeros(n, bool),
        "timeout": np.arange(n) % 20 == 19,
    }
    meta = {"env": "pendulum", "kind": "random", "seed": 0, "dynamics": {"max_steps": 20}}
    return save_dataset(tmp_path_factory.mktemp("ds") / "random.npz", data, meta)


@pytest.fixture(scope="module")
def job_cache():
    """Reuse each command's job across the runs of one config (see the module docstring), and
    the maze trainer of a config across the jobs that eval, report and compare build from a run
    directory (tests/_shared_trainers.py): each built and compiled a trainer of its own."""
    real = commands.run_command
    jobs: dict = {}

    def cached(prog, config_cls, default, doc, make_job, argv, out_default=None):
        def make(cfg):
            key = (prog, repr(cfg))
            if key not in jobs:
                jobs[key] = make_job(cfg)
            return jobs[key]

        return real(prog, config_cls, default, doc, make, argv, out_default)

    mp = pytest.MonkeyPatch()
    mp.setattr(commands, "run_command", cached)
    with shared_trainers({}):
        yield jobs
    mp.undo()


def _argv(name: str, out: Path, extra: list[str]) -> list[str]:
    return [*name.split(), "--out", str(out), *extra, "--no-progress"]


@pytest.mark.parametrize("name", list(COMMANDS))
def test_command_runs_resumes_and_refuses(name, tmp_path, dataset, job_cache, monkeypatch, capfd):
    flags, changed, message = COMMANDS[name]
    if name == "demo":  # the shipped agent's table has its own tests (test_train.py)
        from openended.ued import pretrained

        monkeypatch.setattr(pretrained, "demo_agents", lambda: [])
    if name in ("mopo", "augwm"):
        flags = [*flags, "--dataset", str(dataset)]
    full, cut = tmp_path / "full", tmp_path / "cut"

    # 1. an uninterrupted run
    assert main(_argv(name, full, flags)) == 0, capfd.readouterr().err
    for f in ["config.json", "metrics.jsonl", "eval.json", *ARTEFACTS[name]]:
        assert (full / f).exists(), f
    saved = runs.read_json(full / "config.json")
    assert saved["seed"] == ([0, 1] if name == GROUP else 0)
    assert saved["versions"]["jax"] and saved["created"]
    assert isinstance(saved["command"], str) and saved["command"]  # which command made it
    if name == "cascade":
        assert saved["command"] == "cascade"
    ev = runs.read_json(full / "eval.json")
    assert ev["primary_metric"] and driver.get_field(ev, ev["primary_metric"]) is not None
    # 2. a second run into the same directory is refused
    capfd.readouterr()
    assert main(_argv(name, full, flags)) == 2
    assert "refusing to overwrite" in capfd.readouterr().err

    # 3. Ctrl-C after the first metrics line: the chunk finishes, is checkpointed, one line
    append = runs.MetricsLog.append

    def ctrl_c_after_first(self, row):
        append(self, row)
        if not hasattr(ctrl_c_after_first, "sent"):
            ctrl_c_after_first.sent = True
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(runs.MetricsLog, "append", ctrl_c_after_first)
    assert main(_argv(name, cut, flags)) == 130
    monkeypatch.setattr(runs.MetricsLog, "append", append)
    err = capfd.readouterr().err
    assert "Traceback" not in err
    stop_lines = [ln for ln in err.splitlines() if "interrupted at" in ln]
    resume_as = "train" if name == GROUP else name  # a group's seeds are in its saved config
    assert len(stop_lines) == 1
    assert f"Resume with: openended {resume_as} --out {cut} --resume" in err
    assert runs.latest_checkpoint(cut) is not None and not (cut / "eval.json").exists()
    if name in CUT_CHECKS:
        CUT_CHECKS[name](cut)

    # 4. refusals on resume: a changed non-budget flag, and a run held by another process
    assert main([*name.split(), "--out", str(cut), "--resume", *changed]) == 2
    assert message in capfd.readouterr().err
    with driver.RunLock(cut):
        assert main([*name.split(), "--out", str(cut), "--resume"]) == 2
        assert "in use by another process" in capfd.readouterr().err

    # 5. resume to the end: the same result as the uninterrupted run
    assert main([*name.split(), "--out", str(cut), "--resume", "--no-progress"]) == 0
    rows_full, rows_cut = (runs.MetricsLog(d).read() for d in (full, cut))
    if name in NOT_IDENTICAL:
        assert [r["progress"] for r in rows_cut] == [r["progress"] for r in rows_full]
        assert set(runs.read_json(cut / "eval.json")) == set(ev)
    else:
        assert _strip(rows_cut) == _strip(rows_full)
        assert _strip(runs.read_json(cut / "eval.json")) == _strip(ev)
    # ... and resuming a finished run with the same budget has nothing to do
    assert main([*name.split(), "--out", str(cut), "--resume"]) == 0
    assert "is complete" in capfd.readouterr().err
    if name in EXTRA_CHECKS:
        EXTRA_CHECKS[name](full)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_nan_in_a_watched_loss_is_one_line_and_exit_1(name, tmp_path, dataset, job_cache, capfd):
    """A NaN injected into a watched loss of the second chunk (the jobs compiled above are
    reused, so this costs a chunk or two per command)."""
    flags, _, _ = COMMANDS[name]
    if name in ("mopo", "augwm"):
        flags = [*flags, "--dataset", str(dataset)]
    chunks: list[str] = []
    real = driver._check_finite

    def poisoned(row, watch, where):
        if where not in chunks:
            chunks.append(where)
        if len(chunks) == 2:
            row = {**row, "loss/injected": math.nan}
            watch = (*watch, "loss/")
        return real(row, watch, where)

    mp = pytest.MonkeyPatch()
    mp.setattr(driver, "_check_finite", poisoned)
    try:
        code = main(_argv(name, tmp_path / "nan", flags))
    finally:
        mp.undo()
    err = capfd.readouterr().err
    assert code == 1 and "Traceback" not in err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "loss/injected is nan" in lines[0]
    assert "last checkpoint is kept" in lines[0]
    rows = runs.MetricsLog(tmp_path / "nan").read()
    assert (
        runs.read_json(runs.latest_checkpoint(tmp_path / "nan"))["progress"] == rows[-1]["progress"]
    )
