"""Pictures of maze levels and episodes: RGB arrays, GIFs and level galleries.

Rendering is host-side numpy: it runs after training on a handful of levels, so clarity beats
speed and nothing here needs to trace. Files are written to a temporary name in the target folder
and moved into place with ``os.replace``, so a crashed or concurrent run never leaves a truncated
image where a reader (a report, a dashboard) expects a complete one.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from openended.atomic import atomic_write
from openended.envs.maze import DIR_TO_VEC, MazeLevel, MazeParams, MazeState

WALL_RGB = np.array([128, 128, 128], np.uint8)
FLOOR_RGB = np.array([24, 24, 24], np.uint8)
GOAL_RGB = np.array([0, 200, 0], np.uint8)
AGENT_RGB = np.array([220, 30, 30], np.uint8)
GRID_RGB = np.array([48, 48, 48], np.uint8)
VIEW_RGB = np.array([255, 255, 160], np.float32)
VIEW_ALPHA = 0.25


@functools.cache
def _agent_mask(tile: int, direction: int) -> np.ndarray:
    """Pixels of a triangle pointing in ``direction`` inside one tile (bool[tile, tile])."""
    # Pointing east: base on the left edge region, tip on the right; other directions rotate it.
    centres = (np.arange(tile) + 0.5) / tile
    y, x = np.meshgrid(centres, centres, indexing="ij")
    a, b, c = (0.15, 0.15), (0.85, 0.15), (0.5, 0.85)  # (y, x) vertices

    def side(p, q):
        return (x - p[1]) * (q[0] - p[0]) - (y - p[0]) * (q[1] - p[1])

    s1, s2, s3 = side(a, b), side(b, c), side(c, a)
    inside = ((s1 >= 0) & (s2 >= 0) & (s3 >= 0)) | ((s1 <= 0) & (s2 <= 0) & (s3 <= 0))
    # np.rot90 turns counter-clockwise; directions count clockwise (east, south, west, north).
    return np.rot90(inside, k=-direction).copy()


def _host(tree: Any) -> Any:
    return jax.tree.map(np.asarray, tree)


def _check_tile(tile: int) -> None:
    if tile < 4:
        raise ValueError(f"tile must be at least 4 pixels to draw the agent, got {tile}")


def _draw_grid(wall_map: np.ndarray, goal: np.ndarray, tile: int) -> np.ndarray:
    """Level without the agent, including the one-cell border of walls around the interior."""
    h, w = wall_map.shape
    cells = np.ones((h + 2, w + 2), bool)
    cells[1:-1, 1:-1] = wall_map
    img = np.where(cells[..., None], WALL_RGB, FLOOR_RGB).astype(np.uint8)
    img[goal[0] + 1, goal[1] + 1] = GOAL_RGB
    img = np.repeat(np.repeat(img, tile, axis=0), tile, axis=1)
    # Faint grid lines on floor tiles so distances can be counted by eye.
    floor = np.repeat(np.repeat(~cells, tile, axis=0), tile, axis=1)
    edge = np.zeros_like(floor)
    edge[::tile, :] = edge[:, ::tile] = True
    img[floor & edge] = GRID_RGB
    return img


def _draw_agent(img: np.ndarray, pos: np.ndarray, direction: int, tile: int) -> None:
    r, c = (int(pos[0]) + 1) * tile, (int(pos[1]) + 1) * tile
    img[r : r + tile, c : c + tile][_agent_mask(tile, int(direction) % 4)] = AGENT_RGB


def render_level(level: MazeLevel, tile: int = 16) -> np.ndarray:
    """RGB image ``uint8[(H + 2) tile, (W + 2) tile, 3]`` of one level, border walls included."""
    _check_tile(tile)
    level = _host(level)
    if level.wall_map.ndim != 2:
        raise ValueError(f"render_level takes one level, got wall_map {level.wall_map.shape}")
    img = _draw_grid(level.wall_map, level.goal_pos, tile)
    _draw_agent(img, level.agent_pos, int(level.agent_dir), tile)
    return img


def _view_cells(pos: np.ndarray, direction: int, view_size: int) -> np.ndarray:
    """Interior coordinates of the egocentric window, as ``Maze.get_obs`` samples it."""
    fwd = DIR_TO_VEC[direction]
    right = DIR_TO_VEC[(direction + 1) % 4]
    ahead = np.arange(view_size)[:, None, None]
    lateral = (np.arange(view_size) - view_size // 2)[None, :, None]
    return (pos + ahead * fwd + lateral * right).reshape(-1, 2)


def render_state(state: MazeState, params: MazeParams, tile: int = 16) -> np.ndarray:
    """Like :func:`render_level` at the state's agent pose, with the agent's view window tinted.

    The tint shows what the policy could see when it acted, which is what one needs to judge a
    partially observed decision.
    """
    _check_tile(tile)
    state = _host(state)
    level = state.level
    if level.wall_map.ndim != 2:
        raise ValueError(f"render_state takes one state, got wall_map {level.wall_map.shape}")
    img = _draw_grid(level.wall_map, level.goal_pos, tile)
    h, w = level.wall_map.shape
    direction = int(state.agent_dir) % 4
    tinted = np.zeros((h + 2, w + 2), bool)
    for r, c in _view_cells(state.agent_pos, direction, params.view_size) + 1:
        if 0 <= r < h + 2 and 0 <= c < w + 2:  # cells beyond the drawn border stay unseen
            tinted[r, c] = True
    mask = np.repeat(np.repeat(tinted, tile, axis=0), tile, axis=1)
    blend = (1 - VIEW_ALPHA) * img[mask].astype(np.float32) + VIEW_ALPHA * VIEW_RGB
    img[mask] = np.round(blend).astype(np.uint8)
    _draw_agent(img, state.agent_pos, direction, tile)
    return img


def render_episode(
    states: MazeState, params: MazeParams | None = None, tile: int = 16
) -> list[np.ndarray]:
    """One frame per entry of a time-stacked :class:`MazeState` (leading axis = time).

    With ``params`` each frame tints the view window (:func:`render_state`); without, frames are
    plain level pictures at the agent's pose. The level may be stacked along time too (as a
    ``lax.scan`` over env steps stacks it) or shared by all steps.
    """
    states = _host(states)
    n = states.agent_pos.shape[0]
    stacked_level = states.level.wall_map.ndim == 3
    frames = []
    for t in range(n):
        level = jax.tree.map(lambda x, t=t: x[t], states.level) if stacked_level else states.level
        state = MazeState(
            level=level,
            agent_pos=states.agent_pos[t],
            agent_dir=states.agent_dir[t],
            time=states.time[t],
            done=states.done[t],
        )
        if params is None:
            pose = level.replace(agent_pos=state.agent_pos, agent_dir=state.agent_dir)
            frames.append(render_level(pose, tile))
        else:
            frames.append(render_state(state, params, tile))
    return frames


def save_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: float = 8) -> None:
    """Write frames as a looping GIF, atomically.

    Pillow stores identical consecutive frames once with a longer duration, so reading the file
    back can give fewer frames than were written while playback time is unchanged.
    """
    import imageio.v3 as iio

    if len(frames) == 0:
        raise ValueError("save_gif needs at least one frame")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    shapes = {np.shape(f) for f in frames}
    if len(shapes) != 1:
        raise ValueError(f"all frames must have one shape, got {sorted(shapes)}")
    stack = np.stack([np.asarray(f) for f in frames])
    if stack.ndim != 4 or stack.shape[-1] != 3 or stack.dtype != np.uint8:
        raise ValueError(
            f"frames must be uint8 [H, W, 3] images, got {stack.dtype} {stack.shape[1:]}"
        )
    duration_ms = 1000.0 / fps
    indexed = _indexed(stack)
    if indexed is None:  # more than a GIF palette's 256 colours: Pillow quantizes each frame
        atomic_write(
            path,
            lambda tmp: iio.imwrite(tmp, stack, extension=".gif", duration=duration_ms, loop=0),
            ".gif",
        )
        return
    from PIL import Image

    index, palette = indexed
    images = [Image.fromarray(f) for f in index]
    colours = palette.ravel().tolist()
    for im in images:
        im.putpalette(colours)
    atomic_write(
        path,
        lambda tmp: images[0].save(
            tmp,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=duration_ms,
            loop=0,
        ),
        ".gif",
    )


def _indexed(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``[T, H, W, 3]`` frames as palette indices ``[T, H, W]`` and their ``[K, 3]`` palette,
    exactly, when they hold at most 256 colours (else None). Maze and lava pictures hold a
    handful: given their palette, the GIF is written without Pillow's per-frame colour
    quantization, which took 2.4 ms a frame (0.6 s for a 250-step episode on a 2-core EPYC) and
    three quarters of the GIF's time."""
    packed = (
        (stack[..., 0].astype(np.uint32) << 16)
        | (stack[..., 1].astype(np.uint32) << 8)
        | stack[..., 2].astype(np.uint32)
    )
    colours = np.unique(packed[0])
    if colours.size > 256:
        return None
    # An episode's consecutive frames differ in a few pixels: the first frame's colours and the
    # changed pixels' are all of them.
    changed = packed[1:][packed[1:] != packed[:-1]]
    colours = np.union1d(colours, changed)
    if colours.size > 256:
        return None
    lut = np.zeros(1 << 24, np.uint8)
    lut[colours] = np.arange(colours.size, dtype=np.uint8)
    palette = np.stack([colours >> 16, (colours >> 8) & 255, colours & 255], -1).astype(np.uint8)
    return lut[packed], palette


