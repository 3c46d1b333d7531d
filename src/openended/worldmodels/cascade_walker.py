"""CASCADE's "Exploring Behaviors" (thesis 6.2.3, figure 6.4) on DeepMind Control's walker.

The same deployment loop (:mod:`openended.worldmodels.cascade_run`) and learners
(:class:`openended.worldmodels.cascade_program.CascadeProgram`) as the grids
(:mod:`openended.worldmodels.cascade_grid`), with what a continuous-control body changes:

- **Actions** are 6 torques in [-1, 1]: the RSSM and the ensemble read them as vectors, and
  the explorers are tanh-Gaussian actor-critics that backpropagate through the imagined
  dynamics (:mod:`openended.worldmodels.cascade`).
- **Collection** runs on the host: ``num_envs`` dm_control walkers step one after another
  (:class:`openended.envs.dmc.WalkerBatch`), and each step calls one jitted function that
  filters the observations through the RSSM and samples every explorer's action. Deployment 0
  is uniform random actions: the thesis' **random** initial dataset (learning from scratch).
- **Labels, not coverage**: every step records the rewards of the four URLB tasks (stand,
  walk, run, flip), never shown to the world model or the explorers. A deployment reports how
  much of each task its data already contains (the mean normalised return of its complete
  episodes).
- **Zero-shot after each deployment**, for each task: a reward head is fitted on the frozen
  latents from that task's labels, a task policy is trained in imagination on it, and the
  policy is tested in ``eval_levels`` real episodes (start states drawn from a fixed seed,
  actions the policy's mode), scored as return / 1000 (:func:`openended.envs.dmc.normalised_score`).

Table D.3's walker protocol: 200k transitions per deployment, the initial dataset and two
reward-free deployments (``--deployments 3``), 5k model and 250 explorer updates, lambda 0.1
on random data. Only the random initial dataset is built here; the medium and expert ones
need a trained walker policy to collect them.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.envs import dmc
from openended.rl.sac import sac_act
from openended.worldmodels.cascade_program import CascadeConfig, CascadeProgram
from openended.worldmodels.rssm import feat, initial_state

EVAL_SEED = 2**20
"""Start states of the zero-shot test episodes: independent of the run's seed."""


