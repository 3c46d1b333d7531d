"""Zero-shot evaluation (ued/zeroshot.py) against answers derived by hand.

A stand-in policy that always takes one action plays hand-written levels registered as suite
entries, so every solved rate, return and length below follows from the environment's rules
(maze.py, lava.py) alone: reaching the goal at step t (1-based) pays 1 - 0.9 t / H and ends the
episode, and the evaluator counts nothing after an episode's end.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import pytest

from openended.envs import lava as lv
from openended.envs import maze as mz
from openended.envs import maze_suite
from openended.ued import zeroshot

H = 10  # the horizon of every hand-written entry


class Always:
    """A policy with no parameters that always takes ``action`` (the others' logits are -1e9),
    with the interface the evaluator calls: ``initial_hidden(n)`` and
    ``apply(params, hidden, obs[1, n], start[1, n]) -> (hidden, logits[1, n, A], value)``."""

    def __init__(self, action: int, num_actions: int):
        self.action, self.num_actions = action, num_actions

    def initial_hidden(self, n: int) -> jax.Array:
        return jnp.zeros((n, 1))

    def apply(self, params, hidden, obs, start):
        n = start.shape[1]
        logits = jnp.where(jnp.arange(self.num_actions) == self.action, 0.0, -1e9)
        return hidden, jnp.broadcast_to(logits, (1, n, self.num_actions)), jnp.zeros((1, n))


FORWARD = Always(mz.ACTION_FORWARD, mz.NUM_ACTIONS)

MAZES = {
    # the goal one step ahead: solved at step 1. Walking on into the goal would pay again at
    # every later step (the maze does not stop by itself), so only the mask keeps it at one.
    "OneStep": ">G..\n....\n....",
    "TwoSteps": ">.G.\n....\n....",
    # the goal walled off: forward bumps into the wall until the horizon
    "WalledOff": ">.#G\n..##\n....",
    # solvable in 3 actions (turn, turn, forward), never by a policy that only goes forward
    "FacingAway": "<G..\n....\n....",
}


@pytest.fixture
def maze_entries(monkeypatch):
    for name, text in MAZES.items():
        level = jax.tree.map(jnp.asarray, mz.parse_level(text))
        entry = maze_suite.SuiteEntry(
            name=name, size=(3, 4), max_steps=H, fixed=True, sampler=lambda key, lvl=level: lvl
        )
        monkeypatch.setitem(maze_suite.SUITE, name, entry)
    return list(MAZES)


def test_maze_suite_known_answers(maze_entries):
    out = zeroshot.evaluate_suite(FORWARD, {}, jax.random.key(0), maze_entries, episodes=3)
    want = {
        "OneStep": (1.0, 1 - 0.9 * 1 / H, 1.0, 1 - 0.9 * 1 / H),
        "TwoSteps": (1.0, 1 - 0.9 * 2 / H, 2.0, 1 - 0.9 * 2 / H),
        "WalledOff": (0.0, 0.0, float(H), 0.0),
        "FacingAway": (0.0, 0.0, float(H), 1 - 0.9 * 3 / H),
    }
    for name, (solved, ret, length, optimal) in want.items():
        got = out[name]
        assert got["solved_rate"] == solved, name
        assert got["return_mean"] == pytest.approx(ret, abs=1e-6), name
        assert got["length_mean"] == length, name
        assert got["optimal_return"] == pytest.approx(optimal, abs=1e-6), name
        assert (got["episodes"], got["horizon"]) == (3, H)
    # the cheap learning-curve path gives the same solved rates, all levels in one batch
    rates = zeroshot.suite_solved_rates(FORWARD, {}, jax.random.key(1), maze_entries, 2)
    assert rates == {name: want[name][0] for name in maze_entries}


def test_lava_suite_counts_nothing_after_the_agent_burns(monkeypatch):
    east = Always(2, lv.NUM_ACTIONS)  # MOVES[2] = (0, +1)
    levels = {
        "LavaOneStep": "@G.\n...",
        # lava first: the episode ends at step 1 with 0. The agent is not stopped: moving on
        # east it would reach the goal at step 2, paying and solving, were it not masked.
        "LavaThenGoal": "@LG\n...",
    }
    for name, text in levels.items():
        level = jax.tree.map(jnp.asarray, lv.parse_level(text))
        entry = lv.LavaSuiteEntry(lambda key, lvl=level: lvl, H)
        monkeypatch.setitem(lv.LAVA_SUITE, name, entry)
    out = zeroshot.evaluate_lava_suite(east, {}, jax.random.key(0), list(levels), episodes=2)
    assert out["LavaOneStep"]["solved_rate"] == 1.0
    assert out["LavaOneStep"]["return_mean"] == pytest.approx(1 - 0.9 / H, abs=1e-6)
    assert out["LavaOneStep"]["length_mean"] == 1.0
    burnt = out["LavaThenGoal"]
    assert (burnt["solved_rate"], burnt["return_mean"], burnt["length_mean"]) == (0.0, 0.0, 1.0)
    assert burnt["optimal_return"] == pytest.approx(1 - 0.9 * 2 / H, abs=1e-6)  # around the lava


def test_unknown_levels_and_no_episodes_are_refused():
    with pytest.raises(ValueError, match=r"unknown suite levels \['Nowhere'\]"):
        zeroshot.evaluate_suite(FORWARD, {}, jax.random.key(0), ["Nowhere"])
    with pytest.raises(ValueError, match="episodes=0 is invalid"):
        zeroshot.evaluate_suite(FORWARD, {}, jax.random.key(0), ["SmallCorridor"], episodes=0)
