"""The recipe (thesis 7.1, ``openended recipe``): what the loop counts, what the curriculum over
contexts replays, and what PB2 is told. The run/resume/refusal/Ctrl-C/NaN contract is in
test_all_commands.py; here one tiny run (ACCEL over contexts, PB2 over two agents) is made once
and inspected through spies on the job's parts."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended import driver
from openended.autorl.schedulers import Scheduler
from openended.rl.sac import SACConfig
from openended.ued import curriculum as cc
from openended.worldmodels.ensemble import EnsembleConfig
from openended.worldmodels.recipe import (
    RecipeConfig,
    RecipeEval,
    RecipeJob,
    RecipeProgram,
    RecipeTune,
    RecipeUED,
    preset_config,
)

ALL_FOUR = ("lr", "penalty", "entropy", "horizon")

TINY = RecipeConfig(
    rounds=2,
    collect_steps=20,
    explorers=2,
    max_steps=10,
    epochs_per_round=2,
    t_ready=2,
    horizon=2,
    worlds_per_epoch=2,
    episodes_per_world=2,
    updates_per_epoch=2,
    real_pool=32,
    sac=SACConfig(hidden=(8,), batch_size=8),
    ensemble=EnsembleConfig(num_members=2, num_elites=2, hidden=(8,), max_epochs=2),
    ued=RecipeUED(buffer_size=4, min_fill=0.5),
    tuning=RecipeTune(val_contexts=2, val_starts=2, val_horizon=3),
    eval=RecipeEval(
        mass_scales=(0.5, 1.5), damping_scales=(1.0,), episodes=1, horizon=10, heldout_steps=10
    ),
)


@pytest.fixture(scope="module")
def spied_run(tmp_path_factory):
    """One run of ACCEL over contexts with PB2 (two agents, tuning lr, lambda, the entropy
    target and the rollout length), with what the explorers returned, what went into and came
    out of each interval and what the scheduler was told recorded."""
    tuning = dataclasses.replace(TINY.tuning, params=ALL_FOUR)
    cfg = dataclasses.replace(TINY, curriculum="accel", tune="pb2", population=2, tuning=tuning)
    job = RecipeJob(cfg)
    explored, intervals, told = [], [], []
    explore, interval, step = job.prog.real.explore, job.prog.interval, Scheduler.step

    def spy_explore(key, scales, steps):
        out = explore(key, scales, steps)
        explored.append((np.asarray(scales), len(out["obs"])))
        return out

    def spy_interval(agents, hp, model, data, n, val):
        out = interval(agents, hp, model, data, n, val)
        given = (np.asarray(agents.replay.size), {k: np.asarray(v) for k, v in hp.items()})
        intervals.append((out, model, val, given))
        return out

    def spy_step(self, state, key, scores):
        told.append(np.asarray(scores, np.float64).copy())
        return step(self, state, key, scores)

    job.prog.real.explore, job.prog.interval = spy_explore, spy_interval
    mp = pytest.MonkeyPatch()
    mp.setattr(Scheduler, "step", spy_step)
    try:
        res = driver.run(job, tmp_path_factory.mktemp("recipe") / "run", progress=False)
    finally:
        mp.undo()
    return job, res, explored, intervals, told


def test_every_real_step_is_counted(spied_run):
    job, res, explored, _, _ = spied_run
    from openended.runs import MetricsLog

    rows = MetricsLog(res.run_dir).read()
    # the training dynamics' collections (the held-out cells are drawn once, for the model's
    # error only, and never enter the data)
    train = [n for scales, n in explored if np.all(scales == 1.0)]
    assert train == [TINY.collect_steps] * TINY.rounds
    assert [r["real_steps"] for r in rows] == [20, 40] == [r["transitions"] for r in rows]
    assert res.result["real_steps"] == sum(train) == 40
    held = [(scales.tolist(), n) for scales, n in explored if not np.all(scales == 1.0)]
    assert held == [([[0.5, 1.0], [1.5, 1.0]], 2 * TINY.eval.heldout_steps)]  # drawn once


def test_pb2_is_told_the_validation_return_not_the_training_return(spied_run):
    """The scores the scheduler receives are, agent by agent, an independent recomputation of
    the imagined return under the fixed validation contexts of the trained agents, and differ
    from their imagined returns in their own worlds."""
    job, res, _, intervals, told = spied_run
    assert len(told) == len(intervals) == TINY.rounds * TINY.epochs_per_round // TINY.t_ready == 2
    validate = jax.jit(job.prog.validation)
    for scores, ((agents, m), model, val, _) in zip(told, intervals):
        mine = [
            float(
                validate(jax.tree.map(lambda x: x[b], agents.sac), model, val["starts"], val["z"])
            )
            for b in range(2)
        ]
        np.testing.assert_allclose(scores, mine, rtol=1e-5)
        assert not np.allclose(scores, np.asarray(m["imagine/return"]), rtol=1e-2)
    # the validation contexts are fixed for the run and lie in the training range
    zs = np.stack([np.asarray(val["z"]) for _, _, val, _ in intervals])
    assert np.all(zs == zs[0]) and zs.shape[1:] == (2, 3)
    assert np.all((zs >= TINY.z_low) & (zs <= TINY.z_high))
    from openended.runs import MetricsLog

    rows = MetricsLog(res.run_dir).read()
    logged = [s for r in rows for s in r["tune/scores"]]
    np.testing.assert_allclose(np.asarray(logged), np.stack(told), rtol=1e-6)


def test_plr_replays_the_highest_scoring_contexts():
    """A hand-built score table of four contexts: the curriculum replays (replay_prob 1, rank
    weights at a low temperature, no staleness) only the best one; under min_fill it draws new
    contexts; right after a replay ACCEL edits the last contexts by a small step in range. One
    ACCEL program serves all three (its replay is PLR's)."""
    ued = RecipeUED(buffer_size=4, min_fill=1.0, replay_prob=1.0, temperature=0.01,
                    staleness_coef=0.0, edit_scale=0.05)  # fmt: skip
    z = np.array([[0.6, 0.6, 0.6], [1.4, 0.7, 1.0], [0.9, 1.2, 0.5], [1.1, 1.1, 1.3]])
    scores = np.array([0.1, 3.0, 0.5, 0.2], np.float32)
    prog = RecipeProgram(dataclasses.replace(TINY, curriculum="accel", ued=ued))
    contexts = jax.jit(prog.contexts)
    empty = prog.agent_init(jax.random.key(0))

    def filled(n, last_kind):
        levels = cc.offer(empty.levels, jnp.asarray(z[:n], jnp.float32), jnp.asarray(scores[:n]))
        return empty.replace(levels=levels, last_kind=jnp.int32(last_kind))

    agent = filled(4, cc.NEW)
    assert int(agent.levels.size) == 4
    levels, chosen, kind, slots = contexts(agent, jax.random.key(3))
    assert int(kind) == cc.REPLAY
    np.testing.assert_allclose(np.asarray(chosen), np.tile(z[1], (2, 1)), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(levels.levels)[np.asarray(slots)], np.asarray(chosen))
    # with the buffer under min_fill nothing is replayed: new uniform contexts in range
    few = filled(3, cc.NEW)
    assert int(few.levels.size) == 3
    _, fresh, kind, _ = contexts(few, jax.random.key(3))
    assert int(kind) == cc.NEW and np.all((fresh >= 0.5) & (fresh <= 1.5))
    assert not np.any(np.all(np.isclose(np.asarray(fresh)[:, None], z[None]), -1))
    # right after a replay: ACCEL's edit of the last contexts
    after = agent.replace(last_kind=jnp.int32(cc.REPLAY), last_z=jnp.asarray(z[:2], jnp.float32))
    _, edited, kind, _ = contexts(after, jax.random.key(4))
    step = np.asarray(edited) - z[:2]
    assert int(kind) == cc.EDIT and 0 < np.abs(step).max() < 0.3
    assert np.all((np.asarray(edited) >= 0.5) & (np.asarray(edited) <= 1.5))


def test_bad_flags_are_refused_by_name():
    for kw, text in [
        ({"curriculum": "plr", "worlds": "augwm"}, "--curriculum plr needs --worlds per-episode"),
        ({"collect": "cascade"}, "--collect cascade is not built yet"),
        ({"tune": "pb2"}, "--tune pb2 needs --population >= 2"),
        ({"worlds": "dreams"}, "--worlds 'dreams' is unknown; allowed: per-episode, augwm, none"),
        ({"collect_steps": 21}, "--collect-steps 21 must be a multiple of --explorers 2"),
        ({"task": "mars"}, "--task 'mars' is unknown; allowed: pendulum, halfcheetah"),
        (
            {"tuning": RecipeTune(params=("lr", "gamma"))},
            "--tuning.params lr gamma must name each of lr, penalty, entropy, horizon",
        ),
        (
            {"tuning": RecipeTune(horizon_low=3)},
            r"--tuning.horizon-low 3 must lie in \[1, --horizon 2\]",
        ),
    ]:
        with pytest.raises(ValueError, match=text.replace("(", r"\(").replace(")", r"\)")):
            dataclasses.replace(TINY, **kw).validate()
    with pytest.raises(ValueError, match="--preset 'huge' is unknown; allowed: tiny, benchmark"):
        preset_config("huge")
    bench = preset_config("benchmark")
    assert bench.task == "halfcheetah" and bench.eval.horizon == 1000
    assert (
        bench.eval.mass_scales
        == bench.eval.damping_scales
        == (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75)
    )
    preset_config("benchmark").validate()
    with pytest.raises(ValueError, match="--ued.prioritization 'top' is unknown"):
        dataclasses.replace(TINY, ued=RecipeUED(prioritization="top")).validate()


def test_worlds_scale_the_model_change_and_pvl_is_per_world(spied_run):
    """An imagined world is DAS on the model's step (s + z (s' - s), reward less lambda times
    MOPO's penalty), and the PVL score of each world is the mean positive GAE advantage over
    its own block of episodes: checked against numpy's GAE on the critic's values, for the
    trained agent and model of the spied run, in one compiled function."""
    from openended.worldmodels.ensemble import model_step
    from openended.worldmodels.recipe import imagine_worlds, policy_input, pvl_scores, state_value

    job, _, _, intervals, _ = spied_run
    (agents, _), model, val, _ = intervals[-1]
    cfg = job.cfg
    z = jnp.asarray(np.repeat([[0.5, 1.0, 1.5], [1.2, 0.8, 0.6]], 2, 0), jnp.float32)
    starts = jnp.tile(val["starts"], (2, 1))
    key = jax.random.key(3)

    @jax.jit
    def worlds(sac):
        # lambda < 0 only here: a bonus that makes advantages of both signs, so the clip matters
        traj, _ = imagine_worlds(key, sac, model, starts, z, jnp.float32(-1.6), 2, cfg, True)
        # the first step by hand: the rollout's first key, its action
        k_model = jax.random.split(jax.random.split(key, 2)[0])[1]
        ms = model_step(k_model, model, starts, traj["action"][0], deterministic=True)
        v = state_value(
            sac,
            policy_input(
                jnp.concatenate([traj["obs"], traj["next_obs"][-1:]]),
                jnp.concatenate([traj["z"], traj["z"][-1:]]),
                cfg,
            ),
        )
        return traj, ms, v, pvl_scores(sac, traj, 2, cfg)

    traj, ms, v, pvl = jax.device_get(worlds(jax.tree.map(lambda x: x[0], agents.sac)))
    np.testing.assert_allclose(
        traj["next_obs"][0], starts + z * (ms.next_obs - starts), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(traj["reward"][0], ms.reward + 1.6 * ms.penalty, rtol=1e-5)
    np.testing.assert_array_equal(traj["obs"][1], traj["next_obs"][0])
    r, g, lam = traj["reward"], cfg.sac.gamma, cfg.ued.gae_lambda
    d = r + g * v[1:] - v[:-1]  # [2 steps, 4 episodes]; no terminals
    adv = np.stack([d[0] + g * lam * d[1], d[1]])
    want = np.maximum(adv, 0).reshape(2, 2, 2).mean((0, 2))  # episodes 0-1: world 0, 2-3: 1
    assert (adv > 0).any() and (adv < 0).any(), adv
    np.testing.assert_allclose(pvl, want, rtol=1e-4, atol=1e-6)


def test_a_tuned_horizon_counts_only_its_own_steps(spied_run):
    """With the rollout length tuned, the rollout keeps --horizon steps (the shape) and each
    agent's replay grows by its own length x the rows per trained epoch; the tuned values stay
    in their bounds and reach the program (both lengths, 1 and 2, occur)."""
    job, res, _, intervals, _ = spied_run
    cfg, rows = job.cfg, job.prog.n_rows
    cap = rows * cfg.horizon * cfg.retain_epochs
    lengths, telling = set(), 0
    for (agents, m), _, _, (size_in, hp) in intervals:
        h = np.clip(np.round(hp["horizon"]), 1, cfg.horizon).astype(int)
        lengths |= set(h.tolist())
        trained = np.round(np.asarray(m["curriculum/trained"]) * cfg.t_ready).astype(int)
        want = np.minimum(size_in + trained * h * rows, cap)
        np.testing.assert_array_equal(np.asarray(agents.replay.size), want)
        # a short agent that trained below capacity: the full length would have given more
        telling += int(np.sum((h < cfg.horizon) & (trained > 0) & (want < cap)))
        assert np.all((hp["entropy"] >= -2.0) & (hp["entropy"] <= 0.0))
        assert np.all((hp["horizon"] >= 1.0) & (hp["horizon"] <= cfg.horizon))
    assert lengths == {1, 2} and telling > 0
    from openended.runs import MetricsLog

    logged = MetricsLog(res.run_dir).read()[-1]
    assert len(logged["tune/horizon"][0]) == len(logged["tune/entropy"][0]) == 2


def test_pvl_of_a_shorter_horizon_is_that_of_the_truncated_episode(spied_run):
    """The masked score of the first h steps of a longer rollout equals the ordinary score of
    the rollout cut to h steps (an independent path: GAE bootstrapped from the state after
    step h), and h = --horizon is the unmasked score."""
    from openended.worldmodels.recipe import imagine_worlds, pvl_scores

    job, _, _, intervals, _ = spied_run
    (agents, _), model, val, _ = intervals[-1]
    cfg = job.cfg
    z = jnp.asarray(np.repeat([[0.5, 1.0, 1.5], [1.2, 0.8, 0.6]], 2, 0), jnp.float32)
    starts = jnp.tile(val["starts"], (2, 1))

    @jax.jit
    def scores(sac):
        traj, _ = imagine_worlds(
            jax.random.key(3), sac, model, starts, z, jnp.float32(-1.6), 2, cfg, True
        )
        cut = jax.tree.map(lambda x: x[:1], traj)
        return (
            pvl_scores(sac, traj, 2, cfg, jnp.int32(1)),
            pvl_scores(sac, cut, 2, cfg),
            pvl_scores(sac, traj, 2, cfg, jnp.int32(2)),
            pvl_scores(sac, traj, 2, cfg),
        )

    masked, cut, full_masked, full = jax.device_get(
        scores(jax.tree.map(lambda x: x[0], agents.sac))
    )
    np.testing.assert_allclose(masked, cut, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(full_masked, full, rtol=1e-5, atol=1e-7)
    assert not np.allclose(masked, full, rtol=1e-3)
