"""Our schedulers inside Ray Tune: the drop-in classes in a real ``tune.Tuner`` (metric and mode
in TuneConfig, Ray domains, exploit restores, bounds), their argument checks, and the adapter's
bookkeeping on hand-made result sequences (rows, time-normalised changes, the bandit's rounds,
compiled shapes)."""

from __future__ import annotations

import os
import sys

import jax
import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="Ray Tune: pip install 'ray[tune]' (in the dev extra)")
from ray import tune  # noqa: E402

# The trainable lives in a module that imports only numpy and Ray: Tune's actors unpickle it by
# module, and importing this one (JAX, openended) in every restarted actor cost seconds each.
from _ray_trainable import STEPS, SlowSaves, trainable  # noqa: E402
from openended.autorl import bandits as bd  # noqa: E402
from openended.autorl.ray_tune import (  # noqa: E402
    PB2,
    PBT,
    PB2Mix,
    make_ray_scheduler,
    space_from_ray,
)
from openended.autorl.space import Categorical, Continuous  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    # Workers unpickle the trainable from this module and need our sources: put both on their
    # path (the project may be installed elsewhere, e.g. an editable install of another tree).
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path.insert(0, here)
    src = os.path.join(os.path.dirname(here), "src")
    path = os.pathsep.join([here, src, os.environ.get("PYTHONPATH", "")])
    ray.init(
        # Logical CPUs, for placement only (the machine has 2): four trials of 0.5 CPU fit with
        # room to spare. With num_cpus=2 a cold-cache suite run (2026-12-24 10:46 UTC) hung in
        # the paced test below: 0.5 CPU of the previous Tuner run was still held after its
        # placement groups were removed (16 created, 12 removed, 7 bundle removals answered),
        # so the fourth trial's group stayed pending and the three started trials waited at the
        # barrier for it.
        num_cpus=4,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": path, "JAX_PLATFORMS": "cpu"}},
    )
    yield
    ray.shutdown()


class _History(tune.Callback):
    """Every trial's results, checkpoints, restores and completions, in order: printed when a
    trial does not end at the stop, so that a failing CI run carries its own evidence."""

    def __init__(self) -> None:
        self.events: list[str] = []

    def _log(self, trial, what: str) -> None:
        self.events.append(f"{trial.trial_id} {trial.status:<10} {what}")

    def on_trial_start(self, iteration, trials, trial, **info):
        self._log(trial, "start")

    def on_trial_restore(self, iteration, trials, trial, **info):
        self._log(trial, "restore")

    def on_trial_result(self, iteration, trials, trial, result, **info):
        keys = ("training_iteration", "step", "owner", "restores")
        self._log(trial, "result " + " ".join(f"{k}={result.get(k)}" for k in keys))

    def on_checkpoint(self, iteration, trials, trial, checkpoint, **info):
        self._log(trial, f"checkpoint {os.path.basename(checkpoint.path)}")

    def on_trial_complete(self, iteration, trials, trial, **info):
        self._log(trial, "complete")


def _fit(
    sched, tmp_path, name: str, fn=trainable, space=None, samples=4, stop=STEPS, **tune_config
):
    history = _History()
    tuner = tune.Tuner(
        # All four trials at once (the fixture's 4 logical CPUs): no pausing and resuming.
        tune.with_resources(fn, {"cpu": 0.5}),
        # Ray domains in the param space; "mom" is left out: the scheduler fills it in.
        param_space=space or {"lr": tune.loguniform(1e-4, 1e-1), "opt": tune.choice(["a", "b"])},
        tune_config=tune.TuneConfig(
            scheduler=sched, num_samples=samples, reuse_actors=True, **tune_config
        ),
        run_config=tune.RunConfig(
            storage_path=str(tmp_path),
            name=name,
            verbose=0,
            stop={"training_iteration": stop},
            callbacks=[history],
        ),
    )
    results = tuner.fit()
    assert not results.errors, results.errors
    # Every trial ran to the stop. Read from each trial's last result, which Tune keeps in
    # memory: the per-trial result files behind metrics_dataframe are re-copied on every
    # restore, and in one CI run a trial's file lacked its last rows.
    final = [r.metrics["training_iteration"] for r in results]
    steps = [r.metrics["step"] for r in results]
    assert final == [stop] * len(final) and steps == final, (final, steps, *history.events)
    return [r.metrics_dataframe for r in results]


