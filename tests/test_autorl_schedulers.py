"""Search spaces and the ask/tell schedulers (PBT, PB2 family, random search, ASHA)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from openended.autorl.schedulers import Scheduler, SchedulerConfig
from openended.autorl.space import Categorical, Continuous, SearchSpace

SPACE = SearchSpace.from_dict({"lr": (1e-4, 1e-1, "log"), "clip": (0.1, 0.5)})
MIXED = SearchSpace.from_dict({"lr": (0.0, 1.0), "opt": ["adam", "sgd", "rmsprop"]})


def test_bad_spaces_get_clear_errors():
    with pytest.raises(ValueError, match=r"'lr'.*low=0.5 must be < high=0.1"):
        Continuous("lr", 0.5, 0.1)
    with pytest.raises(ValueError, match=r"'lr'.*log-scale bounds must be > 0"):
        Continuous("lr", 0.0, 1.0, log=True)
    with pytest.raises(ValueError, match="duplicate"):
        Categorical("opt", ("adam", "adam"))
    with pytest.raises(ValueError, match=r"unknown \['lrr'\]"):
        SPACE.check_names(["lrr", "lr", "clip"])
    with pytest.raises(KeyError, match="unknown hyperparameter 'x'"):
        SPACE["x"]
    with pytest.raises(ValueError, match=r"'clip'=0.9 outside \[0.1, 0.5\]"):
        SPACE.validate({"lr": np.array([1e-3]), "clip": np.array([0.9])})
    with pytest.raises(ValueError, match="quantile"):
        SchedulerConfig(quantile=0.7).validate()
    with pytest.raises(ValueError, match="unknown method"):
        SchedulerConfig(method="pbt2").validate()
    with pytest.raises(ValueError, match=r"gp_noise=\(0.0, 1.0\) must be \(low, high\)"):
        SchedulerConfig(gp_noise=(0.0, 1.0)).validate()


def test_log_scale_round_trip_and_sampling():
    hp = SPACE.sample(np.random.default_rng(0), 2000)
    SPACE.validate(hp)
    u = SPACE.to_unit(hp)
    np.testing.assert_allclose(SPACE.from_unit(u)["lr"], hp["lr"], rtol=1e-5)
    # log-uniform: the median of lr is the geometric mean of the bounds
    assert np.median(hp["lr"]) == pytest.approx(np.sqrt(1e-4 * 1e-1), rel=0.15)
    assert abs(np.median(hp["clip"]) - 0.3) < 0.02


def _pbt(pop=8, **kw):
    return Scheduler(SPACE, SchedulerConfig(method="pbt", population=pop, **kw))


def test_pbt_bottom_quarter_copies_top_quarter_and_perturbs():
    sch = _pbt(resample_prob=0.0)
    st, hp0 = sch.init(jax.random.key(0))
    st, dec = sch.step(st, jax.random.key(1), np.arange(8.0))
    assert set(np.flatnonzero(dec.explored)) == {0, 1}
    assert set(dec.parents[:2]) <= {6, 7} and np.all(dec.parents[2:] == np.arange(2, 8))
    for b in (0, 1):
        j = dec.parents[b]
        for name in ("lr", "clip"):
            ratio = dec.hparams[name][b] / hp0[name][j]
            p = SPACE[name]
            clipped = dec.hparams[name][b] in (np.float32(p.low), np.float32(p.high))
            assert clipped or min(abs(ratio - 0.8), abs(ratio - 1.2)) < 1e-5
    for name in ("lr", "clip"):  # survivors keep their values
        np.testing.assert_array_equal(dec.hparams[name][2:], hp0[name][2:])
    np.testing.assert_array_equal(st.start_scores, np.arange(8.0)[dec.parents])


def test_quantile_zero_ties_and_nan_scores():
    sch = _pbt(quantile=0.0)
    st, _ = sch.init(jax.random.key(0))
    _, dec = sch.step(st, jax.random.key(1), np.arange(8.0))
    assert not dec.explored.any()
    sch = _pbt()
    st, _ = sch.init(jax.random.key(0))
    _, dec = sch.step(st, jax.random.key(1), np.ones(8))  # all tied: nobody is copied
    assert not dec.explored.any()
    scores = np.array([3, np.nan, 5, 1, np.nan, 2, 4, 6.0])
    for seed in range(20):
        _, dec = sch.step(st, jax.random.key(seed), scores)
        assert set(np.flatnonzero(dec.explored)) == {1, 4}  # NaN ranks last
        assert set(dec.parents[[1, 4]]) <= {2, 7}  # and is never a parent
    _, dec = sch.step(st, jax.random.key(3), np.full(8, np.nan))
    assert not dec.explored.any()


def test_population_of_two_and_bad_score_count():
    sch = _pbt(pop=2, quantile=0.25)  # ceil(0.5) = 1 agent per quantile
    st, _ = sch.init(jax.random.key(0))
    _, dec = sch.step(st, jax.random.key(1), np.array([0.0, 1.0]))
    assert dec.parents.tolist() == [1, 1]
    with pytest.raises(ValueError, match="3 scores for a population of 2"):
        sch.tell(st, np.zeros(3))


def _simulate(method, space, gain, rounds=12, pop=4, seed=0, **cfg):
    """Scores grow by gain(u, cats) each interval; clones inherit their parent's score."""
    sch = Scheduler(
        space,
        SchedulerConfig(
            method=method,
            population=pop,
            num_rounds=rounds,
            max_data=16,
            gp_starts=2,
            gp_steps=30,
            **cfg,
        ),
    )
    st, hp = sch.init(jax.random.key(seed))
    rng = np.random.default_rng(seed)
    score = np.zeros(pop)
    chosen = []
    for r in range(rounds):
        score = score + gain(space.to_unit(hp), space.categories(hp)) + 0.01 * rng.normal(size=pop)
        st, dec = sch.step(st, jax.random.key(100 + r), score)
        score = score[dec.parents]
        hp = dec.hparams
        space.validate(hp)
        chosen += [
            (r, space.to_unit(hp)[b], space.categories(hp)[b]) for b in np.flatnonzero(dec.explored)
        ]
    return st, chosen


