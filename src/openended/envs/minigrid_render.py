"""Pictures of MiniGrid levels and of state coverage on them (figure 6.2, right).

Host-side numpy, like :mod:`openended.envs.maze_render`, whose agent triangle it reuses: levels
are drawn after a deployment, a handful at a time. Colours are MiniGrid's (walls grey, the goal
green, doors in their own colour: a filled square when closed, a frame when open). A coverage
picture tints every cell the agent stood on by its visit count on a log scale, leaves reachable
cells it never reached black, and hatches floor the agent cannot reach (MultiRoom's outside).
PNGs go through :func:`openended.atomic.atomic_write` (via ``evaluate.plots.save_figure``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
from matplotlib import colormaps
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LogNorm

from openended.envs.maze_render import _agent_mask
from openended.envs.minigrid import MiniGridLevel, reachable_cells
from openended.evaluate.plots import new_figure, save_figure

# MiniGrid's COLORS, in its COLOR_TO_IDX order (red, green, blue, purple, yellow, grey).
PALETTE = np.array(
    [[255, 0, 0], [0, 255, 0], [0, 0, 255], [112, 39, 195], [255, 255, 0], [100, 100, 100]],
    np.uint8,
)
WALL_RGB = PALETTE[5]
GOAL_RGB = PALETTE[1]
FLOOR_RGB = np.array([0, 0, 0], np.uint8)
GRID_RGB = np.array([40, 40, 40], np.uint8)
AGENT_RGB = np.array([255, 0, 0], np.uint8)
UNREACHABLE_RGB = np.array([60, 60, 60], np.uint8)
HEAT_CMAP = "viridis"


# One compile per grid shape; the BFS is a while_loop, slow when run op by op.
_reachable = jax.jit(reachable_cells)


def _reachable_np(level: MiniGridLevel) -> np.ndarray:
    return np.asarray(_reachable(level))


def _host(tree: Any) -> Any:
    return jax.tree.map(np.asarray, tree)


def _one_level(level: MiniGridLevel, what: str) -> MiniGridLevel:
    level = _host(level)
    if level.wall_map.ndim != 2:
        raise ValueError(f"{what} takes one level, got wall_map of shape {level.wall_map.shape}")
    return level


def _check_tile(tile: int) -> None:
    if not isinstance(tile, (int, np.integer)) or tile < 4:
        raise ValueError(f"tile must be an integer of at least 4 pixels, got {tile!r}")


def _upscale(cells: np.ndarray, tile: int) -> np.ndarray:
    return np.repeat(np.repeat(cells, tile, axis=0), tile, axis=1)


def _draw_doors(img: np.ndarray, level: MiniGridLevel, door_open: np.ndarray, tile: int) -> None:
    inset = max(1, tile // 8)
    for (r, c), color, is_open, used in zip(
        level.door_pos, level.door_color, door_open, level.door_mask, strict=True
    ):
        if not used:
            continue
        cell = img[r * tile : (r + 1) * tile, c * tile : (c + 1) * tile]
        rgb = PALETTE[int(color)]
        if is_open:  # a frame: the doorway can be walked through and seen through
            cell[:inset], cell[-inset:], cell[:, :inset], cell[:, -inset:] = rgb, rgb, rgb, rgb
        else:
            cell[:] = rgb
            cell[2 * inset : -2 * inset, 2 * inset : -2 * inset] = (rgb * 0.45).astype(np.uint8)


def render_level(
    level: MiniGridLevel,
    tile: int = 16,
    agent_pos: Any = None,
    agent_dir: Any = None,
    door_open: Any = None,
    floor: np.ndarray | None = None,
) -> np.ndarray:
    """RGB ``uint8[H tile, W tile, 3]`` of one level.

    The agent is drawn at ``agent_pos`` / ``agent_dir`` (default: its start), doors in the states
    ``door_open`` (default: the level's). ``floor`` (``uint8[H, W, 3]``) colours the floor cells
    (default black), which is how :func:`render_coverage` draws its heatmap.
    """
    _check_tile(tile)
    level = _one_level(level, "render_level")
    h, w = level.wall_map.shape
    cells = np.broadcast_to(FLOOR_RGB, (h, w, 3)).copy() if floor is None else floor.copy()
    if cells.shape != (h, w, 3):
        raise ValueError(f"floor must have shape {(h, w, 3)}, got {cells.shape}")
    cells[level.wall_map] = WALL_RGB
    cells[level.goal_pos[0], level.goal_pos[1]] = GOAL_RGB
    img = _upscale(cells.astype(np.uint8), tile)
    # Faint grid lines on the floor so distances can be counted by eye.
    edge = np.zeros((h * tile, w * tile), bool)
    edge[::tile, :] = edge[:, ::tile] = True
    img[edge & _upscale(~level.wall_map, tile)] = GRID_RGB
    _draw_doors(img, level, level.door_open if door_open is None else np.asarray(door_open), tile)
    pos = level.agent_pos if agent_pos is None else np.asarray(agent_pos)
    direction = int(level.agent_dir if agent_dir is None else np.asarray(agent_dir)) % 4
    r, c = int(pos[0]) * tile, int(pos[1]) * tile
    img[r : r + tile, c : c + tile][_agent_mask(tile, direction)] = AGENT_RGB
    return img


def _heat(counts: np.ndarray, vmax: float) -> np.ndarray:
    """Counts to RGB on a log scale; 0 maps to black."""
    norm = LogNorm(vmin=1, vmax=max(vmax, 1.0 + 1e-6), clip=True)
    rgb = (colormaps[HEAT_CMAP](norm(np.maximum(counts, 1)))[..., :3] * 255).astype(np.uint8)
    rgb[counts <= 0] = FLOOR_RGB
    return rgb


def render_coverage(
    level: MiniGridLevel, counts: Any, tile: int = 16, vmax: float | None = None
) -> np.ndarray:
    """One level with each cell tinted by how often the agent stood on it.

    ``counts`` is ``int[H, W]`` (e.g. :attr:`openended.envs.minigrid.Coverage.counts`); colours
    run on a log scale up to ``vmax`` (default the largest count). Reachable cells never visited
    stay black; floor the agent cannot reach is dark grey with a diagonal hatch.
    """
    _check_tile(tile)
    level = _one_level(level, "render_coverage")
    counts = np.asarray(counts)
    if counts.shape != level.wall_map.shape:
        raise ValueError(f"counts has shape {counts.shape}, the level {level.wall_map.shape}")
    reachable = _reachable_np(level)
    floor = _heat(counts, float(counts.max()) if vmax is None else float(vmax))
    unreachable = ~reachable & ~level.wall_map
    floor[unreachable & (counts <= 0)] = UNREACHABLE_RGB
    img = render_level(level, tile, floor=floor)
    yy, xx = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    hatch = ((yy + xx) % max(4, tile // 2) == 0) & _upscale(unreachable, tile)
    img[hatch] = FLOOR_RGB
    return img


def save_coverage_heatmaps(
    levels: Sequence[MiniGridLevel] | MiniGridLevel,
    counts: Any,
    path: str | os.PathLike,
    titles: Sequence[str] | None = None,
    ncols: int = 4,
    tile: int = 12,
) -> Path:
    """A PNG grid of coverage pictures, one per level, on one shared colour scale, atomically.

    ``levels`` is a list or a batched level, ``counts`` ``int[N, H, W]`` (one grid per level).
    Each panel's title defaults to its coverage (visited reachable cells / reachable cells).
    """
    level_list = _level_list(levels)
    counts = np.asarray(counts)
    n = len(level_list)
    if counts.ndim != 3 or counts.shape[0] != n:
        raise ValueError(f"counts must be [N, H, W] with N = {n} levels, got shape {counts.shape}")
    if titles is not None and len(titles) != n:
        raise ValueError(f"got {len(titles)} titles for {n} levels; need one each")
    if not isinstance(ncols, int) or ncols < 1:
        raise ValueError(f"ncols must be a positive integer, got {ncols!r}")
    vmax = float(max(counts.max(), 1))
    ncols = min(ncols, n)
    nrows = math.ceil(n / ncols)
    fig = new_figure(2.6 * ncols + 0.6, 2.8 * nrows)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).reshape(-1)
    for ax in axes:
        ax.axis("off")
    for i, (ax, level) in enumerate(zip(axes, level_list, strict=False)):
        ax.imshow(render_coverage(level, counts[i], tile, vmax=vmax), interpolation="nearest")
        if titles is None:
            reach = _reachable_np(level)
            title = f"coverage {100 * np.mean(counts[i][reach] > 0):.1f}%"
        else:
            title = str(titles[i])
        ax.set_title(title, fontsize=8)
    fig.colorbar(
        ScalarMappable(norm=LogNorm(vmin=1, vmax=max(vmax, 1.0 + 1e-6)), cmap=HEAT_CMAP),
        ax=list(axes),
        shrink=0.8,
        label="visits",
    )
    return save_figure(fig, path)


def _level_list(levels: Sequence[MiniGridLevel] | MiniGridLevel) -> list[MiniGridLevel]:
    if isinstance(levels, MiniGridLevel):
        levels = _host(levels)
        if levels.wall_map.ndim == 2:
            return [levels]
        return [jax.tree.map(lambda x, i=i: x[i], levels) for i in range(levels.wall_map.shape[0])]
    out = list(levels)
    if not out:
        raise ValueError("need at least one level")
    return out
