"""Tests of maze rendering: images, episode frames, GIFs and galleries."""

from __future__ import annotations

import imageio.v3 as iio
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.envs import maze_render as mr
from openended.envs import maze_suite as ms
from openended.envs.maze import (
    ACTION_FORWARD,
    ACTION_LEFT,
    ACTION_RIGHT,
    DIR_TO_VEC,
    Maze,
    MazeLevel,
    MazeParams,
    parse_level,
)

TILE = 16

SMALL = parse_level(
    """
.....
.#...
.#.G.
.>...
"""
)


def _tile(img: np.ndarray, r: int, c: int, tile: int = TILE) -> np.ndarray:
    """Pixels of interior cell (r, c); the drawn border adds one tile on each side."""
    return img[(r + 1) * tile : (r + 2) * tile, (c + 1) * tile : (c + 2) * tile]


def _with_dir(level: MazeLevel, d: int) -> MazeLevel:
    return level.replace(agent_dir=np.array(d, np.int32))


def test_render_level_shape_colours_and_border() -> None:
    img = mr.render_level(SMALL, tile=TILE)
    assert img.dtype == np.uint8 and img.shape == (6 * TILE, 7 * TILE, 3)
    # Border ring and interior walls are grey; floor is dark; goal tile is green at its centre.
    np.testing.assert_array_equal(img[TILE // 2, TILE // 2], mr.WALL_RGB)
    np.testing.assert_array_equal(img[-1, -1], mr.WALL_RGB)
    np.testing.assert_array_equal(_tile(img, 1, 1)[TILE // 2, TILE // 2], mr.WALL_RGB)
    np.testing.assert_array_equal(_tile(img, 0, 4)[TILE // 2, TILE // 2], mr.FLOOR_RGB)
    goal = _tile(img, 2, 3)
    np.testing.assert_array_equal(goal[TILE // 2, TILE // 2], mr.GOAL_RGB)
    assert (goal == mr.GOAL_RGB).all(axis=-1).mean() > 0.8
    # The agent is red and only on its own tile.
    red = (img == mr.AGENT_RGB).all(axis=-1)
    assert red.any() and red.sum() == (_tile(img, 3, 1) == mr.AGENT_RGB).all(axis=-1).sum()


def test_render_level_any_size_and_jax_input() -> None:
    level = ms.SUITE["LargeCorridor"].sample(jax.random.key(0))  # JAX arrays, 19x19
    img = mr.render_level(level, tile=4)
    assert img.shape == (21 * 4, 21 * 4, 3)
    gr, gc = (int(x) for x in level.goal_pos)
    np.testing.assert_array_equal(_tile(img, gr, gc, 4)[2, 2], mr.GOAL_RGB)
    with pytest.raises(ValueError, match="one level"):
        mr.render_level(jax.tree.map(lambda x: jnp.stack([x, x]), level))


@pytest.mark.parametrize("d", range(4))
def test_agent_triangle_points_in_its_direction(d: int) -> None:
    img = mr.render_level(_with_dir(SMALL, d), tile=TILE)
    red = (_tile(img, 3, 1) == mr.AGENT_RGB).all(axis=-1)
    fwd = DIR_TO_VEC[d].astype(float)
    side = DIR_TO_VEC[(d + 1) % 4].astype(float)
    centre = np.array([TILE / 2, TILE / 2])

    def at(offset: np.ndarray) -> bool:
        r, c = (centre + offset * TILE).astype(int)
        return bool(red[r, c])

    assert at(0.3 * fwd), "tip ahead of the centre"
    assert at(-0.3 * fwd + 0.3 * side) and at(-0.3 * fwd - 0.3 * side), "wide base behind"
    assert not at(0.3 * fwd + 0.3 * side) and not at(0.3 * fwd - 0.3 * side), "narrow tip"


def test_agent_tiles_differ_by_direction() -> None:
    tiles = [_tile(mr.render_level(_with_dir(SMALL, d)), 3, 1) for d in range(4)]
    for i in range(4):
        for j in range(i + 1, 4):
            assert not np.array_equal(tiles[i], tiles[j]), (i, j)


def test_render_state_tints_exactly_the_view() -> None:
    env, params = Maze(), MazeParams(max_steps=20, view_size=3)
    level = jax.tree.map(jnp.asarray, SMALL)
    _, state = env.reset_to_level(jax.random.key(0), level, params)
    _, state, _, _, _ = env.step(jax.random.key(0), state, ACTION_LEFT, params)  # face north
    plain = mr.render_level(
        jax.tree.map(np.asarray, level).replace(agent_dir=np.array(3, np.int32))
    )
    img = mr.render_state(state, params)
    assert img.shape == plain.shape
    # Facing north from (3, 1) with a 3x3 view: rows 1..3, columns 0..2 of the interior.
    view = {(r, c) for r in (1, 2, 3) for c in (0, 1, 2)}
    for r in range(-1, 5):
        for c in range(-1, 6):
            a, b = _tile(img, r, c), _tile(plain, r, c)
            if (r, c) in view and (r, c) != (3, 1):
                assert (a.astype(int) > b.astype(int)).all(), (r, c)
            elif (r, c) not in view:
                np.testing.assert_array_equal(a, b, err_msg=str((r, c)))
    # The agent is drawn untinted on top.
    red = (_tile(img, 3, 1) == mr.AGENT_RGB).all(axis=-1)
    np.testing.assert_array_equal(red, (_tile(plain, 3, 1) == mr.AGENT_RGB).all(axis=-1))


def _rollout() -> tuple[object, MazeParams]:
    """Initial state plus six steps, stacked along time: every frame differs from the last."""
    env, params = Maze(), MazeParams(max_steps=50, view_size=5)
    level = jax.tree.map(jnp.asarray, SMALL)
    actions = jnp.array(
        [ACTION_RIGHT, ACTION_LEFT, ACTION_FORWARD, ACTION_FORWARD, ACTION_LEFT, ACTION_RIGHT]
    )

    @jax.jit
    def run(level):
        _, s0 = env.reset_to_level(jax.random.key(0), level, params)

        def step(s, a):
            _, s, _, _, _ = env.step(jax.random.key(0), s, a, params)
            return s, s

        _, states = jax.lax.scan(step, s0, actions)
        return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), s0, states)

    return run(level), params


def test_render_episode_frames_follow_the_agent() -> None:
    states, params = _rollout()
    frames = mr.render_episode(states, params)
    assert len(frames) == 7
    assert all(f.shape == (6 * TILE, 7 * TILE, 3) and f.dtype == np.uint8 for f in frames)
    for a, b in zip(frames, frames[1:], strict=False):
        assert not np.array_equal(a, b)
    # After right, left, forward, forward the agent stands two cells east, facing east.
    pos = np.asarray(states.agent_pos[4])
    np.testing.assert_array_equal(pos, [3, 3])
    assert (_tile(frames[4], 3, 3) == mr.AGENT_RGB).all(axis=-1).any()
    assert not (_tile(frames[4], 3, 1) == mr.AGENT_RGB).all(axis=-1).any()
    # Without params, frames are plain level pictures at the agent's pose.
    plain = mr.render_episode(states)
    pose = SMALL.replace(agent_pos=pos, agent_dir=np.asarray(states.agent_dir[4]))
    np.testing.assert_array_equal(plain[4], mr.render_level(pose))


def test_save_gif_round_trip(tmp_path) -> None:
    states, params = _rollout()
    frames = mr.render_episode(states, params)
    path = tmp_path / "episode.gif"
    path.write_bytes(b"stale")  # replaced, not appended to
    mr.save_gif(frames, path, fps=5)
    back = iio.imread(path, index=None)
    assert back.shape[0] == len(frames)
    assert back.shape[1:3] == frames[0].shape[:2]
    np.testing.assert_array_equal(back[2][..., :3], frames[2])  # palette keeps these colours
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode.gif"]
    # More colours than a GIF palette holds (CarRacing's pictures): Pillow quantizes instead.
    noise = np.random.default_rng(0).integers(0, 256, (3, 24, 24, 3), dtype=np.uint8)
    assert mr._indexed(noise) is None and mr._indexed(np.stack(frames)) is not None
    mr.save_gif(list(noise), tmp_path / "noise.gif")
    assert iio.imread(tmp_path / "noise.gif", index=None).shape[:3] == (3, 24, 24)
    (tmp_path / "noise.gif").unlink()
    with pytest.raises(ValueError, match="one shape"):
        mr.save_gif([frames[0], frames[0][:-1]], tmp_path / "bad.gif")
    with pytest.raises(ValueError, match="at least one"):
        mr.save_gif([], tmp_path / "bad.gif")
    assert not (tmp_path / "bad.gif").exists()


def test_save_level_gallery(tmp_path) -> None:
    levels = [ms.fixed_level(name) for name in ms.FIXED_LAYOUTS]
    levels.append(jax.tree.map(np.asarray, ms.SUITE["SimpleCrossing"].sample(jax.random.key(0))))
    titles = [*ms.FIXED_LAYOUTS, "SimpleCrossing"]
    path = tmp_path / "sub" / "gallery.png"
    mr.save_level_gallery(levels, titles, path, ncols=4)
    img = iio.imread(path)
    # Three rows of four panels come out wider than tall; the panels show wall grey and goal green.
    assert img.ndim == 3 and img.shape[0] > 0 and img.shape[1] > img.shape[0]
    pixels = img[..., :3].reshape(-1, 3)
    assert (pixels == mr.WALL_RGB).all(axis=1).any()
    assert (pixels == mr.GOAL_RGB).all(axis=1).any()
    assert sorted(p.name for p in path.parent.iterdir()) == ["gallery.png"]
    with pytest.raises(ValueError, match="8 titles for 9 levels"):
        mr.save_level_gallery(levels, titles[:-1], tmp_path / "x.png")