def _check_run(dfs, sched):
    # Exploits happened and restored another trial's checkpoint (owner changes, restores > 0).
    assert any((df["restores"] > 0).any() for df in dfs)
    assert any(df["owner"].nunique() > 1 for df in dfs) and sched._num_perturbations > 0
    # Explored values stayed inside the bounds (and were explored: more than the 4 initial).
    lrs = np.concatenate([df["lr"].to_numpy() for df in dfs])
    moms = np.concatenate([df["mom"].to_numpy() for df in dfs])
    assert np.all((lrs >= 1e-4) & (lrs <= 1e-1)) and np.all((moms >= 0.0) & (moms <= 0.9))
    assert len(np.unique(lrs)) > 4
    assert set(np.concatenate([df["opt"].to_numpy() for df in dfs])) <= {"a", "b"}
    # The population and horizon came from Tune: 4 trials, stop at 6 / interval 2 = 3 rounds.
    assert sched.core.cfg.population == 4 and sched.core.cfg.num_rounds == 3
    # A row per trial and interval reached the GP, and a decision fitted it (a warm start).
    assert len(sched._rows) >= 4 and sched._calls > 0 and sched._warm


def test_tuner_runs_our_pb2_given_the_ray_way(local_ray, tmp_path):
    # A Ray PB2 script with one import changed: metric and mode in TuneConfig, [low, high]
    # bounds and Ray domains, no population or horizon given.
    sched = PB2(
        time_attr="training_iteration",
        perturbation_interval=2,
        hyperparam_bounds={
            "lr": tune.loguniform(1e-4, 1e-1),
            "mom": [0.0, 0.9],
            "opt": tune.choice(["a", "b"]),
        },
        # One small padded size (at most 16 rows here): one set of compiles, cheap decisions.
        max_data=32,
        gp_min_capacity=32,
        # Every ready step ranks the whole population: with asynchronous ranking the first
        # exploits of a short run can all be skipped ("no checkpoint" for the chosen parent),
        # which made this test flaky.
        synch=True,
    )
    dfs = _fit(sched, tmp_path, "pb2", metric="score", mode="max")
    _check_run(dfs, sched)


class _SavingAtExploit(PB2):
    """PB2 noting, at each exploit, whether the exploited trial was still saving."""

    saving_at_exploit: list[bool] = []

    def _exploit(self, tune_controller, trial, trial_to_clone):
        self.saving_at_exploit.append(trial.is_saving)
        super()._exploit(tune_controller, trial, trial_to_clone)


def test_a_trial_exploited_while_it_saves_its_pause_checkpoint_runs_to_the_stop(
    local_ray, tmp_path
):
    # Issue 36's [6, 3, 6, 6], made certain. With synch=True the trials that reach a sync point
    # first pause with a checkpoint and stay RUNNING until it is saved; the lower-quantile one is
    # exploited during that save. Ray then kept a STOP decision that ended the trial at its
    # next save, one step after the exploit, with no error (see _OpenEndedPBT._exploit). Here
    # the worst trial (lr 1e-4: score 0) takes 2 s per save and the others 1.5 s per step, so
    # it reaches the sync point first (at 2 s) and is still saving (until 4 s) when the last
    # trial arrives (at 3 s). A barrier starts the four trials' first steps together.
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    sched = _SavingAtExploit(
        time_attr="training_iteration",
        perturbation_interval=2,
        hyperparam_bounds={"lr": tune.loguniform(1e-4, 1e-1), "mom": [0.0, 0.9]},
        max_data=32,
        gp_min_capacity=32,
        synch=True,
    )
    sched.saving_at_exploit = []
    space = {
        "lr": tune.grid_search([1e-4, 0.01, 0.012, 0.015]),
        "opt": "a",
        **{"barrier": str(barrier), "population": 4},
        **{"slow_below_lr": 1e-3, "save_s": 2.0, "step_s": 1.5},
    }
    _fit(sched, tmp_path, "saving", SlowSaves, space, 1, 4, metric="score", mode="max")
    # The run met the case it is about: an exploit of a trial whose save was under way.
    assert True in sched.saving_at_exploit, sched.saving_at_exploit


