"""DeepMind Control's walker for CASCADE's "Exploring Behaviors" (thesis 6.2.3, figure 6.4).

One body, four downstream tasks from the same data, as the thesis takes them from the
Unsupervised RL Benchmark (URLB, Laskin et al. 2021): **stand**, **walk** and **run** are
``dm_control.suite.walker``'s rewards (standing height 1.2, speeds 1 and 8), **flip** is URLB's
(the torso's angular momentum about the y axis at least 5, times the same standing term). Every
step records all four, computed with ``dm_control.utils.rewards.tolerance`` from the physics
after the step, so one reward-free data set can be relabelled for any task afterwards.

Observations are the state (the thesis works from pixels; the issue asks for states):
orientations (14), torso height (1) and velocities (9), 24 numbers. Actions are 6 torques in
[-1, 1]. DreamerV2's DMC settings: action repeat 2 (task rewards summed over the repeats) and
1000-step episodes, so 500 agent steps; episodes never terminate, they only time out. A
return is at most 1000 per task, and :func:`normalised_score` divides by that.

This is a Python environment (MuJoCo through dm_control), so a :class:`WalkerBatch` of ``n``
copies is stepped on the host one after another; the learner stays jitted.
"""

from __future__ import annotations

import numpy as np

TASKS = ("stand", "walk", "run", "flip")
SPIN_SPEED = 5.0
"""URLB's walker flip: angular momentum (about y) for the full move reward."""
ACTION_REPEAT = 2
TIME_LIMIT = 1000
"""Environment steps per episode (dm_control: 25 s at 0.025 s per control step)."""
MAX_RETURN = 1000.0
"""Per-task return bound: at most 1 per environment step."""
OBS_DIM, ACT_DIM = 24, 6


def _require_dm_control():
    try:
        from dm_control import suite
        from dm_control.suite import walker
        from dm_control.utils import rewards
    except ImportError as e:  # pragma: no cover - the dev and mujoco extras install it
        raise ImportError("the walker needs dm_control: pip install 'openended[mujoco]'") from e
    return suite, walker, rewards


def task_rewards(height, upright, velocity, angmom) -> np.ndarray:
    """The four task rewards ``[..., 4]`` (stand, walk, run, flip) from the physics quantities
    dm_control's walker tasks read: torso height, torso upright (cosine), horizontal velocity,
    the torso's angular momentum about y."""
    _, walker, rewards = _require_dm_control()
    h = walker._STAND_HEIGHT
    standing = rewards.tolerance(np.asarray(height), bounds=(h, float("inf")), margin=h / 2)
    stand = (3 * standing + (1 + np.asarray(upright)) / 2) / 4

    def moving(x, speed, margin, value_at_margin):
        return rewards.tolerance(
            np.asarray(x),
            bounds=(speed, float("inf")),
            margin=margin,
            value_at_margin=value_at_margin,
            sigmoid="linear",
        )

    walk = stand * (5 * moving(velocity, walker._WALK_SPEED, walker._WALK_SPEED / 2, 0.5) + 1) / 6
    run = stand * (5 * moving(velocity, walker._RUN_SPEED, walker._RUN_SPEED / 2, 0.5) + 1) / 6
    flip = stand * (5 * moving(angmom, SPIN_SPEED, SPIN_SPEED, 0.0) + 1) / 6
    return np.stack(np.broadcast_arrays(stand, walk, run, flip), -1).astype(np.float32)


def normalised_score(episode_return: np.ndarray) -> np.ndarray:
    """A task return as a fraction of the most a 1000-step episode can earn."""
    return np.asarray(episode_return) / MAX_RETURN


def _stream_seed(seed: int, i: int) -> int:
    return int(np.random.SeedSequence([seed, i]).generate_state(1)[0])


