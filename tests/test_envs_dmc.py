"""DeepMind Control's walker for CASCADE: task rewards against dm_control's own, the batch."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dm_control")

from openended.envs.dmc import TASKS, WalkerBatch, normalised_score, task_rewards  # noqa: E402


@pytest.mark.parametrize("task", ["stand", "walk", "run"])
def test_task_rewards_equal_dm_control_walker_tasks(task):
    from dm_control import suite

    env = suite.load("walker", task, task_kwargs={"random": 3})
    batch = WalkerBatch(1, seed=0, action_repeat=1)
    env.reset()
    rng = np.random.default_rng(0)
    ours, theirs = [], []
    for _ in range(60):
        ts = env.step(rng.uniform(-1, 1, 6))
        theirs.append(ts.reward)
        ours.append(task_rewards(*batch._quantities(env))[TASKS.index(task)])
    np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-6)
    assert np.ptp(theirs) > 0.01  # the random walker falls: the rewards change


def test_flip_rewards_spinning_and_the_standing_term():
    # URLB's flip: full move reward at angular momentum >= 5, none at <= 0, linear between
    up = task_rewards(1.3, 1.0, 0.0, np.array([0.0, 2.5, 5.0, 9.0]))[:, 3]
    np.testing.assert_allclose(up, [1 / 6, (5 * 0.5 + 1) / 6, 1.0, 1.0], rtol=1e-6)
    fallen = task_rewards(0.0, -1.0, 0.0, 9.0)
    assert fallen[3] < 0.05 and fallen[0] < 0.05  # lying down earns ~nothing on any task


def test_walker_batch_is_seeded_times_out_and_sums_the_action_repeat():
    a, b = WalkerBatch(2, seed=1), WalkerBatch(2, seed=1)
    oa, ob = a.reset(), b.reset()
    assert oa.shape == (2, 24) and a.agent_steps == 500
    np.testing.assert_array_equal(oa, ob)
    assert np.abs(oa[0] - oa[1]).max() > 0  # the two copies start differently
    rng = np.random.default_rng(0)
    done = np.zeros(2, bool)
    total = np.zeros((2, 4))
    steps = 0
    while not done.any():
        obs, r, done = a.step(rng.uniform(-1, 1, (2, 6)))
        total += r
        steps += 1
    assert steps == 500 and done.all()
    assert np.all(r <= 2.0 + 1e-6) and np.all(total <= 1000)  # at most 1 per env step
    with pytest.raises(RuntimeError, match="reset it first"):
        a.step(np.zeros((2, 6)))
    assert a.reset(0).shape == (24,)
    np.testing.assert_allclose(normalised_score(np.array([1000.0, 250.0])), [1.0, 0.25])
    with pytest.raises(ValueError, match="at least 1"):
        WalkerBatch(0, seed=0)
