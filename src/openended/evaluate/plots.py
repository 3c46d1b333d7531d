"""Plots of training logs and evaluation results, written as PNGs.

Figures are built on ``matplotlib.figure.Figure`` with an explicit Agg canvas rather
than through ``pyplot``: that leaves the process-wide backend and pyplot's figure
registry alone (others may be plotting in the same process) and needs no display.
Every PNG is written to a temporary file in the destination directory and moved into
place with ``os.replace``, so a reader never sees a half-written image.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from openended.atomic import atomic_write
from openended.evaluate.stats import METRICS, binomial_ci, summarize_run_eval

__all__ = [
    "DPI",
    "X_KEY",
    "read_metrics",
    "x_axis",
    "smooth",
    "plot_training_curves",
    "plot_complexity",
    "plot_zero_shot",
    "plot_aggregate",
]

DPI = 100
# Matplotlib's layout engine for every figure the package draws. "constrained" keeps titles,
# labels and legends apart; the test suite sets "none", which draws the same pixels' worth of
# figure without the engine's repeated text layout (a third of a figure's drawing time).
LAYOUT = "constrained"
X_KEY = "env_steps"

METRIC_LABELS = {
    "iqm": "IQM",
    "mean": "Mean",
    "median": "Median",
    "optimality_gap": "Optimality gap",
}


# --------------------------------------------------------------------------- I/O


def read_metrics(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read ``metrics.jsonl`` (or a run directory holding it) into column arrays.

    Every key seen on any line becomes a float array with one entry per logged line, NaN
    where the line lacks the key or holds a non-numeric value, so columns stay aligned
    with the x axis ``metrics["env_steps"]`` (see :func:`x_axis`). A truncated last line,
    as left by a run killed mid-write, is skipped; a malformed line elsewhere is an
    error.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "metrics.jsonl"
    lines = path.read_text(encoding="utf-8").splitlines()
    last = max((i for i, line in enumerate(lines) if line.strip()), default=-1)
    rows: list[dict[str, Any]] = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            if i == last:
                break
            raise ValueError(f"{path}:{i + 1}: malformed JSON line ({err})") from None
        if not isinstance(row, dict):
            raise ValueError(f"{path}:{i + 1}: expected a JSON object, got {row!r}")
        rows.append(row)
    return metric_columns(rows)


def metric_columns(rows: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """Metrics lines as column arrays: a float array per key seen on any line, NaN where a
    line lacks the key or holds a non-numeric value; all-NaN columns are dropped."""
    keys: list[str] = []
    for row in rows:
        keys.extend(k for k in row if k not in keys)
    out: dict[str, np.ndarray] = {}
    for key in keys:
        col = np.full(len(rows), np.nan)
        for j, row in enumerate(rows):
            value = row.get(key)
            # bool is an int subclass but a flag, not a measurement.
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                col[j] = float(value)
        if np.isfinite(col).any():
            out[key] = col
    return out


def x_axis(metrics: Mapping[str, np.ndarray]) -> tuple[np.ndarray, str]:
    """The x axis for training plots: env steps, else updates, else the line index."""
    for key, label in ((X_KEY, "environment steps"), ("update", "update")):
        if key in metrics and np.isfinite(metrics[key]).any():
            return np.asarray(metrics[key], dtype=np.float64), label
    lengths = {len(v) for v in metrics.values()}
    if not lengths:
        raise ValueError("metrics are empty: nothing to plot")
    return np.arange(max(lengths), dtype=np.float64), "log line"


def smooth(y: np.ndarray, weight: float) -> np.ndarray:
    """Bias-corrected exponential moving average that skips NaNs (TensorBoard style).

    ``weight`` in [0, 1): 0 returns ``y`` unchanged. Missing values stay missing rather
    than dragging the average towards zero.
    """
    if not 0.0 <= weight < 1.0:
        raise ValueError(f"smoothing weight must be in [0, 1), got {weight!r}")
    y = np.asarray(y, dtype=np.float64)
    if weight == 0.0:
        return y.copy()
    out = np.full_like(y, np.nan)
    acc, norm = 0.0, 0.0
    for i, v in enumerate(y):
        if math.isfinite(v):
            acc = weight * acc + (1 - weight) * v
            norm = weight * norm + (1 - weight)
            out[i] = acc / norm
    return out


def new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout=LAYOUT)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, out_png: str | os.PathLike[str]) -> Path:
    # No bbox_inches="tight": the pixel size must stay figsize * DPI.
    return atomic_write(out_png, lambda tmp: fig.savefig(tmp, format="png", dpi=DPI), ".png")


def _colors(n: int) -> list[Any]:
    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _plot_series(
    ax: Any, x: np.ndarray, y: np.ndarray, label: str, color: Any, smoothing: float
) -> bool:
    mask = np.isfinite(x) & np.isfinite(y)
    if not mask.any():
        return False
    if smoothing > 0:
        ax.plot(x[mask], y[mask], color=color, alpha=0.25, linewidth=1)
        ax.plot(x[mask], smooth(y[mask], smoothing), color=color, label=label, linewidth=1.6)
    else:
        ax.plot(x[mask], y[mask], color=color, label=label, linewidth=1.4)
    return True


def _no_data(ax: Any, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what} logged", ha="center", va="center", transform=ax.transAxes)
    ax.set_xticks([])
    ax.set_yticks([])


# --------------------------------------------------------------------------- training


def plot_training_curves(
    metrics: Mapping[str, np.ndarray],
    out_png: str | os.PathLike[str],
    smoothing: float = 0.0,
) -> Path:
    """Return, solved rate, losses and entropy against environment steps (2 x 2 grid).

    Args:
      metrics: columns from :func:`read_metrics`.
      out_png: destination PNG (1000 x 700 pixels).
      smoothing: EMA weight in [0, 1); when > 0 the raw curve is drawn faintly behind.
    """
    x, xlabel = x_axis(metrics)
    losses = [k for k in metrics if k.startswith("loss/") and k != "loss/entropy"]
    panels: list[tuple[str, list[str], str]] = [
        ("Training return", ["train/return"], "return"),
        ("Training solved rate", ["train/solved_rate"], "solved rate"),
        ("Losses", losses, "loss"),
        ("Policy entropy", ["loss/entropy"], "entropy"),
    ]
    fig = new_figure(10, 7)
    axes = fig.subplots(2, 2, sharex=True).ravel()
    for ax, (title, keys, ylabel) in zip(axes, panels, strict=True):
        ax.set_title(title)
        drawn = False
        for key, color in zip(keys, _colors(len(keys)), strict=True):
            if key in metrics:
                label = key.split("/", 1)[-1]
                drawn |= _plot_series(ax, x, metrics[key], label, color, smoothing)
        if not drawn:
            _no_data(ax, ylabel)
            continue
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if len(keys) > 1:
            ax.legend(fontsize=8)
    if "train/solved_rate" in metrics:
        axes[1].set_ylim(-0.02, 1.02)
    for ax in axes[2:]:
        ax.set_xlabel(xlabel)
    return save_figure(fig, out_png)


def plot_complexity(
    metrics: Mapping[str, np.ndarray],
    out_png: str | os.PathLike[str],
    smoothing: float = 0.0,
) -> Path:
    """Level complexity of training and buffer levels against environment steps.

    One panel per measure found as ``complexity/train_<measure>`` or
    ``complexity/buffer_<measure>`` (walls and shortest path first), with the training
    and buffer curves overlaid. Raises ``ValueError`` when no complexity is logged.
    Output is 5 inches wide per panel and 4 inches tall.
    """
    x, xlabel = x_axis(metrics)
    measures: list[str] = []
    for key in metrics:
        for source in ("train_", "buffer_"):
            prefix = f"complexity/{source}"
            if key.startswith(prefix) and key[len(prefix) :] not in measures:
                measures.append(key[len(prefix) :])
    if not measures:
        raise ValueError(
            "no complexity/train_* or complexity/buffer_* metrics to plot; "
            f"keys present: {sorted(metrics)}"
        )
    preferred = [m for m in ("walls", "shortest_path") if m in measures]
    measures = preferred + [m for m in measures if m not in preferred]
    fig = new_figure(5 * len(measures), 4)
    axes = np.atleast_1d(fig.subplots(1, len(measures), sharex=True))
    train_color, buffer_color = _colors(2)
    for ax, measure in zip(axes, measures, strict=True):
        ax.set_title(measure.replace("_", " ").capitalize())
        drawn = False
        for source, color in (("train", train_color), ("buffer", buffer_color)):
            key = f"complexity/{source}_{measure}"
            if key in metrics:
                label = f"{source} levels"
                drawn |= _plot_series(ax, x, metrics[key], label, color, smoothing)
        if drawn:
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
        ax.set_xlabel(xlabel)
    return save_figure(fig, out_png)


# --------------------------------------------------------------------------- evaluation


def _is_run_levels(data: Mapping[str, Any]) -> bool:
    return bool(data) and all(isinstance(v, Mapping) and "solved_rate" in v for v in data.values())


def _as_estimates(
    eval_levels: Mapping[str, Any], aggregate: Mapping[str, Any] | None
) -> tuple[dict[str, dict[str, tuple[float, float, float]]], dict[str, Any], str]:
    """Normalise both accepted inputs to ``{series: {level: (point, lo, hi)}}``."""
    if _is_run_levels(eval_levels):
        per_level: dict[str, tuple[float, float, float]] = {}
        for name, stats in eval_levels.items():
            rate = float(stats["solved_rate"])
            episodes = stats.get("episodes")
            if isinstance(episodes, int) and episodes > 0 and 0.0 <= rate <= 1.0:
                lo, hi = binomial_ci(rate, episodes)
            else:
                lo = hi = rate
            per_level[str(name)] = (rate, lo, hi)
        agg = dict(aggregate) if aggregate is not None else summarize_run_eval(eval_levels)
        note = "error bars: 95% Wilson interval over episodes"
        return {"run": per_level}, {"run": agg}, note
    series: dict[str, dict[str, tuple[float, float, float]]] = {}
    for algo, levels in eval_levels.items():
        if not isinstance(levels, Mapping) or not levels:
            raise ValueError(f"zero-shot entry {algo!r} must map level -> {{point, ci}}")
        series[str(algo)] = {}
        for level, est in levels.items():
            try:
                point = float(est["point"])
                lo, hi = (float(v) for v in est["ci"])
            except (KeyError, TypeError, ValueError):
                raise ValueError(
                    f"zero-shot entry {algo!r}/{level!r} must be {{'point': p, 'ci': [lo, hi]}}, "
                    f"got {est!r}"
                ) from None
            series[str(algo)][str(level)] = (point, lo, hi)
    agg: dict[str, Any] = {}
    if aggregate is not None:
        agg = {str(k): v for k, v in aggregate.items()}
    method = next((e.get("ci_method") for lv in eval_levels.values() for e in lv.values()), None)
    note = f"error bars: 95% CI, {method}" if method else "error bars: 95% CI"
    return series, agg, note


def _bars(ax: Any, groups: list[str], series: dict[str, list[tuple[float, float, float]]]) -> None:
    n = max(len(series), 1)
    width = 0.8 / n
    centres = np.arange(len(groups), dtype=np.float64)
    for i, ((name, vals), color) in enumerate(zip(series.items(), _colors(n), strict=False)):
        pts = np.array([v[0] for v in vals])
        lo = np.array([v[1] for v in vals])
        hi = np.array([v[2] for v in vals])
        # Clip so a CI that (numerically) misses its point never yields negative bars.
        err = np.stack([np.maximum(pts - lo, 0), np.maximum(hi - pts, 0)])
        ax.bar(
            centres + (i - (n - 1) / 2) * width,
            pts,
            width,
            yerr=err,
            capsize=3,
            color=color,
            label=name,
            error_kw={"linewidth": 1},
        )
    ax.set_xticks(centres)
    ax.set_xticklabels(groups, rotation=45, ha="right", fontsize=8)


def plot_zero_shot(
    eval_levels: Mapping[str, Any],
    out_png: str | os.PathLike[str],
    aggregate: Mapping[str, Any] | None = None,
) -> Path:
    """Per-level solved rate bars with 95% error bars, plus an aggregate panel.

    Accepts either

    * one run's ``eval.json["levels"]`` (``{level: {"solved_rate", "episodes", ...}}``):
      error bars are Wilson intervals over episodes, and the aggregate panel shows
      ``aggregate`` (the ``eval.json["aggregate"]`` block) or, if omitted,
      :func:`~openended.evaluate.stats.summarize_run_eval` of the levels; or
    * per-algorithm estimates ``{algo: {level: {"point", "ci"}}}`` as returned by
      :func:`~openended.evaluate.stats.per_task_ci`, with ``aggregate`` from
      :func:`~openended.evaluate.stats.aggregate_scores`. Without it the aggregate panel
      is left with a note, since per-level means alone cannot give aggregate CIs.

    Output is ``max(8, 2 + 0.45 * levels * algos)`` + 4 inches wide, 4.5 inches tall.
    """
    if not isinstance(eval_levels, Mapping) or not eval_levels:
        raise ValueError(f"eval_levels is empty or not a mapping: {eval_levels!r}")
    series, agg, note = _as_estimates(eval_levels, aggregate)
    levels: list[str] = []
    for per_level in series.values():
        levels.extend(k for k in per_level if k not in levels)
    level_vals = {
        name: [per_level.get(lv, (math.nan,) * 3) for lv in levels]
        for name, per_level in series.items()
    }
    left = max(8.0, 2 + 0.45 * len(levels) * len(series))
    fig = new_figure(left + 4, 4.5)
    grid = fig.add_gridspec(1, 2, width_ratios=[left, 4])
    ax_levels = fig.add_subplot(grid[0, 0])
    ax_agg = fig.add_subplot(grid[0, 1], sharey=ax_levels)
    _bars(ax_levels, levels, level_vals)
    ax_levels.set_ylabel("solved rate")
    ax_levels.set_ylim(0, 1.05)
    ax_levels.set_title(f"Zero-shot solved rate per level ({note})", fontsize=9)
    ax_levels.grid(axis="y", alpha=0.3)
    if len(series) > 1:
        ax_levels.legend(fontsize=8)
    agg_metrics = [m for m in ("iqm", "mean", "median") if any(m in a for a in agg.values())]
    if agg_metrics:
        agg_vals = {
            name: [
                (
                    float(agg[name][m]["point"]),
                    float(agg[name][m]["ci"][0]),
                    float(agg[name][m]["ci"][1]),
                )
                if name in agg and m in agg[name]
                else (math.nan,) * 3
                for m in agg_metrics
            ]
            for name in series
        }
        _bars(ax_agg, [METRIC_LABELS[m] for m in agg_metrics], agg_vals)
        ax_agg.set_title("Aggregate over levels (95% CI)", fontsize=9)
        ax_agg.grid(axis="y", alpha=0.3)
    else:
        _no_data(ax_agg, "aggregate")
    return save_figure(fig, out_png)


def plot_aggregate(
    agg: Mapping[str, Any],
    out_png: str | os.PathLike[str],
    metrics: Sequence[str] = ("iqm", "mean", "optimality_gap"),
    score_label: str = "solved rate",
) -> Path:
    """rliable-style interval estimates: one panel per metric, one row per algorithm, on the
    axis of ``score_label`` (the per-level score aggregated).

    Each algorithm's 95% CI is a horizontal bar with its point estimate as a black
    tick. ``agg`` is :func:`~openended.evaluate.stats.aggregate_scores` output, or one
    run's ``eval.json["aggregate"]`` block (shown as a single row "run"). Output is
    3.2 inches wide per metric and ``1.2 + 0.45 * algorithms`` inches tall.
    """
    if not isinstance(agg, Mapping) or not agg:
        raise ValueError(f"agg is empty or not a mapping: {agg!r}")
    if any(m in agg and isinstance(agg[m], Mapping) and "point" in agg[m] for m in METRICS):
        agg = {"run": agg}
    unknown = [m for m in metrics if m not in METRIC_LABELS]
    if unknown or not metrics:
        raise ValueError(f"unknown metrics {unknown}; choose from {list(METRIC_LABELS)}")
    algos = list(agg)
    for algo in algos:
        missing = [m for m in metrics if m not in agg[algo]]
        if missing:
            raise ValueError(f"aggregate for {algo!r} lacks metrics {missing}")
    fig = new_figure(3.2 * len(metrics), 1.2 + 0.45 * len(algos))
    axes = np.atleast_1d(fig.subplots(1, len(metrics), sharey=True))
    ys = np.arange(len(algos))[::-1]
    for ax, metric in zip(axes, metrics, strict=True):
        for y, algo, color in zip(ys, algos, _colors(len(algos)), strict=True):
            est = agg[algo][metric]
            lo, hi = (float(v) for v in est["ci"])
            point = float(est["point"])
            # Zero-width CIs (single run, single task) would vanish; give them a sliver.
            ax.barh(y, max(hi - lo, 1e-3), left=lo, height=0.6, color=color, alpha=0.75)
            ax.vlines(point, y - 0.3, y + 0.3, color="black", linewidth=1.5)
        ax.set_title(METRIC_LABELS[metric])
        ax.set_yticks(ys)
        ax.set_yticklabels(algos)
        ax.grid(axis="x", alpha=0.3)
        ax.spines[["top", "right", "left"]].set_visible(False)
    fig.supxlabel(f"{score_label} (optimality gap: lower is better)", fontsize=9)
    return save_figure(fig, out_png)


# --------------------------------------------------------------------------- learning curves


def curve_points(metrics: Mapping[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The learning-curve points of a run: PPO updates and the solved rate per level at each
    (the ``curve/*`` columns written every ``curve_every`` updates; ``mean`` included)."""
    if "curve/update" not in metrics:
        return np.zeros(0), {}
    rows = np.isfinite(metrics["curve/update"])
    updates = metrics["curve/update"][rows]
    levels = {
        k.removeprefix("curve/"): v[rows]
        for k, v in metrics.items()
        if k.startswith("curve/") and k != "curve/update"
    }
    return updates, levels