def test_pb2_moves_explorers_to_the_optimum():
    space = SearchSpace([Continuous("x", 0.0, 1.0)])
    _, chosen = _simulate("pb2", space, lambda u, c: 1.0 - 4.0 * (u[:, 0] - 0.7) ** 2)
    late = np.array([u[0] for r, u, _ in chosen if r >= 2])
    assert len(late) >= 6
    # UCB still probes the edges now and then (their std is high), but most choices exploit:
    # uniform choices would land within 0.1 of the optimum 20% of the time.
    assert np.mean(np.abs(late - 0.7) < 0.1) >= 0.6


def test_gp_noise_bounds_reach_the_fit():
    # The default floor models a noisy objective; a low cap makes the GP nearly interpolate.
    space = SearchSpace([Continuous("x", 0.0, 1.0)])
    gain = lambda u, c: 1.0 - 4.0 * (u[:, 0] - 0.7) ** 2  # noqa: E731
    st, _ = _simulate("pb2", space, gain, rounds=4, gp_noise=(1e-6, 1e-4))
    fitted = [float(p.noise_var) for p in st.gp_warm.values()]
    # Below the default floor of 1e-3, so the cap, not the default bounds, was used.
    assert fitted and all(1e-6 * 0.999 <= v <= 1e-4 * 1.001 for v in fitted)


@pytest.mark.parametrize("method", ["pb2-mix", "pb2-mult", "pb2-indep"])
def test_bandit_methods_choose_categories_and_learn(method):
    def gain(u, c):
        return np.where(c[:, 0] == 1, 1.0, 0.0) + 0.5 * (1 - 4 * (u[:, 0] - 0.3) ** 2)

    st, chosen = _simulate(method, MIXED, gain)
    assert len(chosen) >= 4
    cats = np.array([c[0] for _, _, c in chosen])
    assert set(cats) <= {0, 1, 2}
    # TV.EXP3.M got feedback: the weights moved off uniform, towards arm 1
    w = np.asarray(st.exp3.weights)
    assert int(st.exp3.t) >= 3 and w.argmax() == 1


