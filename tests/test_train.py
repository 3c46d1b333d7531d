"""The UED trainer end to end: learning, Robust PLR's stop-gradient, resume, refusal, errors."""

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _shared_trainers import shared_trainers
from openended import driver, runs
from openended.rl.ppo import PPOConfig
from openended.ued import experiment
from openended.ued import train as train_mod
from openended.ued.config import TrainConfig, UEDConfig, replace_fields
from openended.ued.train import EDIT, NEW, REPLAY, UEDTrainer

# One small config shared by most tests, so they share compiled code.
SMALL = TrainConfig(
    algo="accel",
    total_steps=32 * 16 * 8,
    num_envs=32,
    num_steps=16,
    maze_size=7,
    max_episode_steps=30,
    hidden_size=32,
    log_every=2,
    checkpoint_every=1,
    eval_episodes=2,
    ued=UEDConfig(buffer_size=64, min_fill=0.25, max_walls=10, num_edit_parents=4),
)


# SMALL's compiled trainer, shared by the tests that run it through experiment.train and by
# those that step it themselves (_small_trainer): one trace and compile of ACCEL's step
TRAINERS: dict = {}


def _small_trainer() -> UEDTrainer:
    """The trainer experiment.train runs SMALL on under ``shared_trainers(TRAINERS)``."""
    with shared_trainers(TRAINERS):
        return experiment.make_trainer(SMALL)


def _leaves_equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_ppo_learns_a_tiny_maze():
    """DR on 5x5 open rooms: the student's solved rate and return must rise well above chance."""
    cfg = TrainConfig(
        algo="dr",
        total_steps=16 * 32 * 60,
        num_envs=16,
        num_steps=32,
        maze_size=5,
        max_episode_steps=20,
        network="mlp",
        hidden_size=64,
        log_every=20,
        ued=UEDConfig(max_walls=0),
        ppo=PPOConfig(lr=3e-3, ent_coef=0.01, gamma=0.95, gae_lambda=0.9, epochs=4, minibatches=2),
    )
    tr = UEDTrainer(cfg)
    state = tr.init(jax.random.PRNGKey(0))
    rows = []
    for _ in range(3):
        state, m = tr.train_chunk(state, 20)
        m = jax.device_get(m)
        rows.append((float(np.mean(m["train/solved_rate"])), float(np.mean(m["train/return"]))))
    (_, r0), (s2, r2) = rows[0], rows[-1]
    assert s2 > 0.9, rows
    assert r2 > r0 + 0.1, rows


def test_robust_plr_does_not_train_on_new_levels():
    # With min_fill 1.0 the 64-level buffer needs two NEW steps before it may replay.
    cfg = dataclasses.replace(
        SMALL, algo="robust-plr", ued=dataclasses.replace(SMALL.ued, min_fill=1.0)
    )
    tr = UEDTrainer(cfg)
    state = tr.init(jax.random.PRNGKey(1))
    before = jax.device_get(state.train_state)
    state, m = tr.train_chunk(state, 2)
    m = jax.device_get(m)
    assert np.all(m["branch"] == NEW) and np.all(m["trained"] == 0)
    after = jax.device_get(state.train_state)
    assert _leaves_equal(before.params, after.params)
    assert _leaves_equal(before.opt_state, after.opt_state)
    assert int(state.buffer.size) > 0  # ...but the levels were scored and curated
    # Once the buffer is filled past min_fill, replay steps do train, and only they. The branch
    # is drawn at random: run until a replay step has happened, so the check is never vacuous.
    branch, trained = [], []
    for _ in range(4):
        params = jax.device_get(state.train_state.params)
        state, m = tr.train_chunk(state, 2)
        m = jax.device_get(m)
        branch += m["branch"].tolist()
        trained += (m["trained"] > 0).tolist()
        if REPLAY in m["branch"]:
            break
    assert REPLAY in branch, branch
    assert trained == [b == REPLAY for b in branch]
    assert not _leaves_equal(params, jax.device_get(state.train_state.params))