def plot_learning_curves(metrics: Mapping[str, np.ndarray], out_png: str | os.PathLike) -> Path:
    """Zero-shot solved rate per eval-suite level (thin) and their mean (thick) against PPO
    updates, for one run."""
    updates, levels = curve_points(metrics)
    fig = new_figure(9, 5)
    ax = fig.subplots()
    if not len(updates):
        _no_data(ax, "learning curve")
        return save_figure(fig, out_png)
    names = [n for n in levels if n != "mean"]
    for name, color in zip(names, _colors(len(names)), strict=True):
        ax.plot(updates, levels[name], color=color, linewidth=1.1, alpha=0.8, label=name)
    ax.plot(updates, levels["mean"], color="black", linewidth=2.4, label="mean")
    ax.set_xlabel("PPO updates")
    ax.set_ylabel("zero-shot solved rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper left")
    return save_figure(fig, out_png)


def curve_bands(
    runs: Sequence[tuple[np.ndarray, np.ndarray]],
    reps: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean over runs and a percentile-bootstrap CI over runs, at the updates every run
    reached (each run's curve linearly interpolated onto the first run's points)."""
    end = min(u[-1] for u, _ in runs)
    grid = np.asarray(runs[0][0], np.float64)
    grid = grid[grid <= end]
    ys = np.stack([np.interp(grid, u, y) for u, y in runs])
    mean = ys.mean(0)
    if len(runs) == 1:
        return grid, mean, mean, mean
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(runs), (reps, len(runs)))
    boot = ys[idx].mean(1)
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(boot, [alpha, 1 - alpha], axis=0)
    return grid, mean, lo, hi


def plot_curve_comparison(
    groups: Mapping[str, Sequence[Mapping[str, np.ndarray]]],
    out_png: str | os.PathLike,
    levels: Sequence[str] | None = None,
    reps: int = 2000,
    seed: int = 0,
) -> Path:
    """Learning curves of several algorithms (several seeds each): the mean over seeds of the
    suite-mean solved rate with a 95% bootstrap band, then one small panel per level."""
    curves = {algo: [curve_points(m) for m in ms] for algo, ms in groups.items()}
    curves = {a: [c for c in cs if len(c[0])] for a, cs in curves.items()}
    names = list(levels or [])
    if not names:
        for cs in curves.values():
            for _, lv in cs:
                names += [n for n in lv if n != "mean" and n not in names]
    panels = ["mean", *names]
    cols = min(4, len(panels))
    nrows = -(-len(panels) // cols)
    fig = new_figure(3.6 * cols, 2.8 * nrows)
    axes = np.atleast_1d(fig.subplots(nrows, cols, sharex=True, sharey=True)).ravel()
    for ax, panel in zip(axes, panels, strict=False):
        ax.set_title("suite mean" if panel == "mean" else panel, fontsize=9)
        for (algo, cs), color in zip(curves.items(), _colors(len(curves)), strict=True):
            runs = [(u, lv[panel]) for u, lv in cs if panel in lv]
            if not runs:
                continue
            x, mean, lo, hi = curve_bands(runs, reps, seed)
            ax.plot(x, mean, color=color, label=f"{algo} ({len(runs)})", linewidth=1.6)
            ax.fill_between(x, lo, hi, color=color, alpha=0.2, linewidth=0)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    for ax in axes[len(panels) :]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7)
    for ax in axes[(nrows - 1) * cols :]:
        ax.set_xlabel("PPO updates")
    axes[0].set_ylabel("zero-shot solved rate")
    return save_figure(fig, out_png)


COMPLEXITY_PANELS = (
    ("complexity/train_shortest_path", "shortest path, levels trained on"),
    ("complexity/train_walls", "walls, levels trained on"),
    ("complexity/buffer_shortest_path", "shortest path, buffer"),
    ("complexity/buffer_walls", "walls, buffer"),
)


def complexity_series(metrics: Mapping[str, np.ndarray], key: str) -> tuple[np.ndarray, np.ndarray]:
    """One run's ``key`` against PPO updates, on the rows that logged it. A buffer measure of a
    run whose buffer never held a level (DR) is empty rather than a line of zeros."""
    if key not in metrics or "grad_updates" not in metrics:
        return np.zeros(0), np.zeros(0)
    rows = np.isfinite(metrics[key]) & np.isfinite(metrics["grad_updates"])
    if key.startswith("complexity/buffer_") and "buffer/size" in metrics:
        rows &= np.nan_to_num(metrics["buffer/size"]) > 0
    return metrics["grad_updates"][rows], metrics[key][rows]


def plot_complexity_comparison(
    groups: Mapping[str, Sequence[Mapping[str, np.ndarray]]],
    out_png: str | os.PathLike,
    reps: int = 2000,
    seed: int = 0,
) -> Path:
    """Emergent complexity of several algorithms against PPO updates: shortest path and wall
    count of the levels trained on and of the buffer, mean over seeds with a 95% bootstrap band."""
    fig = new_figure(4.2 * len(COMPLEXITY_PANELS), 3.4)
    axes = np.atleast_1d(fig.subplots(1, len(COMPLEXITY_PANELS), sharex=True))
    for ax, (key, title) in zip(axes, COMPLEXITY_PANELS, strict=True):
        ax.set_title(title, fontsize=9)
        for (algo, ms), color in zip(groups.items(), _colors(len(groups)), strict=True):
            runs = [c for c in (complexity_series(m, key) for m in ms) if len(c[0]) > 1]
            if not runs:
                continue
            x, mean, lo, hi = curve_bands(runs, reps, seed)
            ax.plot(x, mean, color=color, label=f"{algo} ({len(runs)})", linewidth=1.6)
            ax.fill_between(x, lo, hi, color=color, alpha=0.2, linewidth=0)
        ax.set_xlabel("PPO updates")
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=7)
    return save_figure(fig, out_png)
