"""CarRacing tracks as UED levels: Bezier tracks from control points, and fixed centre lines.

A level is a closed centre line that :mod:`openended.envs.carracing` lays gymnasium's road
tiles along. Two kinds:

- :class:`BezierTrack`, the UED parameterisation of Robust PLR (thesis lines 812-818; dcd's
  ``CarRacingBezier``): 3 to 12 control points in the unit square, scaled to gymnasium's
  playfield (2000/6 units, as dcd scales them), sorted counter-clockwise around their mean and
  joined by cubic Bezier segments that pass through every point. The tangent at a point blends
  the directions of its outgoing and incoming chords (weight ``p = atan(edgy)/pi + 1/2`` on the
  outgoing one) and each handle is ``rad`` times the chord. The curvature constraint that
  keeps it drivable: the radius of curvature never drops below :data:`MIN_TURN_RADIUS`, the
  road's half-width (a tighter turn folds the inner edge of the road over itself, so its tiles
  are not polygons), control points are at least a road width apart, and parts of the road more
  than two road widths apart along the track never come within one road width of each other
  (no overlapping or crossing road). dcd uses ``rad = edgy = 0.2`` and no check; with
  ``rad = 0.2`` the sharpest turn of a uniform 12-point track has a median radius of 1.6 units
  (a quarter of the half-width; dcd's env skips the tile vertices Box2D rejects), and no draw in
  200 passed the constraint. Here ``rad = 0.4`` (rounder corners through the same points): 14%
  of uniform draws pass (both measured with seed 0; see ``tests/test_carracing_tracks.py``).
- :class:`CentreLineTrack`, a fixed centre line: the 21 tracks of the F1 benchmark (20 Formula
  One circuits plus Laguna Seca; Jiang et al. 2021, from dcd's ``racetracks/formula1.py``,
  shipped compactly in ``envs/data/f1_tracks.json.gz``, see ``scripts/make_f1_tracks_data.py``),
  each with the playfield bound, bird's-eye zoom and episode length dcd gives it. Load one with
  :func:`f1_track`.

Both resample their centre line by arc length at gymnasium's tile length (21/6 units), so a lap
is worth 1000 reward spread over tiles of the stock size whatever the source's point spacing
(dcd lays one tile per source point: ~5000 tiles of 0.4 units on an F1 track).

Generators and editors: :func:`sample_dr` draws 12 uniform control points (dcd's DR) until the
track is valid; :func:`edit_track` is ACCEL's editor (move, add or remove one control point per
edit; an edit that would break the track is redrawn, and after ``max_tries`` failures the track
is returned unedited, so the result is always valid). Levels save to and load from JSON
(:func:`track_to_json`, :func:`track_from_json`) and pack into the fixed-size vector the level
buffer stores (:func:`BezierTrack.to_vector`).
"""

from __future__ import annotations

import gzip
import json
import math
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np

from openended.checks import check_integers

# gymnasium's CarRacing geometry (gymnasium/envs/box2d/car_racing.py), in world units.
SCALE = 6.0
PLAYFIELD = 2000 / SCALE
TRACK_DETAIL_STEP = 21 / SCALE
TRACK_TURN_RATE = 0.31
TRACK_WIDTH = 40 / SCALE  # half the road's width
MIN_TURN_RADIUS = TRACK_WIDTH  # the inner edge of the road must not fold
STOCK_MAX_EPISODE_STEPS = 1000  # CarRacing-v3 and dcd's CarRacing-Bezier registration
BEZIER_FULL_ZOOM = 0.25  # dcd's bird's-eye zoom for generated tracks

MIN_POINTS, MAX_POINTS = 3, 12
MIN_POINT_SEP = 2 * TRACK_WIDTH / PLAYFIELD  # control points at least a road width apart
RAD, EDGY = 0.4, 0.2  # handle length (dcd: 0.2, see the module doc) and dcd's tangent blend
SAMPLES_PER_SEGMENT = 40  # dcd's numpoints

F1_DATA = "f1_tracks.json.gz"


