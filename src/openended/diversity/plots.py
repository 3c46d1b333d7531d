"""Pictures for the diversity part: point-maze trajectories, training curves, ridge trees."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from openended.atomic import atomic_write  # noqa: E402


def _save(fig, path: Path) -> Path:
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"))
    plt.close(fig)
    return Path(path)


def plot_maze_trajectories(env, positions: np.ndarray, path: Path, title: str = "") -> Path:
    """Each agent's trajectory [M, T+1, 2] in the maze, with walls, start and goal."""
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    for x1, y1, x2, y2 in np.asarray(env.walls):
        ax.plot([x1, x2], [y1, y2], color="black", lw=3)
    goal = np.asarray(env.goal)
    ax.add_patch(plt.Circle(goal, env.goal_radius, color="tab:green", alpha=0.4))
    ax.plot(*np.asarray(env.start), "ks", ms=7)
    for i, traj in enumerate(np.asarray(positions)):
        ax.plot(traj[:, 0], traj[:, 1], lw=1.5, label=f"agent {i}")
        ax.plot(*traj[-1], "o", color=ax.lines[-1].get_color())
    ax.set(xlim=(-1, 1), ylim=(-1, 1), aspect="equal", title=title)
    ax.legend(fontsize=7, loc="lower left")
    return _save(fig, path)


def plot_es_curves(rows: list[dict[str, Any]], path: Path) -> Path:
    it = np.array([r["iteration"] for r in rows])
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    axes[0].plot(it, [r["reward_max"] for r in rows], label="best agent")
    axes[0].plot(it, [r["reward_mean"] for r in rows], label="mean")
    axes[0].set(xlabel="iteration", ylabel="return (-distance to goal)")
    axes[0].legend()
    axes[1].plot(it, [r["diversity"] for r in rows])
    axes[1].set(xlabel="iteration", ylabel="population diversity det K")
    axes[2].plot(it, [r["lambda"] for r in rows])
    axes[2].set(xlabel="iteration", ylabel="lambda (mean over the chunk)")
    fig.tight_layout()
    return _save(fig, path)


def plot_ridge_tree(rides: list[Any], path: Path, title: str = "") -> Path:
    """The tree of ridges: one node per ride at its branching depth (top: rides from the MIS),
    children under the ride they branched from, leaves spread left to right in depth-first
    order; colour is the loss at the ride's end, a black ring marks a minimum."""
    children: dict[int | None, list[Any]] = {}
    for r in rides:
        children.setdefault(r.parent, []).append(r)
    xs: dict[int, float] = {}
    counter = [0]

    def place(r) -> float:
        kids = children.get(r.ride_id, [])
        if not kids:
            xs[r.ride_id] = counter[0]
            counter[0] += 1
        else:
            xs[r.ride_id] = float(np.mean([place(k) for k in kids]))
        return xs[r.ride_id]

    for r in children.get(None, []):
        place(r)
    fig, ax = plt.subplots(figsize=(max(6, min(16, 0.12 * counter[0] + 4)), 4))
    for r in rides:
        if r.parent is not None and r.parent in xs:
            ax.plot(
                [xs[r.parent], xs[r.ride_id]],
                [len(r.fingerprint) - 1, len(r.fingerprint)],
                color="grey",
                lw=0.5,
                zorder=1,
            )
    sc = ax.scatter(
        [xs[r.ride_id] for r in rides],
        [len(r.fingerprint) for r in rides],
        c=[r.end_loss for r in rides],
        cmap="viridis_r",
        s=22,
        edgecolors=["black" if r.is_minimum else "none" for r in rides],
        zorder=2,
    )
    fig.colorbar(sc, ax=ax, label="loss at ride end")
    depths = sorted({len(r.fingerprint) for r in rides}) or [1]
    ax.set_yticks(range(depths[0], depths[-1] + 1))
    ax.invert_yaxis()
    ax.set(xlabel="rides (depth-first order)", ylabel="branching depth", xticks=[])
    ax.set_title(title or "tree of ridges (black ring: minimum)")
    return _save(fig, path)


def plot_surface_rides(loss_fn, rides: list[Any], path: Path, extent: float = 6.0) -> Path:
    import jax
    import jax.numpy as jnp

    g = np.linspace(-extent, extent, 200)
    xx, yy = np.meshgrid(g, g)
    pts = jnp.asarray(np.stack([xx.ravel(), yy.ravel()], 1), jnp.float32)
    zz = np.asarray(jax.vmap(loss_fn)(pts)).reshape(xx.shape)
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.contourf(xx, yy, np.clip(zz, None, np.percentile(zz, 60)), levels=30, cmap="Greys_r")
    for r in rides:
        if r.path is not None and len(r.path):
            ax.plot(r.path[:, 0], r.path[:, 1], "s-", ms=2, lw=1)
        ax.plot(*r.theta_end[:2], "o", ms=6, mfc="none", color="red" if r.is_minimum else "blue")
    ax.set(aspect="equal", title="Ridge Rider rides (red ring: minimum)")
    return _save(fig, path)