# Stays slow: each real Tuner run costs seconds of Ray trial start-up, checkpoints and restores
# on 2 cores. PB2Mix shares its Tune integration (_OpenEndedPBT: ready steps, exploits,
# checkpoint restores, bounds) with PB2, whose Tuner run above is in the default suite; what
# PB2Mix adds, the EXP3 bandit over the categorical, is checked by default on scripted trials
# (test_bandit_draws_and_updates_once_per_round, test_bandit_arm_drawn_for_no_explorer_is_not_
# played). A Tuner run of PB2Mix itself is the one thing only this test covers.
@pytest.mark.slow
def test_tuner_runs_pb2_mix_with_metric_on_the_scheduler(local_ray, tmp_path):
    sched = PB2Mix(
        time_attr="training_iteration",
        metric="score",
        mode="max",
        perturbation_interval=2,
        hyperparam_bounds={
            "lr": tune.loguniform(1e-4, 1e-1),
            "mom": tune.uniform(0.0, 0.9),
            "opt": tune.choice(["a", "b"]),
        },
        seed=1,
        synch=True,  # as in the test above
    )
    dfs = _fit(sched, tmp_path, "mix")
    _check_run(dfs, sched)
    assert sched._exp3 is not None and int(sched._exp3.t) >= 1


# -- arguments ---------------------------------------------------------------------------------


def test_spaces_read_the_ray_way():
    sp = space_from_ray(
        {
            "a": [1e-4, 1e-2],  # Ray PB2's hyperparam_bounds: a range, not two choices
            "b": tune.uniform(0.1, 0.5),
            "c": tune.loguniform(1e-5, 1e-3),
            "d": tune.choice(["adam", "sgd"]),
            "e": (1e-3, 1e-1, "log"),
            "f": Continuous("f", -1.0, -0.5),
        }
    )
    a, b, c, d, e, f = sp.params
    assert (a.low, a.high, a.log) == (1e-4, 1e-2, False) and isinstance(a, Continuous)
    assert (b.low, b.high, b.log) == (0.1, 0.5, False)
    assert c.log and e.log and (f.low, f.high) == (-1.0, -0.5)
    assert isinstance(d, Categorical) and d.choices == ("adam", "sgd")
    # Ray PBT's hyperparam_mutations: a list is the set of choices.
    (g,) = space_from_ray({"g": [16, 32, 64]}, lists_are_choices=True).params
    assert isinstance(g, Categorical) and g.choices == (16, 32, 64)


@pytest.mark.parametrize(
    "bounds, match",
    [
        ({"x": [1, 2, 3]}, r"\[1, 2, 3\] is not \[low, high\]; for a categorical use tune.choice"),
        ({"x": ["a", "b"]}, "is not \\[low, high\\]"),
        ({"x": tune.randint(0, 4)}, "Ray domain .* is not supported"),
        ({"x": tune.quniform(0, 1, 0.1)}, "is not supported"),
        ({"x": {"y": [0, 1]}}, "nested hyperparameter dicts are not supported"),
        ({"x": lambda: 1}, "callables are not supported"),
        ({"x": [1.0, 0.5]}, "low=1.0 must be < high=0.5"),
        ({}, "non-empty dict"),
    ],
)
def test_bad_spaces_get_clear_errors(bounds, match):
    with pytest.raises(ValueError, match=match):
        PB2(hyperparam_bounds=bounds, warmup=False)


def test_bad_settings_get_clear_errors():
    hb = {"lr": [1e-4, 1e-2]}
    for kw, match in [
        ({"mode": "up"}, "mode='up' must be 'max' or 'min'"),
        ({"perturbation_interval": 0}, "perturbation_interval=0 must be > 0"),
        ({"quantile_fraction": 0.7}, "quantile=0.7 must lie in"),
        ({"population": 1}, "population=1 must be >= 2"),
        ({"num_rounds": 0}, "num_rounds=0 must be >= 1"),
        ({"query_context": "now"}, "query_context='now'"),
        ({"gp_noise": (0.5, 0.1)}, "gp_noise=\\(0.5, 0.1\\)"),
    ]:
        with pytest.raises(ValueError, match=match):
            PB2(hyperparam_bounds=hb, warmup=False, **kw)
    with pytest.raises(TypeError, match="unexpected arguments \\['gp_stepz'\\]"):
        PB2(hyperparam_bounds=hb, warmup=False, gp_stepz=3)
    with pytest.raises(ValueError, match="needs hyperparam_bounds"):
        PB2(warmup=False)
    with pytest.raises(ValueError, match="unknown Ray method"):
        make_ray_scheduler("asha", hb, metric="score")
    with pytest.raises(ValueError, match="log-scale bounds must be > 0"):
        make_ray_scheduler("pb2", {"lr": (0.0, 1.0, "log")}, metric="score", warmup=False)


