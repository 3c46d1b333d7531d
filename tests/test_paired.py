"""PAIRED and the minimax adversary: regret, the design environment, the jitted step, the CLI."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _shared_trainers import shared_trainers
from openended.cli import main
from openended.envs import maze as mz
from openended.envs.maze_design import MazeDesign, check_design_params, design_to_level
from openended.ued import experiment
from openended.ued.config import PAIREDConfig, TrainConfig, UEDConfig
from openended.ued.paired import PAIREDTrainer
from openended.ued.scores import paired_regret

SMALL = TrainConfig(
    algo="paired",
    total_steps=2 * 16 * 16 * 4,
    num_envs=16,
    num_steps=16,
    maze_size=7,
    max_episode_steps=20,
    hidden_size=32,
    log_every=2,
    checkpoint_every=1,
    eval_episodes=2,
    eval_suite=("SmallCorridor",),
    ued=UEDConfig(max_walls=6),
    paired=PAIREDConfig(teacher_hidden=32, noise_dim=4),
)
# the CLI run's compiled trainer (the fixture below), reused by its resume
TRAINERS: dict = {}


def _numpy_returns(rewards: np.ndarray, dones: np.ndarray) -> list[list[float]]:
    """Completed-episode returns per column, by a plain loop."""
    out = []
    for n in range(rewards.shape[1]):
        eps, run = [], 0.0
        for t in range(rewards.shape[0]):
            run += rewards[t, n]
            if dones[t, n]:
                eps.append(run)
                run = 0.0
        out.append(eps)
    return out


def test_paired_regret_matches_a_loop():
    rng = np.random.default_rng(0)
    t, n = 40, 12
    r_a, r_p = rng.uniform(0, 1, (t, n)), rng.uniform(0, 1, (t, n))
    d_a, d_p = rng.uniform(size=(t, n)) < 0.15, rng.uniform(size=(t, n)) < 0.15
    d_a[:, 0] = False  # an antagonist with no finished episode counts 0
    d_p[:, 1] = False
    ant, pro = _numpy_returns(r_a, d_a), _numpy_returns(r_p, d_p)
    want_max = [(max(a) if a else 0.0) - (np.mean(p) if p else 0.0) for a, p in zip(ant, pro)]
    want_mean = [(np.mean(a) if a else 0.0) - (np.mean(p) if p else 0.0) for a, p in zip(ant, pro)]
    got_max = paired_regret(r_a, d_a, r_p, d_p, "max")
    got_mean = paired_regret(r_a, d_a, r_p, d_p, "mean")
    np.testing.assert_allclose(got_max, want_max, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got_mean, want_mean, rtol=1e-5, atol=1e-5)
    # A protagonist as good as the antagonist's best has no regret.
    same = paired_regret(r_a, d_a, r_a, d_a, "mean")
    np.testing.assert_allclose(same, 0.0, atol=1e-6)
    with pytest.raises(ValueError, match="antagonist='best' is invalid"):
        paired_regret(r_a, d_a, r_p, d_p, "best")


def _design(actions, placement, num_walls, size=5):
    params = check_design_params(size, size, num_walls, placement)
    env = MazeDesign(params)
    obs, state = env.reset_to_level(jax.random.PRNGKey(0), jnp.zeros(3), params)
    assert obs.aux.shape == (params.num_steps + 3,)
    dones = []
    for a in actions:
        obs, state, reward, done, _ = env.step(jax.random.PRNGKey(1), state, a, params)
        assert float(reward) == 0.0
        dones.append(bool(done))
    return design_to_level(state), dones, obs


def test_design_first_places_goal_agent_then_walls():
    # Goal at cell 7 = (1, 2); agent asked for the goal's cell goes to the next one, 8 = (1, 3);
    # walls at 0, 7 (the goal: no-op), 8 (the agent: no-op), 0 again (no-op).
    level, dones, obs = _design([7, 7, 0, 7, 8, 0], "first", num_walls=4)
    assert dones == [False] * 5 + [True]
    assert level.goal_pos.tolist() == [1, 2] and level.agent_pos.tolist() == [1, 3]
    assert int(mz.num_walls(level)) == 1 and bool(level.wall_map[0, 0])
    assert bool(mz.is_valid(level))
    img = np.asarray(obs.image)
    assert img[1, 2, 1] == 1 and img[1, 3, 2] == 1 and img[..., 1].sum() == 1


def test_design_last_places_walls_then_goal_and_agent_clearing_walls():
    level, dones, _ = _design([3, 4, 9, 3, 4], "last", num_walls=3)
    assert dones[-1] and not any(dones[:-1])
    assert level.goal_pos.tolist() == [0, 3]  # on a wall, which it cleared
    assert level.agent_pos.tolist() == [0, 4]
    assert not bool(level.wall_map[0, 3]) and not bool(level.wall_map[0, 4])
    assert int(mz.num_walls(level)) == 1 and bool(level.wall_map[1, 4])


@pytest.mark.parametrize("placement", ["first", "last"])
def test_random_designs_are_always_valid(placement):
    params = check_design_params(6, 6, 20, placement)
    env = MazeDesign(params)

    def one(key):
        k_reset, k_act = jax.random.split(key)
        _, state = env.reset_to_level(k_reset, jnp.zeros(2), params)
        acts = jax.random.randint(k_act, (params.num_steps,), 0, 36)
        state, _ = jax.lax.scan(lambda s, a: (env.step(key, s, a, params)[1], None), state, acts)
        return design_to_level(state)

    levels = jax.vmap(one)(jax.random.split(jax.random.PRNGKey(3), 200))
    assert bool(jnp.all(jax.vmap(mz.is_valid)(levels)))
    assert int(jnp.max(mz.num_walls(levels))) <= 20


def test_design_params_are_checked():
    with pytest.raises(ValueError, match=r"num_walls=30 is invalid: allowed 0..23"):
        check_design_params(5, 5, 30, "first")
    with pytest.raises(ValueError, match="placement='middle' is invalid"):
        check_design_params(5, 5, 3, "middle")
    with pytest.raises(ValueError, match="paired.placement='x' is invalid"):
        dataclasses.replace(SMALL, paired=PAIREDConfig(placement="x")).validate()
    with pytest.raises(ValueError, match="paired.teacher_hidden=0 is invalid"):
        dataclasses.replace(SMALL, paired=PAIREDConfig(teacher_hidden=0)).validate()


def test_teacher_return_sits_on_the_last_design_step():
    tr = PAIREDTrainer(SMALL)
    # tr.init is compiled already: a jit around it would compile a program of its own
    state = tr.init(jax.random.PRNGKey(0))
    levels, traj = jax.jit(tr.design_levels)(state.teacher.params, jax.random.PRNGKey(1))
    assert bool(jnp.all(jax.vmap(mz.is_valid)(levels)))
    assert traj.done.shape == (tr.design_params.num_steps, SMALL.num_envs)
    assert bool(jnp.all(traj.done[-1])) and not bool(jnp.any(traj.done[:-1]))
    ret = jnp.linspace(-1.0, 1.0, SMALL.num_envs)
    traj2, _, targets = tr.teacher_batch(traj, ret)
    assert float(jnp.abs(traj2.reward[:-1]).sum()) == 0.0
    np.testing.assert_allclose(traj2.reward[-1], ret)
    # lambda-returns with the reward only at the end: the last target is the return itself.
    np.testing.assert_allclose(targets[-1], ret, atol=1e-6)


@pytest.fixture(scope="module")
def paired_run(tmp_path_factory):
    """One small PAIRED run through the CLI: run directory, metrics, eval, report."""
    run = tmp_path_factory.mktemp("paired") / "run"
    argv = [
        "train",
        "--out",
        str(run),
        "--algo",
        "paired",
        "--total-steps",
        str(SMALL.total_steps),
        "--num-envs",
        "16",
        "--num-steps",
        "16",
        "--maze-size",
        "7",
        "--max-episode-steps",
        "20",
        "--hidden-size",
        "32",
        "--log-every",
        "2",
        "--checkpoint-every",
        "1",
        "--eval-episodes",
        "2",
        "--eval-suite",
        "SmallCorridor",
        "--ued.max-walls",
        "6",
        "--paired.teacher-hidden",
        "32",
        "--paired.noise-dim",
        "4",
        "--curve-every",
        "0",
        "--no-progress",
    ]
    with shared_trainers(TRAINERS):
        assert main(argv) == 0
    return run


def test_paired_run_directory_end_to_end(paired_run):
    rows = [json.loads(x) for x in (paired_run / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [1024, 2048]  # two students x 16 envs x 16 steps
    for r in rows:
        assert "loss/teacher_policy" in r and "loss/antagonist_policy" in r
        assert all(np.isfinite(v) for v in r.values() if isinstance(v, float))
    ev = json.loads((paired_run / "eval.json").read_text())
    assert ev["checkpoint_update"] == 4 and "SmallCorridor" in ev["levels"]
    assert (paired_run / "report.md").exists() and (paired_run / "buffer_gallery.png").exists()
    cfg = experiment.load_run_config(paired_run)
    assert cfg.algo == "paired" and cfg.paired.noise_dim == 4


def test_paired_step_trains_all_three_agents(paired_run):
    with shared_trainers(TRAINERS):
        cfg, tr, after = experiment.restore_run(paired_run)
    before = tr.init(jax.random.PRNGKey(cfg.seed))
    for name in ("train_state", "antagonist", "teacher"):
        b = jax.tree.leaves(getattr(before, name).params)
        a = jax.tree.leaves(getattr(after, name).params)
        assert any(not np.array_equal(x, y) for x, y in zip(b, a)), name
    assert int(after.iteration) == 4 and int(after.grad_updates) == 4
    assert bool(jnp.all(jax.vmap(mz.is_valid)(jax.tree.map(jnp.asarray, after.last_levels))))


def _spied_step(tr: PAIREDTrainer):
    """``tr.train_step``, jitted, that also returns what the students played (reward and done per
    step) and the reward sequence the teacher's PPO update was given, captured while it traces.
    The tests recompute the teacher's return from the rollouts with a plain loop."""
    seen: dict = {}
    play, update = tr._play, tr._update

    def spy_play(params, levels, key):
        out = play(params, levels, key)
        role = "pro" if params is seen["state"].train_state.params else "ant"
        seen[role] = (out[1].reward, out[1].done)
        return out

    def spy_update(ts, key, batch, ppo_cfg):
        if ppo_cfg is tr.teacher_ppo:
            seen["teacher_reward"] = batch[1].reward
        return update(ts, key, batch, ppo_cfg)

    def step(state):
        seen.clear()
        seen["state"] = state
        new, metrics = tr.train_step(state)
        return new, metrics, {k: v for k, v in seen.items() if k != "state"}

    tr._play, tr._update = spy_play, spy_update
    return jax.jit(step)