class InvalidTrackError(ValueError):
    """A track that cannot be driven or built (the message names what is wrong)."""


# -- geometry -------------------------------------------------------------------------------


def sort_ccw(points: np.ndarray) -> np.ndarray:
    """Control points ordered counter-clockwise by angle around their mean (ties by index)."""
    d = points - points.mean(0)
    return points[np.argsort(np.arctan2(d[:, 1], d[:, 0]), kind="stable")]


def _bezier_segments(points: np.ndarray, rad: float, edgy: float) -> np.ndarray:
    """The cubic control polygons ``[n, 4, 2]`` of the closed curve through ``points``."""
    nxt = np.roll(points, -1, axis=0)
    chord = nxt - points
    length = np.linalg.norm(chord, axis=1)
    u = chord / length[:, None]
    p = math.atan(edgy) / math.pi + 0.5
    tangent = p * u + (1 - p) * np.roll(u, 1, axis=0)  # outgoing and incoming chord
    norm = np.linalg.norm(tangent, axis=1, keepdims=True)
    # A point where the curve doubles back (opposite chords) has no blended direction; the
    # outgoing chord is used there, and the curvature check then rejects the cusp.
    tangent = np.where(norm > 1e-9, tangent / np.maximum(norm, 1e-12), u)
    h = rad * length[:, None]
    return np.stack(
        [points, points + h * tangent, nxt - h * np.roll(tangent, -1, axis=0), nxt], axis=1
    )


def bezier_curve(
    points: np.ndarray, samples: int = SAMPLES_PER_SEGMENT, rad: float = RAD, edgy: float = EDGY
) -> tuple[np.ndarray, np.ndarray]:
    """Dense samples of the closed curve through ``points`` (in the order given) and the
    curvature at each, from the analytic derivatives: ``([n * samples, 2], [n * samples])``.
    Sample ``i * samples`` is exactly control point ``i``."""
    seg = _bezier_segments(np.asarray(points, np.float64), rad, edgy)
    t = np.linspace(0.0, 1.0, samples, endpoint=False)[:, None]
    b0, b1, b2, b3 = (seg[:, None, k] for k in range(4))
    s = 1 - t
    pos = s**3 * b0 + 3 * s**2 * t * b1 + 3 * s * t**2 * b2 + t**3 * b3
    d1 = 3 * (s**2 * (b1 - b0) + 2 * s * t * (b2 - b1) + t**2 * (b3 - b2))
    d2 = 6 * (s * (b2 - 2 * b1 + b0) + t * (b3 - 2 * b2 + b1))
    cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    speed = np.linalg.norm(d1, axis=-1)
    curvature = np.abs(cross) / np.maximum(speed, 1e-12) ** 3
    return pos.reshape(-1, 2), curvature.reshape(-1)