def test_metric_and_mode_from_the_scheduler_or_tuneconfig():
    hb = {"lr": [1e-4, 1e-2]}
    s = PB2(hyperparam_bounds=hb, warmup=False)  # Ray's docs: metric/mode in TuneConfig only
    assert s.set_search_properties("score", "min") and (s._metric, s._metric_op) == ("score", -1)
    s = PB2(metric="score", mode="max", hyperparam_bounds=hb, warmup=False)
    assert s.set_search_properties("score", "max")  # both places, agreeing: accepted
    assert s.set_search_properties(None, None) and s._metric == "score"
    with pytest.raises(ValueError, match="TuneConfig\\(metric='loss'\\) conflicts with .*'score'"):
        s.set_search_properties("loss", None)
    with pytest.raises(ValueError, match="TuneConfig\\(mode='min'\\) conflicts"):
        s.set_search_properties(None, "min")


# -- the adapter's bookkeeping on hand-made result sequences -----------------------------------


class _NS:
    """A picklable attribute bag (the scheduler, trials included, is pickled by Tune)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


class _Trial:
    """The few attributes of a Tune trial that PBT's bookkeeping reads (no Tune run needed)."""

    def __init__(self, tid: str, config: dict, stop: dict | None = None):
        self.trial_id = self.experiment_tag = tid
        self.config = dict(config)
        self.evaluated_params: dict = {}
        self.stopping_criterion = stop or {}
        ckpt = _NS(checkpoint_config=_NS(num_to_keep=None))
        self.run_metadata = _NS(checkpoint_manager=ckpt)

    def is_finished(self) -> bool:
        return False


_CTRL = type("Ctrl", (), {"search_alg": None})()


def _add(sched, trials):
    sched.set_search_properties("score", "max")
    for t in trials:
        sched.on_trial_add(_CTRL, t)


def _report(sched, trial, time, score):
    sched._save_trial_state(sched._trial_state[trial], time, {"score": score}, trial)


@pytest.mark.parametrize("query_context", ["last-start", "clone-score"])
def test_rows_and_query_from_a_known_result_sequence(query_context, monkeypatch):
    # Two trials, ready every 5 iterations; A is exploited from B at iteration 10. Rows are
    # (unit x, categories, start score, round, change per iteration); a trial's first interval
    # has no start score and gives no row; after the exploit A's interval starts from B's score.
    sched = PB2(
        time_attr="training_iteration",
        perturbation_interval=5,
        hyperparam_bounds={"lr": [0.0, 1.0]},
        query_context=query_context,
        warmup=False,
    )
    a, b = _Trial("A", {"lr": 0.2}), _Trial("B", {"lr": 0.8})
    _add(sched, [a, b])
    seen = []

    def record(st, key, parents, cats, pending=None):
        seen.append(st)
        return st, np.array([[0.5]])

    monkeypatch.setattr(sched.core, "_gp_continuous", record)
    assert sched.core.cfg.population == 2  # read from the trials Tune added
    _report(sched, a, 5, 1.0)
    _report(sched, b, 5, 3.0)
    _report(sched, a, 10, 2.0)
    _report(sched, b, 10, 6.0)
    config, _ = sched._get_new_config(a, b)
    assert config["lr"] == 0.5
    (st,) = seen
    assert st.round == 2  # B's last ready step, iteration 10, is round 2: the query is round 3
    np.testing.assert_allclose(st.data_u[:, 0], [0.2, 0.8])
    np.testing.assert_allclose(st.data_ctx, [1.0, 3.0])
    np.testing.assert_allclose(st.data_t, [2.0, 2.0])
    np.testing.assert_allclose(st.data_y, [1.0 / 5, 3.0 / 5])
    # last-start: B's last row started at 3.0, inside the data; clone-score: B's 6.0, beyond it.
    assert st.scores.tolist() == ([3.0] if query_context == "last-start" else [6.0])
    a.config = config  # Tune's exploit: A continues from B's checkpoint with the new config
    sched._trial_state[a].last_train_time = 10
    _report(sched, a, 15, 8.0)
    u, c, start, t, y = sched._rows[-1]
    assert (u.tolist(), c.shape, start, t, y) == ([0.5], (0,), 6.0, 3.0, 2.0 / 5)


