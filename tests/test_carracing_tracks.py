"""CarRacing tracks as levels: the F1 data, Bezier tracks, validation, JSON and the editor."""

import json

import numpy as np
import pytest

from openended.envs import carracing_tracks as T


def test_every_f1_track_loads_and_closes():
    names = T.f1_names(include_laguna_seca=True)
    assert len(names) == 21 and len(T.f1_names()) == 20 and "LagunaSeca" not in T.f1_names()
    for name in names:
        tr = T.f1_track(name)
        assert tr.is_valid()
        # The source's last point is one spacing from its first: the loop closes.
        assert tr.closing_gap() < 1.5, name
        xy = tr.centre_line()
        steps = np.linalg.norm(np.diff(np.vstack([xy, xy[:1]]), axis=0), axis=1)
        assert steps.max() < 1.2 * T.TRACK_DETAIL_STEP and steps.min() > 0.5 * T.TRACK_DETAIL_STEP
        assert tr.max_episode_steps >= 1500 and 0.1 <= tr.full_zoom <= 0.3
    with pytest.raises(ValueError, match="unknown F1 track 'Atlantis'"):
        T.f1_track("Atlantis")


def test_bezier_track_passes_through_its_control_points():
    tr = T.sample_dr(np.random.default_rng(3))
    dense, _ = tr.curve()
    np.testing.assert_allclose(dense[:: T.SAMPLES_PER_SEGMENT], tr.points * T.PLAYFIELD, atol=1e-9)
    # The tiled centre line (resampled, centred) passes within one tile of every control point.
    xy = T.resample_closed(dense)
    d = np.linalg.norm(xy[None] - (tr.points * T.PLAYFIELD)[:, None], axis=-1).min(1)
    assert d.max() <= T.TRACK_DETAIL_STEP / 2 + 1e-9


def test_curvature_matches_an_independent_estimate_and_the_constraint_holds():
    rng = np.random.default_rng(0)
    for _ in range(5):
        tr = T.sample_dr(rng)
        xy, kappa = T.bezier_curve(tr.points * T.PLAYFIELD, samples=400)
        # Circumradius of consecutive sample triples: a discrete curvature estimate.
        a, b, c = xy, np.roll(xy, -1, 0), np.roll(xy, -2, 0)
        ab, bc, ca = (np.linalg.norm(u - v, axis=1) for u, v in ((a, b), (b, c), (c, a)))
        area2 = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
        k_est = 2 * area2 / (ab * bc * ca)
        # Curvature jumps where two cubic segments meet (the chain is only tangent-continuous),
        # so triples straddling a control point are left out.
        inner = (np.arange(len(xy)) + 1) % 400 != 0
        inner &= (np.arange(len(xy)) + 2) % 400 != 0
        np.testing.assert_allclose(k_est[inner], np.roll(kappa, -1)[inner], rtol=0.02, atol=1e-4)
        assert 1 / k_est.max() >= 0.95 * T.MIN_TURN_RADIUS


def test_points_on_a_circle_give_a_circle_with_the_circle_handle_length():
    # 12 points on a circle of radius R; a cubic arc of angle a approximates it best with
    # handles (4/3) tan(a/4) R long, i.e. rad = (4/3) tan(a/4) / (2 sin(a/2)) of the chord, and
    # deviates from it by under 1e-5 R.
    a = 2 * np.pi / 12
    ang = np.arange(12) * a
    pts = 100.0 * np.stack([np.cos(ang), np.sin(ang)], 1)
    rad = (4 / 3) * np.tan(a / 4) / (2 * np.sin(a / 2))
    xy, kappa = T.bezier_curve(pts, rad=rad, edgy=0.0)  # edgy 0: tangents bisect the chords
    np.testing.assert_allclose(np.linalg.norm(xy, axis=1), 100.0, rtol=1e-5)
    np.testing.assert_allclose(kappa, 1 / 100.0, rtol=1e-3)
    # The same points as a track (scaled into the unit square) are valid.
    assert T.BezierTrack(0.5 + pts / 250).is_valid()


