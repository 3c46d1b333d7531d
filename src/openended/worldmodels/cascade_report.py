"""Report of an ``openended cascade`` run: the per-deployment curves of thesis fig. 6.2 (state
coverage, rewarding episodes, zero-shot success) and the training signals behind them, from
``metrics.jsonl`` alone, plus links to each deployment's coverage heatmaps.

Written by the run when it finishes (``CascadeJob.after_eval``) and by ``openended report RUN``
for a run still under way, so a half-done benchmark can be looked at.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from openended.atomic import atomic_write_text
from openended.runs import MetricsLog, read_json

__all__ = ["write_cascade_report", "is_cascade_run"]

# (metrics key, panel title); a panel is drawn only if some deployment logged the key
PANELS: tuple[tuple[tuple[str, ...], str], ...] = (
    (("coverage", "coverage_per_explorer"), "state coverage (held-out levels)"),
    (("rewarding_episodes",), "rewarding episodes found"),
    (("zero_shot_success",), "zero-shot success"),
    (("model_loss", "recon", "kl", "ensemble_loss"), "world-model losses"),
    (("infogain", "popdiv"), "explorer objective terms"),
    (("zero_shot_return", "task_return_imagined"), "task return (real / imagined)"),
    # the walker: four tasks from one data set
    (
        ("zero_shot_stand", "zero_shot_walk", "zero_shot_run", "zero_shot_flip", "zero_shot_score"),
        "zero-shot score (return / 1000)",
    ),
    (("data_stand", "data_walk", "data_run", "data_flip"), "task return in the data (/ 1000)"),
)
TABLE = (
    ("policy", "policy"),
    ("transitions", "transitions"),
    ("coverage", "coverage"),
    ("coverage_per_explorer", "per explorer"),
    ("rewarding_episodes", "rewarding eps"),
    ("rewarding_total", "rewarding total"),
    ("zero_shot_success", "zero-shot success"),
    ("model_loss", "model loss"),
    ("infogain", "InfoGain"),
    ("popdiv", "PopDiv"),
    ("zero_shot_score", "zero-shot score"),
    ("data_walk", "walk in data"),
)


def is_cascade_run(run_dir: str | os.PathLike[str]) -> bool:
    """Whether ``run_dir/config.json`` is an ``openended cascade`` run's."""
    path = Path(run_dir) / "config.json"
    if not path.exists():
        return False
    saved = read_json(path)
    if saved.get("command") is not None:
        return saved["command"] == "cascade"
    cfg = saved.get("config", {})  # a run made before config.json named its command
    return "deployments" in cfg and "explorer_steps" in cfg


def _cell(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool) or isinstance(v, (int, str)):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "nan"
        return f"{v:.3f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"
    return str(v)


def plot_deployments(rows: list[dict[str, Any]], out_png: Path) -> Path:
    """One panel per signal, the deployment on the x axis (0 is the random deployment)."""
    from openended.evaluate.plots import metric_columns, new_figure, save_figure

    cols_of = metric_columns(rows)
    panels = [(keys, title) for keys, title in PANELS if any(k in cols_of for k in keys)]
    cols = 3
    nrows = max(1, math.ceil(len(panels) / cols))
    fig = new_figure(4.0 * cols, 2.8 * nrows)
    axes = fig.subplots(nrows, cols, squeeze=False).ravel()
    x = cols_of["deployment"]
    for ax, (keys, title) in zip(axes, panels):
        for key in keys:
            if key in cols_of:
                ax.plot(x, cols_of[key], marker="o", lw=1.4, label=key)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("deployment")
        ax.set_xticks(x)
        ax.legend(fontsize=7)
    for ax in axes[len(panels) :]:
        ax.set_axis_off()
    return save_figure(fig, out_png)


def write_cascade_report(run_dir: str | os.PathLike[str]) -> Path:
    """Write ``RUN/plots/deployments.png`` and ``RUN/report.md``; returns the report's path."""
    run = Path(run_dir)
    saved = read_json(run / "config.json")
    cfg = saved["config"]
    rows = [r for r in MetricsLog(run).read() if "deployment" in r]
    if not rows:
        raise ValueError(f"{run}/metrics.jsonl has no finished deployment to report")
    plot = plot_deployments(rows, run / "plots" / "deployments.png")
    table = [(k, name) for k, name in TABLE if any(k in r for r in rows)]
    done = (run / "eval.json").exists()
    title = f"# {cfg['method']} on {cfg['env']}, seed {saved.get('seed', cfg.get('seed'))}"
    lines = [
        title,
        "",
        f"{len(rows)} of {cfg['deployments']} deployments of {cfg['deployment_size']:,} "
        f"transitions {'(finished)' if done else '(under way)'}; population "
        f"{cfg.get('population')}, lam {cfg.get('lam')}, {cfg['model_steps']:,} model and "
        f"{cfg['explorer_steps']:,} explorer updates per deployment. Deployment 0 is random. "
        "Coverage, rewarding episodes and the data's task returns are those of the policies "
        "that collected the deployment; the losses and objective terms are of the training "
        "that followed it.",
        "",
        f"![per-deployment curves]({plot.relative_to(run).as_posix()})",
        "",
        "| deployment | " + " | ".join(name for _, name in table) + " |",
        "|---|" + "---|" * len(table),
    ]
    for r in rows:
        lines.append(
            f"| {r['deployment']} | " + " | ".join(_cell(r.get(k)) for k, _ in table) + " |"
        )
    seconds = [r.get("phase_seconds", {}) for r in rows]
    phases = sorted({k for s in seconds for k in s})
    if phases:
        total = {k: sum(s.get(k, 0.0) for s in seconds) for k in phases}
        lines += [
            "",
            "Wall time per phase, all deployments: "
            + ", ".join(f"{k} {v:.0f} s" for k, v in total.items())
            + ".",
        ]
    pics = [
        (r["deployment"], p)
        for r in rows
        if (p := run / "deployments" / str(r["deployment"]) / "coverage.png").exists()
    ]
    if pics:
        lines += ["", "## Coverage of each explorer on held-out level 0 (fig. 6.2 right)", ""]
        for d, p in pics:
            lines += [f"Deployment {d}:", "", f"![deployment {d}]({p.relative_to(run).as_posix()})"]
            lines.append("")
    return atomic_write_text(run / "report.md", "\n".join(lines).rstrip() + "\n")