def test_change_is_divided_by_the_elapsed_time():
    # Uneven reporting: A reports after 4 and then 12 more iterations, B after 4 and 6. The
    # row is the change per iteration, as in Ray's PB2 (it used to be the raw change).
    sched = PB2(
        time_attr="training_iteration",
        perturbation_interval=4,
        hyperparam_bounds={"lr": [0.0, 1.0]},
        warmup=False,
    )
    a, b = _Trial("A", {"lr": 0.2}), _Trial("B", {"lr": 0.8})
    _add(sched, [a, b])
    _report(sched, a, 4, 1.0)
    _report(sched, b, 4, 1.0)
    _report(sched, a, 16, 7.0)  # +6 over 12 iterations
    _report(sched, b, 10, 4.0)  # +3 over 6 iterations
    assert [r[4] for r in sched._rows] == [0.5, 0.5]
    _report(sched, b, 10, 5.0)  # no time elapsed: no row (Ray drops these too)
    assert len(sched._rows) == 2


def _bandit_setup(population: int, monkeypatch):
    # 4 joint arms; population 8 with quantile 0.25 gives k = 2 arms per round.
    sched = PB2Mix(
        time_attr="training_iteration",
        perturbation_interval=5,
        hyperparam_bounds={"lr": [0.0, 1.0], "opt": tune.choice(["a", "b", "c", "d"])},
        num_rounds=10,
        warmup=False,
    )
    trials = [_Trial(f"T{i}", {"lr": 0.1 * i, "opt": "abcd"[i % 4]}) for i in range(population)]
    _add(sched, trials)
    monkeypatch.setattr(
        sched.core,
        "_gp_continuous",
        lambda st, key, par, cats, pending=None: (st, np.zeros((1, 1))),
    )
    draws = []
    real_select = bd.exp3_select

    def select(key, state, cfg):
        draws.append(real_select(key, state, cfg))
        return draws[-1]

    monkeypatch.setattr(bd, "exp3_select", select)
    for i, t in enumerate(trials):
        _report(sched, t, 5, float(i))
    for i, t in enumerate(trials):
        _report(sched, t, 10, 2.0 * i)  # improvements i / 5 per iteration
    return sched, trials, draws


def test_bandit_draws_and_updates_once_per_round(monkeypatch):
    sched, trials, draws = _bandit_setup(8, monkeypatch)
    cfg = sched.core.exp3_cfg
    assert (cfg.num_arms, cfg.plays) == (4, 2)
    w0 = sched._exp3
    # Two explorers in round 2 share one DepRound draw and get its two distinct arms.
    c0, _ = sched._get_new_config(trials[0], trials[7])
    c1, _ = sched._get_new_config(trials[1], trials[6])
    assert len(draws) == 1 and c0["opt"] != c1["opt"]
    mask, p, s0 = draws[0]
    arms = ["abcd".index(c0["opt"]), "abcd".index(c1["opt"])]
    assert sorted(arms) == sorted(np.flatnonzero(np.asarray(mask)).tolist())
    for t, c in zip(trials[:2], (c0, c1)):
        t.config = c
        sched._trial_state[t].last_train_time = 10
    gains = np.zeros(4, np.float32)
    for t, score, arm in zip(trials[:2], (20.0, 16.0), arms):
        assert int(sched._exp3.t) == 0  # waits for all of the round's explorers
        _report(sched, t, 15, score)
        # Each gain is min-max scaled over the recent changes as its explorer reports.
        lo, hi = min(sched._recent_y), max(sched._recent_y)
        gains[arm] = (sched._rows[-1][4] - lo) / (hi - lo)
    assert int(sched._exp3.t) == 1  # one update for the round (it used to be one per explore)
    # Both drawn arms were played, each with probability p_c (k plays per round).
    want = bd.exp3_update(w0, cfg, np.asarray(mask), gains, np.asarray(p), np.asarray(s0))
    np.testing.assert_allclose(np.asarray(sched._exp3.weights), np.asarray(want.weights), 1e-6)


