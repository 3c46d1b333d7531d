"""Aggregate evaluation statistics with bootstrap confidence intervals.

Thin, typed wrappers around rliable (Agarwal et al., 2021). Scores are arranged as
``[num_runs, num_tasks]`` matrices per algorithm, where a task is one held-out
evaluation level and a score is that level's solved rate in [0, 1].

Two details of rliable shape this module:

* Its stratified bootstrap resamples *runs* within each task. With a single run every
  resample is the original data and the CI collapses to a point, which would
  misleadingly suggest certainty. With one run we therefore resample *tasks* instead
  (rliable's ``task_bootstrap``) and record that in each result's ``ci_method``.
* It draws indices from NumPy's global RNG and ignores ``random_state``. Every call
  here seeds the global RNG and restores its previous state afterwards, so results
  are reproducible from ``seed`` and callers' own global-RNG streams are untouched.
"""

from __future__ import annotations

import contextlib
import math
import zlib
from collections.abc import Iterator, Mapping, Sequence
from statistics import NormalDist
from typing import Any, TypedDict

import numpy as np

from openended.checks import is_integer

__all__ = [
    "CONFIDENCE",
    "METRICS",
    "CI_RUNS",
    "CI_TASKS",
    "CI_NONE",
    "Estimate",
    "aggregate_scores",
    "probability_of_improvement",
    "aggregate_difference",
    "per_task_ci",
    "summarize_run_eval",
    "binomial_ci",
]

CONFIDENCE = 0.95
# Order matters: it is the order of rows in reports and of panels in plots.
METRICS: tuple[str, ...] = ("iqm", "mean", "median", "optimality_gap")

CI_RUNS = "stratified bootstrap over runs (percentile)"
CI_TASKS = "bootstrap over tasks (percentile); single run, so no across-run uncertainty"
CI_NONE = "none: a single run on a single task cannot be resampled"


class Estimate(TypedDict):
    """A point estimate with its 95% confidence interval."""

    point: float
    ci: list[float]
    ci_method: str
    num_runs: int
    num_tasks: int


# --------------------------------------------------------------------------- helpers


@contextlib.contextmanager
def _global_seed(seed: int, key: str) -> Iterator[None]:
    """Seed NumPy's global RNG for the duration of the block, then restore it.

    The stream is derived from both ``seed`` and ``key`` (an algorithm or pair name) so
    that one algorithm's CI does not change when another algorithm is added to or
    removed from the comparison.
    """
    # The legacy global RNG is deliberate: it is the only source rliable draws from.
    state = np.random.get_state()  # noqa: NPY002
    entropy = np.random.SeedSequence([int(seed), zlib.crc32(key.encode("utf-8"))])
    np.random.seed(int(entropy.generate_state(1)[0]))  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


def _check_reps(reps: int) -> None:
    if not is_integer(reps) or reps < 1:
        raise ValueError(f"reps must be a positive integer, got {reps!r}")


def _as_matrix(name: str, value: Any) -> np.ndarray:
    """Convert one algorithm's scores to a finite float [num_runs, num_tasks] matrix."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (ValueError, TypeError) as err:
        # NumPy raises on ragged nested lists; say which algorithm was ragged.
        raise ValueError(
            f"scores for {name!r} are ragged or non-numeric; every run must have the same "
            f"number of tasks ({err})"
        ) from None
    if arr.ndim != 2:
        raise ValueError(
            f"scores for {name!r} must be a 2-D [num_runs, num_tasks] array, got shape "
            f"{arr.shape}; wrap a single run's per-task scores as shape (1, num_tasks)"
        )
    if arr.size == 0:
        raise ValueError(f"scores for {name!r} are empty (shape {arr.shape})")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        run, task = (int(i) for i in bad[0])
        raise ValueError(
            f"scores for {name!r} contain {bad.shape[0]} non-finite value(s); first at "
            f"run {run}, task {task}: {arr[run, task]!r}"
        )
    return arr


def _validate_scores(scores: Mapping[str, Any]) -> dict[str, np.ndarray]:
    if not isinstance(scores, Mapping):
        raise ValueError(
            f"scores must be a mapping of algorithm name -> [num_runs, num_tasks] array, "
            f"got {type(scores).__name__}"
        )
    if not scores:
        raise ValueError("scores is empty: pass at least one algorithm")
    out = {str(name): _as_matrix(str(name), value) for name, value in scores.items()}
    # Aggregates over different task sets are not comparable, so refuse them outright.
    tasks = {name: arr.shape[1] for name, arr in out.items()}
    if len(set(tasks.values())) > 1:
        raise ValueError(f"all algorithms must be scored on the same tasks; num_tasks = {tasks}")
    return out


def _ci_method(num_runs: int, num_tasks: int) -> str:
    if num_runs > 1:
        return CI_RUNS
    if num_tasks > 1:
        return CI_TASKS
    return CI_NONE


def _interval(
    key: str,
    data: np.ndarray | list[np.ndarray],
    func: Any,
    *,
    task_bootstrap: bool,
    resample: bool,
    reps: int,
    seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Point estimate and (2, k) CI for ``func`` via rliable, reproducibly seeded."""
    if not resample:
        point = np.atleast_1d(np.asarray(func(*data) if isinstance(data, list) else func(data)))
        return point, np.stack([point, point])
    with _global_seed(seed, key):
        from rliable import library as rly

        points, cis = rly.get_interval_estimates(
            {key: data},
            func,
            method="percentile",
            task_bootstrap=task_bootstrap,
            reps=int(reps),
            confidence_interval_size=CONFIDENCE,
        )
    point = np.atleast_1d(np.asarray(points[key], dtype=np.float64))
    ci = np.asarray(cis[key], dtype=np.float64).reshape(2, -1)
    return point, ci


