"""BipedalWalker terrains for UED: gymnasium's Box2D walker on terrain built from a level vector.

The design space is the thesis' 8-D one (table B.5): stump height range, stair height range,
number of stair steps, ground roughness and pit gap range. Where a range is given, every
obstacle of that kind draws its size from it. The terrain is a sequence of grass stretches
(whose slope noise scales with the roughness) and, between them, one obstacle each, drawn
among the kinds the level enables (a kind is off when its range tops out at 0 or, for stairs,
when there are no steps). Sizes are in units of gymnasium's terrain step (14/30 m), as in POET.
The agent sees gymnasium's 24-D proprioception and lidar and outputs 4 torques; rewards are
gymnasium's (forward progress, torque cost, -100 for falling).

The 5-D POET encoding (Wang et al. 2019) is the stump and pit ranges and the roughness, with
the difficulty thresholds of thesis table 4.1 (stump high >= 2.4, pit gap high >= 6,
roughness >= 4.5): a level meeting 0/1/2/3 of them is easy / challenging / very challenging /
extremely challenging.

This runs at Python speed (Box2D on the host), one environment per object; see
``benchmarks/bench_walker_steps.py`` for steps/s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from openended.checks import check_integers

FIELDS = (
    "stump_low",
    "stump_high",
    "stair_low",
    "stair_high",
    "stair_steps",
    "roughness",
    "pit_low",
    "pit_high",
)
MAXIMA = np.array([5, 5, 5, 5, 9, 10, 10, 10], np.float64)  # table B.5, "Max Value"
EDIT_SIZE = np.array([0.2, 0.2, 0.2, 0.2, 1, 0.6, 0.4, 0.4])  # table B.5, "Edit Size"
POET_FIELDS = ("stump_low", "stump_high", "pit_low", "pit_high", "roughness")
POET_THRESHOLDS = {"stump_high": 2.4, "pit_high": 6.0, "roughness": 4.5}  # table 4.1
DIFFICULTY = ("easy", "challenging", "very challenging", "extremely challenging")


@dataclass(frozen=True)
class WalkerLevel:
    stump_low: float = 0.0
    stump_high: float = 0.0
    stair_low: float = 0.0
    stair_high: float = 0.0
    stair_steps: int = 0
    roughness: float = 0.0
    pit_low: float = 0.0
    pit_high: float = 0.0

    def validate(self) -> WalkerLevel:
        for name, top in zip(FIELDS, MAXIMA):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v):
                raise ValueError(f"{name}={v!r} is invalid: allowed a number in [0, {top:g}]")
            if not 0 <= v <= top:
                raise ValueError(f"{name}={v!r} is out of range: allowed [0, {top:g}]")
        if int(self.stair_steps) != self.stair_steps:
            raise ValueError(f"stair_steps={self.stair_steps!r} is invalid: allowed an integer")
        for kind in ("stump", "stair", "pit"):
            lo, hi = getattr(self, f"{kind}_low"), getattr(self, f"{kind}_high")
            if lo > hi:
                raise ValueError(
                    f"{kind}_low={lo!r} > {kind}_high={hi!r}: a range needs low <= high"
                )
        return self

    def to_vector(self) -> np.ndarray:
        return np.array([getattr(self, f) for f in FIELDS], np.float64)

    @classmethod
    def from_vector(cls, x: Any) -> WalkerLevel:
        x = np.asarray(x, np.float64)
        if x.shape != (len(FIELDS),):
            raise ValueError(
                f"a walker level vector has {len(FIELDS)} entries {FIELDS}, got {x.shape}"
            )
        kw = {f: float(v) for f, v in zip(FIELDS, x)}
        kw["stair_steps"] = int(round(kw["stair_steps"]))
        return cls(**kw).validate()

    @classmethod
    def from_poet(cls, x: Any) -> WalkerLevel:
        """The 5-D POET encoding (stump low, stump high, pit low, pit high, roughness)."""
        x = np.asarray(x, np.float64)
        if x.shape != (5,):
            raise ValueError(f"a POET level vector has 5 entries {POET_FIELDS}, got {x.shape}")
        return cls(**{f: float(v) for f, v in zip(POET_FIELDS, x)}).validate()


def repair_level(x: np.ndarray) -> np.ndarray:
    """Clip to the design space, integer steps, and low <= high in every range."""
    x = np.clip(x, 0.0, MAXIMA)
    x[4] = np.round(x[4])
    for lo, hi in ((0, 1), (2, 3), (6, 7)):
        if x[lo] > x[hi]:
            x[lo], x[hi] = x[hi], x[lo]
    return x


def sample_dr(rng: np.random.Generator) -> WalkerLevel:
    """Domain randomisation: every parameter uniform between 0 and its maximum (ranges sorted)."""
    x = rng.uniform(0.0, MAXIMA)
    x[4] = rng.integers(0, int(MAXIMA[4]) + 1)
    return WalkerLevel.from_vector(repair_level(x))


def sample_easy(rng: np.random.Generator) -> WalkerLevel:
    """ACCEL's simple start (table B.5, "Easy Init"): stumps and stairs in [0, 0.4], one stair
    step, roughness U(0, 0.6), pits in [0, 0.8]."""
    top = np.array([0.4, 0.4, 0.4, 0.4, 0.0, 0.6, 0.8, 0.8])
    x = rng.uniform(0.0, top)
    x[4] = 1
    return WalkerLevel.from_vector(repair_level(x))


def edit_level(rng: np.random.Generator, level: WalkerLevel, num_edits: int = 1) -> WalkerLevel:
    """ACCEL's edit (thesis B.3.1): pick one of the eight parameters and add or subtract its edit
    size (roughness: a draw from U(0, 0.6)); clipped to the design space."""
    check_integers((("num_edits", num_edits),), 1)
    x = level.to_vector()
    for _ in range(num_edits):
        i = int(rng.integers(len(FIELDS)))
        size = rng.uniform(0.0, EDIT_SIZE[i]) if FIELDS[i] == "roughness" else EDIT_SIZE[i]
        x[i] += size if rng.uniform() < 0.5 else -size
        x = repair_level(x)
    return WalkerLevel.from_vector(x)


def poet_difficulty(level: WalkerLevel) -> int:
    """How many of table 4.1's thresholds the level meets (0 easy .. 3 extremely challenging)."""
    return sum(getattr(level, f) >= t for f, t in POET_THRESHOLDS.items())