def test_bandit_arm_drawn_for_no_explorer_is_not_played(monkeypatch):
    from _exp3_oracle import exp3_update_loop

    sched, trials, draws = _bandit_setup(8, monkeypatch)
    cfg = sched.core.exp3_cfg
    w0 = np.asarray(sched._exp3.weights)
    # One explorer in round 2: of the k = 2 drawn arms only the one it gets is played, with
    # probability p_c / 2 (it used to be p_c, and each explore its own draw and update).
    c0, _ = sched._get_new_config(trials[0], trials[7])
    trials[0].config = c0
    sched._trial_state[trials[0]].last_train_time = 10
    _report(sched, trials[0], 15, 20.0)  # round 2 complete: its update is applied
    assert int(sched._exp3.t) == 1
    # The next round draws again (one draw per round) without updating again.
    sched._trial_state[trials[7]].last_train_time = 15
    sched._get_new_config(trials[1], trials[7])
    assert len(draws) == 2 and int(sched._exp3.t) == 1
    arm = "abcd".index(c0["opt"])
    mask, p, s0 = (np.asarray(x) for x in draws[0])
    assert int(mask.sum()) == 2 and mask[arm]
    # The explorer went on from T7's score 14 at iteration 10: a change of (20 - 14) / 5 = 1.2
    # per iteration. Round 1's changes were i / 5 for trials i = 0..7, so min-max scaled over
    # all of them the gain is 1.2 / 1.4.
    assert sched._rows[-1][4] == pytest.approx(1.2)
    gains = np.zeros(4)
    gains[arm] = 1.2 / 1.4
    played = np.arange(4) == arm
    want = exp3_update_loop(w0, 4, 2, cfg.horizon, played, gains, p / 2, s0)
    np.testing.assert_allclose(np.asarray(sched._exp3.weights), want, rtol=1e-5)


def test_population_and_horizon_are_read_from_tune_and_checked():
    hb = {"lr": [0.0, 1.0]}
    stop = {"training_iteration": 100}
    s = PB2(
        time_attr="training_iteration", perturbation_interval=5, hyperparam_bounds=hb, warmup=False
    )
    _add(s, [_Trial(f"T{i}", {"lr": 0.5}, stop) for i in range(6)])
    assert (s.core.cfg.population, s.core.cfg.num_rounds) == (6, 20)
    s = PB2(perturbation_interval=5, hyperparam_bounds=hb, population=4, warmup=False)
    with pytest.raises(ValueError, match="population=4\\) but Tune creates more trials"):
        _add(s, [_Trial(f"T{i}", {"lr": 0.5}) for i in range(5)])
    s = PB2(perturbation_interval=5, hyperparam_bounds=hb, population=4, warmup=False)
    _add(s, [_Trial(f"T{i}", {"lr": 0.5}) for i in range(3)])
    with pytest.raises(ValueError, match="population=4\\) but Tune created 3 trials"):
        s.core  # noqa: B018
    s = PB2(
        time_attr="training_iteration",
        perturbation_interval=5,
        hyperparam_bounds=hb,
        num_rounds=50,
        warmup=False,
    )
    _add(s, [_Trial(f"T{i}", {"lr": 0.5}, stop) for i in range(4)])
    with pytest.raises(ValueError, match="num_rounds=50\\) but RunConfig\\(stop=.* gives 20"):
        s.core  # noqa: B018


def test_missing_hyperparameters_are_sampled_into_the_config():
    s = PB2(
        hyperparam_bounds={"lr": [1e-4, 1e-2], "opt": tune.choice(["a", "b"])}, warmup=False, seed=3
    )
    t = _Trial("A", {"lr": 1e-3})
    _add(s, [t])
    assert t.config["lr"] == 1e-3 and t.config["opt"] in ("a", "b")
    assert t.evaluated_params == {"opt": t.config["opt"]}


