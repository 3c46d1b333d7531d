"""The README's figure, ``docs/readme_figure.png``: the agent the project ships (and the demo
plays beside its own run) solving a held-out maze, and the learning curves of the maze
comparison at 500 PPO updates (``benchmarks/results/maze_equal_updates/``).

Left: one solved episode of the shipped DR agent (``openended.ued.pretrained.DEMO_AGENT``) on
SixteenRooms, drawn as the path it walked (the first episode key, counting from 0, whose
episode reaches the goal; the agent solves this level in 60% of its evaluation episodes).
Right: the zero-shot solved rate, averaged over the held-out suite, against PPO updates: the
mean over 3 seeds per algorithm, with the seeds' range shaded.

    .venv/bin/python scripts/make_readme_figure.py [OUT.png]
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from openended.envs.maze_render import render_level  # noqa: E402
from openended.evaluate.plots import curve_points, read_metrics  # noqa: E402
from openended.ued import pretrained  # noqa: E402
from openended.ued.zeroshot import record_episode  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "maze_equal_updates"
ALGOS = ("dr", "plr", "robust-plr", "accel", "accel-dr")
LEVEL = "SixteenRooms"
TILE = 16


def solved_episode(max_tries: int = 50):
    """The first episode key whose episode of the shipped agent on LEVEL is solved."""
    cfg, trainer, params = pretrained.load(pretrained.DEMO_AGENT)
    entry = trainer.domain.heldout.levels[LEVEL]
    for k in range(max_tries):
        key = jax.random.PRNGKey(k)
        level = entry.sample(key)
        states, info = record_episode(
            trainer.net, params, level, entry.max_steps, key, trainer.domain.heldout
        )
        if info["solved"]:
            return level, jax.device_get(states), info, k
    raise RuntimeError(f"no solved episode on {LEVEL} in {max_tries} keys")


def path_picture(level, states) -> np.ndarray:
    """The level with the agent at its start (the triangle) and the cells it walked tinted."""
    img = render_level(level, TILE).astype(np.float32)
    for r, c in {tuple(int(x) for x in p) for p in np.asarray(states.agent_pos)}:
        # rendered with a one-cell border, so cell (r, c) is at tile (r + 1, c + 1)
        cell = img[(r + 1) * TILE : (r + 2) * TILE, (c + 1) * TILE : (c + 2) * TILE]
        cell[:] = 0.55 * cell + 0.45 * np.array([70, 130, 230])
    return np.round(img).astype(np.uint8)


def curves() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for algo in ALGOS:
        runs = sorted(RESULTS.glob(f"{algo}-s[0-9]-u500"))
        per_seed = []
        for run in runs:
            updates, levels = curve_points(read_metrics(run))
            per_seed.append(levels["mean"])
        n = min(len(s) for s in per_seed)
        out[algo] = (updates[:n], np.stack([s[:n] for s in per_seed]))
    return out


def main(out: Path) -> Path:
    level, states, info, k = solved_episode()
    fig, (ax_maze, ax_curve) = plt.subplots(
        1, 2, figsize=(9.6, 4.0), dpi=100, gridspec_kw={"width_ratios": [1, 1.45]}
    )
    ax_maze.imshow(path_picture(level, states), interpolation="nearest")
    ax_maze.set_axis_off()
    steps = int(info["length"])
    ax_maze.set_title(
        f"Shipped DR agent (500 PPO updates) on the held-out\n{LEVEL}: from the triangle to the"
        f" goal in {steps} steps",
        fontsize=9,
    )
    for algo, (updates, seeds) in curves().items():
        mean = seeds.mean(0)
        (line,) = ax_curve.plot(updates, mean, label=algo, lw=1.8)
        ax_curve.fill_between(
            updates, seeds.min(0), seeds.max(0), color=line.get_color(), alpha=0.15
        )
    ax_curve.set_xlabel("PPO updates")
    ax_curve.set_ylabel("zero-shot solved rate (suite mean)")
    ax_curve.set_title(
        "Maze comparison at equal updates: mean of 3 seeds (range shaded)", fontsize=9
    )
    ax_curve.grid(alpha=0.3)
    ax_curve.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    print(f"{out} ({out.stat().st_size / 1024:.0f} kB; episode key {k}, {steps} steps)")
    return out


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "readme_figure.png")