def test_plr_trains_on_new_levels():
    cfg = dataclasses.replace(SMALL, algo="plr")
    tr = UEDTrainer(cfg)
    state = tr.init(jax.random.PRNGKey(1))
    before = jax.device_get(state.train_state.params)
    state, m = tr.train_chunk(state, 2)
    assert np.all(jax.device_get(m["trained"]) == 1)
    assert not _leaves_equal(before, jax.device_get(state.train_state.params))


def test_accel_edits_right_after_replay_and_edits_the_easiest():
    tr = _small_trainer()
    state = tr.init(jax.random.PRNGKey(2))
    state, m = tr.train_chunk(state, 2)
    branch = []
    # The branch is drawn at random: beyond the four steps always checked, run on until a replay
    # step with a step after it has happened, so the pairing below is checked at least once.
    for i in range(6):
        state, m = tr.train_chunk(state, 2)
        branch += jax.device_get(m["branch"]).tolist()
        if i >= 1 and REPLAY in branch[:-1]:
            break
    assert REPLAY in branch[:-1], branch
    for a, b in zip(branch, branch[1:]):
        if a == REPLAY:
            assert b == EDIT
        if b == EDIT:
            assert a == REPLAY
    easy = np.array([0.1, 0.9, -0.3, 0.5, 0.7, 0.0] + [-1.0] * 26, np.float32)
    parents = np.asarray(tr.edit_parents(easy))
    # The four easiest (highest return minus score) are 1, 4, 3, 0, in that order, repeated.
    assert list(parents[:4]) == [1, 4, 3, 0] and set(parents) == {0, 1, 3, 4}
    batch = UEDTrainer(
        dataclasses.replace(SMALL, ued=dataclasses.replace(SMALL.ued, edit_criterion="batch"))
    )
    assert list(np.asarray(batch.edit_parents(easy))) == list(range(32))


def test_resume_gives_the_same_final_parameters(tmp_path):
    """Parameters, optimiser state and level buffer bit-identical after a resume (the
    all-commands test compares metrics and eval.json only). Its runs share SMALL's compiled
    trainer, without the learning curve (a zero-shot evaluation on the whole suite at every
    curve point, checked in test_all_commands.py's train run)."""
    cfg = dataclasses.replace(SMALL, curve_every=0)
    with shared_trainers(TRAINERS):
        full = experiment.train(cfg, tmp_path / "full", progress=False, evaluate=False)
        part = experiment.train(
            cfg, tmp_path / "part", progress=False, evaluate=False, stop_after_chunks=2
        )
        assert runs.latest_checkpoint(part).name == f"ckpt_{4 * cfg.steps_per_iteration:012d}.json"
        experiment.train(cfg, tmp_path / "part", resume=True, progress=False, evaluate=False)
        _, _, a = experiment.restore_run(full)
        _, _, b = experiment.restore_run(part)
    assert int(a.iteration) == int(b.iteration) == cfg.num_iterations
    assert _leaves_equal(a.train_state.params, b.train_state.params)
    assert _leaves_equal(a.train_state.opt_state, b.train_state.opt_state)
    assert _leaves_equal(a.buffer, b.buffer)
    assert int(a.buffer.size) > 0  # the buffers compared hold levels
    ma, mb = (driver.without_timings(runs.MetricsLog(d).read()) for d in (full, part))
    assert [r["iteration"] for r in ma] == [r["iteration"] for r in mb] == [2, 4, 6, 8]
    assert ma == mb