def test_invalid_tracks_are_rejected_with_the_reason():
    with pytest.raises(T.InvalidTrackError, match="3 <= n <= 12"):
        T.BezierTrack(np.zeros((13, 2)))
    with pytest.raises(T.InvalidTrackError, match=r"lie in \[0, 1\]"):
        T.BezierTrack([[0, 0], [1.5, 0], [1, 1], [0, 1]]).validate()
    with pytest.raises(T.InvalidTrackError, match="neighbouring control points"):
        T.BezierTrack([[0.1, 0.1], [0.1, 0.1001], [0.9, 0.5], [0.5, 0.9]]).validate()
    hairpin = [[0.76, 0.5], [0.53, 0.79], [0.41, 0.73], [0.71, 0.93], [0.11, 0.73]]
    with pytest.raises(T.InvalidTrackError, match="sharpest turn has radius 1.41"):
        T.BezierTrack(hairpin).validate()
    with pytest.raises(T.InvalidTrackError, match="kind='spiral'"):
        T.track_from_json({"kind": "spiral"})


def test_is_valid_is_false_for_each_broken_constraint():
    # is_valid is what the DR sampler and the editor filter on; each constraint broken once.
    ang = np.arange(12) * 2 * np.pi / 12
    ring = 0.5 + 0.4 * np.stack([np.cos(ang), np.sin(ang)], 1)
    assert T.BezierTrack(ring).is_valid()
    bad = {
        "a point outside the unit square": [[0, 0], [1.5, 0], [1, 1], [0, 1]],
        "two points closer than a road width": [[0.1, 0.1], [0.1, 0.1001], [0.9, 0.5], [0.5, 0.9]],
        "a hairpin": [[0.76, 0.5], [0.53, 0.79], [0.41, 0.73], [0.71, 0.93], [0.11, 0.73]],
    }
    for name, pts in bad.items():
        assert not T.BezierTrack(pts).is_valid(), name
    with pytest.raises(T.InvalidTrackError, match="must be finite"):
        T.BezierTrack([[0.1, 0.1], [np.nan, 0.5], [0.9, 0.9]])
    # centre-line tracks: a circle of radius 100 in a playfield of 150 is valid
    ang = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    circle = 100 * np.stack([np.cos(ang), np.sin(ang)], 1)
    good = dict(name="ring", xy=circle, playfield=150.0, full_zoom=0.2, max_episode_steps=900)
    assert T.CentreLineTrack(**good).is_valid()
    broken = {
        "does not close": (dict(good, xy=circle[:100]), "does not close"),
        "leaves the playfield": (dict(good, playfield=90.0), "beyond the playfield"),
        "zoom 0": (dict(good, full_zoom=0.0), "full_zoom=0.0 must be > 0"),
        "no steps": (dict(good, max_episode_steps=0), "max_episode_steps=0 must be > 0"),
    }
    for name, (kw, msg) in broken.items():
        tr = T.CentreLineTrack(**kw)
        assert not tr.is_valid(), name
        with pytest.raises(T.InvalidTrackError, match=msg):
            tr.validate()
    with pytest.raises(T.InvalidTrackError, match="10 <= n <= 100000"):
        T.CentreLineTrack(**dict(good, xy=circle[:9]))
    # the vector form the level buffer holds
    with pytest.raises(T.InvalidTrackError, match="a track vector has 25 entries"):
        T.BezierTrack.from_vector(np.zeros(24))
    with pytest.raises(T.InvalidTrackError, match="allowed 3..12"):
        T.BezierTrack.from_vector(np.r_[2.0, np.zeros(24)])


def test_json_and_vector_round_trips():
    tr = T.sample_dr(np.random.default_rng(1), num_points=7)
    back = T.track_from_json(json.dumps(T.track_to_json(tr)))
    np.testing.assert_allclose(back.points, tr.points, atol=1e-6)
    vec = tr.to_vector()
    assert vec.shape == (25,) and vec[0] == 7
    np.testing.assert_allclose(T.BezierTrack.from_vector(vec).points, tr.points, atol=1e-6)
    assert T.track_to_json(T.f1_track("Monaco")) == {"kind": "f1", "name": "Monaco"}
    assert T.track_from_json({"kind": "f1", "name": "Monaco"}) == T.f1_track("Monaco")


def test_editor_never_returns_an_invalid_track():
    rng = np.random.default_rng(7)
    tr = T.sample_dr(rng)
    counts, changed = set(), 0
    for _ in range(150):
        new = T.edit_track(rng, tr, num_edits=2)
        assert new.is_valid()
        changed += new != tr
        counts.add(len(new.points))
        tr = new
    assert changed > 100  # edits do happen
    assert len(counts) >= 3  # points are added and removed, not only moved