def sample_extremely_challenging(rng: np.random.Generator) -> WalkerLevel:
    """A level meeting all three thresholds, resampled per episode (thesis table 4.2; ranges as
    in dcd's evaluation: stump high U(2.4, 3), pit high U(6, 8), roughness U(4.5, 8))."""
    return WalkerLevel(
        stump_high=rng.uniform(2.4, 3.0),
        pit_high=rng.uniform(6.0, 8.0),
        roughness=rng.uniform(4.5, 8.0),
    ).validate()


# The held-out suite (thesis table B.2): gymnasium's own Basic and Hardcore, dcd's "Med" levels,
# the resampled "Extremely Challenging" one and POET's six rose levels (table B.3).
_ROSES = {  # roughness, stump low, stump high, pit high, pit low (POET, as dcd encodes them)
    "1a": (5.6, 2.4, 2.82, 6.4, 4.48),
    "1b": (5.44, 1.8, 2.82, 6.72, 4.48),
    "2a": (7.2, 1.98, 2.82, 7.2, 5.6),
    "2b": (5.76, 2.16, 2.76, 7.2, 1.6),
    "3a": (5.28, 1.98, 2.76, 7.2, 4.8),
    "3b": (4.8, 2.4, 2.76, 4.48, 4.8),
}

TEST_SUITE: dict[str, WalkerLevel | str | Callable[[np.random.Generator], WalkerLevel]] = {
    "Basic": "gymnasium",
    "Hardcore": "gymnasium-hardcore",
    "Stairs": WalkerLevel(stair_low=2, stair_high=2, stair_steps=5),
    "PitGap": WalkerLevel(pit_low=5, pit_high=5),
    "Stump": WalkerLevel(stump_low=2, stump_high=2),
    "Roughness": WalkerLevel(roughness=5),
    "ExtremelyChallenging": sample_extremely_challenging,
    **{
        f"POETRose{k}": WalkerLevel(
            roughness=r, stump_low=sl, stump_high=sh, pit_low=min(pl, ph), pit_high=max(pl, ph)
        )
        for k, (r, sl, sh, ph, pl) in _ROSES.items()
    },
}


def make_env(level: WalkerLevel | None = None, hardcore: bool = False) -> Any:
    """A gymnasium BipedalWalker whose terrain follows ``level`` (None: gymnasium's own
    terrain, ``hardcore`` as in BipedalWalkerHardcore-v3). Needs ``gymnasium[box2d]``."""
    try:
        from gymnasium.envs.box2d import bipedal_walker as bw
    except ImportError as e:  # Box2D missing
        raise ImportError(
            "BipedalWalker terrains need Box2D: pip install 'gymnasium[box2d]' (or openended[ued])"
        ) from e
    if level is None:
        return bw.BipedalWalker(hardcore=hardcore)
    return _terrain_class(bw)(level.validate())


_CLASS: dict[str, type] = {}