def test_refuses_to_overwrite_and_to_resume_nothing(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    with pytest.raises(runs.RunDirError, match="refusing to overwrite"):
        experiment.train(SMALL, d, progress=False, evaluate=False)
    assert (d / "notes.txt").read_text() == "mine"
    with pytest.raises(runs.RunDirError, match="no config.json"):
        experiment.train(SMALL, tmp_path / "other", resume=True, progress=False)


def test_resume_with_a_changed_config_is_refused(tmp_path):
    # without the learning curve, as in the test above: its whole-suite zero-shot evaluation
    # compiled a program per held-out maze for a check of the saved config
    cfg = dataclasses.replace(SMALL, curve_every=0)
    with shared_trainers(TRAINERS):
        d = experiment.train(
            cfg, tmp_path / "r", progress=False, evaluate=False, stop_after_chunks=1
        )
        with pytest.raises(runs.RunDirError, match="ppo.lr: saved 0.0001, given 0.5"):
            experiment.train(replace_fields(cfg, ppo__lr=0.5), d, resume=True, progress=False)


def test_nan_loss_stops_the_run_naming_the_update(tmp_path, monkeypatch):
    real = train_mod.ppo_update

    def poisoned(key, state, *args):
        # NaN from the third PPO update on (grad_updates is not visible here, so count calls
        # through the optimizer step counter).
        state, metrics = real(key, state, *args)
        bad = state.step > 2 * SMALL.ppo.epochs
        metrics["loss/value"] = jnp.where(bad, jnp.nan, metrics["loss/value"])
        return state, metrics

    monkeypatch.setattr(train_mod, "ppo_update", poisoned)
    # without the learning curve: its zero-shot evaluation of the whole suite at update 0 (a
    # program per held-out maze size and ~180 small compiles, 12 of this test's 20 CPU seconds
    # on a cold cache) is checked in test_all_commands.py's train run
    cfg = dataclasses.replace(SMALL, algo="dr", curve_every=0)
    with pytest.raises(experiment.NonFiniteLossError, match=r"loss/value is nan at PPO update 2 "):
        experiment.train(cfg, tmp_path / "nan", progress=False, evaluate=False)
    # The checkpoint before the NaN is kept; nothing after it was written.
    assert (
        runs.latest_checkpoint(tmp_path / "nan").name
        == f"ckpt_{2 * SMALL.steps_per_iteration:012d}.json"
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (
            {"algo": "poet"},
            "algo='poet' is invalid: allowed dr | plr | robust-plr | accel | paired | minimax",
        ),
        ({"num_envs": 0}, "num_envs=0 is invalid"),
        ({"ued": UEDConfig(max_walls=500)}, r"ued.max_walls=500 is invalid: allowed 0..167"),
        ({"ued": UEDConfig(replay_prob=1.5)}, r"ued.replay_prob=1.5 is invalid"),
        ({"ued": UEDConfig(temperature=0.0)}, r"ued.temperature=0.0 is invalid"),
        ({"ued": UEDConfig(score="value")}, r"ued.score='value' is invalid: allowed pvl"),
        ({"ppo": PPOConfig(minibatches=3)}, r"ppo.minibatches=3 must divide num_envs=32"),
        ({"ppo": PPOConfig(lr=-1.0)}, r"ppo.lr=-1.0 is invalid"),
        ({"eval_suite": ("SixteenRooms", "Maze9")}, r"eval_suite=\['Maze9'\] is invalid"),
    ],
)
def test_bad_config_values_get_clear_errors(change, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(TrainConfig(), **change).validate()


def test_maxmc_and_regret_scores_stay_finite_with_short_rollouts():
    """16-step rollouts end few episodes on 30-step mazes; scores must still be finite."""
    for score in ("maxmc", "regret"):
        # Robust PLR, the smallest buffer program (about half ACCEL's compile): two steps take
        # the same kinds of step under either (a new step, then a new or a replay step; ACCEL
        # edits only after a replay), and every kind scores its levels the same way.
        ued = dataclasses.replace(SMALL.ued, score=score)
        tr = UEDTrainer(dataclasses.replace(SMALL, algo="robust-plr", ued=ued))
        state, m = tr.train_chunk(tr.init(jax.random.PRNGKey(4)), 2)
        buf = jax.device_get(state.buffer)
        assert np.all(np.isfinite(buf.scores[buf.filled])), score
        assert buf.filled.sum() > 0
        if score == "regret":  # true regret lies in [0, optimal return]
            opt = buf.extras["optimal_return"][buf.filled]
            assert np.all(buf.scores[buf.filled] <= opt + 1e-6)
            assert np.all(buf.scores[buf.filled] >= -1e-6)


def test_config_diff_names_every_nested_difference():
    from openended.runs import config_diff

    saved = {"lr": 1e-3, "ppo": {"epochs": 4, "clip": 0.2}, "gone": 1}
    given = {"lr": 1e-3, "ppo": {"epochs": 5, "clip": 0.2}, "new": 2}
    assert config_diff(saved, given) == [
        "gone: saved 1, given None",
        "new: saved None, given 2",
        "ppo.epochs: saved 4, given 5",
    ]
    assert config_diff(saved, dict(saved)) == []


def test_a_shipped_agent_is_its_runs_student_and_reproduces_its_eval(tmp_path, capsys):
    from openended import cli
    from openended.ued import pretrained

    cfg = dataclasses.replace(SMALL, eval_suite=("SixteenRooms",), curve_every=0)
    ship = tmp_path / "shipped"
    with shared_trainers(TRAINERS):  # SMALL's trainer: the eval suite is the job's
        run = experiment.train(cfg, tmp_path / "run", progress=False, evaluate=False)
        with pytest.raises(runs.RunDirError, match="finished run"):
            pretrained.export(run, "a", root=ship)
        experiment.evaluate_run(run)  # eval.json without the pictures and report
        pretrained.export(run, "a", root=ship)
        _, _, state = experiment.restore_run(run)
    assert pretrained.available(ship) == ["a"]
    loaded_cfg, _, params = pretrained.load("a", root=ship)
    assert loaded_cfg == cfg
    assert _leaves_equal(params, state.train_state.params)
    recorded = json.loads((run / "eval.json").read_text())["levels"]
    assert pretrained.evaluate("a", root=ship) == recorded
    with pytest.raises(FileExistsError, match="never overwritten"):
        pretrained.export(run, "a", root=ship)
    blob = bytearray((ship / "a" / pretrained.PARAMS_FILE).read_bytes())
    blob[-1] ^= 1
    (ship / "a" / pretrained.PARAMS_FILE).write_bytes(bytes(blob))
    with pytest.raises(ValueError, match="checksum"):
        pretrained.load("a", root=ship)
    with pytest.raises(FileNotFoundError, match="available: a"):
        pretrained.load("b", root=ship)
    assert pretrained.demo_agents() == [pretrained.DEMO_AGENT]  # what the package ships now

    # a second agent: the demo's table gains its column, played for real with the run's key
    blob[-1] ^= 1
    (ship / "a" / pretrained.PARAMS_FILE).write_bytes(bytes(blob))
    with shared_trainers(TRAINERS):
        pretrained.export(run, "b", root=ship)
        assert pretrained.demo_agents(ship) == ["a", "b"]
        shutil.copytree(pretrained.PRETRAINED_DIR / pretrained.DEMO_AGENT, ship / "dr")
        (ship / "dr" / "config.json").write_text('{"config": {"env": "lava"}}')
        assert pretrained.demo_agents(ship) == ["a", "b"]  # a lava agent is not the demo's
        rows = [
            {"progress": u, "curve/update": u, "curve/SixteenRooms": r, "curve/mean": r}
            for u, r in [(0, 0.0), (2, 0.5)]
        ]
        (tmp_path / "demo").mkdir()
        (tmp_path / "demo" / "metrics.jsonl").write_text(
            "".join(json.dumps(r) + "\n" for r in rows)
        )
        cli.print_before_after(tmp_path / "demo", shipped=["a", "b"], root=ship)
    cells = {ln.split()[0]: ln.split()[1:] for ln in capsys.readouterr().out.splitlines() if ln}
    want = f"{recorded['SixteenRooms']['solved_rate']:.2f}"
    assert cells["level"][-2:] == ["a", "b"]
    assert cells["SixteenRooms"] == ["0.00", "0.50", want, want]


def test_the_demos_shipped_agent_reproduces_its_recorded_evaluation():
    # The first level of the shipped eval is played with the same key and episode count.
    from openended.ued import pretrained

    folder = pretrained.PRETRAINED_DIR / pretrained.DEMO_AGENT
    recorded = json.loads((folder / "eval.json").read_text())["levels"]
    first = next(iter(recorded))
    played = pretrained.evaluate(pretrained.DEMO_AGENT, [first])
    assert played[first]["solved_rate"] == pytest.approx(recorded[first]["solved_rate"])
    assert played[first]["return_mean"] == pytest.approx(recorded[first]["return_mean"], rel=1e-5)
    assert recorded[first]["solved_rate"] > 0.3  # a trained agent, not an initialisation


def test_the_demos_table_puts_the_shipped_agent_beside_the_run(tmp_path, monkeypatch, capsys):
    from openended import cli
    from openended.ued import pretrained

    rows = [
        {"progress": u, "curve/update": u, "curve/A": a, "curve/B": b, "curve/mean": (a + b) / 2}
        for u, a, b in [(0, 0.0, 0.1), (20, 0.5, 0.25)]
    ]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    asked = []

    played = {"x": (0.75, 0.25), "maze-accel-u5000-s1": (1.0, 0.5)}

    def fake_evaluate(name, names, root):
        asked.append((name, names, root))
        return {"A": {"solved_rate": played[name][0]}, "B": {"solved_rate": played[name][1]}}

    monkeypatch.setattr(pretrained, "evaluate", fake_evaluate)
    monkeypatch.setattr(pretrained, "describe", lambda name, root: f"agent {name}")
    cli.print_before_after(tmp_path, shipped=["x", "maze-accel-u5000-s1"], root=tmp_path)
    # each agent on the run's levels, without the curve's mean
    assert asked == [(n, ["A", "B"], tmp_path) for n in played]
    out = capsys.readouterr().out
    table = {ln.split()[0]: ln.split()[1:] for ln in out.splitlines() if ln}
    assert table["level"][-2:] == ["x", "maze-accel-u5000-s1"]  # one column per agent
    assert table["A"] == ["0.00", "0.50", "0.75", "1.00"]
    assert table["B"] == ["0.10", "0.25", "0.25", "0.50"]
    assert table["mean"] == ["0.05", "0.38", "0.50", "0.75"]
    assert "shipped maze-accel-u5000-s1: agent maze-accel-u5000-s1" in out


def test_shipping_picks_the_best_training_levels_not_the_held_out_suite(tmp_path):
    from openended.ued import pretrained

    # seed 1 solves its training levels best over the last tenth (updates 91-100) though seed 0
    # did better before and seed 2 holds the best held-out score: only training counts
    last = {0: 0.6, 1: 0.8, 2: 0.7}
    dirs = []
    for seed, final in last.items():
        d = tmp_path / f"seed-{seed}"
        d.mkdir()
        rows = [{"progress": 0, "curve/update": 0, "curve/mean": 0.0}]
        rows += [
            {
                "grad_updates": u,
                "train/solved_rate": 0.9 - seed / 10 if u <= 90 else final,
                "train/return": final / 2,
            }
            for u in range(10, 101, 10)
        ]
        (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        (d / "config.json").write_text(json.dumps({"config": {"seed": seed}}))
        held_out = 0.9 if seed == 2 else 0.1
        (d / "eval.json").write_text(json.dumps({"aggregate": {"iqm": {"point": held_out}}}))
        dirs.append(d)
    ranked = pretrained.choose_for_shipping(dirs)
    assert [r["seed"] for r in ranked] == [1, 2, 0]
    assert ranked[0]["updates"] == [90, 100] and ranked[0]["chunks"] == 1
    assert ranked[0]["train_solved_rate"] == pytest.approx(0.8)
    whole = pretrained.choose_for_shipping(dirs, last=1.0)  # every chunk: seed 0 leads
    assert whole[0]["seed"] == 0
    with pytest.raises(ValueError, match=r"last=0 is invalid"):
        pretrained.choose_for_shipping(dirs, last=0)