class WalkerBatch:
    """``n`` walkers stepped together on the host. Copy ``i`` draws its start states from the
    seed sequence ``(seed, i)``, so a batch is reproducible from its seed."""

    def __init__(self, n: int, seed: int, action_repeat: int = ACTION_REPEAT):
        if n < 1:
            raise ValueError(f"n={n} walkers: must be at least 1")
        if action_repeat < 1:
            raise ValueError(f"action_repeat={action_repeat}: must be at least 1")
        suite, _, _ = _require_dm_control()
        import mujoco

        self._mj = mujoco
        self.n, self.action_repeat = n, action_repeat
        self.envs = [
            suite.load("walker", "walk", task_kwargs={"random": _stream_seed(seed, i)})
            for i in range(n)
        ]
        self.agent_steps = TIME_LIMIT // action_repeat
        self.t = np.zeros(n, np.int64)

    @staticmethod
    def _obs(ts) -> np.ndarray:
        o = ts.observation
        return np.concatenate(
            [o["orientations"], np.atleast_1d(o["height"]), o["velocity"]]
        ).astype(np.float32)

    def _quantities(self, env) -> tuple[float, float, float, float]:
        ph = env.physics
        # subtree angular momenta are computed on request (mj_subtreeVel), not by every step
        self._mj.mj_subtreeVel(ph.model.ptr, ph.data.ptr)
        angmom = float(ph.named.data.subtree_angmom["torso"][1])
        return ph.torso_height(), ph.torso_upright(), ph.horizontal_velocity(), angmom

    def reset(self, i: int | None = None) -> np.ndarray:
        """Reset every copy (``[n, 24]``) or only copy ``i`` (``[24]``)."""
        if i is not None:
            self.t[i] = 0
            return self._obs(self.envs[i].reset())
        self.t[:] = 0
        return np.stack([self._obs(e.reset()) for e in self.envs])

    def step_one(self, i: int, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """Step copy ``i``: its observation ``[24]``, task rewards ``[4]`` (summed over the
        action repeat) and whether its episode has timed out. A timed-out copy must be
        :meth:`reset` before it steps again."""
        if self.t[i] >= self.agent_steps:
            raise RuntimeError(f"walker {i} stepped after its episode ended; reset it first")
        env = self.envs[i]
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        rew = np.zeros(len(TASKS), np.float32)
        for _ in range(self.action_repeat):
            ts = env.step(a)
            rew += task_rewards(*self._quantities(env))
        self.t[i] += 1
        return self._obs(ts), rew, bool(self.t[i] >= self.agent_steps)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step every copy with ``actions [n, 6]``: :meth:`step_one`'s results stacked."""
        outs = [self.step_one(i, actions[i]) for i in range(self.n)]
        obs, rew, done = zip(*outs, strict=True)
        return np.stack(obs), np.stack(rew), np.asarray(done)

    def close(self) -> None:
        for e in self.envs:
            e.close()


def rollout(walkers: WalkerBatch, policy, steps: int) -> dict[str, np.ndarray]:
    """``steps`` records per walker in DreamerV2's convention: record t holds the observation
    o_t, the action that led to it (zeros at an episode's start), the four task rewards
    received on arriving and ``is_first``; an episode's last observation is recorded, and the
    record after it starts the next episode. ``policy(obs [n, 24], prev_action [n, 6],
    is_first [n], t) -> actions [n, 6]`` sees each record as it is made (a recurrent policy
    keeps its own state)."""
    n = walkers.n
    out = {
        "obs": np.zeros((n, steps, OBS_DIM), np.float32),
        "prev_action": np.zeros((n, steps, ACT_DIM), np.float32),
        "labels": np.zeros((n, steps, len(TASKS)), np.float32),
        "is_first": np.zeros((n, steps), bool),
    }
    obs = walkers.reset()
    prev = np.zeros((n, ACT_DIM), np.float32)
    rew = np.zeros((n, len(TASKS)), np.float32)
    first, done = np.ones(n, bool), np.zeros(n, bool)
    for t in range(steps):
        out["obs"][:, t], out["prev_action"][:, t] = obs, prev
        out["labels"][:, t], out["is_first"][:, t] = rew, first
        act = np.asarray(policy(obs, prev, first, t))
        for i in range(n):
            if done[i]:  # o_t was the episode's last: the next record starts a new one
                obs[i], prev[i], rew[i], first[i], done[i] = walkers.reset(i), 0, 0, True, False
            else:
                obs[i], rew[i], done[i] = walkers.step_one(i, act[i])
                prev[i], first[i] = act[i], False
    return out