def resample_closed(xy: np.ndarray, step: float = TRACK_DETAIL_STEP) -> np.ndarray:
    """Points every ~``step`` units of arc length along the closed polyline ``xy`` (a whole
    number of equal steps, starting at ``xy[0]``)."""
    closed = np.vstack([xy, xy[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(round(arc[-1] / step)), MIN_POINTS)
    s = np.linspace(0.0, arc[-1], n, endpoint=False)
    return np.stack([np.interp(s, arc, closed[:, k]) for k in range(2)], axis=1)


def self_clearance(xy: np.ndarray, step: float = TRACK_DETAIL_STEP) -> float:
    """Smallest distance between two points of a closed, evenly spaced centre line that are
    more than two road widths apart along it (the gap where the road could overlap itself)."""
    n = len(xy)
    gap = int(math.ceil(4 * TRACK_WIDTH / step))
    if n <= 2 * gap:
        return math.inf
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    i, j = np.indices((n, n))
    along = np.minimum(np.abs(i - j), n - np.abs(i - j))
    return float(d[along > gap].min())


def _check_points(points: Any, low: int, high: int, what: str) -> np.ndarray:
    try:
        pts = np.asarray(points, np.float64)
    except (TypeError, ValueError) as e:
        raise InvalidTrackError(f"{what} must be numbers shaped [n, 2], got {points!r}") from e
    if pts.ndim != 2 or pts.shape[1] != 2 or not low <= len(pts) <= high:
        raise InvalidTrackError(
            f"{what} must be shaped [n, 2] with {low} <= n <= {high}, got shape {pts.shape}"
        )
    if not np.isfinite(pts).all():
        raise InvalidTrackError(f"{what} must be finite, got {pts.tolist()}")
    return pts


# -- levels ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BezierTrack:
    """A track from 3-12 control points in ``[0, 1]^2`` (stored sorted counter-clockwise)."""

    points: np.ndarray
    max_episode_steps: int = STOCK_MAX_EPISODE_STEPS
    full_zoom: float = BEZIER_FULL_ZOOM
    playfield: float = PLAYFIELD
    name: str = ""

    def __post_init__(self) -> None:
        pts = _check_points(self.points, MIN_POINTS, MAX_POINTS, "control points")
        object.__setattr__(self, "points", sort_ccw(pts))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, BezierTrack) and np.array_equal(self.points, other.points)

    def curve(self) -> tuple[np.ndarray, np.ndarray]:
        """The dense world-unit curve through the scaled control points and its curvature."""
        return bezier_curve(self.points * self.playfield)

    def problems(self) -> list[str]:
        """Every constraint the track breaks (empty: valid)."""
        out = []
        p = self.points
        if (p < 0).any() or (p > 1).any():
            out.append(f"control points must lie in [0, 1]^2, got {p.tolist()}")
        sep = np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1).min()
        if sep < MIN_POINT_SEP:
            out.append(
                f"neighbouring control points are {sep:.4f} apart; allowed >= {MIN_POINT_SEP:.4f}"
                " (one road width)"
            )
            return out  # the curve is degenerate: no curvature to check
        _, kappa = self.curve()
        radius = 1.0 / max(float(kappa.max()), 1e-12)
        if radius < MIN_TURN_RADIUS:
            out.append(
                f"sharpest turn has radius {radius:.2f}; allowed >= {MIN_TURN_RADIUS:.2f} "
                "(the road's half-width)"
            )
            return out  # the clearance check costs more and adds nothing to a rejection
        clear = self_clearance(self.centre_line())
        if clear < 2 * TRACK_WIDTH:
            out.append(
                f"the road comes within {clear:.2f} of itself; allowed >= {2 * TRACK_WIDTH:.2f} "
                "(one road width)"
            )
        return out

    def validate(self) -> BezierTrack:
        bad = self.problems()
        if bad:
            raise InvalidTrackError("invalid Bezier track: " + "; ".join(bad))
        return self

    def is_valid(self) -> bool:
        return not self.problems()

    def centre_line(self) -> np.ndarray:
        """Evenly spaced centre-line points, centred on the origin (as dcd centres tracks)."""
        xy = resample_closed(self.curve()[0])
        return xy - (xy.min(0) + xy.max(0)) / 2

    def to_vector(self) -> np.ndarray:
        """``[n, x1, y1, ..., x12, y12]`` zero-padded: the fixed shape the level buffer holds."""
        v = np.zeros(1 + 2 * MAX_POINTS, np.float32)
        v[0] = len(self.points)
        v[1 : 1 + 2 * len(self.points)] = self.points.reshape(-1)
        return v

    @classmethod
    def from_vector(cls, v: Any) -> BezierTrack:
        v = np.asarray(v, np.float64)
        if v.shape != (1 + 2 * MAX_POINTS,):
            raise InvalidTrackError(
                f"a track vector has {1 + 2 * MAX_POINTS} entries, got shape {v.shape}"
            )
        n = int(round(v[0]))
        if not MIN_POINTS <= n <= MAX_POINTS:
            raise InvalidTrackError(
                f"track vector holds n={v[0]!r} points; allowed {MIN_POINTS}..{MAX_POINTS}"
            )
        # float32 storage: the points round-trip to float32 precision.
        return cls(v[1 : 1 + 2 * n].reshape(n, 2))