def _terrain_class(bw: Any) -> type:
    if "cls" in _CLASS:
        return _CLASS["cls"]
    step, length, height = bw.TERRAIN_STEP, bw.TERRAIN_LENGTH, bw.TERRAIN_HEIGHT
    grass, startpad, scale = bw.TERRAIN_GRASS, bw.TERRAIN_STARTPAD, bw.SCALE

    class TerrainWalker(bw.BipedalWalker):
        def __init__(self, level: WalkerLevel):
            super().__init__(hardcore=False)
            self.level = level

        def set_level(self, level: WalkerLevel) -> None:
            """Takes effect at the next reset (which rebuilds the terrain)."""
            self.level = level.validate()

        def _box(self, x0: float, y0: float, x1: float, y1: float) -> None:
            # Box2D asserts on a polygon of (near) zero area; such a sliver (a stump or stair a
            # fraction of a millimetre high, which edits and U(0, high) draws can produce) is
            # flat ground anyway, so it is left out.
            if abs(x1 - x0) * abs(y1 - y0) < 1e-6:
                return
            self.fd_polygon.shape.vertices = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
            body = self.world.CreateStaticBody(fixtures=self.fd_polygon)
            body.color1, body.color2 = (255, 255, 255), (153, 153, 153)
            self.terrain.append(body)

        def _generate_terrain(self, hardcore: bool) -> None:
            lv, rng = self.level, self.np_random
            kinds = [
                k
                for k, on in (
                    ("stump", lv.stump_high > 0),
                    ("stairs", lv.stair_steps > 0 and lv.stair_high > 0),
                    ("pit", lv.pit_high > 0),
                )
                if on
            ]
            self.terrain, self.terrain_x, self.terrain_y = [], [], []
            y, velocity = height, 0.0
            i, segment_end = 0, startpad  # grass until segment_end, then an obstacle
            while i < length:
                x = i * step
                if i < segment_end or not kinds or i >= length - grass:
                    velocity = 0.8 * velocity + 0.01 * np.sign(height - y)
                    if i > startpad:
                        velocity += rng.uniform(-lv.roughness, lv.roughness) / scale
                    y += velocity
                    self.terrain_x.append(x)
                    self.terrain_y.append(y)
                    i += 1
                    continue
                kind = kinds[int(rng.integers(len(kinds)))]
                if kind == "stump":
                    w = int(rng.integers(1, 3))
                    h = rng.uniform(lv.stump_low, lv.stump_high)
                    self._box(x, y, x + w * step, y + h * step)
                    n = w
                    ys = [y] * n
                elif kind == "pit":
                    gap = rng.uniform(lv.pit_low, lv.pit_high)
                    n = max(1, math.ceil(gap)) + 2
                    self._box(x, y, x + step, y - 4 * step)  # the pit's near wall
                    far = x + (1 + gap) * step
                    self._box(far, y, far + step, y - 4 * step)
                    ys = [y] + [y - 4 * step] * (n - 2) + [y]
                else:  # stairs, all up or all down
                    sign = 1 if rng.uniform() > 0.5 else -1
                    h = rng.uniform(lv.stair_low, lv.stair_high)
                    w = int(rng.integers(4, 6))
                    ys = []
                    for s in range(int(lv.stair_steps)):
                        top = y + sign * s * h * step
                        self._box(x + s * w * step, top - step, x + (s + 1) * w * step, top)
                        ys += [top] * w
                    n = len(ys)
                for k in range(min(n, length - i)):
                    self.terrain_x.append((i + k) * step)
                    self.terrain_y.append(ys[k])
                y = ys[-1]
                i += n
                segment_end = i + int(rng.integers(grass // 2, grass))
            self.terrain_poly = []
            for j in range(len(self.terrain_x) - 1):
                edge = [
                    (self.terrain_x[j], self.terrain_y[j]),
                    (self.terrain_x[j + 1], self.terrain_y[j + 1]),
                ]
                self.fd_edge.shape.vertices = edge
                body = self.world.CreateStaticBody(fixtures=self.fd_edge)
                color = (76, 255 if j % 2 == 0 else 204, 76)
                body.color1 = body.color2 = color
                self.terrain.append(body)
                self.terrain_poly.append(
                    (edge + [(edge[1][0], 0), (edge[0][0], 0)], (102, 153, 76))
                )
            self.terrain.reverse()

    _CLASS["cls"] = TerrainWalker
    return TerrainWalker


def suite_env(name: str, rng: np.random.Generator) -> Any:
    """An environment for one suite level (procedural ones drawn from ``rng``)."""
    if name not in TEST_SUITE:
        raise ValueError(f"unknown walker suite level {name!r}; allowed: {sorted(TEST_SUITE)}")
    entry = TEST_SUITE[name]
    if entry == "gymnasium":
        return make_env(None)
    if entry == "gymnasium-hardcore":
        return make_env(None, hardcore=True)
    level = entry(rng) if callable(entry) else entry
    return make_env(level)


__all__ = [
    "TEST_SUITE",
    "WalkerLevel",
    "edit_level",
    "make_env",
    "poet_difficulty",
    "sample_dr",
    "sample_easy",
    "sample_extremely_challenging",
    "suite_env",
]
