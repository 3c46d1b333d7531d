"""gymnasium's CarRacing on a given track: the level of a UED curriculum or an F1 circuit.

:class:`TrackCarRacing` subclasses ``gymnasium.envs.box2d.car_racing.CarRacing`` and replaces
only its track generation: with a level set (:mod:`openended.envs.carracing_tracks`) the road is
laid along the level's centre line; without one it is gymnasium's own random track ("the
original CarRacing tracks" of the zero-shot evaluation). Everything else is gymnasium's: the
Box2D car, 96x96x3 pixel observations, the 3-D continuous action (steer, gas, brake), the dense
reward (+1000/N per new tile of N, -0.1 per frame, -100 for leaving the playfield) and the end
of the episode when the lap is complete (95% of the tiles and back at the start). Two things a
level adds, as dcd's ``CarRacingBezier`` does: its playfield bound (the F1 tracks are larger
than gymnasium's 2000/6 units, so leaving gymnasium's bound is not the end there) and its
episode length in frames (1000 for generated tracks, the F1 benchmark's own per circuit),
after which the episode is truncated. ``info["lap_fraction"]`` is the fraction of the tiles
visited so far. The agent's camera is gymnasium's for every track (zoom 2.7, as in dcd; a
level's ``full_zoom`` is dcd's bird's-eye zoom, kept as data); gymnasium zooms the camera in
over each episode's first second, which dcd switches off (``animate_zoom=False``) and this env
keeps, so the first ~6 agent steps of an episode see a wider view than dcd's.

Rendering: :func:`render_track` draws a track from above (road, kerbs, start), optionally with
the tiles coloured (e.g. by what an agent reached); :func:`save_track_gallery` writes a PNG grid
of tracks in the style of the maze gallery and :func:`episode_frames` collects frames for
:func:`openended.envs.maze_render.save_gif`.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from openended.envs import carracing_tracks as T

KERB_MIN_TILES = 4  # gymnasium's BORDER_MIN_COUNT: a kerb needs this many tiles of one turn
KERB_TURN = T.TRACK_TURN_RATE * 0.2  # gymnasium's per-tile turn that counts as a hard turn
BORDER = 8 / T.SCALE  # kerb width


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def track_geometry(xy: np.ndarray) -> dict[str, np.ndarray]:
    """Per-tile geometry of a closed, evenly spaced centre line ``xy [N, 2]``: the car-frame
    angle ``beta`` (the car faces along increasing index; gymnasium's ``Car`` takes this
    angle), the road quads ``[N, 4, 2]`` (tile i joins point i-1 to point i), and which tiles
    get a kerb and on which side (gymnasium's rule: a run of ``KERB_MIN_TILES`` tiles all
    turning one way by more than ``KERB_TURN``, and the tiles just before it)."""
    nxt = np.roll(xy, -1, axis=0)
    heading = np.arctan2(nxt[:, 1] - xy[:, 1], nxt[:, 0] - xy[:, 0])
    beta = heading - np.pi / 2
    normal = np.stack([np.cos(beta), np.sin(beta)], 1)
    left, right = xy - T.TRACK_WIDTH * normal, xy + T.TRACK_WIDTH * normal
    prev = lambda a: np.roll(a, 1, axis=0)  # noqa: E731
    quads = np.stack([left, right, prev(right), prev(left)], axis=1)
    turn = _wrap(beta - np.roll(beta, 1))
    n = len(xy)
    hard = np.zeros(n, bool)
    for i in range(n):
        window = turn[(i - np.arange(KERB_MIN_TILES)) % n]
        hard[i] = np.all(np.abs(window) > KERB_TURN) and abs(np.sign(window).sum()) == len(window)
    kerb = hard.copy()
    for k in range(1, KERB_MIN_TILES):
        kerb |= np.roll(hard, -k)
    # The kerb sits on the outside of the turn: +normal when turning left (positive turn).
    side = -np.sign(turn)
    side[side == 0] = 1
    w0, w1 = T.TRACK_WIDTH, T.TRACK_WIDTH + BORDER
    s = side[:, None]
    kerbs = np.stack(
        [
            xy + s * w0 * normal,
            xy + s * w1 * normal,
            prev(xy + s * w1 * normal),
            prev(xy + s * w0 * normal),
        ],
        axis=1,
    )
    return {"beta": beta, "quads": quads, "kerb": kerb, "kerbs": kerbs}


_CLASS: dict[str, type] = {}


def _env_class() -> type:
    if "cls" in _CLASS:
        return _CLASS["cls"]
    try:
        from gymnasium.envs.box2d import car_racing as cr
    except ImportError as e:  # Box2D missing
        raise ImportError(
            "CarRacing needs Box2D: pip install 'gymnasium[box2d]' (or openended[ued])"
        ) from e

    class TrackCarRacing(cr.CarRacing):
        """gymnasium's CarRacing whose road follows ``track`` (None: gymnasium's own)."""

        def __init__(self, track: T.Track | None = None, render_mode: str | None = None):
            super().__init__(render_mode=render_mode)
            self.level = None if track is None else track.validate()
            self.frames = 0
            self.skip_render = False
            """While True, steps return no observation (None): gymnasium renders the 96x96
            view every frame, ~98% of a step's cost, and an action-repeat wrapper that looks
            only at the last frame of a repeat need not pay for the others."""

        def _render(self, mode: str):
            if self.skip_render and mode == "state_pixels":
                return None
            return super()._render(mode)

        def set_level(self, track: T.Track | None) -> None:
            """Takes effect at the next reset (which rebuilds the road)."""
            self.level = None if track is None else track.validate()

        @property
        def max_episode_steps(self) -> int:
            return T.STOCK_MAX_EPISODE_STEPS if self.level is None else self.level.max_episode_steps

        @property
        def playfield(self) -> float:
            return cr.PLAYFIELD if self.level is None else self.level.playfield

        def _create_track(self) -> bool:
            if self.level is None:
                return super()._create_track()
            xy = self.level.centre_line()
            geo = track_geometry(xy)
            self.road, self.track = [], []
            for i in range(len(xy)):
                self.fd_tile.shape.vertices = [tuple(map(float, p)) for p in geo["quads"][i]]
                tile = self.world.CreateStaticBody(fixtures=self.fd_tile)
                tile.userData = tile  # gymnasium's contact listener reads the tile from here
                tile.color = self.road_color + 0.01 * (i % 3) * 255
                tile.road_visited = False
                tile.road_friction = 1.0
                tile.idx = i
                tile.fixtures[0].sensor = True
                self.road_poly.append(([tuple(p) for p in geo["quads"][i]], tile.color))
                self.road.append(tile)
                if geo["kerb"][i]:
                    color = (255, 255, 255) if i % 2 == 0 else (255, 0, 0)
                    self.road_poly.append(([tuple(p) for p in geo["kerbs"][i]], color))
                # gymnasium's track entries are (alpha, beta, x, y); the car starts at entry 0.
                self.track.append((0.0, float(geo["beta"][i]), float(xy[i, 0]), float(xy[i, 1])))
            return True

        def reset(self, *, seed: int | None = None, options: dict | None = None):
            self.frames = 0
            obs, info = super().reset(seed=seed, options=options)
            info["lap_fraction"] = 0.0
            return obs, info

        def step(self, action):
            before = self.reward
            obs, reward, terminated, truncated, info = super().step(action)
            if action is None:
                return obs, reward, terminated, truncated, info
            self.frames += 1
            x, y = self.car.hull.position
            inside = abs(x) <= self.playfield and abs(y) <= self.playfield
            if terminated and info.get("lap_finished") is False and inside:
                # Off gymnasium's playfield but inside this level's: the drive goes on.
                terminated, reward = False, self.reward - before
                del info["lap_finished"]
            if not terminated and self.frames >= self.max_episode_steps:
                truncated = True
            info["lap_fraction"] = self.tile_visited_count / len(self.track)
            return obs, reward, terminated, truncated, info

    _CLASS["cls"] = TrackCarRacing
    return TrackCarRacing


def make_env(track: T.Track | None = None, render_mode: str | None = None) -> Any:
    """A CarRacing env on ``track`` (None: gymnasium's random tracks); needs gymnasium[box2d]."""
    return _env_class()(track, render_mode=render_mode)


def centre_line_controller(env: Any, lookahead: int = 4, speed: float = 35.0) -> np.ndarray:
    """A scripted driver: steer toward the centre-line point ``lookahead`` tiles past the
    nearest one, hold ``speed`` (world units/s) with gas and brake."""
    xy = np.array([t[2:4] for t in env.track])
    pos = np.array(env.car.hull.position)
    i = int(np.argmin(np.linalg.norm(xy - pos, axis=1)))
    target = xy[(i + lookahead) % len(xy)]
    fwd = np.array(env.car.hull.GetWorldVector((0, 1)))
    to = target - pos
    err = math.atan2(fwd[0] * to[1] - fwd[1] * to[0], fwd @ to)  # left of heading: > 0
    v = float(np.linalg.norm(env.car.hull.linearVelocity))
    steer = float(np.clip(-2.0 * err, -1, 1))  # gymnasium's steer: +1 turns right
    gas = 0.3 if v < speed else 0.0
    brake = 0.4 if v > 1.3 * speed else 0.0
    return np.array([steer, gas, brake], np.float32)


# -- dcd's training wrapper, one per vector-env worker ---------------------------------------

STOCK = "CarRacing"  # the level name of gymnasium's own random tracks
OBS_SHAPE = (96, 96, 12)  # 4 stacked RGB frames


def make_dcd_env(
    index: int, action_repeat: int = 8, frame_stack: int = 4, render_every_frame: bool = True
) -> Any:
    """dcd's CarRacing wrapper (``envs/wrappers/car_racing_wrappers.py``) over our env, as an
    ``AsyncVectorEnv`` worker: the action repeated ``action_repeat`` frames, the last
    ``frame_stack`` RGB frames stacked, and, in training, dcd's shaping (+100 when the episode
    ends, -0.05 per frame on grass, the end once the last 100 frames average <= -0.1 reward).
    ``reset(options=...)`` takes ``levels`` (``{worker index: level}``: a track vector, an F1
    name or "CarRacing"), ``eval`` (no shaping, no early end) and ``max_frames`` (0: the
    track's own limit); these persist until changed. ``info`` has the unshaped gymnasium
    return so far and the lap fraction.

    ``render_every_frame=False`` renders only the last frame of each repeat (~7x faster at
    repeat 8): the grass test then uses that frame for every frame of the repeat and the early
    end is checked after the repeat (frame by frame over its rewards), so an episode can run
    up to ``action_repeat - 1`` frames past dcd's end. The default is dcd's."""
    import gymnasium as gym

    class DcdCarRacing(gym.Env):
        def __init__(self) -> None:
            self.env = make_env(None)
            self.observation_space = gym.spaces.Box(0, 255, OBS_SHAPE, np.uint8)
            self.action_space = self.env.action_space
            self.eval, self.max_frames = False, 0
            self.stack: deque = deque(maxlen=frame_stack)
            self.history: deque = deque(maxlen=100)

        def _set_level(self, level: Any) -> None:
            if isinstance(level, str):
                self.env.set_level(None if level == STOCK else T.f1_track(level))
            else:
                self.env.set_level(T.BezierTrack.from_vector(np.asarray(level)))

        def reset(self, *, seed: int | None = None, options: dict | None = None):
            options = options or {}
            if index in options.get("levels", {}):
                self._set_level(options["levels"][index])
            self.eval = bool(options.get("eval", self.eval))
            self.max_frames = int(options.get("max_frames", self.max_frames))
            obs, _ = self.env.reset(seed=seed)
            self.history.extend([0.0] * 100)
            self.stack.extend([obs] * frame_stack)
            self.frames, self.raw_return, self.lap = 0, 0.0, 0.0
            return np.concatenate(self.stack, -1), {}

        def _shape(self, r: float, end: bool, obs: np.ndarray) -> tuple[float, bool]:
            """dcd's training reward for one frame and whether the early end fires."""
            if self.eval:
                return r, False
            if end:
                r += 100.0  # no penalty for the episode ending
            if obs[:, :, 1].mean() > 185.0:
                r -= 0.05  # on grass
            self.history.append(r)
            return r, float(np.mean(self.history)) <= -0.1

        def step(self, action):
            total, early, raw = 0.0, False, []
            for k in range(action_repeat):
                self.env.skip_render = not render_every_frame and k < action_repeat - 1
                obs, r, term, trunc, info = self.env.step(np.asarray(action, np.float64))
                self.frames += 1
                self.raw_return += r
                self.lap = info.get("lap_fraction", self.lap)
                end = term or trunc or (0 < self.max_frames <= self.frames)
                if render_every_frame:
                    r, early = self._shape(r, end, obs)
                    total += r
                else:
                    raw.append(r)
                if end or early:
                    break
            if not render_every_frame:
                if obs is None:  # the repeat ended on a frame that was not rendered
                    self.env.skip_render = False
                    obs = self.env._render("state_pixels")
                for j, r in enumerate(raw):
                    r, early_j = self._shape(r, end and j == len(raw) - 1, obs)
                    total += r
                    early = early or early_j
            self.stack.append(obs)
            info = {"lap_fraction": self.lap, "raw_return": self.raw_return}
            return np.concatenate(self.stack, -1), total, bool(end or early), False, info

        def close(self) -> None:
            self.env.close()

    return DcdCarRacing()


# -- rendering ------------------------------------------------------------------------------

ROAD, GRASS, VISITED = (102, 102, 102), (102, 204, 102), (70, 110, 200)


def render_track(
    track: T.Track,
    tile: int = 8,
    tile_colors: Sequence[tuple[int, int, int]] | None = None,
) -> np.ndarray:
    """A bird's-eye uint8 image ``[16 tile, 16 tile, 3]`` of the whole playfield: grass, the
    road (or each road tile in ``tile_colors``), kerbs and the start line in white."""
    from PIL import Image, ImageDraw

    size = 16 * tile
    xy = track.centre_line()
    geo = track_geometry(xy)
    half = track.playfield
    img = Image.new("RGB", (size, size), GRASS)
    draw = ImageDraw.Draw(img)

    def px(p: np.ndarray) -> list[tuple[float, float]]:
        q = (np.asarray(p) + half) / (2 * half) * size
        return [(float(a), float(size - b)) for a, b in q]

    colors = tile_colors if tile_colors is not None else [ROAD] * len(xy)
    if len(colors) != len(xy):
        raise ValueError(f"got {len(colors)} tile colours for a track of {len(xy)} tiles")
    for i in range(len(xy)):
        draw.polygon(px(geo["quads"][i]), fill=tuple(int(c) for c in colors[i]))
        if geo["kerb"][i]:
            draw.polygon(px(geo["kerbs"][i]), fill=(255, 255, 255) if i % 2 else (220, 0, 0))
    start = geo["quads"][0][:2]
    draw.line(px(start), fill=(255, 255, 255), width=max(1, tile // 4))
    return np.asarray(img, np.uint8)


def save_track_gallery(
    tracks: Sequence[T.Track], titles: Sequence[str], path: str | os.PathLike, ncols: int = 7
) -> None:
    """A PNG grid of tracks, one title each (the maze gallery's layout)."""
    from openended.envs.maze_render import save_level_gallery

    save_level_gallery(list(tracks), list(titles), path, ncols=ncols, tile=12, render=render_track)


def episode_frames(
    env: Any,
    policy: Callable[[Any, np.ndarray], np.ndarray],
    max_frames: int = 400,
    every: int = 4,
    seed: int = 0,
) -> tuple[list[np.ndarray], float]:
    """Drive ``policy(env, obs) -> action`` for up to ``max_frames`` frames; returns every
    ``every``-th observation, upscaled 2x, and the return."""
    obs, _ = env.reset(seed=seed)
    frames, ret = [], 0.0
    for t in range(max_frames):
        obs, r, term, trunc, _ = env.step(policy(env, obs))
        ret += float(r)
        if t % every == 0:
            frames.append(np.repeat(np.repeat(obs, 2, axis=0), 2, axis=1))
        if term or trunc:
            break
    return frames, ret


__all__ = [
    "STOCK",
    "centre_line_controller",
    "make_dcd_env",
    "episode_frames",
    "make_env",
    "render_track",
    "save_track_gallery",
    "track_geometry",
]
