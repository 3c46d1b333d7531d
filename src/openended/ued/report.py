"""Markdown reports for one run directory and for comparisons across runs.

A run directory holds ``config.json``, ``metrics.jsonl`` and ``eval.json`` (any may be
missing while a run is in progress), optionally ``buffer_gallery.png`` and
``episode.gif``. Reports are written next to them, atomically, so a report viewer
polling the directory never reads a partial file.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from openended.atomic import atomic_write_text
from openended.evaluate import plots
from openended.evaluate.stats import (
    CONFIDENCE,
    METRICS,
    aggregate_scores,
    per_task_ci,
    probability_of_improvement,
    summarize_run_eval,
)

__all__ = ["write_report", "write_comparison_report", "write_milestone_report"]

_METRIC_LABELS = plots.METRIC_LABELS
_GALLERY = "buffer_gallery.png"
_GIF = "episode.gif"


# --------------------------------------------------------------------------- helpers


def _read_json(path: Path) -> Any | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON ({err})") from None


def _find(tree: Any, key: str) -> Any | None:
    """First value for ``key`` in a nested dict, shallowest match first.

    Config fields such as ``algo`` may sit at the top level or inside a nested
    dataclass depending on how the training config is organised.
    """
    queue = [tree]
    while queue:
        node = queue.pop(0)
        if isinstance(node, Mapping):
            if key in node and not isinstance(node[key], Mapping):
                return node[key]
            queue.extend(v for v in node.values() if isinstance(v, Mapping))
    return None


def _num(value: Any, digits: int = 3) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        return "n/a"
    if not math.isfinite(float(value)):
        return "n/a"
    return f"{float(value):.{digits}f}"


def _int(value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
        return "n/a"
    if not math.isfinite(float(value)):
        return "n/a"
    return str(int(value))


def _ci(est: Mapping[str, Any]) -> str:
    lo, hi = est["ci"]
    return f"[{_num(float(lo))}, {_num(float(hi))}]"


def _est(est: Mapping[str, Any]) -> str:
    return f"{_num(float(est['point']))} {_ci(est)}"


def _steps(value: Any) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
        return f"{int(value):,}"
    return "?"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows]
    return out


def _last_finite(col: np.ndarray) -> float | None:
    finite = col[np.isfinite(col)]
    return float(finite[-1]) if finite.size else None


def _has_aggregate(block: Any) -> bool:
    return isinstance(block, Mapping) and all(
        isinstance(block.get(m), Mapping) and "point" in block[m] and "ci" in block[m]
        for m in METRICS
    )


# --------------------------------------------------------------------------- one run


def write_report(run_dir: str | os.PathLike[str], reps: int = 2000, seed: int = 0) -> Path:
    """Make ``RUN/plots/*.png`` and write ``RUN/report.md`` from whatever the run holds.

    Reads ``config.json``, ``metrics.jsonl`` and ``eval.json`` if present. If
    ``eval.json`` lacks its ``"aggregate"`` block, it is computed here with
    :func:`~openended.evaluate.stats.summarize_run_eval` (``reps``, ``seed``) for the
    report only; ``eval.json`` itself is never modified.

    Returns:
      The path of ``report.md``.

    Raises:
      FileNotFoundError: ``run_dir`` is not a directory or holds none of the three files.
    """
    run = Path(run_dir)
    if not run.is_dir():
        raise FileNotFoundError(f"run directory {run} does not exist")
    cfg_file = _read_json(run / "config.json")
    ev = _read_json(run / "eval.json")
    metrics_path = run / "metrics.jsonl"
    metrics = plots.read_metrics(metrics_path) if metrics_path.is_file() else None
    if cfg_file is None and ev is None and metrics is None:
        raise FileNotFoundError(
            f"{run} holds none of config.json, metrics.jsonl, eval.json: nothing to report"
        )
    plot_dir = run / "plots"
    cfg_file = cfg_file if isinstance(cfg_file, Mapping) else {}
    cfg = cfg_file.get("config", cfg_file)

    algo, run_seed, total = _find(cfg, "algo"), _find(cfg, "seed"), _find(cfg, "total_steps")
    updates = _find(cfg, "total_updates")
    budget = f"{_steps(updates)} PPO updates" if updates else f"{_steps(total)} env steps"
    if cfg_file:
        title = f"# {algo or 'unknown algorithm'} — seed {run_seed}, {budget}"
    else:
        title = f"# Run report: {run.name}"
    lines = [title, "", f"Run directory: `{run.resolve()}`"]
    if cfg_file.get("created"):
        lines.append(f"Created: {cfg_file['created']}")
    lines.append(f"Report written: {datetime.now(timezone.utc).isoformat(timespec='seconds')}")
    lines.append("")

    versions = cfg_file.get("versions")
    if isinstance(versions, Mapping) and versions:
        lines += ["## Versions", ""]
        lines += _table(["package", "version"], [[k, str(v)] for k, v in versions.items()])
        lines.append("")
    elif not cfg_file:
        lines += ["_No config.json: algorithm, seed and versions unknown._", ""]

    lines += _training_section(metrics, plot_dir)
    lines += _eval_section(ev, plot_dir, reps, seed)

    for name, heading, alt in (
        (_GALLERY, "Buffer levels", "Buffer gallery"),
        (_GIF, "Example episode", "Episode"),
    ):
        if (run / name).is_file():
            lines += [f"## {heading}", "", f"![{alt}]({name})", ""]

    return atomic_write_text(run / "report.md", "\n".join(lines).rstrip() + "\n")


def _training_section(metrics: dict[str, np.ndarray] | None, plot_dir: Path) -> list[str]:
    lines = ["## Training", ""]
    if metrics is None:
        return lines + ["_No metrics.jsonl._", ""]
    if not metrics:
        return lines + ["_metrics.jsonl holds no numeric values yet._", ""]
    n_lines = max(len(v) for v in metrics.values())
    lines += [f"{n_lines} log lines. Last logged value of each metric:", ""]
    rows = []
    for key, col in metrics.items():
        last = _last_finite(col)
        integral = key in ("update", "env_steps") and last is not None
        shown = "n/a" if last is None else f"{last:.5g}"
        rows.append([key, _steps(last) if integral else shown])
    lines += _table(["metric", "last value"], rows)
    lines.append("")
    plots.plot_training_curves(metrics, plot_dir / "training_curves.png")
    lines += ["![Training curves](plots/training_curves.png)", ""]
    if any(k.startswith(("complexity/train_", "complexity/buffer_")) for k in metrics):
        plots.plot_complexity(metrics, plot_dir / "complexity.png")
        lines += ["![Level complexity](plots/complexity.png)", ""]
    updates, levels = plots.curve_points(metrics)
    if len(updates):
        lines += ["## Learning curves", ""]
        lines += [
            f"Zero-shot solved rate on the eval suite at {len(updates)} points, from update "
            f"{int(updates[0])} to {int(updates[-1])} (``curve_episodes`` episodes per level "
            "each; the final evaluation below uses ``eval_episodes``).",
            "",
        ]
        lines += _table(
            ["level", f"update {int(updates[0])}", f"update {int(updates[-1])}"],
            [[n, _num(v[0], 2), _num(v[-1], 2)] for n, v in levels.items()],
        )
        plots.plot_learning_curves(metrics, plot_dir / "learning_curves.png")
        lines += ["", "![Learning curves](plots/learning_curves.png)", ""]
    return lines


def _eval_section(ev: Any, plot_dir: Path, reps: int, seed: int) -> list[str]:
    lines = ["## Zero-shot evaluation", ""]
    if not isinstance(ev, Mapping):
        return lines + ["_No eval.json._", ""]
    levels = ev.get("levels")
    if not isinstance(levels, Mapping) or not levels:
        return lines + ["_eval.json lists no levels._", ""]
    horizon = ev.get("horizon")
    # Suite levels may carry their own horizon; show the column only when one differs.
    odd = any(
        isinstance(s, Mapping) and s.get("horizon") not in (None, horizon) for s in levels.values()
    )
    if odd:
        horizon_text = (
            f"episode horizon {_int(horizon)} steps by default, per level as in the table"
        )
    else:
        horizon_text = f"episode horizon {_int(horizon)} steps"
    steps = ev.get("env_steps")
    # Say what eval.json records and leave out what it does not (a host-env trainer such as
    # CarRacing records the steps and per-level episodes, not an update or a horizon).
    update = ev.get("checkpoint_update")
    if update is None and steps is not None:
        text = f"After {_steps(steps)} env steps"
    else:
        text = f"Checkpoint at update {_int(update)}"
        text += f" ({_steps(steps)} env steps)" if steps is not None else ""
    if ev.get("episodes_per_level") is not None:
        text += f"; {_int(ev.get('episodes_per_level'))} episodes per level"
    if horizon is not None or odd:
        text += f"; {horizon_text} (an episode not solved within its horizon counts as unsolved)"
    lines.append(text + ".")
    lines.append("")
    agg = ev.get("aggregate")
    computed = not _has_aggregate(agg)
    if computed:
        agg = summarize_run_eval(levels, reps=reps, seed=seed)
    # The aggregate block names the per-level score it aggregates (CarRacing: the lap
    # fraction); the table shows that score and the headings and plots are labelled by it.
    score = str(agg.get("score", "solved_rate"))
    label = score.replace("_", " ")
    columns = [("solved_rate", "solved rate"), ("return_mean", "return (mean)")]
    columns += [("length_mean", "length (mean)"), ("optimal_return", "optimal return")]
    if score != "solved_rate":
        columns.insert(0, (score, label))
    header = ["level"] + [h for _, h in columns] + ["episodes"] + (["horizon"] if odd else [])
    rows = []
    for name, s in levels.items():
        s = s if isinstance(s, Mapping) else {}
        row = [str(name)] + [_num(s.get(k)) for k, _ in columns]
        rows.append(row + [_int(s.get("episodes"))] + ([_int(s.get("horizon"))] if odd else []))
    lines += _table(header, rows)
    lines.append("")

    lines += [f"### Aggregate {label} over levels", ""]
    lines += _table(
        ["metric", "point", f"{CONFIDENCE:.0%} CI"],
        [[_METRIC_LABELS[m], _num(agg[m]["point"]), _ci(agg[m])] for m in METRICS],
    )
    lines.append("")
    method = agg.get("ci_method", "bootstrap over levels")
    note = f"CI: {method}"
    if "reps" in agg:
        note += f", {agg['reps']} resamples, seed {agg.get('seed')}"
    note += f". Optimality gap is 1 − {label} clipped at 0 (lower is better)."
    if computed:
        note += " eval.json has no aggregate block; computed for this report."
    lines += [note, ""]

    if score == "solved_rate":  # per-level bars with Wilson intervals over episodes
        plots.plot_zero_shot(levels, plot_dir / "zero_shot.png", aggregate=agg)
        lines += ["![Zero-shot solved rate](plots/zero_shot.png)", ""]
    plots.plot_aggregate(agg, plot_dir / "aggregate.png", score_label=label)
    lines += [f"![Aggregate {label}](plots/aggregate.png)", ""]
    return lines


# --------------------------------------------------------------------------- comparison


def _load_run_scores(algo: str, run: Path) -> tuple[dict[str, float], dict[str, Any], Any]:
    ev = _read_json(run / "eval.json")
    if ev is None:
        raise FileNotFoundError(f"run {run} of {algo!r} has no eval.json")
    levels = ev.get("levels") if isinstance(ev, Mapping) else None
    if not isinstance(levels, Mapping) or not levels:
        raise ValueError(f"{run / 'eval.json'} lists no levels")
    rates: dict[str, float] = {}
    for name, s in levels.items():
        value = s.get("solved_rate") if isinstance(s, Mapping) else None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{run / 'eval.json'}: level {name!r} has solved_rate {value!r}")
        rates[str(name)] = float(value)
    cfg = _read_json(run / "config.json")
    seed = _find(cfg.get("config", cfg), "seed") if isinstance(cfg, Mapping) else None
    played = {str(n): s.get("horizon") for n, s in levels.items() if isinstance(s, Mapping)}
    # where every level records the one horizon it was played at, that is the run's horizon
    # (eval.json's top-level value was the training episode length before it named the suite's)
    shared = set(played.values())
    default = shared.pop() if len(shared) == 1 and None not in shared else ev.get("horizon")
    return rates, {"default": default, "levels": played}, seed


def _final_complexity(
    run_metrics: Mapping[str, Sequence[Mapping[str, np.ndarray]]],
) -> dict[str, dict[str, float]]:
    """Per algorithm, the mean over its runs of each complexity measure's last logged value."""
    out: dict[str, dict[str, float]] = {}
    for algo, ms in run_metrics.items():
        row = {}
        for key, _ in plots.COMPLEXITY_PANELS:
            last = [y[-1] for _, y in (plots.complexity_series(m, key) for m in ms) if len(y)]
            if last:
                row[key] = float(np.mean(last))
        if row:
            out[algo] = row
    return out


def write_comparison_report(
    runs: Mapping[str, Sequence[str | os.PathLike[str]]],
    out_dir: str | os.PathLike[str],
    reps: int = 2000,
    seed: int = 0,
    pairs: Sequence[tuple[str, str]] | None = None,
) -> Path:
    """Compare algorithms across seeds from their runs' ``eval.json`` solved rates.

    Args:
      runs: algorithm name -> run directories (one per seed). Every run must be
        evaluated on the same levels with the same horizon.
      out_dir: receives ``comparison.md``, ``comparison.json`` and
        ``plots/aggregate.png``, ``plots/zero_shot.png``.
      reps, seed: bootstrap replications and seed for all CIs.
      pairs: ``(x, y)`` pairs for probability of improvement; default every pair of
        algorithms once, in the order given by ``runs``.

    Returns:
      The path of ``comparison.md``.
    """
    if not isinstance(runs, Mapping) or not runs:
        raise ValueError("runs is empty: pass {algorithm: [run_dir, ...]}")
    out = Path(out_dir)
    level_names: list[str] | None = None
    horizons: dict[str, Any] = {}
    scores: dict[str, np.ndarray] = {}
    run_info: dict[str, list[dict[str, Any]]] = {}
    for algo, dirs in runs.items():
        algo = str(algo)
        if isinstance(dirs, (str, os.PathLike)) or not dirs:
            raise ValueError(f"runs[{algo!r}] must be a non-empty list of run directories")
        paths = [Path(d) for d in dirs]
        resolved = [p.resolve() for p in paths]
        if len(set(resolved)) != len(resolved):
            raise ValueError(f"runs[{algo!r}] lists the same run directory more than once")
        rows = []
        run_info[algo] = []
        for path in paths:
            rates, horizon, run_seed = _load_run_scores(algo, path)
            if level_names is None:
                level_names = list(rates)
            elif set(rates) != set(level_names):
                missing = sorted(set(level_names) - set(rates))
                extra = sorted(set(rates) - set(level_names))
                raise ValueError(
                    f"run {path} of {algo!r} was evaluated on different levels: "
                    f"missing {missing}, extra {extra}"
                )
            horizons[str(path)] = horizon
            rows.append([rates[name] for name in level_names])
            run_info[algo].append({"path": str(path), "seed": run_seed})
        scores[algo] = np.asarray(rows, dtype=np.float64)
    assert level_names is not None
    # Solved rates at different horizons are not comparable (longer = easier).
    distinct = {json.dumps(h, sort_keys=True): p for p, h in horizons.items()}
    if len(distinct) > 1:
        first, *others = distinct.values()
        raise ValueError(
            f"runs were evaluated with different horizons: {first} has {horizons[first]}, "
            f"{others[0]} has {horizons[others[0]]}"
        )
    horizon = next(iter(horizons.values()))["default"]
    level_horizons = next(iter(horizons.values()))["levels"]
    per_level_horizon = any(h not in (None, horizon) for h in level_horizons.values())

    algos = list(scores)
    if pairs is None:
        pairs = list(itertools.combinations(algos, 2))
    agg = aggregate_scores(scores, reps=reps, seed=seed)
    poi = probability_of_improvement(scores, pairs, reps=reps, seed=seed) if pairs else {}
    per_level = per_task_ci(scores, reps=reps, seed=seed, task_names=level_names)

    plots.plot_aggregate(agg, out / "plots" / "aggregate.png")
    plots.plot_zero_shot(per_level, out / "plots" / "zero_shot.png", aggregate=agg)
    run_metrics = {
        a: [plots.read_metrics(p) for p in map(Path, dirs) if (p / "metrics.jsonl").is_file()]
        for a, dirs in runs.items()
    }
    has_curves = any("curve/update" in m for ms in run_metrics.values() for m in ms)
    if has_curves:
        plots.plot_curve_comparison(
            run_metrics, out / "plots" / "learning_curves.png", level_names, reps, seed
        )

    complexity = _final_complexity(run_metrics)
    if complexity:
        plots.plot_complexity_comparison(run_metrics, out / "plots" / "complexity.png", reps, seed)

    result = {
        "score": "solved_rate",
        "algorithms": algos,
        "levels": level_names,
        "horizon": horizon,
        "level_horizons": level_horizons,
        "reps": int(reps),
        "seed": int(seed),
        "confidence": CONFIDENCE,
        "runs": run_info,
        "scores": {a: s.tolist() for a, s in scores.items()},
        "aggregate": agg,
        "probability_of_improvement": [{"x": x, "y": y, **est} for (x, y), est in poi.items()],
        "per_level": per_level,
        "complexity_final": complexity,
    }
    atomic_write_text(out / "comparison.json", json.dumps(result, indent=2) + "\n")

    lines = [
        f"# Comparison: {', '.join(algos)}",
        "",
        f"Zero-shot solved rate on {len(level_names)} levels, episode horizon "
        f"{_int(horizon)} steps"
        + (" by default (per-level horizons in comparison.json)" if per_level_horizon else "")
        + f". {CONFIDENCE:.0%} CIs from {reps} bootstrap resamples "
        f"(seed {seed}).",
        "",
        "## Aggregate solved rate",
        "",
    ]
    lines += _table(
        ["algorithm", "runs"] + [_METRIC_LABELS[m] for m in METRICS],
        [[a, str(len(scores[a]))] + [_est(agg[a][m]) for m in METRICS] for a in algos],
    )
    lines.append("")
    for a in algos:
        lines.append(f"- {a}: CI by {agg[a][METRICS[0]]['ci_method']}")
    lines += [
        "",
        "Optimality gap is 1 − solved rate clipped at 0 (lower is better).",
        "",
        "![Aggregate solved rate](plots/aggregate.png)",
        "",
    ]
    if poi:
        lines += ["## Probability of improvement", ""]
        lines += _table(
            ["X", "Y", "P(X > Y)", f"{CONFIDENCE:.0%} CI", "CI method"],
            [[x, y, _num(e["point"]), _ci(e), e["ci_method"]] for (x, y), e in poi.items()],
        )
        lines += ["", "P(X > Y) > 0.5 with a CI excluding 0.5 means X reliably beats Y.", ""]
    lines += [
        "## Per-level solved rate (mean over runs)",
        "",
        f"{CONFIDENCE:.0%} CIs by stratified bootstrap over runs; an algorithm with a single run "
        "shows its point as the interval.",
        "",
    ]
    lines += _table(
        ["level"] + algos,
        [[lv] + [_est(per_level[a][lv]) for a in algos] for lv in level_names],
    )
    lines += ["", "![Zero-shot solved rate per level](plots/zero_shot.png)", ""]
    if has_curves:
        lines += [
            "## Learning curves",
            "",
            "Mean over runs with a 95% percentile-bootstrap band over runs; the first panel is "
            "the mean over levels.",
            "",
            "![Learning curves](plots/learning_curves.png)",
            "",
        ]
    if complexity:
        lines += [
            "## Emergent complexity",
            "",
            "Mean over runs of the last logged value (levels trained on, and the level buffer);"
            " curves in plots/complexity.png.",
            "",
        ]
        measures = [k for k, _ in plots.COMPLEXITY_PANELS]
        lines += _table(
            ["algorithm", *[dict(plots.COMPLEXITY_PANELS)[k] for k in measures]],
            [[a, *[_num(complexity[a].get(k), 1) for k in measures]] for a in complexity],
        )
        lines += ["", "![Emergent complexity](plots/complexity.png)", ""]
    lines += ["## Runs", ""]
    for a in algos:
        for info in run_info[a]:
            lines.append(f"- {a}, seed {info['seed']}: `{info['path']}`")
    return atomic_write_text(out / "comparison.md", "\n".join(lines) + "\n")


# --------------------------------------------------------------------------- at given updates


def _curve_rows(run: Path) -> tuple[dict[int, dict[str, float]], dict[str, np.ndarray]]:
    """A run's learning-curve points by PPO update (level -> solved rate, without the suite
    mean) and its metrics columns; both empty for a run that has logged nothing yet."""
    if not (run / "metrics.jsonl").is_file():
        return {}, {}
    metrics = plots.read_metrics(run)
    updates, levels = plots.curve_points(metrics)
    names = [n for n in levels if n != "mean"]
    points = {}
    for i, u in enumerate(updates):
        row = {n: float(levels[n][i]) for n in names if math.isfinite(levels[n][i])}
        if len(row) == len(names):
            points[int(u)] = row
    return points, metrics


def _value_at(metrics: Mapping[str, np.ndarray], key: str, update: int) -> float | None:
    """``key``'s last logged value at or before PPO update ``update`` (None if never logged)."""
    x, y = plots.complexity_series(metrics, key)
    y = y[x <= update]
    return float(y[-1]) if len(y) else None


_AT_MEASURES = ("complexity/buffer_walls", "complexity/train_walls")


def write_milestone_report(
    runs: Mapping[str, Sequence[str | os.PathLike[str]]],
    out_dir: str | os.PathLike[str],
    milestones: Sequence[int],
    pairs: Sequence[tuple[str, str]] | None = None,
    reps: int = 2000,
    seed: int = 0,
    figures: bool = True,
    tolerance: int = 0,
) -> Path:
    """Zero-shot aggregates (IQM, mean, median, optimality gap) and probability of improvement,
    each with bootstrap CIs, at the PPO updates ``milestones``, from the runs' learning curves.

    A run counts at a milestone ``m`` with its first curve point in ``[m, m + tolerance]``, so
    runs still training (and copies of them) can be reported on the points they have; every
    run without one is listed as missing, with its last curve update. A curve point is taken
    at the end of the chunk that passes a multiple of ``curve_every``, and a chunk of Robust
    PLR's or ACCEL's training steps ends wherever their updates have got to (at 1,003, say), so
    give ``tolerance`` as ``curve_every - 1`` for those; the update each run was read at is in
    ``milestones.json`` (``read_at``). The score matrix at a milestone is [runs, held-out levels]
    of the curve's solved rates (its ``curve_episodes`` per level), so these are not the final
    ``eval.json`` numbers.

    Writes ``milestones.json`` and ``milestones.md`` to ``out_dir``, and with ``figures`` the
    curves of every run so far (mean with a 95% bootstrap band) in ``plots/learning_curves.png``
    and the wall counts of the buffer and of the levels trained on against PPO updates in
    ``plots/complexity.png``. ``pairs``: ``(x, y)`` for P(x > y); default each algorithm
    against ``dr`` where there is one, else every pair. Returns the path of ``milestones.md``.
    """
    if not isinstance(runs, Mapping) or not runs:
        raise ValueError("runs is empty: pass {algorithm: [run_dir, ...]}")
    bad = [m for m in milestones if isinstance(m, bool) or not isinstance(m, int) or m < 0]
    if not milestones or bad:
        raise ValueError(f"milestones={list(milestones)} is invalid: allowed PPO updates >= 0")
    if isinstance(tolerance, bool) or not isinstance(tolerance, int) or tolerance < 0:
        raise ValueError(f"tolerance={tolerance!r} is invalid: allowed PPO updates >= 0")
    out = Path(out_dir)
    algos = [str(a) for a in runs]
    if pairs is None:
        others = [a for a in algos if a != "dr"]
        pairs = [(a, "dr") for a in others] if "dr" in algos else []
        pairs = pairs or list(itertools.combinations(algos, 2))
    level_names: list[str] | None = None
    loaded: dict[str, list[tuple[Path, Any, dict[int, dict[str, float]], Any]]] = {}
    for algo, dirs in runs.items():
        loaded[str(algo)] = []
        for path in map(Path, dirs):
            points, metrics = _curve_rows(path)
            cfg = _read_json(path / "config.json")
            run_seed = _find(cfg.get("config", cfg), "seed") if isinstance(cfg, Mapping) else None
            for row in points.values():
                if level_names is None:
                    level_names = sorted(row)
                elif sorted(row) != level_names:
                    raise ValueError(
                        f"run {path} of {algo!r} has curve levels {sorted(row)}, the others "
                        f"{level_names}: its curve evaluates another suite"
                    )
            loaded[str(algo)].append((path, run_seed, points, metrics))

    at: dict[str, Any] = {}
    lines_at: list[str] = []
    for m in milestones:
        scores, missing, seeds, measures, read_at = {}, {}, {}, {}, {}
        for algo, entries in loaded.items():
            rows, reached = [], []
            for path, run_seed, points, metrics in entries:
                u = min((u for u in points if m <= u <= m + tolerance), default=None)
                if u is not None:
                    rows.append([points[u][n] for n in level_names or []])
                    reached.append((metrics, u))
                    seeds.setdefault(algo, []).append(run_seed)
                    read_at.setdefault(algo, []).append(u)
                else:
                    last = max(points) if points else None
                    missing.setdefault(algo, []).append(
                        {"run": str(path), "seed": run_seed, "last_curve_update": last}
                    )
            if rows:
                scores[algo] = np.asarray(rows, np.float64)
                vals = {k: [_value_at(mt, k, u) for mt, u in reached] for k in _AT_MEASURES}
                measures[algo] = {
                    k: float(np.mean(v)) for k, v in vals.items() if v and None not in v
                }
        agg = aggregate_scores(scores, reps=reps, seed=seed) if scores else {}
        have = [(x, y) for x, y in pairs if x in scores and y in scores]
        poi = probability_of_improvement(scores, have, reps=reps, seed=seed) if have else {}
        at[str(m)] = {
            "runs": {a: int(len(s)) for a, s in scores.items()},
            "seeds": seeds,
            "read_at": read_at,
            "aggregate": agg,
            "probability_of_improvement": [{"x": x, "y": y, **e} for (x, y), e in poi.items()],
            "complexity": measures,
            "missing": missing,
        }
        lines_at += [f"## At {m:,} PPO updates", ""]
        if not scores:
            lines_at += ["No run has a curve point here yet.", ""]
        else:
            lines_at += _table(
                ["algorithm", "runs (seeds)", "read at", "IQM [95% CI]", "mean [95% CI]"]
                + ["buffer walls"],
                [
                    [
                        a,
                        f"{len(scores[a])} ({', '.join(map(str, seeds[a]))})",
                        ", ".join(f"{u:,}" for u in read_at[a]),
                        _est(agg[a]["iqm"]),
                        _est(agg[a]["mean"]),
                        _num(measures[a].get("complexity/buffer_walls"), 1),
                    ]
                    for a in scores
                ],
            )
            lines_at.append("")
            for (x, y), e in poi.items():
                lines_at.append(f"- P({x} > {y}) {_est(e)} ({e['ci_method']})")
            lines_at.append("")
        for algo, gone in missing.items():
            for g in gone:
                last = g["last_curve_update"]
                where = "no curve point yet" if last is None else f"last curve point {last:,}"
                lines_at.append(f"- missing: {algo} seed {g['seed']} ({where}; `{g['run']}`)")
        if missing:
            lines_at.append("")

    result = {
        "score": "solved_rate (learning-curve points)",
        "milestones": [int(m) for m in milestones],
        "levels": level_names or [],
        "pairs": [list(p) for p in pairs],
        "reps": int(reps),
        "seed": int(seed),
        "confidence": CONFIDENCE,
        "at": at,
    }
    atomic_write_text(out / "milestones.json", json.dumps(result, indent=2) + "\n")
    lines = [
        f"# Zero-shot solved rate at {', '.join(f'{m:,}' for m in milestones)} PPO updates",
        "",
        f"From the runs' learning-curve points on {len(level_names or [])} held-out levels "
        f"({', '.join(level_names or [])}); {CONFIDENCE:.0%} CIs from {reps} bootstrap "
        f"resamples (seed {seed}). Runs still training count at the points they have reached; "
        f"a run is read at its first curve point from the milestone to {tolerance} updates "
        "after it (read at: the update of each run's point). "
        f"Written {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC.",
        "",
        *lines_at,
    ]
    if figures:
        metrics = {a: [e[3] for e in es if e[3]] for a, es in loaded.items()}
        metrics = {a: ms for a, ms in metrics.items() if ms}
        if any(e[2] for es in loaded.values() for e in es):
            plots.plot_curve_comparison(
                metrics, out / "plots" / "learning_curves.png", level_names, reps, seed
            )
            lines += ["![Learning curves](plots/learning_curves.png)", ""]
        if any(k.startswith("complexity/") for ms in metrics.values() for mt in ms for k in mt):
            plots.plot_complexity_comparison(metrics, out / "plots" / "complexity.png", reps, seed)
            lines += ["![Walls and shortest paths over PPO updates](plots/complexity.png)", ""]
    return atomic_write_text(out / "milestones.md", "\n".join(lines) + "\n")