def _aggregate_mean(x: np.ndarray) -> np.ndarray:
    from rliable import metrics

    return np.array([metrics.aggregate_mean(x)])


def _aggregate_vector(x: np.ndarray) -> np.ndarray:
    # One function for all four metrics so they share the same bootstrap resamples. rliable is
    # imported where it is used: with its arch and scipy.stats imports it takes 2 s, which every
    # command paid at start-up before it drew a figure.
    from rliable import metrics

    return np.array(
        [
            metrics.aggregate_iqm(x),
            metrics.aggregate_mean(x),
            metrics.aggregate_median(x),
            metrics.aggregate_optimality_gap(x, gamma=1),
        ]
    )


def _per_task_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + 0.5 P(X = Y) per task over all run pairs.

    Equal to rliable's Mann-Whitney based ``metrics.probability_of_improvement`` per
    task (U counts ties as one half), but vectorised: rliable's version calls scipy once
    per task per resample, which is ~100x slower at a few thousand reps.
    """
    diff = x[:, None, :] - y[None, :, :]
    return (diff > 0).mean(axis=(0, 1)) + 0.5 * (diff == 0).mean(axis=(0, 1))


def _poi(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.array([_per_task_improvement(x, y).mean()])


def _estimate(point: float, lo: float, hi: float, method: str, runs: int, tasks: int) -> Estimate:
    return Estimate(
        point=float(point),
        ci=[float(lo), float(hi)],
        ci_method=method,
        num_runs=int(runs),
        num_tasks=int(tasks),
    )


# --------------------------------------------------------------------------- public API


def aggregate_scores(
    scores: Mapping[str, np.ndarray], reps: int = 2000, seed: int = 0
) -> dict[str, dict[str, Estimate]]:
    """IQM, mean, median and optimality gap per algorithm with 95% bootstrap CIs.

    Args:
      scores: algorithm name -> ``[num_runs, num_tasks]`` scores in [0, 1]. All
        algorithms must share ``num_tasks``; ``num_runs`` may differ.
      reps: bootstrap replications.
      seed: seeds the bootstrap; identical inputs and seed give identical CIs.

    Returns:
      ``{algo: {metric: Estimate}}`` with metrics in :data:`METRICS`. The optimality gap
      uses ``gamma = 1`` (the best possible solved rate). Each estimate's ``ci_method``
      says whether runs (``num_runs > 1``) or tasks (single run) were resampled.
    """
    _check_reps(reps)
    data = _validate_scores(scores)
    out: dict[str, dict[str, Estimate]] = {}
    for name, arr in data.items():
        runs, tasks = arr.shape
        method = _ci_method(runs, tasks)
        point, ci = _interval(
            name,
            arr,
            _aggregate_vector,
            task_bootstrap=runs == 1,
            resample=method != CI_NONE,
            reps=reps,
            seed=seed,
        )
        out[name] = {
            metric: _estimate(point[i], ci[0, i], ci[1, i], method, runs, tasks)
            for i, metric in enumerate(METRICS)
        }
    return out


def probability_of_improvement(
    scores: Mapping[str, np.ndarray],
    pairs: Sequence[tuple[str, str]],
    reps: int = 2000,
    seed: int = 0,
) -> dict[tuple[str, str], Estimate]:
    """Average probability that algorithm X beats Y on a task, with 95% CIs.

    The estimate is the mean over tasks of ``P(X > Y) + 0.5 P(X = Y)`` across all pairs
    of runs (rliable's definition). With several runs per algorithm, each algorithm's
    runs are resampled independently within tasks (rliable's stratified independent
    bootstrap). If either algorithm has a single run, the per-task probabilities are
    resampled over tasks instead, as stated in ``ci_method``.

    Args:
      scores: algorithm name -> ``[num_runs, num_tasks]`` scores.
      pairs: ``(x, y)`` pairs; each result estimates ``P(x > y)``.
      reps: bootstrap replications.
      seed: seeds the bootstrap.

    Returns:
      ``{(x, y): Estimate}`` in the order of ``pairs``; ``num_runs`` is ``min`` of the two.
    """
    _check_reps(reps)
    data = _validate_scores(scores)
    if isinstance(pairs, (str, bytes)) or not isinstance(pairs, Sequence):
        raise ValueError(f"pairs must be a sequence of (x, y) tuples, got {pairs!r}")
    if len(pairs) == 0:
        raise ValueError("pairs is empty: pass at least one (x, y) pair")
    out: dict[tuple[str, str], Estimate] = {}
    for pair in pairs:
        if isinstance(pair, (str, bytes)) or len(pair) != 2:
            raise ValueError(f"each pair must be an (x, y) tuple of two names, got {pair!r}")
        x, y = str(pair[0]), str(pair[1])
        for name in (x, y):
            if name not in data:
                raise ValueError(
                    f"unknown algorithm {name!r} in pair {pair!r}; known: {sorted(data)}"
                )
        if x == y:
            raise ValueError(f"pair {pair!r} compares {x!r} with itself")
        sx, sy = data[x], data[y]
        tasks = sx.shape[1]
        runs = min(sx.shape[0], sy.shape[0])
        key = f"{x} > {y}"
        if runs > 1:
            method = CI_RUNS
            point, ci = _interval(
                key, [sx, sy], _poi, task_bootstrap=False, resample=True, reps=reps, seed=seed
            )
        else:
            # Resampling a single run is a no-op; resample the per-task probabilities.
            method = _ci_method(1, tasks)
            per_task = _per_task_improvement(sx, sy)[None, :]
            point, ci = _interval(
                key,
                per_task,
                _aggregate_mean,
                task_bootstrap=True,
                resample=method != CI_NONE,
                reps=reps,
                seed=seed,
            )
        out[(x, y)] = _estimate(point[0], ci[0, 0], ci[1, 0], method, runs, tasks)
    return out


def _difference(metric: str):
    from rliable import metrics

    agg = {"iqm": metrics.aggregate_iqm, "mean": metrics.aggregate_mean}[metric]
    return lambda x, y: np.array([agg(x) - agg(y)])


def aggregate_difference(
    x: np.ndarray,
    y: np.ndarray,
    metric: str = "iqm",
    reps: int = 2000,
    seed: int = 0,
    key: str = "x - y",
) -> Estimate:
    """``metric`` (``iqm`` or ``mean``) of ``x`` minus that of ``y`` (``[num_runs, num_tasks]``
    each, the same tasks), with a 95% CI from resampling each one's runs independently within
    tasks (rliable's stratified independent bootstrap, as :func:`probability_of_improvement`
    does). An equivalence test reads it: the two are equivalent within a margin m when the
    whole CI lies in [-m, m]."""
    if metric not in ("iqm", "mean"):
        raise ValueError(f"metric={metric!r} is invalid: allowed iqm | mean")
    _check_reps(reps)
    data = _validate_scores({"x": x, "y": y})
    sx, sy = data["x"], data["y"]
    runs = min(sx.shape[0], sy.shape[0])
    if runs < 2:
        raise ValueError(f"num_runs={runs} is invalid for a CI of a difference: allowed >= 2")
    point, ci = _interval(
        key,
        [sx, sy],
        _difference(metric),
        task_bootstrap=False,
        resample=True,
        reps=reps,
        seed=seed,
    )
    return _estimate(point[0], ci[0, 0], ci[1, 0], CI_RUNS, runs, sx.shape[1])


def per_task_ci(
    scores: Mapping[str, np.ndarray],
    reps: int = 2000,
    seed: int = 0,
    task_names: Sequence[str] | None = None,
) -> dict[str, dict[str, Estimate]]:
    """Per-task mean across runs with a 95% bootstrap CI across runs (for bar charts).

    With a single run there is nothing to resample per task, so the CI equals the point
    and ``ci_method`` says so; :func:`binomial_ci` gives an across-episode interval for
    that case instead.

    Returns:
      ``{algo: {task_name: Estimate}}``; task names default to ``"task_0"``, ...
    """
    _check_reps(reps)
    data = _validate_scores(scores)
    tasks = next(iter(data.values())).shape[1]
    if task_names is None:
        names = [f"task_{i}" for i in range(tasks)]
    else:
        names = [str(n) for n in task_names]
        if len(names) != tasks:
            raise ValueError(f"got {len(names)} task_names for {tasks} tasks: {names}")
        if len(set(names)) != len(names):
            raise ValueError(f"task_names must be unique, got {names}")
    out: dict[str, dict[str, Estimate]] = {}
    for name, arr in data.items():
        runs = arr.shape[0]
        method = CI_RUNS if runs > 1 else "none: single run, CI equals the point"
        point, ci = _interval(
            name,
            arr,
            lambda x: np.mean(x, axis=0),
            task_bootstrap=False,
            resample=runs > 1,
            reps=reps,
            seed=seed,
        )
        out[name] = {
            task: _estimate(point[i], ci[0, i], ci[1, i], method, runs, 1)
            for i, task in enumerate(names)
        }
    return out


def binomial_ci(rate: float, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval for a success rate measured over ``n`` Bernoulli episodes.

    Used for a single run's per-level solved rates, where the only available
    uncertainty is across evaluation episodes. Wilson rather than the normal
    approximation because solved rates often sit at exactly 0 or 1.
    """
    if not is_integer(n) or n < 1:
        raise ValueError(f"n must be a positive integer number of episodes, got {n!r}")
    if not math.isfinite(rate) or not 0.0 <= rate <= 1.0:
        raise ValueError(f"rate must be in [0, 1], got {rate!r}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    denom = 1 + z * z / n
    centre = (rate + z * z / (2 * n)) / denom
    half = z * math.sqrt(rate * (1 - rate) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def summarize_run_eval(
    levels: Mapping[str, Any], reps: int = 2000, seed: int = 0, score: str = "solved_rate"
) -> dict:
    """The ``"aggregate"`` block of one run's ``eval.json``.

    Aggregates the per-level ``score`` (the solved rate, or another score in [0, 1] such as
    CarRacing's lap fraction; the block records which) (IQM, mean, median, optimality gap with
    ``gamma = 1``) with 95% CIs from a bootstrap over levels, the only resampling
    available for a single run.

    Args:
      levels: the ``"levels"`` block of ``eval.json``: ``{name: {score: ...}}``.
      score: the per-level field to aggregate.

    Returns:
      ``{"score": score, "levels": [...], "num_levels", "reps", "seed",
      "confidence", "ci_method", "iqm": {"point", "ci"}, "mean": ..., "median": ...,
      "optimality_gap": ...}``.
    """
    if not isinstance(levels, Mapping):
        raise ValueError(f"levels must be a mapping of level name -> stats, got {levels!r}")
    if not levels:
        raise ValueError("levels is empty: no evaluation levels to summarise")
    names: list[str] = []
    rates: list[float] = []
    for name, stats in levels.items():
        if not isinstance(stats, Mapping) or score not in stats:
            raise ValueError(f"level {name!r} has no {score!r}: {stats!r}")
        try:
            rate = float(stats[score])
        except (TypeError, ValueError):
            raise ValueError(f"level {name!r} has a non-numeric {score} {stats[score]!r}") from None
        if not math.isfinite(rate) or not 0.0 <= rate <= 1.0:
            raise ValueError(f"level {name!r} has {score} {rate!r}; expected a value in [0, 1]")
        names.append(str(name))
        rates.append(rate)
    agg = aggregate_scores({"run": np.asarray(rates)[None, :]}, reps=reps, seed=seed)["run"]
    out: dict[str, Any] = {
        "score": score,
        "levels": names,
        "num_levels": len(names),
        "reps": int(reps),
        "seed": int(seed),
        "confidence": CONFIDENCE,
        "ci_method": (
            "bootstrap over levels (percentile)"
            if len(names) > 1
            else "none: a single level cannot be resampled"
        ),
    }
    for metric in METRICS:
        out[metric] = {"point": agg[metric]["point"], "ci": list(agg[metric]["ci"])}
    return out
