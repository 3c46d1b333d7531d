"""A recipe run's ``report.md`` and ``plots/rounds.png``, from ``metrics.jsonl`` alone (so a run
under way can be reported on): per round the zero-shot return on the real test grid, the
model's error on held-out dynamics, the curriculum's distribution of trained contexts, and the
PBT / PB2 schedules of the learning rate and MOPO's lambda."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from openended.atomic import atomic_write_text
from openended.evaluate.plots import new_figure, save_figure
from openended.runs import MetricsLog, read_json


def plot_rounds(rows: list[dict], z_range: tuple[float, float], out_png: Path) -> Path:
    fig = new_figure(12, 8)
    rounds = [r["iteration"] for r in rows]
    ax = fig.add_subplot(2, 2, 1)
    ax.plot(rounds, [r["zero_shot/mean_return"] for r in rows], marker="o")
    ax.set(xlabel="round", ylabel="mean return", title="zero-shot on the real test grid")
    ax = fig.add_subplot(2, 2, 2)
    ax.plot(
        rounds,
        [r["model/heldout_dynamics_rmse"] for r in rows],
        marker="o",
        label="held-out dynamics",
    )
    ax.plot(
        rounds,
        [r["model/holdout_rmse"] for r in rows],
        marker="s",
        label="training dynamics (holdout split)",
    )
    ax.set(xlabel="round", ylabel="one-step RMSE", title="world model error")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(2, 2, 3)
    hist = np.asarray([r["curriculum/z_hist"] for r in rows], float)
    hist = hist / np.maximum(hist.sum(1, keepdims=True), 1)
    ax.imshow(
        hist.T,
        origin="lower",
        aspect="auto",
        cmap="viridis",
        extent=(rounds[0] - 0.5, rounds[-1] + 0.5, *z_range),
    )
    ax.set(
        xlabel="round",
        ylabel="z (every coordinate)",
        title="contexts trained on (fraction per round)",
    )
    ax = fig.add_subplot(2, 2, 4)
    lr = np.concatenate([np.asarray(r["tune/lr"]) for r in rows])
    pen = np.concatenate([np.asarray(r["tune/penalty"]) for r in rows])
    x = np.arange(len(lr))
    for b in range(lr.shape[1]):
        ax.plot(x, lr[:, b], color=f"C{b}", label=f"agent {b} lr")
    ax.set(xlabel="interval", ylabel="learning rate", yscale="log", title="tuned schedules")
    twin = ax.twinx()
    for b in range(pen.shape[1]):
        twin.plot(x, pen[:, b], color=f"C{b}", linestyle="--")
    twin.set_ylabel("MOPO lambda (dashed)")
    return save_figure(fig, out_png)


def is_recipe_run(run_dir: str | Path) -> bool:
    """Whether ``run_dir/config.json`` is an ``openended recipe`` run's."""
    path = Path(run_dir) / "config.json"
    return path.exists() and read_json(path).get("command") == "recipe"


def write_recipe_report(run_dir: str | Path) -> Path:
    run_dir = Path(run_dir)
    saved = read_json(run_dir / "config.json")
    cfg = saved["config"]
    rows = MetricsLog(run_dir).read()
    done = (run_dir / "eval.json").exists()
    lines = [
        f"# Recipe run: {run_dir.name}",
        "",
        # runs saved before --task existed ran on the Pendulum
        f"task {cfg.get('task', 'pendulum')}, collect {cfg['collect']}, worlds {cfg['worlds']}, "
        f"curriculum {cfg['curriculum']}, "
        f"tune {cfg['tune']} (population {cfg['population']}), preset {cfg['preset']}, "
        f"seed {saved['seed']}. {len(rows)} of {cfg['rounds']} rounds "
        f"({'finished' if done else 'under way'}).",
        "",
        "The tuning objective, and the choice of the agent tested zero-shot on the real test "
        "grid, is the imagined return under a fixed validation set of "
        f"{cfg['tuning']['val_contexts']} contexts (no real steps).",
        "",
    ]
    if cfg["worlds"] != "per-episode":
        how = {
            "augwm": "AugWM draws a z per SAC transition, uniform over the training range",
            "none": "MOPO has no context",
        }[cfg["worlds"]]
        lines += [
            f"With --worlds {cfg['worlds']} imagined episodes run at z = 1 (the context plot "
            f"shows only that); {how}.",
            "",
        ]
    lines += [
        "| round | real steps | zero-shot mean return | model RMSE, held-out dynamics | "
        "validation score | imagined return | replay | lr (best) | lambda (best) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        b = r["best_agent"]
        lines.append(
            f"| {r['iteration']} | {r['real_steps']} | {r['zero_shot/mean_return']:.1f} | "
            f"{r['model/heldout_dynamics_rmse']:.4f} | {r['score']:.2f} | "
            f"{r['imagine/return']:.2f} | {r['curriculum/replay']:.2f} | "
            f"{r['tune/lr'][-1][b]:.2e} | {r['tune/penalty'][-1][b]:.2f} |"
        )
    if rows:
        plot_rounds(rows, (cfg["z_low"], cfg["z_high"]), run_dir / "plots" / "rounds.png")
        lines += ["", "![per-round curves](plots/rounds.png)"]
    out = run_dir / "report.md"
    atomic_write_text(out, "\n".join(lines) + "\n")
    return out