def _as_level_list(levels: MazeLevel | Sequence[MazeLevel]) -> list[MazeLevel]:
    if isinstance(levels, MazeLevel):
        levels = _host(levels)
        if levels.wall_map.ndim == 2:
            return [levels]
        return [jax.tree.map(lambda x, i=i: x[i], levels) for i in range(levels.wall_map.shape[0])]
    return list(levels)


def save_level_gallery(
    levels: MazeLevel | Sequence[MazeLevel],
    titles: Sequence[str],
    path: str | os.PathLike,
    ncols: int = 8,
    tile: int = 8,
    render: Any = None,
) -> None:
    """Write a PNG grid of rendered levels with one title each, atomically.

    ``render(level, tile)`` draws one level (default: the maze's :func:`render_level`; another
    domain passes its own, and then ``levels`` must be a list).

    ``levels`` is a list (sizes may differ) or a batched level. Uses matplotlib's Agg canvas
    directly, so it neither needs a display nor changes the pyplot backend of the caller.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    level_list = _as_level_list(levels) if render is None else list(levels)
    render = render_level if render is None else render
    if not level_list:
        raise ValueError("save_level_gallery needs at least one level")
    if len(titles) != len(level_list):
        raise ValueError(f"got {len(titles)} titles for {len(level_list)} levels; need one each")
    if ncols < 1:
        raise ValueError(f"ncols must be at least 1, got {ncols}")
    ncols = min(ncols, len(level_list))
    nrows = math.ceil(len(level_list) / ncols)
    fig = Figure(figsize=(2.0 * ncols, 2.3 * nrows), dpi=100)
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).reshape(-1)
    for ax in axes:
        ax.axis("off")
    for ax, level, title in zip(axes, level_list, titles, strict=False):
        ax.imshow(render(level, tile), interpolation="nearest")
        ax.set_title(str(title), fontsize=8)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"), ".png")