class WalkerProgram(CascadeProgram):
    """The walker's collection, data layout and zero-shot test around the shared learners. Its
    state space has no cells: no coverage (the base's), data returns per task instead."""

    def __init__(self, cfg: CascadeConfig):
        super().__init__(cfg, dmc.OBS_DIM, dmc.ACT_DIM, continuous=True)
        self.tasks = dmc.TASKS
        self.act_step = jax.jit(self._act_impl)
        self.fit_task = jax.jit(self._fit_task_impl, static_argnames=("n_reward", "n_task"))

    def _act_impl(self, model, actors, h, prev_action, obs, is_first, key, random, mode):
        """One step of ``n`` walkers: the posterior from the new observations, then an action
        from each walker's own actor (``actors`` stacked ``[n]``), uniform where ``random``,
        the tanh of the mean where ``mode``."""
        rssm = self.world.rssm
        k_obs, k_act, k_u = jax.random.split(key, 3)
        h, _ = rssm.obs_step(model, h, prev_action, rssm.encode(model, obs), is_first, k_obs)
        f = feat(h)
        keys = jax.random.split(k_act, obs.shape[0])
        sampled = jax.vmap(self.explorers.act)(actors, f, keys)
        apply = self.explorers.actor.apply
        greedy = jax.vmap(lambda a, x, k: sac_act(a, apply, x, k, True))(actors, f, keys)
        action = jnp.where(mode, greedy, sampled)
        uniform = jax.random.uniform(k_u, action.shape, minval=-1.0, maxval=1.0)
        return h, jnp.where(random, uniform, action)

    def _run(self, model, actors, key, random: bool, steps: int, walkers: dmc.WalkerBatch,
             mode: bool = False) -> dict[str, np.ndarray]:  # fmt: skip
        """:func:`openended.envs.dmc.rollout` with every walker's actor acting on its RSSM
        posterior (the filter's state carried from record to record)."""
        carry = {"h": initial_state(self.world.rssm.cfg, (walkers.n,))}
        flags = jnp.bool_(random), jnp.bool_(mode)

        def policy(obs, prev, first, t):
            carry["h"], act = self.act_step(
                model, actors, carry["h"], prev, obs, first, jax.random.fold_in(key, t), *flags
            )
            return act

        return dmc.rollout(walkers, policy, steps)

    # -- what the job calls ---------------------------------------------------------------

    def empty_data(self, streams: int, steps: int) -> dict[str, np.ndarray]:
        n, t = streams, steps
        return {
            "obs": np.zeros((n, t, dmc.OBS_DIM), np.float32),
            "prev_action": np.zeros((n, t, dmc.ACT_DIM), np.float32),
            "reward": np.zeros((n, t), np.float32),  # reward-free: the model never sees a task
            "terminal": np.zeros((n, t), bool),  # the walker only times out
            "is_first": np.zeros((n, t), bool),
            "labels": np.zeros((n, t, len(self.tasks)), np.float32),
        }

    def collect_deployment(self, model, actors, key, random: bool) -> dict[str, np.ndarray]:
        cfg = self.cfg
        who = np.arange(cfg.num_envs) // (cfg.num_envs // cfg.population)
        mine = jax.tree.map(lambda p: p[who], actors)
        seed = int(jax.random.randint(key, (), 0, 2**30))
        walkers = dmc.WalkerBatch(cfg.num_envs, seed)
        try:
            rec = self._run(model, mine, key, random, self.steps_per_env, walkers)
        finally:
            walkers.close()
        n, t = rec["is_first"].shape
        rec["reward"] = np.zeros((n, t), np.float32)
        rec["terminal"] = np.zeros((n, t), bool)
        return rec

    def initial_dataset(self, path: str) -> tuple[dict[str, np.ndarray], str]:
        """Deployment 0 from a dataset file (medium or expert): its records and its kind."""
        from openended.worldmodels.walker_data import load_dataset

        data, meta = load_dataset(path)
        want = (self.cfg.num_envs, self.steps_per_env)
        got = data["is_first"].shape
        if got != want:
            raise ValueError(
                f"--initial-data {path}: {got[0]} streams of {got[1]} steps, but this run "
                f"collects {want[0]} of {want[1]} (--num-envs x --deployment-size / --num-envs)"
            )
        empty = self.empty_data(*want)
        missing = set(empty) - set(data)
        if missing:
            raise ValueError(f"--initial-data {path}: lacks {', '.join(sorted(missing))}")
        return {k: data[k].astype(v.dtype) for k, v in empty.items()}, str(meta.get("kind"))

    def data_metrics(self, new: dict[str, np.ndarray]) -> dict[str, Any]:
        """Episodes, and each task's mean normalised return over the complete episodes."""
        first = new["is_first"]
        ep = np.cumsum(first, 1)  # episode index per stream
        out: dict[str, Any] = {"episodes": int(first.sum())}
        for k, task in enumerate(self.tasks):
            rets = []
            for s in range(len(first)):
                # an episode is complete if a later one starts in the same stream
                for e in range(1, int(ep[s, -1])):
                    rets.append(new["labels"][s, ep[s] == e, k].sum())
            out[f"data_{task}"] = float(np.mean(dmc.normalised_score(rets))) if rets else None
        return out

    def _task_target(self, batch, task):
        return jnp.take(batch["labels"], task, axis=-1)

    def zero_shot_eval(self, wm, data, filled, key, n_reward: int, n_task: int) -> dict[str, float]:
        cfg, out, scores = self.cfg, {}, []
        episodes = max(cfg.eval_levels, 1)
        for k, task in enumerate(self.tasks):
            k_fit, k_test = jax.random.split(jax.random.fold_in(key, k))
            actor, m = self.fit_task(
                wm, data, filled, k_fit, jnp.int32(k), n_reward=n_reward, n_task=n_task
            )
            mine = jax.tree.map(lambda p: jnp.repeat(p, episodes, 0), actor)
            walkers = dmc.WalkerBatch(episodes, EVAL_SEED)
            try:
                rec = self._run(wm["model"], mine, k_test, False, walkers.agent_steps + 1,
                                walkers, mode=True)  # fmt: skip
            finally:
                walkers.close()
            score = dmc.normalised_score(rec["labels"][:, :, k].sum(1))
            out[f"zero_shot_{task}"] = float(score.mean())
            out[f"task_return_imagined_{task}"] = float(m["task_return_imagined"])
            out[f"reward_head_loss_{task}"] = float(m["reward_head_loss"])
            scores.append(score)
        out["zero_shot_score"] = float(np.mean(scores))
        return out