def test_warmup_compiles_every_shape_before_the_decisions():
    # After the warm-up no decision compiles anything, whatever the data size, the number of
    # pending points (data padded to 32 rows, pending points to 8) or the kind of refit (full
    # ones when the rows grew by half). The shapes are the Tuner test's, so in a full run this
    # one finds them compiled already.
    from openended.autorl import gp, ucb

    s = PB2(
        time_attr="training_iteration",
        perturbation_interval=5,
        hyperparam_bounds={"lr": [0.0, 1.0], "clip": [0.1, 0.3]},
        population=8,
        max_data=32,
        gp_min_capacity=32,
    )
    s._wait_for_warmup()
    sizes = (gp._fit._cache_size(), ucb.select_batch._cache_size())
    rng = np.random.default_rng(0)
    for n, n_pend in ((8, 0), (11, 3), (20, 7), (28, 1)):
        s._rows = [
            (rng.uniform(size=2), np.zeros(0, np.int32), float(i), i // 8 + 1.0, rng.normal())
            for i in range(n)
        ]
        chosen = [(rng.uniform(size=2), 1.0, np.zeros(0, np.int32)) for _ in range(n_pend)]
        s._round_batch = (20, chosen)
        _, unit = s._explore_batch(s._state(1.0, 20), jax.random.key(n), np.zeros((1, 0)), 20)
        assert unit.shape == (1, 2) and np.all((unit >= 0) & (unit <= 1))
    assert (gp._fit._cache_size(), ucb.select_batch._cache_size()) == sizes
    assert s._full_rows == {"tv_se:None:3": 20}  # full fits at 8 rows, then 20 (>= 1.5 x 11)


def test_scheduler_pickles_mid_run():
    # Tune pickles its scheduler with the experiment state (a warm-up thread must not stop it).
    import pickle

    s = PB2(perturbation_interval=5, hyperparam_bounds={"lr": [0.0, 1.0]}, warmup=False)
    a, b = _Trial("A", {"lr": 0.2}), _Trial("B", {"lr": 0.8})
    _add(s, [a, b])
    _report(s, a, 5, 1.0)
    _report(s, b, 5, 3.0)
    s._warm_thread = __import__("threading").Thread(target=lambda: None)
    s2 = pickle.loads(pickle.dumps(s))
    assert s2._last == {"A": 1.0, "B": 3.0} and s2._warm_thread is None
    s2._wait_for_warmup()  # returns at once


def test_pbt_takes_ray_pbt_arguments():
    s = PBT(
        time_attr="training_iteration",
        perturbation_interval=5,
        hyperparam_mutations={"lr": tune.loguniform(1e-4, 1e-1), "bs": [16, 32, 64]},
        resample_probability=0.0,
        perturbation_factors=(1.2, 0.8),
    )
    a, b = _Trial("A", {"lr": 0.01, "bs": 32}), _Trial("B", {"lr": 0.02, "bs": 64})
    _add(s, [a, b])
    _report(s, a, 5, 1.0)
    _report(s, b, 5, 2.0)
    config, _ = s._get_new_config(a, b)
    assert config["bs"] == 64 and config["lr"] in (pytest.approx(0.024), pytest.approx(0.016))


def test_explored_value_at_a_bound_stays_inside_it(monkeypatch):
    # The space maps a unit value of 1 to float32(0.1) = 0.10000000149, just above the bound;
    # the config Tune gets must be inside [low, high] (a Tuner run caught lr > 0.1).
    s = PB2(
        perturbation_interval=5, hyperparam_bounds={"lr": tune.loguniform(1e-4, 0.1)}, warmup=False
    )
    a, b = _Trial("A", {"lr": 0.01}), _Trial("B", {"lr": 0.02})
    _add(s, [a, b])
    monkeypatch.setattr(
        s.core, "_gp_continuous", lambda st, key, par, cats, pending=None: (st, np.ones((1, 1)))
    )
    _report(s, a, 5, 1.0)
    _report(s, b, 5, 2.0)
    config, _ = s._get_new_config(a, b)
    assert config["lr"] == 0.1


def test_the_ray_tune_example_runs(local_ray, tmp_path, monkeypatch, capsys):
    """examples/pb2_ray_tune.py, the script of docs/ray_tune.md, at a tiny budget."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "pb2_ray_tune.py"
    spec = importlib.util.spec_from_file_location("example_pb2_ray_tune", path)
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, mod)
    spec.loader.exec_module(mod)
    # the actors cannot import the example by name: its trainable travels by value
    ray.cloudpickle.register_pickle_by_value(mod)
    made = []

    def pb2(**kw):  # the example's scheduler, at the GP shapes the tests above compiled
        made.append(PB2(**kw, max_data=32, gp_min_capacity=32))
        return made[-1]

    monkeypatch.setattr(mod, "PB2", pb2)
    argv = ["--iterations", "4", "--interval", "2", "--samples", "2", "--storage", str(tmp_path)]
    results = mod.main(argv)
    assert not results.errors
    assert [r.metrics["training_iteration"] for r in results] == [4] * 2
    assert made[0]._num_perturbations > 0  # exploits happened
    lrs = {lr for r in results for lr in r.metrics_dataframe["config/lr"]}
    assert len(lrs) > 2 and all(1e-4 <= lr <= 1e-1 for lr in lrs)  # explored, in bounds
    out = capsys.readouterr().out
    assert "best: lr" in out and "lr schedule" in out