def test_random_search_never_changes_and_asha_restarts_the_worst():
    sch = Scheduler(SPACE, SchedulerConfig(method="random", population=4))
    st, hp = sch.init(jax.random.key(0))
    _, dec = sch.step(st, jax.random.key(1), np.arange(4.0))
    assert not dec.explored.any() and np.all(dec.hparams["lr"] == hp["lr"])

    sch = Scheduler(SPACE, SchedulerConfig(method="asha", population=6, asha_eta=3))
    st, hp = sch.init(jax.random.key(0))
    scores = np.array([5.0, 4.0, 6.0, 3.0, 2.0, 1.0])
    st, dec = sch.step(st, jax.random.key(1), scores)  # everyone reaches rung 0 (age 1)
    # Asynchronous: each agent is compared with the records at its rung so far (agent order),
    # and continues only in their top third: 5 (first), 6 (best so far) continue.
    assert dec.reset.tolist() == [False, True, False, True, True, True]
    assert np.all(dec.hparams["lr"][~dec.reset] == hp["lr"][~dec.reset])
    assert np.all(dec.hparams["lr"][dec.reset] != hp["lr"][dec.reset])
    st, dec = sch.step(st, jax.random.key(2), np.full(6, 10.0))
    # Survivors are at age 2 (no rung); the restarted slots reach rung 0 again and, with the
    # best score yet, each continues.
    assert not dec.reset.any()
    assert len(st.rungs[0]) == 10 and 1 not in st.rungs


def test_schedulers_are_reproducible_with_their_key():
    space = SearchSpace([Continuous("x", 0.0, 1.0)])
    runs = [
        _simulate("pb2", space, lambda u, c: -np.abs(u[:, 0] - 0.5), rounds=4) for _ in range(2)
    ]
    a, b = ([np.r_[u, c] for _, u, c in ch] for _, ch in runs)
    np.testing.assert_array_equal(np.array(a), np.array(b))


def test_pending_points_from_other_calls_push_the_next_choice_away():
    """The Ray adapter explores one trial per call: earlier choices in the round are pending."""
    space = SearchSpace([Continuous("x", 0.0, 1.0)])
    cfg = SchedulerConfig(method="pb2", population=4, max_data=16, gp_starts=2, gp_steps=30)
    sch = Scheduler(space, cfg)
    st, _ = sch.init(jax.random.key(0))
    rng = np.random.default_rng(0)
    n = 12
    u = rng.uniform(0.0, 0.4, size=(n, 1))  # data on the left only: UCB explores the right
    st = st.replace(
        round=3,
        scores=np.zeros(4),
        data_u=u,
        data_ctx=np.zeros(n),
        data_c=np.zeros((n, 0), np.int32),
        data_t=np.repeat([1.0, 2.0, 3.0], 4),
        data_y=np.sin(5 * u[:, 0]) + 0.01 * rng.normal(size=n),
    )
    no_cats = np.zeros((1, 0), np.int32)
    _, first = sch._gp_continuous(st, jax.random.key(1), np.array([0]), no_cats)
    pending = (first, np.zeros(1), no_cats)
    _, second = sch._gp_continuous(st, jax.random.key(1), np.array([0]), no_cats, pending)
    assert first[0, 0] > 0.4
    assert abs(second[0, 0] - first[0, 0]) > 0.1


def test_validate_accepts_negative_bounds_and_rejects_just_outside():
    # The slack used to scale the bounds by 1 -+ 1e-6, which moves a negative bound inward:
    # Continuous("bias", -1, -0.5) rejected -1 and -0.5 themselves.
    sp = SearchSpace.from_dict({"bias": (-1.0, -0.5), "w": (-2.0, 3.0)})
    sp.validate({"bias": np.array([-1.0, -0.5]), "w": np.array([-2.0, 3.0])})
    sp.validate({"bias": np.float32([-1.0, -0.5]), "w": np.float32([-2.0, 3.0])})
    for bad in (-1.001, -0.499):
        with pytest.raises(ValueError, match="'bias'="):
            sp.validate({"bias": np.array([bad]), "w": np.array([0.0])})


