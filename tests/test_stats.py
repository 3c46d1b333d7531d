"""Statistics wrappers: point estimates against independent formulas, CI behaviour."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.stats
from rliable import metrics as rl_metrics

from openended.evaluate import stats

REPS = 500


def _scores(runs: int, tasks: int = 12, seed: int = 0, high: float = 1.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, high, size=(runs, tasks))


def _discrete(runs: int, tasks: int, seed: int) -> np.ndarray:
    # Solved rates over 4 episodes take 5 values, so ties between runs are common.
    return np.random.default_rng(seed).integers(0, 5, size=(runs, tasks)) / 4


def _pairwise_poi(x: np.ndarray, y: np.ndarray) -> float:
    per_task = []
    for m in range(x.shape[1]):
        wins = ties = 0
        for a in x[:, m]:
            for b in y[:, m]:
                wins += a > b
                ties += a == b
        per_task.append((wins + 0.5 * ties) / (x.shape[0] * y.shape[0]))
    return float(np.mean(per_task))


# --------------------------------------------------------------------------- points


def test_point_estimates_match_independent_formulas() -> None:
    x = _scores(5, high=1.3)  # some scores above 1 exercise the optimality-gap clip
    est = stats.aggregate_scores({"a": x}, reps=REPS)["a"]
    assert est["iqm"]["point"] == pytest.approx(scipy.stats.trim_mean(x.ravel(), 0.25))
    assert est["mean"]["point"] == pytest.approx(x.mean())
    assert est["median"]["point"] == pytest.approx(np.median(x.mean(axis=0)))
    assert est["optimality_gap"]["point"] == pytest.approx(np.mean(np.maximum(1 - x, 0)))
    assert set(est) == set(stats.METRICS)


def test_iqm_is_not_the_mean() -> None:
    # Guards against an implementation that silently returns the mean as IQM.
    x = np.array([[0.0, 0.0, 0.1, 0.2, 0.9, 1.0, 1.0, 1.0]])
    est = stats.aggregate_scores({"a": x}, reps=REPS)["a"]
    assert est["iqm"]["point"] == pytest.approx(np.mean([0.1, 0.2, 0.9, 1.0]))
    assert est["iqm"]["point"] != pytest.approx(est["mean"]["point"])


def test_probability_of_improvement_matches_pairwise_count() -> None:
    x, y = _discrete(5, 10, seed=1), _discrete(4, 10, seed=2)
    res = stats.probability_of_improvement({"x": x, "y": y}, [("x", "y"), ("y", "x")], reps=REPS)
    assert res[("x", "y")]["point"] == pytest.approx(_pairwise_poi(x, y))
    # rliable's own (Mann-Whitney) metric agrees with the vectorised one used here.
    assert res[("x", "y")]["point"] == pytest.approx(rl_metrics.probability_of_improvement(x, y))
    assert res[("x", "y")]["point"] + res[("y", "x")]["point"] == pytest.approx(1.0)
    assert list(res) == [("x", "y"), ("y", "x")]


def test_probability_of_improvement_of_identical_scores_is_half() -> None:
    x = _discrete(3, 6, seed=3)
    res = stats.probability_of_improvement({"x": x, "y": x.copy()}, [("x", "y")], reps=REPS)
    assert res[("x", "y")]["point"] == pytest.approx(0.5)


def test_probability_of_improvement_clear_winner() -> None:
    lo, hi = _scores(4, seed=4) * 0.4, 0.6 + _scores(4, seed=5) * 0.4
    res = stats.probability_of_improvement({"hi": hi, "lo": lo}, [("hi", "lo")], reps=REPS)
    assert res[("hi", "lo")]["point"] == 1.0
    assert res[("hi", "lo")]["ci"] == [1.0, 1.0]


# --------------------------------------------------------------------------- intervals


def test_cis_contain_points() -> None:
    data = {"a": _scores(5, seed=6), "b": _scores(8, seed=7)}
    for algo, ests in stats.aggregate_scores(data, reps=REPS).items():
        for metric, est in ests.items():
            lo, hi = est["ci"]
            assert lo <= est["point"] <= hi, (algo, metric, est)
            assert lo < hi
            assert est["ci_method"] == stats.CI_RUNS
    poi = stats.probability_of_improvement(data, [("a", "b")], reps=REPS)[("a", "b")]
    assert poi["ci"][0] <= poi["point"] <= poi["ci"][1]


def test_cis_shrink_with_more_runs() -> None:
    few = stats.aggregate_scores({"a": _scores(3, seed=8)}, reps=REPS)["a"]
    many = stats.aggregate_scores({"a": _scores(30, seed=8)}, reps=REPS)["a"]
    for metric in stats.METRICS:
        w_few = few[metric]["ci"][1] - few[metric]["ci"][0]
        w_many = many[metric]["ci"][1] - many[metric]["ci"][0]
        # Bootstrap widths scale ~1/sqrt(runs): sqrt(10) ~ 3.2, so 0.6 leaves margin.
        assert w_many < 0.6 * w_few, (metric, w_few, w_many)
    pf = stats.probability_of_improvement(
        {"a": _scores(3, seed=8), "b": _scores(3, seed=9)}, [("a", "b")], reps=REPS
    )[("a", "b")]
    pm = stats.probability_of_improvement(
        {"a": _scores(30, seed=8), "b": _scores(30, seed=9)}, [("a", "b")], reps=REPS
    )[("a", "b")]
    assert pm["ci"][1] - pm["ci"][0] < pf["ci"][1] - pf["ci"][0]


def test_same_seed_same_cis_and_global_rng_restored() -> None:
    data = {"a": _scores(4, seed=10), "b": _scores(6, seed=11)}
    # rliable draws from the legacy global RNG, so that is the stream that must survive.
    np.random.seed(123)  # noqa: NPY002
    expected_draw = np.random.rand()  # noqa: NPY002
    np.random.seed(123)  # noqa: NPY002
    first = stats.aggregate_scores(data, reps=REPS, seed=3)
    assert np.random.rand() == expected_draw  # noqa: NPY002
    second = stats.aggregate_scores(data, reps=REPS, seed=3)
    other = stats.aggregate_scores(data, reps=REPS, seed=4)
    assert first == second
    assert first["a"]["iqm"]["ci"] != other["a"]["iqm"]["ci"]
    p1 = stats.probability_of_improvement(data, [("a", "b")], reps=REPS, seed=3)
    p2 = stats.probability_of_improvement(data, [("a", "b")], reps=REPS, seed=3)
    assert p1 == p2
    t1 = stats.per_task_ci(data, reps=REPS, seed=3)
    assert t1 == stats.per_task_ci(data, reps=REPS, seed=3)


def test_algorithm_ci_does_not_depend_on_other_algorithms() -> None:
    a, b = _scores(4, seed=12), _scores(4, seed=13)
    alone = stats.aggregate_scores({"a": a}, reps=REPS)["a"]
    together = stats.aggregate_scores({"b": b, "a": a}, reps=REPS)["a"]
    assert alone == together


def test_single_run_bootstraps_over_tasks() -> None:
    x = _scores(1, tasks=15, seed=14)
    est = stats.aggregate_scores({"a": x}, reps=REPS)["a"]
    for metric in stats.METRICS:
        lo, hi = est[metric]["ci"]
        assert est[metric]["ci_method"] == stats.CI_TASKS
        assert lo < hi, metric  # a run bootstrap would collapse to the point
        assert lo <= est[metric]["point"] <= hi
    # Resampled tasks keep the mean inside the observed range of task scores.
    assert x.min() <= est["mean"]["ci"][0] and est["mean"]["ci"][1] <= x.max()
    assert est["iqm"]["num_runs"] == 1 and est["iqm"]["num_tasks"] == 15

    poi = stats.probability_of_improvement(
        {"a": x, "b": _scores(5, tasks=15, seed=15)}, [("a", "b")], reps=REPS
    )[("a", "b")]
    assert poi["ci_method"] == stats.CI_TASKS
    assert poi["ci"][0] < poi["ci"][1]


def test_single_run_single_task_has_degenerate_ci() -> None:
    est = stats.aggregate_scores({"a": np.array([[0.4]])}, reps=REPS)["a"]
    assert est["mean"]["ci"] == [0.4, 0.4]
    assert est["mean"]["ci_method"] == stats.CI_NONE


def test_per_task_ci() -> None:
    x, y = _scores(6, tasks=4, seed=16), _scores(1, tasks=4, seed=17)
    names = ["w", "x", "y", "z"]
    res = stats.per_task_ci({"a": x, "b": y}, reps=REPS, task_names=names)
    assert list(res["a"]) == names
    for i, name in enumerate(names):
        est = res["a"][name]
        assert est["point"] == pytest.approx(x[:, i].mean())
        assert x[:, i].min() <= est["ci"][0] <= est["point"] <= est["ci"][1] <= x[:, i].max()
        assert est["ci"][0] < est["ci"][1]
        assert res["b"][name]["ci"] == [pytest.approx(y[0, i])] * 2
    assert "single run" in res["b"]["w"]["ci_method"]
    assert list(stats.per_task_ci({"a": x}, reps=REPS)["a"]) == [f"task_{i}" for i in range(4)]


def test_summarize_run_eval() -> None:
    rates = [0.0, 0.25, 0.5, 0.75, 1.0, 1.0, 0.9, 0.1]
    levels = {f"L{i}": {"solved_rate": r, "return_mean": r / 2} for i, r in enumerate(rates)}
    agg = stats.summarize_run_eval(levels, reps=REPS, seed=1)
    r = np.asarray(rates)
    assert agg["iqm"]["point"] == pytest.approx(scipy.stats.trim_mean(r, 0.25))
    assert agg["mean"]["point"] == pytest.approx(r.mean())
    assert agg["median"]["point"] == pytest.approx(np.median(r))
    assert agg["optimality_gap"]["point"] == pytest.approx(np.mean(1 - r))
    for m in stats.METRICS:
        assert agg[m]["ci"][0] <= agg[m]["point"] <= agg[m]["ci"][1]
    assert agg["levels"] == list(levels) and agg["num_levels"] == 8
    assert "levels" in agg["ci_method"]
    assert agg == stats.summarize_run_eval(levels, reps=REPS, seed=1)
    json.dumps(agg)  # goes straight into eval.json
    assert agg["score"] == "solved_rate"


def test_summarize_run_eval_other_score() -> None:
    """CarRacing aggregates the lap fraction; its solved rate (lap >= 0.95) is mostly 0, so a
    block that read the solved rate, or labelled the lap fraction as one, would show here."""
    laps = [0.2, 0.4, 0.6, 0.9, 0.05, 0.3]
    levels = {f"T{i}": {"lap_fraction": f, "solved_rate": 0.0} for i, f in enumerate(laps)}
    agg = stats.summarize_run_eval(levels, reps=REPS, seed=1, score="lap_fraction")
    assert agg["score"] == "lap_fraction"
    assert agg["mean"]["point"] == pytest.approx(np.mean(laps))
    assert agg["iqm"]["point"] == pytest.approx(scipy.stats.trim_mean(laps, 0.25))
    with pytest.raises(ValueError, match="'T0' has no 'return_mean'"):
        stats.summarize_run_eval(levels, reps=REPS, score="return_mean")


@pytest.mark.parametrize(
    ("levels", "match"),
    [
        ({}, "empty"),
        ({"maze_a": {"solved_rate": float("nan")}}, "'maze_a'"),
        ({"maze_a": {"solved_rate": 0.5}, "maze_b": {"solved_rate": 1.5}}, "'maze_b'.*1.5"),
        ({"maze_a": {"return_mean": 1.0}}, "'maze_a' has no 'solved_rate'"),
        ({"maze_a": {"solved_rate": "high"}}, "'maze_a'.*'high'"),
    ],
)
def test_summarize_run_eval_errors(levels: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        stats.summarize_run_eval(levels, reps=REPS)


def test_binomial_ci_matches_scipy_wilson() -> None:
    for k, n in [(0, 10), (3, 10), (10, 10), (37, 50)]:
        ref = scipy.stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
        lo, hi = stats.binomial_ci(k / n, n)
        assert lo == pytest.approx(ref.low) and hi == pytest.approx(ref.high)
    with pytest.raises(ValueError, match="episodes"):
        stats.binomial_ci(0.5, 0)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("scores", "match"),
    [
        ({}, "empty"),
        ({"ragged": [[0.1, 0.2], [0.3]]}, "'ragged' are ragged"),
        ({"nan": np.array([[0.1, 0.2, 0.3], [0.4, 0.5, np.nan]])}, "'nan'.*run 1, task 2"),
        ({"none": np.zeros((0, 3))}, "'none' are empty"),
        ({"flat": np.zeros(3)}, "'flat' must be a 2-D.*\\(3,\\)"),
        ({"a": np.zeros((2, 3)), "b": np.zeros((2, 4))}, "same tasks.*'b': 4"),
        ({"words": [["a", "b"]]}, "'words'.*non-numeric"),
    ],
)
def test_bad_scores_raise(scores: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        stats.aggregate_scores(scores, reps=REPS)
    with pytest.raises(ValueError, match=match):
        stats.per_task_ci(scores, reps=REPS)


def test_bad_pairs_and_reps_raise() -> None:
    data = {"a": _scores(2, seed=18), "b": _scores(2, seed=19)}
    with pytest.raises(ValueError, match="unknown algorithm 'c'"):
        stats.probability_of_improvement(data, [("a", "c")], reps=REPS)
    with pytest.raises(ValueError, match="itself"):
        stats.probability_of_improvement(data, [("a", "a")], reps=REPS)
    with pytest.raises(ValueError, match="pairs is empty"):
        stats.probability_of_improvement(data, [], reps=REPS)
    with pytest.raises(ValueError, match="'abc'"):
        stats.probability_of_improvement(data, ["abc"], reps=REPS)
    with pytest.raises(ValueError, match="reps"):
        stats.aggregate_scores(data, reps=0)
    with pytest.raises(ValueError, match="3 task_names for 12 tasks"):
        stats.per_task_ci(data, reps=REPS, task_names=["p", "q", "r"])


def test_iqm_difference_against_scipy_and_shift() -> None:
    x, y = _scores(3, 8, seed=1, high=0.7), _scores(4, 8, seed=2, high=0.7)
    d = stats.aggregate_difference(x, y, reps=REPS)
    want = scipy.stats.trim_mean(x.ravel(), 0.25) - scipy.stats.trim_mean(y.ravel(), 0.25)
    assert d["point"] == pytest.approx(want, abs=1e-12)
    assert d["ci"][0] <= d["point"] <= d["ci"][1]
    assert d["num_runs"] == 3 and d["num_tasks"] == 8 and d["ci_method"] == stats.CI_RUNS
    # The IQM moves with a constant shift; with the same seed the resamples are the same, so
    # the whole CI moves by the shift.
    same = stats.aggregate_difference(x, x.copy(), reps=REPS)
    assert same["point"] == 0.0 and same["ci"][0] < 0 < same["ci"][1]
    s = stats.aggregate_difference(x + 0.3, x, reps=REPS)
    assert s["point"] == pytest.approx(0.3)
    assert s["ci"] == pytest.approx([c + 0.3 for c in same["ci"]])


def test_mean_difference_and_bad_metric() -> None:
    x, y = _scores(3, 8, seed=3), _scores(3, 8, seed=4)
    d = stats.aggregate_difference(x, y, "mean", reps=REPS)
    assert d["point"] == pytest.approx(x.mean() - y.mean())
    with pytest.raises(ValueError, match="metric='median' is invalid: allowed iqm | mean"):
        stats.aggregate_difference(x, y, "median")


def test_iqm_difference_needs_two_runs() -> None:
    with pytest.raises(ValueError, match="num_runs=1 is invalid"):
        stats.aggregate_difference(_scores(1, 8), _scores(3, 8))
    with pytest.raises(ValueError, match="same tasks"):
        stats.aggregate_difference(_scores(3, 8), _scores(3, 7))
