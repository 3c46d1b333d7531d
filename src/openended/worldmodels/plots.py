"""Pictures for the world-model experiments (written atomically, fixed pixel size)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps

from openended.evaluate.plots import new_figure, save_figure


def plot_grid(out_png: str | os.PathLike, grids: Mapping[str, Mapping[str, Any]]) -> Path:
    """Side-by-side heatmaps of mean return over mass x damping scales, one per method.

    Each value holds ``mass_scales``, ``damping_scales`` and ``returns`` [mass, damping]. All
    panels share one colour scale so the methods compare at a glance.
    """
    names = list(grids)
    vals = [np.asarray(grids[n]["returns"], float) for n in names]
    lo = min(float(v.min()) for v in vals)
    hi = max(float(v.max()) for v in vals)
    fig = new_figure(4.2 * len(names) + 0.8, 3.8)
    axes = fig.subplots(1, len(names), squeeze=False)[0]
    im = None
    for ax, name, v in zip(axes, names, vals, strict=True):
        g = grids[name]
        im = ax.imshow(v, origin="lower", cmap="viridis", vmin=lo, vmax=hi, aspect="auto")
        ax.set_xticks(range(len(g["damping_scales"])), [f"{d:g}" for d in g["damping_scales"]])
        ax.set_yticks(range(len(g["mass_scales"])), [f"{m:g}" for m in g["mass_scales"]])
        ax.set_xlabel("damping scale")
        ax.set_ylabel("mass scale")
        ax.set_title(f"{name}: mean {v.mean():.0f}")
        for i in range(v.shape[0]):
            for j in range(v.shape[1]):
                ax.text(j, i, f"{v[i, j]:.0f}", ha="center", va="center", fontsize=6, color="w")
    fig.colorbar(im, ax=list(axes), label="return")
    return save_figure(fig, out_png)


def plot_change(out_png: str | os.PathLike, runs: Mapping[str, Mapping[str, Any]]) -> Path:
    """Figure 6.8: cumulative return and rolling per-step reward when dynamics change mid-way."""
    fig = new_figure(10, 3.6)
    ax_c, ax_r = fig.subplots(1, 2)
    cmap = colormaps["tab10"]
    change_at = None
    for i, (name, r) in enumerate(runs.items()):
        mean = np.asarray(r["mean_reward"], float)
        sem = np.asarray(r["sem_reward"], float)
        t = np.arange(len(mean))
        cum = np.cumsum(mean)
        ax_c.plot(t, cum, color=cmap(i), label=name)
        w = max(1, len(mean) // 40)
        roll = np.convolve(mean, np.ones(w) / w, mode="same")
        roll_sem = np.convolve(sem, np.ones(w) / w, mode="same")
        ax_r.plot(t, roll, color=cmap(i), label=name)
        ax_r.fill_between(t, roll - roll_sem, roll + roll_sem, color=cmap(i), alpha=0.25)
        change_at = r.get("change_at", change_at)
    for ax in (ax_c, ax_r):
        if change_at is not None:
            ax.axvline(change_at, color="k", ls="--", lw=0.8)
        ax.set_xlabel("step")
    ax_c.set_ylabel("cumulative return")
    ax_r.set_ylabel("rolling mean reward (+- SEM)")
    ax_c.legend(fontsize=8)
    return save_figure(fig, out_png)


def plot_context(
    out_png: str | os.PathLike,
    contexts: np.ndarray,
    labels: Sequence[str] | None = None,
    change_at: int | None = None,
) -> Path:
    """The estimated context z over an episode, one line per state dimension."""
    z = np.asarray(contexts, float)
    fig = new_figure(6, 3.4)
    ax = fig.subplots()
    for d in range(z.shape[1]):
        ax.plot(z[:, d], label=labels[d] if labels else f"z[{d}]")
    if change_at is not None:
        ax.axvline(change_at, color="k", ls="--", lw=0.8)
    ax.set_xlabel("step")
    ax.set_ylabel("estimated context z")
    ax.legend(fontsize=8)
    return save_figure(fig, out_png)


def plot_lambdas(
    out_png: str | os.PathLike, lambdas: Sequence[float], probs: np.ndarray, grid: Sequence[float]
) -> Path:
    """RP1: the lambda chosen each round (dots) and the exponential-weights distribution."""
    probs = np.asarray(probs, float)
    fig = new_figure(8, 3.4)
    ax_l, ax_p = fig.subplots(1, 2)
    ax_l.plot(range(1, len(lambdas) + 1), lambdas, "o-", ms=4)
    ax_l.set_xlabel("round")
    ax_l.set_ylabel("lambda chosen")
    for i, lam in enumerate(grid):
        ax_p.plot(range(1, len(probs) + 1), probs[:, i], label=f"lambda={lam:g}")
    ax_p.set_xlabel("round")
    ax_p.set_ylabel("sampling probability")
    ax_p.legend(fontsize=7)
    return save_figure(fig, out_png)


def plot_lambda_shares(
    out_png: str | os.PathLike, shares: Mapping[str, np.ndarray], grid: Sequence[float]
) -> Path:
    """RP1: one stacked bar per run, the share of its rounds that chose each lambda (see
    :func:`openended.worldmodels.rp1.lambda_shares`)."""
    runs = list(shares)
    mat = np.asarray([shares[r] for r in runs], float)
    fig = new_figure(6.5, 0.9 + 0.32 * len(runs))
    ax = fig.subplots()
    colors = colormaps["viridis"](np.linspace(0, 1, len(grid)))
    left = np.zeros(len(runs))
    for i, lam in enumerate(grid):
        ax.barh(runs, mat[:, i], left=left, color=colors[i], label=f"lambda={lam:g}")
        left += mat[:, i]
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of rounds")
    ax.invert_yaxis()
    ax.legend(fontsize=7, ncol=len(grid), loc="lower center", bbox_to_anchor=(0.5, 1.0))
    return save_figure(fig, out_png)


def plot_lambda_improvement(
    out_png: str | os.PathLike, stats: Mapping[float, Mapping[str, float]], title: str = ""
) -> Path:
    """Thesis figure 6.1: mean one-step improvement of the evaluation return after each lambda
    (bars, +- SEM) with the one-sample t-statistic of those improvements written on each bar.

    ``stats[lam]`` holds ``mean``, ``sem``, ``t`` and ``n`` (see
    :func:`openended.worldmodels.rp1.lambda_improvement`).
    """
    lams = sorted(stats)
    mean = np.array([stats[x]["mean"] for x in lams], float)
    sem = np.array([stats[x]["sem"] for x in lams], float)
    fig = new_figure(5.5, 3.6)
    ax = fig.subplots()
    pos = np.arange(len(lams))
    ax.bar(pos, mean, yerr=np.nan_to_num(sem), color="tab:blue", alpha=0.8, capsize=3)
    ax.axhline(0, color="k", lw=0.8)
    for i, x in enumerate(lams):
        s = stats[x]
        ax.annotate(
            f"t={s['t']:.2f}\nn={int(s['n'])}",
            (i, mean[i] if np.isfinite(mean[i]) else 0.0),
            ha="center",
            va="bottom",
            fontsize=7,
        )
    ax.set_xticks(pos, [f"{x:g}" for x in lams])
    ax.set_xlabel("lambda chosen")
    ax.set_ylabel("mean one-step change of return")
    if title:
        ax.set_title(title, fontsize=9)
    return save_figure(fig, out_png)