def test_full_refits_follow_the_growth_of_the_data(monkeypatch):
    # With gp_full_refit_growth=1.5 a fit is full (gp_starts x gp_steps) at the first decision
    # and whenever the rows reach 1.5x those of the last full fit; cheap refits in between.
    from openended.autorl import gp

    calls = []

    def fake_fit(key, data, kind="tv_se", bounds=None, warm=None, n_starts=4, steps=60, lr=0.1):
        calls.append((int(data.mask.sum()), n_starts, steps, warm is not None))
        return gp.default_params(data.x.shape[-1], bounds), 0.0

    monkeypatch.setattr(gp, "fit", fake_fit)
    # Only the fits are under test: the UCB search (a compile per data size) is skipped.
    from openended.autorl import schedulers

    monkeypatch.setattr(
        schedulers, "select_batch", lambda key, *a, **kw: (np.full((1, 1), 0.5), np.zeros(1))
    )
    space = SearchSpace([Continuous("x", 0.0, 1.0)])
    cfg = SchedulerConfig(
        method="pb2",
        population=2,
        gp_starts=4,
        gp_steps=60,
        gp_refit_starts=1,
        gp_refit_steps=10,
        gp_full_refit_growth=1.5,
        gp_fit_window=12,
        gp_min_capacity=16,
    )
    sched = Scheduler(space, cfg)
    st, _ = sched.init(jax.random.key(0))
    rng = np.random.default_rng(0)
    for n in (4, 5, 6, 8, 9, 13, 20):
        st = st.replace(
            data_u=rng.uniform(size=(n, 1)),
            data_ctx=rng.uniform(size=n),
            data_c=np.zeros((n, 0), np.int32),
            data_t=np.arange(n, dtype=float),
            data_y=rng.normal(size=n),
            scores=np.array([0.5, 0.7]),
        )
        st, u = sched._gp_continuous(st, jax.random.key(n), np.array([1]), np.zeros((1, 0)))
        assert u.shape == (1, 1)
    full = (4, 60)
    cheap = (1, 10)
    # 4: first fit; 6 >= 1.5 * 4; 9 >= 1.5 * 6; the window caps the fitted rows at 12 (< 13.5).
    want = [(4, *full), (5, *cheap), (6, *full), (8, *cheap), (9, *full), (12, *cheap)]
    want.append((12, *cheap))
    assert [c[:3] for c in calls] == want
    assert [c[3] for c in calls] == [False] + [True] * 6  # later fits start from the previous
    with pytest.raises(ValueError, match="gp_full_refit_growth=1.0 must be > 1"):
        SchedulerConfig(gp_full_refit_growth=1.0).validate()


def test_pb2_mix_explores_with_no_pending_points_padded(monkeypatch):
    # The Ray adapter pads pending points (pending_capacity=8); the first explore of a round has
    # none, and with the mixed kernel their (0, m) categories used to fail to reshape.
    from openended.autorl import gp, schedulers

    seen = []

    def fake_select(key, params, data, kind, dim, context, t_query, cats, beta, **kw):
        seen.append((kind, kw["pending"].c.shape, int(kw["pending"].mask.sum())))
        return np.full((len(context), dim), 0.5), np.zeros(len(context))

    monkeypatch.setattr(
        gp, "fit", lambda key, data, kind, **kw: (gp.default_params(data.x.shape[-1]), 0.0)
    )
    monkeypatch.setattr(schedulers, "select_batch", fake_select)
    sched = Scheduler(MIXED, SchedulerConfig(method="pb2-mix", population=2, pending_capacity=8))
    st, _ = sched.init(jax.random.key(0))
    rng = np.random.default_rng(0)
    st = st.replace(
        data_u=rng.uniform(size=(6, 1)),
        data_ctx=rng.uniform(size=6),
        data_c=rng.integers(0, 3, size=(6, 1)).astype(np.int32),
        data_t=np.arange(6.0),
        data_y=rng.normal(size=6),
        scores=np.array([0.5, 0.7]),
    )
    _, u = sched._gp_continuous(st, jax.random.key(1), np.array([1]), np.array([[2]], np.int32))
    assert u.tolist() == [[0.5]] and seen == [("tv_mixed", (8, 1), 0)]