@dataclass(frozen=True, eq=False)
class CentreLineTrack:
    """A fixed centre line (world units, closed: the last point joins the first)."""

    name: str
    xy: np.ndarray
    playfield: float
    full_zoom: float
    max_episode_steps: int
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "xy", _check_points(self.xy, 10, 100_000, "centre line"))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, CentreLineTrack) and (
            self.name == other.name and np.array_equal(self.xy, other.xy)
        )

    def closing_gap(self) -> float:
        """Distance from the last point back to the first, in units of the median spacing."""
        seg = np.linalg.norm(np.diff(self.xy, axis=0), axis=1)
        return float(np.linalg.norm(self.xy[-1] - self.xy[0]) / max(np.median(seg), 1e-12))

    def problems(self) -> list[str]:
        out = []
        if self.closing_gap() > 3.0:
            out.append(
                f"centre line does not close: the end is {self.closing_gap():.1f} point spacings "
                "from the start; allowed <= 3"
            )
        half = np.abs(self.centre_line()).max() + TRACK_WIDTH
        if half > self.playfield:
            out.append(
                f"the road reaches {half:.1f} from the centre, beyond the playfield "
                f"{self.playfield:.1f}"
            )
        for name, v, ok in (
            ("playfield", self.playfield, self.playfield > 0),
            ("full_zoom", self.full_zoom, self.full_zoom > 0),
            ("max_episode_steps", self.max_episode_steps, self.max_episode_steps >= 1),
        ):
            if not ok:
                out.append(f"{name}={v!r} must be > 0")
        return out

    def validate(self) -> CentreLineTrack:
        bad = self.problems()
        if bad:
            raise InvalidTrackError(f"invalid centre-line track {self.name!r}: " + "; ".join(bad))
        return self

    def is_valid(self) -> bool:
        return not self.problems()

    def centre_line(self) -> np.ndarray:
        if "xy" not in self._cache:
            xy = resample_closed(self.xy)
            # A source line that doubles back on itself for a moment (Portugal's does, by ~2
            # units near its point 4340) leaves one tile far shorter than the rest after
            # resampling; such points are dropped so every tile has about the stock length.
            step = np.linalg.norm(xy - np.roll(xy, 1, axis=0), axis=1)
            xy = xy[step >= TRACK_DETAIL_STEP / 2]
            self._cache["xy"] = xy - (xy.min(0) + xy.max(0)) / 2
        return self._cache["xy"]


Track = BezierTrack | CentreLineTrack


# -- the F1 benchmark -----------------------------------------------------------------------


@lru_cache(maxsize=1)
def _f1_data() -> dict[str, Any]:
    raw = resources.files("openended.envs").joinpath("data", F1_DATA).read_bytes()
    return json.loads(gzip.decompress(raw))


def f1_names(include_laguna_seca: bool = False) -> tuple[str, ...]:
    """The F1 benchmark's track names, in the data's order (20 circuits, + Laguna Seca)."""
    names = tuple(t["name"] for t in _f1_data()["tracks"])
    return names if include_laguna_seca else tuple(n for n in names if n != "LagunaSeca")


def f1_source() -> str:
    return _f1_data()["source"]


@lru_cache(maxsize=32)
def f1_track(name: str) -> CentreLineTrack:
    """One track of the F1 benchmark by name (``Monaco``, ``Italy``, ..., ``LagunaSeca``)."""
    for t in _f1_data()["tracks"]:
        if t["name"] == name:
            return CentreLineTrack(
                name=name,
                xy=np.asarray(t["xy"], np.float64),
                playfield=t["bounds"] / SCALE,  # dcd: playfield = bounds / SCALE
                full_zoom=float(t["full_zoom"]),
                max_episode_steps=int(t["max_episode_steps"]),
            ).validate()
    raise ValueError(f"unknown F1 track {name!r}; allowed: {', '.join(f1_names(True))}")


# -- JSON -----------------------------------------------------------------------------------


