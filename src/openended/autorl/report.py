"""Report of a tuning run: population curves, hyperparameter schedules and the categories
chosen over time (as thesis fig. 3.4), from ``metrics.jsonl`` alone."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from openended.atomic import atomic_write, atomic_write_text
from openended.evaluate import plots
from openended.runs import MetricsLog, read_json

DPI = 110


def _figure(w: float, h: float, n: int = 1) -> tuple[Figure, list[Any]]:
    fig = Figure(figsize=(w, h * n), dpi=DPI, layout=plots.LAYOUT)
    FigureCanvasAgg(fig)
    axes = [fig.add_subplot(n, 1, i + 1) for i in range(n)]
    return fig, axes


def _save(fig: Figure, path: Path) -> None:
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=DPI), ".png")


def load_history(run_dir: Path) -> list[dict[str, Any]]:
    return MetricsLog(run_dir).read()


def write_tune_report(run_dir: str | Path) -> Path:
    run_dir = Path(run_dir)
    saved = read_json(run_dir / "config.json")
    cfg, seed = saved["config"], saved["seed"]
    rows = load_history(run_dir)
    if not rows:
        raise ValueError(f"{run_dir}/metrics.jsonl has no rounds to report")
    plots = run_dir / "plots"
    scores = np.array([r["scores"] for r in rows], np.float64)  # [R, B]
    rounds = np.arange(1, len(rows) + 1)
    b = scores.shape[1]
    colors = colormaps["tab10"](np.arange(b) % 10)
    names = list(rows[0]["hparams"])
    cats = [n for n in names if isinstance(rows[0]["hparams"][n][0], str)]
    conts = [n for n in names if n not in cats]

    fig, (ax,) = _figure(7, 3.2)
    for i in range(b):
        ax.plot(rounds, scores[:, i], color=colors[i], lw=1, alpha=0.8, label=f"agent {i}")
    ax.plot(rounds, np.nanmax(scores, 1), color="k", lw=2, label="best")
    for r, row in enumerate(rows):
        for i, e in enumerate(row["explored"]):
            if e:
                ax.axvline(r + 1.5, color=colors[i], lw=0.4, alpha=0.3)
    ax.set(xlabel="ready step", ylabel="score", title=f"{cfg['method']}: population")
    ax.legend(fontsize=7, ncol=min(b + 1, 5))
    _save(fig, plots / "population.png")

    if conts:
        fig, axes = _figure(7, 2.4, len(conts))
        for ax, n in zip(axes, conts):
            v = np.array([r["hparams"][n] for r in rows], np.float64)
            for i in range(b):
                ax.step(rounds, v[:, i], where="post", color=colors[i], lw=1)
            if np.all(v > 0) and v.max() / v.min() > 20:
                ax.set_yscale("log")
            ax.set(ylabel=n)
        axes[0].set_title("hyperparameter schedules (one line per agent)")
        axes[-1].set_xlabel("ready step")
        _save(fig, plots / "schedules.png")

    cat_summary = {}
    if cats:
        fig, axes = _figure(7, 2.4, len(cats))
        for ax, n in zip(axes, cats):
            choices = sorted({c for r in rows for c in r["hparams"][n]})
            counts = np.array([[r["hparams"][n].count(c) for c in choices] for r in rows]).T
            ax.imshow(
                counts,
                aspect="auto",
                cmap="Blues",
                origin="lower",
                extent=(0.5, len(rows) + 0.5, -0.5, len(choices) - 0.5),
            )
            ax.set_yticks(range(len(choices)), choices)
            ax.set(ylabel=n)
            half = len(rows) // 2
            cat_summary[n] = {
                c: (int(counts[j, :half].sum()), int(counts[j, half:].sum()))
                for j, c in enumerate(choices)
            }
        axes[0].set_title("agents per category over time (darker = more)")
        axes[-1].set_xlabel("ready step")
        _save(fig, plots / "categories.png")

    final = scores[-1]
    best = int(np.nanargmax(np.where(np.isfinite(final), final, -np.inf)))
    lines = [
        f"# Tuning run: {cfg['method']} on {cfg['trainer']} / {cfg['env']}",
        "",
        f"Population {cfg['population']}, {len(rows)} of {cfg['rounds']} ready steps, "
        f"t_ready = {cfg['t_ready']} iterations, seed {seed}.",
        "",
        f"**Best agent at the end: {best}, score {final[best]:.3f}** "
        f"(population mean {np.nanmean(final):.3f}).",
        "",
        "| agent | final score | " + " | ".join(names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for i in range(b):
        vals = []
        for n in names:
            v = rows[-1]["hparams"][n][i]
            vals.append(v if isinstance(v, str) else f"{v:.4g}")
        lines.append(f"| {i} | {final[i]:.3f} | " + " | ".join(vals) + " |")
    n_exp = sum(sum(r["explored"]) for r in rows)
    lines += ["", f"Explore steps: {n_exp} agent replacements over {len(rows)} ready steps.", ""]
    lines += ["![population](plots/population.png)", ""]
    if conts:
        lines += ["![schedules](plots/schedules.png)", ""]
    if cats:
        lines += [
            "![categories](plots/categories.png)",
            "",
            "Agent-intervals per category (first half / second half of training):",
            "",
        ]
        for n, summ in cat_summary.items():
            lines.append(f"- {n}: " + ", ".join(f"{c} {a}/{z}" for c, (a, z) in summ.items()))
        lines.append("")
    path = run_dir / "report.md"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
