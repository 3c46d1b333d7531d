"""BipedalWalker figures: the POET difficulty composition of the buffer over training (thesis
fig. 4.13) and rose plots of level parameters (fig. 4.12)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from openended.evaluate.plots import new_figure, save_figure, x_axis

CLASSES = ("easy", "challenging", "very_challenging", "extremely_challenging")
ROSE_AXES = ("stump_high", "pit_high", "roughness", "stump_low", "pit_low")


def plot_poet_composition(metrics: Mapping[str, np.ndarray], out_png: str | os.PathLike) -> Path:
    """Stacked fractions of buffer levels per POET difficulty class against env steps."""
    keys = [f"complexity/buffer_poet_{c}" for c in CLASSES]
    missing = [k for k in keys if k not in metrics]
    if missing:
        raise ValueError(f"no buffer composition to plot: missing {missing}")
    x, xlabel = x_axis(metrics)
    ys = np.nan_to_num(np.stack([np.asarray(metrics[k], float) for k in keys]))
    fig = new_figure(7, 4)
    ax = fig.subplots()
    ax.stackplot(x, ys, labels=[c.replace("_", " ") for c in CLASSES], alpha=0.85)
    ax.set_ylim(0, 1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of buffer levels")
    ax.set_title("POET difficulty of the level buffer")
    ax.legend(fontsize=8, loc="upper left")
    return save_figure(fig, out_png)


def plot_rose(
    levels: Sequence[Mapping[str, float]],
    labels: Sequence[str],
    out_png: str | os.PathLike,
    maxima: Mapping[str, float] | None = None,
) -> Path:
    """One polar "rose" per level over the POET parameters, each axis scaled by its maximum."""
    if len(levels) != len(labels):
        raise ValueError(f"got {len(labels)} labels for {len(levels)} levels; need one each")
    if not levels:
        raise ValueError("plot_rose needs at least one level")
    maxima = maxima or {
        "stump_high": 5,
        "pit_high": 10,
        "roughness": 10,
        "stump_low": 5,
        "pit_low": 10,
    }
    angles = np.linspace(0, 2 * np.pi, len(ROSE_AXES), endpoint=False)
    fig = new_figure(3 * len(levels), 3.3)
    for i, (lv, label) in enumerate(zip(levels, labels)):
        ax = fig.add_subplot(1, len(levels), i + 1, projection="polar")
        r = np.array([lv[a] / maxima[a] for a in ROSE_AXES])
        ax.bar(angles, r, width=2 * np.pi / len(ROSE_AXES) * 0.9, alpha=0.7)
        ax.set_xticks(angles)
        ax.set_xticklabels([a.replace("_", "\n") for a in ROSE_AXES], fontsize=6)
        ax.set_ylim(0, 1)
        ax.set_yticklabels([])
        ax.set_title(label, fontsize=8)
    return save_figure(fig, out_png)
