"""BipedalWalker terrains: the 8-D design space, POET's encoding and thresholds, terrain built
from the parameters, the test suite, and clear errors."""

import importlib.util

import numpy as np
import pytest

from openended.envs import walker as W


def test_level_validation_names_the_bad_value():
    with pytest.raises(ValueError, match=r"stump_high=6 is out of range: allowed \[0, 5\]"):
        W.WalkerLevel(stump_high=6).validate()
    with pytest.raises(ValueError, match="pit_low=3 > pit_high=2: a range needs low <= high"):
        W.WalkerLevel(pit_low=3, pit_high=2).validate()
    with pytest.raises(ValueError, match="stair_steps=2.5 is invalid: allowed an integer"):
        W.WalkerLevel(stair_steps=2.5).validate()
    with pytest.raises(ValueError, match=r"roughness=nan is invalid"):
        W.WalkerLevel(roughness=float("nan")).validate()
    with pytest.raises(ValueError, match="a walker level vector has 8 entries"):
        W.WalkerLevel.from_vector(np.zeros(5))
    with pytest.raises(ValueError, match="unknown walker suite level 'Moon'"):
        W.suite_env("Moon", np.random.default_rng(0))


def test_generators_and_edits_stay_in_the_design_space():
    rng = np.random.default_rng(0)
    dr = np.stack([W.sample_dr(rng).to_vector() for _ in range(300)])
    assert np.all(dr >= 0) and np.all(dr <= W.MAXIMA)
    assert np.all(dr[:, 0] <= dr[:, 1]) and np.all(dr[:, 6] <= dr[:, 7])
    assert dr[:, 7].max() > 8 and dr[:, 4].max() == 9  # covers the space
    easy = np.stack([W.sample_easy(rng).to_vector() for _ in range(100)])
    assert easy[:, [0, 1, 2, 3]].max() <= 0.4 and easy[:, 5].max() <= 0.6
    assert easy[:, [6, 7]].max() <= 0.8 and np.all(easy[:, 4] == 1)
    level = W.WalkerLevel(stump_low=1, stump_high=2, stair_steps=3, roughness=2, pit_high=4)
    for _ in range(200):
        child = W.edit_level(rng, level)
        diff = child.to_vector() - level.to_vector()
        changed = np.nonzero(np.abs(diff) > 1e-12)[0]
        assert len(changed) <= 2  # one parameter (two if a range had to be reordered)
        if len(changed) == 1 and W.FIELDS[changed[0]] != "roughness":
            assert abs(diff[changed[0]]) == pytest.approx(W.EDIT_SIZE[changed[0]])
    # Many edits from the easy start grow difficulty, and never leave the space.
    lv = W.sample_easy(rng)
    for _ in range(400):
        lv = W.edit_level(rng, lv)
    assert lv.validate() is lv


def test_poet_encoding_and_difficulty():
    assert W.poet_difficulty(W.WalkerLevel()) == 0
    assert W.poet_difficulty(W.WalkerLevel(stump_high=2.4)) == 1
    assert W.poet_difficulty(W.WalkerLevel.from_poet([0, 3, 0, 7, 5])) == 3
    rng = np.random.default_rng(1)
    assert all(W.poet_difficulty(W.sample_extremely_challenging(rng)) == 3 for _ in range(50))
    roses = [W.TEST_SUITE[f"POETRose{k}"] for k in ("1a", "1b", "2a", "2b", "3a", "3b")]
    assert [W.poet_difficulty(r) for r in roses] == [3, 3, 3, 3, 3, 2]
    with pytest.raises(ValueError, match="a POET level vector has 5 entries"):
        W.WalkerLevel.from_poet([1, 2])


needs_box2d = pytest.mark.skipif(
    importlib.util.find_spec("Box2D") is None, reason="terrains need gymnasium[box2d]"
)


def _terrain(level, seed=0):
    env = W.make_env(level)
    env.reset(seed=seed)
    ys = np.asarray(env.terrain_y)
    boxes = [b for b in env.terrain if b.fixtures[0].shape.type == 2]  # polygons: obstacles
    return env, ys, boxes


@needs_box2d
def test_terrain_follows_the_parameters():
    step = 14 / 30
    _, flat_y, flat_boxes = _terrain(W.WalkerLevel())
    assert not flat_boxes
    assert np.ptp(flat_y) < 0.5  # no roughness: only the gentle return-to-height drift
    _, rough_y, _ = _terrain(W.WalkerLevel(roughness=8))
    assert np.std(np.diff(rough_y)) > 5 * np.std(np.diff(flat_y))
    _, _, stumps = _terrain(W.WalkerLevel(stump_low=2, stump_high=2))
    heights = [np.ptp([v[1] for v in b.fixtures[0].shape.vertices]) for b in stumps]
    assert len(stumps) >= 5 and np.allclose(heights, 2 * step)
    _, pit_y, pits = _terrain(W.WalkerLevel(pit_low=5, pit_high=5))
    assert len(pits) >= 6 and len(pits) % 2 == 0  # two walls per pit
    drops = np.diff(pit_y)
    assert np.isclose(drops.min(), -4 * step, atol=0.05)
    _, stair_y, stairs = _terrain(W.WalkerLevel(stair_low=1, stair_high=1, stair_steps=3))
    assert len(stairs) >= 6 and len(stairs) % 3 == 0
    jumps = np.abs(np.diff(stair_y))
    assert np.any(np.isclose(jumps, step, atol=1e-6))


@needs_box2d
def test_suite_envs_step_with_gymnasium_interfaces():
    rng = np.random.default_rng(0)
    for name in ("Basic", "Hardcore", "Stairs", "ExtremelyChallenging"):
        env = W.suite_env(name, rng)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (24,)
        total = 0.0
        for _ in range(50):
            obs, r, term, trunc, _ = env.step(np.zeros(4, np.float32))
            total += r
            assert np.all(np.isfinite(obs))
            if term or trunc:
                break
        assert np.isfinite(total)
    # Same level and seed: the same terrain.
    a = _terrain(W.WalkerLevel(stump_high=3, pit_high=6, roughness=4), seed=3)[1]
    b = _terrain(W.WalkerLevel(stump_high=3, pit_high=6, roughness=4), seed=3)[1]
    np.testing.assert_array_equal(a, b)


def test_a_sliver_obstacle_does_not_crash_box2d():
    # A stump 1e-9 high (edits can make one) used to fail Box2D's "area > b2_epsilon" assert.
    env = W.make_env(W.WalkerLevel(stump_low=0.0, stump_high=1e-9, stair_high=1e-9, stair_steps=2))
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        assert np.all(np.isfinite(obs))
    obs, *_ = env.step(np.zeros(4))
    assert np.all(np.isfinite(obs))