def test_paired_teacher_return_is_the_antagonists_best_minus_the_protagonists_mean():
    tr = PAIREDTrainer(SMALL)
    assert SMALL.paired.antagonist == "max"
    s1, m, seen = jax.device_get(_spied_step(tr)(tr.init(jax.random.PRNGKey(0))))
    ant, pro = _numpy_returns(*seen["ant"]), _numpy_returns(*seen["pro"])
    want = np.array([(max(a) if a else 0.0) - (np.mean(p) if p else 0.0) for a, p in zip(ant, pro)])
    # Non-zero somewhere, so that a sign error or the students swapped would show.
    assert np.any(np.abs(want) > 0.05), want
    reward = np.asarray(seen["teacher_reward"])
    np.testing.assert_allclose(reward[-1], want, atol=1e-5)
    assert not reward[:-1].any()  # the design steps themselves pay nothing
    np.testing.assert_allclose(s1.last_scores, want, atol=1e-5)
    assert float(m["paired/teacher_return"]) == pytest.approx(want.mean(), abs=1e-5)
    assert float(m["paired/regret"]) == pytest.approx(want.mean(), abs=1e-5)


def test_minimax_teacher_gets_minus_the_student_return():
    cfg = dataclasses.replace(SMALL, algo="minimax")
    tr = PAIREDTrainer(cfg)
    s0 = tr.init(jax.random.PRNGKey(0))
    ant_before = jax.device_get(s0.antagonist.params)
    s1, m, seen = jax.device_get(_spied_step(tr)(s0))
    assert "ant" not in seen  # one student: no antagonist rollout
    want = -np.array([np.mean(p) if p else 0.0 for p in _numpy_returns(*seen["pro"])])
    # Some student finished an episode with a positive return, so a sign error would show.
    assert np.any(want < -0.05), want
    np.testing.assert_allclose(np.asarray(seen["teacher_reward"])[-1], want, atol=1e-5)
    np.testing.assert_allclose(s1.last_scores, want, atol=1e-5)
    np.testing.assert_allclose(m["paired/regret"], 0.0)
    assert all(
        np.array_equal(x, y)
        for x, y in zip(jax.tree.leaves(ant_before), jax.tree.leaves(s1.antagonist.params))
    )
    assert cfg.steps_per_iteration == SMALL.steps_per_iteration // 2


