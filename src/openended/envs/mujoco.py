"""Gymnasium MuJoCo tasks (HalfCheetah, Walker2d, Hopper) with changeable mass and damping.

Needs the optional extra ``openended[mujoco]`` (gymnasium's MuJoCo envs run from the ``mujoco``
wheel; nothing to download). The thesis' dynamics shift multiplies every body's mass and every
joint's damping by a factor: ``model.body_mass[:] = m * original`` and
``model.dof_damping[:] = d * original``. Changes to the model persist across ``reset``, so the
originals are copied once at construction and every change is relative to them.

Actions are normalised to ``[-1, 1]`` (as everywhere in this package) and scaled to the task's
bounds here. ``velocity_state=True`` appends the forward velocity the task's reward is computed
from (gymnasium's ``info["x_velocity"]``, the torso's x displacement over the step divided by
dt) as a last observation entry: Ready Policy One's augmented state (thesis appendix D.1,
after the rllab tasks ME-TRPO used), from which the reward can be read off the state. At reset,
before any step, it is the root's instantaneous x velocity. :func:`walker2d_termination` is the
model-side termination of Walker2d-v5 (healthy height and angle), for imagined rollouts.

Hopper is built as Ready Policy One's appendix D.1 runs it: "We remove early stopping from
Hopper since we found it was necessary for convergence", so a fallen hopper's episode goes on
to its step limit (``terminate_when_unhealthy=False``; pass ``True`` for gymnasium's rule).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

TASKS = {"halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5", "hopper": "Hopper-v5"}
# gymnasium.make keyword defaults per task (overridden by the caller's): see the module docstring
TASK_DEFAULTS: dict[str, dict[str, Any]] = {"hopper": {"terminate_when_unhealthy": False}}


def _require_gymnasium_mujoco():
    try:
        import gymnasium as gym
        import mujoco  # noqa: F401
    except ImportError as e:
        raise ImportError(
            "MuJoCo tasks need gymnasium and mujoco: pip install 'openended[mujoco]'"
        ) from e
    return gym


class MujocoDynamicsEnv:
    """One gymnasium MuJoCo env whose mass and damping can be scaled at any time."""

    def __init__(
        self,
        task: str = "halfcheetah",
        seed: int = 0,
        velocity_state: bool = False,
        **make_kwargs: Any,
    ):
        if task not in TASKS:
            raise ValueError(f"task {task!r} is unknown; allowed: {', '.join(TASKS)}")
        gym = _require_gymnasium_mujoco()
        self.task = task
        make_kwargs = {**TASK_DEFAULTS.get(task, {}), **make_kwargs}
        self.env = gym.make(TASKS[task], **make_kwargs)
        self.model = self.env.unwrapped.model
        self.original_mass = self.model.body_mass.copy()
        self.original_damping = self.model.dof_damping.copy()
        self.low = self.env.action_space.low.astype(np.float64)
        self.high = self.env.action_space.high.astype(np.float64)
        self.velocity_state = bool(velocity_state)
        self.obs_dim = int(self.env.observation_space.shape[0]) + self.velocity_state
        self.act_dim = int(self.env.action_space.shape[0])
        self.mass_scale = self.damping_scale = 1.0
        self._seed = seed
        self._first_reset = True

    def set_dynamics(self, mass_scale: float = 1.0, damping_scale: float = 1.0) -> None:
        """Scale all masses and damping relative to the originals (not cumulatively)."""
        for name, v in (("mass_scale", mass_scale), ("damping_scale", damping_scale)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v!r} is invalid: must be a finite number > 0")
        self.model.body_mass[:] = self.original_mass * mass_scale
        self.model.dof_damping[:] = self.original_damping * damping_scale
        self.mass_scale, self.damping_scale = float(mass_scale), float(damping_scale)

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is None and self._first_reset:
            seed = self._seed
        self._first_reset = False
        obs, _ = self.env.reset(seed=seed)
        return self._observe(obs, float(self.env.unwrapped.data.qvel[0]))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        a = self.low + (a + 1.0) * 0.5 * (self.high - self.low)
        obs, reward, terminated, truncated, info = self.env.step(a)
        obs = self._observe(obs, float(info["x_velocity"]))
        return obs, float(reward), bool(terminated), bool(truncated)

    def _observe(self, obs: np.ndarray, velocity: float) -> np.ndarray:
        if self.velocity_state:
            obs = np.append(obs, velocity)
        return obs.astype(np.float32)

    def close(self) -> None:
        self.env.close()


def run_episodes(
    env: MujocoDynamicsEnv,
    policy: Callable[[np.ndarray], np.ndarray],
    episodes: int,
    horizon: int = 1000,
    change: tuple[int, float, float] | None = None,
) -> np.ndarray:
    """Per-step rewards ``[episodes, horizon]`` (zeros after a termination).

    ``change = (step, mass_scale, damping_scale)`` switches the dynamics mid-episode; the
    dynamics in force before the call are restored at the start of every episode.
    """
    start = (env.mass_scale, env.damping_scale)
    out = np.zeros((episodes, horizon))
    for e in range(episodes):
        env.set_dynamics(*start)
        obs = env.reset()
        for t in range(horizon):
            if change is not None and t == change[0]:
                env.set_dynamics(change[1], change[2])
            obs, r, term, trunc = env.step(policy(obs))
            out[e, t] = r
            if term or trunc:
                break
    env.set_dynamics(*start)
    return out


def walker2d_termination(obs, action, next_obs):
    """Walker2d-v5's unhealthy condition on the model's next state (z in (0.8, 2), |angle| < 1)."""
    del obs, action
    z, angle = next_obs[:, 0], next_obs[:, 1]
    healthy = (z > 0.8) & (z < 2.0) & (angle > -1.0) & (angle < 1.0)
    return ~healthy


def termination_fn(task: str) -> Callable | None:
    """The model-side termination for ``task`` as :class:`MujocoDynamicsEnv` builds it by default
    (None: its episodes never terminate, only truncate)."""
    if task not in TASKS:
        raise ValueError(f"task {task!r} is unknown; allowed: {', '.join(TASKS)}")
    return {"halfcheetah": None, "walker2d": walker2d_termination, "hopper": None}[task]
