"""The recipe (thesis 7.1, ``openended recipe``): what the loop counts, what the curriculum over
contexts replays, what PB2 is told, and what CASCADE's explorers optimise and never read. The
run/resume/refusal/Ctrl-C/NaN contract is in test_all_commands.py; here one tiny run (ACCEL over
contexts, PB2 over two agents) is made once and inspected through spies on the job's parts, and
once more with CASCADE's explorers collecting round 2 (the whole recipe: every program but the
explorers' is the first run's, so compiled once)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended import driver
from openended.autorl.schedulers import Scheduler
from openended.rl.sac import SACConfig
from openended.runs import MetricsLog, list_checkpoints, load_checkpoint
from openended.ued import curriculum as cc
from openended.worldmodels.ensemble import EnsembleConfig, predict
from openended.worldmodels.recipe import (
    RecipeConfig,
    RecipeEval,
    RecipeJob,
    RecipeProgram,
    RecipeTune,
    RecipeUED,
    preset_config,
)
from openended.worldmodels.recipe_explore import RecipeCascade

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


CASCADE = RecipeCascade(
    lam=0.3,
    horizon=2,
    rollouts=2,
    updates=4,
    starts=4,
    sac=SACConfig(hidden=(8,), batch_size=8, init_alpha=0.1),
)
TIMING = ("time_s", "chunk_s", "phase_seconds")


@pytest.fixture(scope="module")
def spied_run(tmp_path_factory):
    """One run of ACCEL over contexts with PB2 (two agents, tuning lr, lambda, the entropy
    target and the rollout length), with what the explorers returned, what went into and came
    out of each interval and what the scheduler was told recorded."""
    job = RecipeJob(recipe_row(collect="random"))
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


def recipe_row(collect: str) -> RecipeConfig:
    tuning = dataclasses.replace(TINY.tuning, params=ALL_FOUR)
    return dataclasses.replace(
        TINY,
        curriculum="accel",
        tune="pb2",
        population=2,
        tuning=tuning,
        collect=collect,
        cascade=CASCADE,
    )


@pytest.fixture(scope="module")
def cascade_run(spied_run, tmp_path_factory):
    """The spied run's config with CASCADE's explorers collecting (round 1 is random: there is
    no model yet) and PBT, with every collection and every explorer training recorded (its
    inputs and the explorers it returned)."""
    # PBT in place of PB2: the scheduler runs on the host, so every program is the spied run's,
    # and PB2's GP costs seconds a decision under the suite's XLA flags
    job = RecipeJob(dataclasses.replace(recipe_row(collect="cascade"), tune="pbt"))
    prog = job.prog
    explored, collected, trained = [], [], []
    explore, collect, train = prog.real.explore, prog.real.collect, prog.train_explorers

    def spy_explore(key, scales, steps):
        out = explore(key, scales, steps)
        explored.append((np.asarray(scales), len(out["obs"])))
        return out

    def spy_collect(key, actors, apply_fn, steps):
        out = collect(key, actors, apply_fn, steps)
        collected.append((actors, out))
        return out

    def spy_train(key, model, data):
        out = train(key, model, data)
        trained.append((key, model, data, out))
        return out

    prog.real.explore, prog.real.collect, prog.train_explorers = spy_explore, spy_collect, spy_train
    res = driver.run(job, tmp_path_factory.mktemp("cascade") / "run", progress=False)
    # copies: a test below advances the job again
    return job, res, list(explored), list(collected), list(trained)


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
        ({"collect": "greedy"}, "--collect 'greedy' is unknown; allowed: random, cascade"),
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


def test_every_real_step_is_counted_with_cascade_collection(cascade_run):
    """Round 1 collects at random, round 2 with the explorers trained that round in round 1's
    model; the count is exactly what the two collections returned, and round 2's collection ran
    the policies of the explorers trained for it."""
    job, res, explored, collected, trained = cascade_run
    rows = MetricsLog(res.run_dir).read()
    assert [n for scales, n in explored if np.all(scales == 1.0)] == [TINY.collect_steps]
    assert len(trained) == len(collected) == 1  # round 2
    actors, new = collected[0]
    (_, _, _, (sac, _)) = trained[0]
    for a, b in zip(jax.tree.leaves(actors), jax.tree.leaves(sac.actor.params), strict=True):
        assert a.shape[0] == TINY.explorers
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert len(new["obs"]) == TINY.collect_steps
    assert np.array_equal(new["obs"][1:10], new["next_obs"][:9])  # explorer 1's episode
    assert [r["real_steps"] for r in rows] == [20, 40] == [r["transitions"] for r in rows]
    assert res.result["real_steps"] == 40
    # the explorers' stats, round 2 only; the first explorer sees no one, so no PopDiv
    assert "explore/popdiv" not in rows[0]
    assert rows[1]["explore_each/popdiv"][0] == 0.0 < rows[1]["explore_each/popdiv"][1]


def test_explorer_reward_is_eq_6_9_by_hand(cascade_run):
    """On one imagined batch of round 2's trained explorers in the round's model (the
    program's own path), the reward is (1 - lam) InfoGain + lam PopDiv: InfoGain the elites'
    std of their predicted mean state change, mean over the state dimensions, and PopDiv the
    mean distance of each reached state to its 5 nearest states (every step, the start
    included) of the explorers before it, here in numpy."""
    job, _, _, _, trained = cascade_run
    _, model, data, (sac, _) = trained[0]
    pool = jnp.asarray(data["obs"][:16])
    box = (data["obs"].min(0) - 1.0, data["obs"].max(0) + 1.0)
    trans, _ = jax.jit(job.prog.explorers.batch)(jax.random.key(5), sac, model, pool, box)
    obs, act, nxt, reward = (
        np.asarray(trans[k], np.float64) for k in ("obs", "action", "next_obs", "reward")
    )
    b, h, n, d = obs.shape
    pred = jax.jit(predict)(
        model, trans["obs"].reshape(-1, d), trans["action"].reshape(-1, job.prog.ad)
    )
    members = np.asarray(pred.mean, np.float64)[np.asarray(model.elites)]
    info = members[..., 1:].std(0).mean(-1).reshape(b, h, n)  # column 0 is the reward
    # with 4 starts (fewer than divwm's 10 sampled ones) every start's trajectory is a reference
    states = np.concatenate([obs[:, :1], nxt], 1)  # [b, h + 1, n, d]
    div = np.zeros((b, h, n))
    for i in range(1, b):
        ref = states[:i].reshape(-1, d)
        dist = np.linalg.norm(nxt[i][:, :, None] - ref[None, None], axis=-1)  # [h, n, refs]
        div[i] = np.sort(dist, -1)[..., :5].mean(-1)
    lam = CASCADE.lam
    assert div[1].min() > 0 and info.min() > 0
    np.testing.assert_allclose(reward, (1 - lam) * info + lam * div, rtol=2e-4, atol=1e-6)
    assert act.shape == (b, h, n, job.prog.ad) and np.all(np.abs(act) <= 1)


def test_explorers_never_read_a_reward(cascade_run):
    """The same key, model and states with the data's rewards scrambled and the model's
    reward output (its mean and log-variance columns, bound and output scaling) changed
    member by member give bit-identical explorers and stats."""
    job, _, _, _, trained = cascade_run
    key, model, data, (sac, stats) = trained[0]
    rng = np.random.default_rng(0)
    scrambled = {**data, "reward": -3.0 * rng.permutation(data["reward"]) + 1.0}
    p = jax.tree.map(np.array, model.params)["params"]
    last = max((k for k in p if k.startswith("Dense")), key=lambda k: int(k.split("_")[1]))
    for col in (0, model.out_dim):  # the reward's mean and log-variance
        kernel = p[last]["kernel"]
        kernel[..., col] = rng.normal(size=kernel[..., col].shape)
        p[last]["bias"][..., col] += rng.normal(size=kernel.shape[0])
    p["max_logvar"][..., 0] += 1.0
    norm = model.out_norm.replace(
        mean=model.out_norm.mean.at[0].add(5.0), std=model.out_norm.std.at[0].multiply(3.0)
    )
    other = model.replace(params={"params": jax.tree.map(jnp.asarray, p)}, out_norm=norm)
    reward = lambda m: np.asarray(
        jax.jit(predict)(m, data["obs"][:4], data["action"][:4]).mean[..., 0]
    )
    assert not np.allclose(reward(other), reward(model))
    got = job.prog.train_explorers(key, other, scrambled)
    for a, b in zip(jax.tree.leaves((sac, stats)), jax.tree.leaves(got), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_resumed_round_equals_the_uninterrupted_one(cascade_run):
    """Round 2 (the first CASCADE round) advanced again from round 1's checkpoint, restored
    as a resume restores it: its explorers train in the restored model on the restored data,
    so every logged number of the round equals the uninterrupted run's (and the restored
    state's types are the run's: nothing is compiled again)."""
    job, res, _, _, _ = cascade_run
    ckpt = [m for m in list_checkpoints(res.run_dir) if m.stem.endswith("_000000000001")]
    _, tree, host = load_checkpoint(ckpt[0], None, job.host_types)
    state = job.restore(job.init(), tree, host)
    assert state.round == 1 and state.real_steps == 20
    programs = [job.prog.interval, job.prog.explorers.train]
    compiled = [p._cache_size() for p in programs]
    state, row = job.advance(state, 1)
    assert [p._cache_size() for p in programs] == compiled
    logged = MetricsLog(res.run_dir).read()[1]
    assert "explore/infogain" in row and state.real_steps == 40
    for k, v in row.items():
        if k not in TIMING:
            assert logged[k] == v, k


def test_bad_cascade_values_are_refused_by_name():
    cfg = dataclasses.replace(TINY, collect="cascade", cascade=CASCADE)
    for kw, text in [
        ({"cascade": RecipeCascade(lam=1.5)}, "--cascade.lam 1.5 must be in [0, 1]"),
        ({"cascade": RecipeCascade(horizon=0)}, "--cascade.horizon 0 must be >= 1"),
        ({"cascade": RecipeCascade(updates=7, rollouts=2)}, "--cascade.updates 7 must be a"),
        ({"cascade": RecipeCascade(horizon=1, starts=2)}, "give each explorer 4 reference"),
        ({"explorers": 1}, "--collect cascade needs --explorers >= 2, got 1"),
    ]:
        with pytest.raises(ValueError, match=text.replace("[", r"\[").replace("]", r"\]")):
            dataclasses.replace(cfg, **kw).validate()
    dataclasses.replace(TINY, explorers=1).validate()  # random collection: any count