def test_teacher_learns_from_its_return():
    """The teacher's PPO, on a synthetic return (goal in the top row pays 1), must learn it."""
    cfg = dataclasses.replace(
        SMALL,
        ppo=dataclasses.replace(SMALL.ppo, lr=3e-3, anneal_lr=False),
        paired=PAIREDConfig(teacher_hidden=32, noise_dim=4, teacher_ent_coef=0.0),
        ued=UEDConfig(max_walls=1),
    )
    tr = PAIREDTrainer(cfg)
    state = tr.init(jax.random.PRNGKey(0))

    @jax.jit
    def step(ts, key):
        k1, k2 = jax.random.split(key)
        levels, traj = tr.design_levels(ts.params, k1)
        ret = (levels.goal_pos[:, 0] == 0).astype(jnp.float32)
        batch = tr.teacher_batch(traj, ret)
        h0 = tr.teacher_net.initial_hidden(cfg.num_envs)
        ts, _ = tr._update(ts, k2, (h0, *batch), tr.teacher_ppo)
        return ts, ret.mean()

    ts, rates = state.teacher, []
    for k in jax.random.split(jax.random.PRNGKey(1), 40):
        ts, r = step(ts, k)
        rates.append(float(r))
    assert np.mean(rates[:5]) < 0.35, rates
    assert np.mean(rates[-5:]) > 0.8, rates


def test_paired_resume_continues_the_run(paired_run, tmp_path):
    """A finished run resumed with a bigger budget continues from its checkpoint (on the
    fixture's compiled trainer: the budget is the job's, not the trainer's)."""
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(paired_run, run)
    cfg = dataclasses.replace(
        experiment.load_run_config(run), total_steps=SMALL.total_steps * 3 // 2
    )
    with shared_trainers(TRAINERS):
        experiment.train(cfg, run, resume=True, progress=False, evaluate=False)
        _, _, state = experiment.restore_run(run)
        assert len(TRAINERS) == 1  # the run's own trainer: nothing compiled again
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [1024, 2048, 3072]
    assert int(state.iteration) == 6 and int(state.grad_updates) == 6