def track_to_json(track: Track) -> dict[str, Any]:
    """A JSON-ready dict; an F1 track is written by name."""
    if isinstance(track, BezierTrack):
        return {"kind": "bezier", "points": np.round(track.points, 6).tolist()}
    if track.name in f1_names(True) and track == f1_track(track.name):
        return {"kind": "f1", "name": track.name}
    return {
        "kind": "centre_line",
        "name": track.name,
        "xy": track.xy.tolist(),
        "playfield": track.playfield,
        "full_zoom": track.full_zoom,
        "max_episode_steps": track.max_episode_steps,
    }


def track_from_json(d: dict[str, Any] | str) -> Track:
    """Inverse of :func:`track_to_json` (also accepts the JSON text); validates the track."""
    if isinstance(d, str):
        d = json.loads(d)
    kind = d.get("kind") if isinstance(d, dict) else None
    if kind == "bezier":
        return BezierTrack(np.asarray(d["points"], np.float64)).validate()
    if kind == "f1":
        return f1_track(d["name"])
    if kind == "centre_line":
        return CentreLineTrack(
            d["name"],
            np.asarray(d["xy"]),
            d["playfield"],
            d["full_zoom"],
            int(d["max_episode_steps"]),
        ).validate()
    raise InvalidTrackError(f"track kind={kind!r} is invalid: allowed bezier | f1 | centre_line")


# -- generator and editor -------------------------------------------------------------------


def sample_dr(
    rng: np.random.Generator, num_points: int = MAX_POINTS, max_tries: int = 10_000
) -> BezierTrack:
    """Domain randomisation: ``num_points`` control points uniform in the unit square (dcd's
    ``get_random_points``), redrawn until the track is valid."""
    if not MIN_POINTS <= num_points <= MAX_POINTS:
        raise ValueError(f"num_points={num_points} is invalid: allowed {MIN_POINTS}..{MAX_POINTS}")
    for _ in range(max_tries):
        track = BezierTrack(rng.uniform(0.0, 1.0, (num_points, 2)))
        if track.is_valid():
            return track
    raise RuntimeError(f"no valid track with {num_points} points in {max_tries} draws")


EDIT_SIGMA = 0.05  # a moved point's Gaussian step, as a fraction of the playfield


def _edit_once(rng: np.random.Generator, pts: np.ndarray) -> np.ndarray:
    ops = ["move"]
    if len(pts) < MAX_POINTS:
        ops.append("add")
    if len(pts) > MIN_POINTS:
        ops.append("remove")
    op = ops[int(rng.integers(len(ops)))]
    if op == "move":
        i = int(rng.integers(len(pts)))
        pts = pts.copy()
        pts[i] = np.clip(pts[i] + rng.normal(0.0, EDIT_SIGMA, 2), 0.0, 1.0)
        return pts
    if op == "add":
        return np.vstack([pts, rng.uniform(0.0, 1.0, (1, 2))])
    return np.delete(pts, int(rng.integers(len(pts))), axis=0)


def edit_track(
    rng: np.random.Generator, track: BezierTrack, num_edits: int = 1, max_tries: int = 50
) -> BezierTrack:
    """ACCEL's editor: ``num_edits`` edits, each moving (Gaussian step), adding (uniform) or
    removing one control point. An edit giving an invalid track is redrawn; after ``max_tries``
    invalid draws that edit is skipped, so the result is always a valid track."""
    check_integers((("num_edits", num_edits),), 1)
    track = track.validate()
    for _ in range(num_edits):
        for _ in range(max_tries):
            cand = BezierTrack(_edit_once(rng, track.points))
            if cand.is_valid():
                track = cand
                break
    return track


__all__ = [
    "BezierTrack",
    "CentreLineTrack",
    "InvalidTrackError",
    "MIN_TURN_RADIUS",
    "Track",
    "bezier_curve",
    "edit_track",
    "f1_names",
    "f1_track",
    "sample_dr",
    "track_from_json",
    "track_to_json",
]
