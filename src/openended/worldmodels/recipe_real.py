"""The real environment of ``openended recipe``: the only place its loop takes real steps.

Two backends with one interface (``obs_dim``, ``act_dim``, ``explore``, ``collect``,
``evaluate``):

- ``pendulum``: the JAX Pendulum (``tiny`` preset), each call one jitted program;
- ``halfcheetah``: gymnasium MuJoCo HalfCheetah-v5 with scaled mass and damping (the thesis'
  task for table 6.2; ``benchmark`` preset), host loops: random explorers are
  :func:`mujoco_eval.random_dataset` on each dynamics setting, and the zero-shot grid is
  :func:`mujoco_eval.evaluate_mujoco_grid_batched` (every cell stepped together, one jitted
  policy call per step).

``explore(key, scales, steps)`` runs one uniform-action explorer per row of ``scales`` [n, 2]
(mass and damping factors) for ``steps`` real steps each, with resets every ``max_steps``;
``collect(key, actors, apply_fn, steps)`` runs one SAC policy (sampled actions) per row of the
stacked actor parameters ``actors`` on the training dynamics the same way (CASCADE's
explorers);
``evaluate(key, sac, model, ctx)`` is the mean return per test-grid cell (flattened row-major,
mass outer) of the deterministic policy, with Algorithm 12's context when ``ctx`` is given.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.envs.pendulum import Pendulum, make_params
from openended.rl.sac import SACState, sac_act
from openended.worldmodels.ensemble import EnsembleModel
from openended.worldmodels.evaluate import ContextConfig, evaluate_grid, grid_scales

TASKS = ("pendulum", "halfcheetah")


class PendulumReal:
    def __init__(self, max_steps: int, mass_scales, damping_scales, episodes: int, horizon: int):
        self.env, self.base = Pendulum(), make_params(max_steps=max_steps)
        self.obs_dim, self.act_dim = self.env.obs_dim, self.env.act_dim
        self.grid = (tuple(mass_scales), tuple(damping_scales))
        self.episodes, self.horizon = episodes, horizon
        self._explore = jax.jit(self._explore_jax, static_argnums=(2, 4))

    def explore(self, key: jax.Array, scales: np.ndarray, steps: int) -> dict[str, np.ndarray]:
        out = self._explore(key, jnp.asarray(scales, jnp.float32), steps)
        return jax.tree.map(np.asarray, out)

    def collect(self, key: jax.Array, actors, apply_fn, steps: int) -> dict[str, np.ndarray]:
        n = jax.tree.leaves(actors)[0].shape[0]
        out = self._explore(key, jnp.ones((n, 2), jnp.float32), steps, actors, apply_fn)
        return jax.tree.map(np.asarray, out)

    def _explore_jax(
        self, key: jax.Array, scales: jax.Array, steps: int, actors=None, apply_fn=None
    ):
        env, base, ad = self.env, self.base, self.act_dim

        def action(params, k, obs):
            if apply_fn is None:
                return jax.random.uniform(k, (ad,), minval=-1, maxval=1)
            return sac_act(params, apply_fn, obs[None], k)[0]

        def one(k, scale, params):
            p = base.replace(mass=base.mass * scale[0], damping=base.damping * scale[1])
            k0, ks = jax.random.split(k)
            obs, st = env.reset(k0, p)

            def step(c, k):
                obs, st = c
                ka, ke, kr = jax.random.split(k, 3)
                a = action(params, ka, obs)
                nxt, st2, r, done, info = env.step(ke, st, a, p)
                o0, s0 = env.reset(kr, p)
                c = jax.tree.map(lambda x, y: jnp.where(done, x, y), (o0, s0), (nxt, st2))
                return c, {
                    "obs": obs,
                    "action": a,
                    "reward": r,
                    "next_obs": nxt,
                    "done": info["terminal"],
                }

            return jax.lax.scan(step, (obs, st), jax.random.split(ks, steps))[1]

        out = jax.vmap(one)(jax.random.split(key, scales.shape[0]), scales, actors)
        return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), out)

    def evaluate(
        self, key: jax.Array, sac: SACState, model: EnsembleModel, ctx: ContextConfig | None
    ) -> np.ndarray:
        actor = sac.actor
        grid = evaluate_grid(
            key,
            self.env,
            self.base,
            *self.grid,
            self.episodes,
            self.horizon,
            actor.params,
            actor.apply_fn,
            model if ctx else None,
            ctx,
        )
        return grid.reshape(-1)


class CheetahReal:
    def __init__(self, max_steps: int, mass_scales, damping_scales, episodes: int, horizon: int):
        from openended.envs.mujoco import MujocoDynamicsEnv  # the mujoco extra

        self._make = lambda: MujocoDynamicsEnv("halfcheetah")
        self.env = self._make()
        self.obs_dim, self.act_dim = self.env.obs_dim, self.env.act_dim
        self.max_steps = max_steps
        self.grid = (tuple(mass_scales), tuple(damping_scales))
        self.episodes, self.horizon = episodes, horizon
        self._cells: list[Any] = []
        self._act: dict[Any, Any] = {}

    def explore(self, key: jax.Array, scales: np.ndarray, steps: int) -> dict[str, np.ndarray]:
        from openended.worldmodels.mujoco_eval import random_dataset

        seeds = np.asarray(jax.random.randint(key, (len(scales),), 0, 2**31 - 1))
        parts = []
        for (m, d), seed in zip(np.asarray(scales, float), seeds, strict=True):
            self.env.set_dynamics(float(m), float(d))
            parts.append(random_dataset(self.env, steps, int(seed), horizon=self.max_steps))
        self.env.set_dynamics(1.0, 1.0)
        return self._cat(parts)

    def collect(self, key: jax.Array, actors, apply_fn, steps: int) -> dict[str, np.ndarray]:
        from openended.worldmodels.mujoco_eval import policy_dataset

        if apply_fn not in self._act:
            # one compile per run: the step's key is folded in, not split on the host
            self._act[apply_fn] = jax.jit(
                lambda p, obs, k, t: sac_act(p, apply_fn, obs[None], jax.random.fold_in(k, t))[0]
            )
        policy = self._act[apply_fn]
        self.env.set_dynamics(1.0, 1.0)
        n = jax.tree.leaves(actors)[0].shape[0]
        k_seed, k_act = jax.random.split(key)
        seeds = np.asarray(jax.random.randint(k_seed, (n,), 0, 2**31 - 1))
        parts = []
        for i, (seed, k) in enumerate(zip(seeds, jax.random.split(k_act, n), strict=True)):
            params = jax.tree.map(lambda x, i=i: x[i], actors)
            act = lambda obs, t, p=params, k=k: np.asarray(policy(p, obs, k, t))
            parts.append(policy_dataset(self.env, act, steps, int(seed), horizon=self.max_steps))
        return self._cat(parts)

    @staticmethod
    def _cat(parts: list[dict]) -> dict[str, np.ndarray]:
        cat = lambda k: np.concatenate([p[k] for p in parts])
        return {
            "obs": cat("obs").astype(np.float32),
            "action": cat("action").astype(np.float32),
            "reward": cat("reward").astype(np.float32),
            "next_obs": cat("next_obs").astype(np.float32),
            "done": cat("terminal").astype(bool),
        }

    def evaluate(
        self, key: jax.Array, sac: SACState, model: EnsembleModel, ctx: ContextConfig | None
    ) -> np.ndarray:
        from openended.worldmodels.mujoco_eval import evaluate_mujoco_grid_batched

        cells = len(grid_scales(*self.grid)[0])
        self._cells += [self._make() for _ in range(cells - len(self._cells))]
        seed = int(jax.random.randint(key, (), 0, 2**30))
        actor = sac.actor
        grid = evaluate_mujoco_grid_batched(
            self._cells,
            actor.params,
            actor.apply_fn,
            model if ctx else None,
            ctx,
            *self.grid,
            self.episodes,
            self.horizon,
            seed,
        )
        return grid.reshape(-1)


def make_real(task: str, max_steps: int, mass_scales, damping_scales, episodes, horizon):
    """The real environment of a recipe run (``task`` in :data:`TASKS`)."""
    backends = {"pendulum": PendulumReal, "halfcheetah": CheetahReal}
    if task not in backends:
        raise ValueError(f"--task {task!r} is unknown; allowed: {', '.join(TASKS)}")
    return backends[task](max_steps, mass_scales, damping_scales, episodes, horizon)
