"""CASCADE on the JAX grids (thesis 6.2.3, "Exploring Worlds"): their domains and their program.

**Domains.** CASCADE's grids are the registered curriculum domains
(:mod:`openended.ued.domain`): ``maze`` (:class:`openended.ued.domains.MazeDomain`),
``minigrid-fourrooms`` and ``minigrid-multiroom`` (:mod:`openended.ued.minigrid_domain`), each
with its default generator (DR), adapted by :class:`GridDomain` with what exploring needs on top
of the protocol: one level of the generator, the observation as a flat binary vector, the
agent's cell in a state and the cells state coverage counts. :data:`GRIDS` names them as
``--env`` does (maze, fourrooms, multiroom).

**Program.** :class:`GridProgram` runs a deployment's collection jitted end to end (every env
a fresh level, or the held-out levels), state coverage with
:func:`openended.envs.minigrid.coverage`, and the zero-shot test on the held-out levels.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.envs import minigrid as mg
from openended.envs.maze_gen import sample_dr
from openended.ued.config import TrainConfig
from openended.ued.domain import Domain
from openended.ued.domains import MazeDomain
from openended.ued.minigrid_domain import FourRoomsDomain, MultiRoomDomain
from openended.worldmodels.cascade_program import DATA_KEYS, CascadeConfig, CascadeProgram
from openended.worldmodels.rssm import feat, initial_state

# -- domains -----------------------------------------------------------------------------------


class GridDomain(Domain):
    """What CASCADE adds to a jittable :class:`~openended.ued.domain.Domain` (``env``,
    ``env_params``, ``num_actions``, ``sample(key, n)``) to explore it; mixed into a registered
    domain's class, built from the episode length (None: the domain's own):

    - ``sample_level(key)``: one level of the generator, such that ``sample(key, n)`` is
      ``vmap(sample_level)(split(key, n))`` (every env of a deployment draws its own);
    - ``obs_vec(obs)`` and ``obs_dim``: the observation as a flat binary vector (stored uint8);
    - ``position(state)``: the agent's cell ``int32[2]``, for state coverage;
    - ``walls(level)``: the wall map ``bool[H, W]`` (cells indexed like ``position``);
    - ``coverage_cells(level)``: the cells ``bool[H, W]`` coverage counts (its denominator);
    - ``max_steps``: the episode length.
    """

    obs_dim: int = 0
    max_steps: int = 0

    @property
    def params(self) -> Any:
        """The environment parameters (``env_params``)."""
        return self.env_params

    def sample_level(self, key: jax.Array) -> Any:
        raise NotImplementedError(f"grid domain {self.name!r} must define sample_level(key)")

    def obs_vec(self, obs: Any) -> jax.Array:
        raise NotImplementedError(f"grid domain {self.name!r} must define obs_vec(obs)")

    def position(self, state: Any) -> jax.Array:
        return state.agent_pos

    def walls(self, level: Any) -> jax.Array:
        return level.wall_map

    def coverage_cells(self, level: Any) -> jax.Array:
        """Default: every cell that is not a wall."""
        return ~level.wall_map

    def free_cells(self, level: Any) -> jax.Array:
        """Number of cells an agent could occupy in a level (coverage's denominator)."""
        return jnp.sum(self.coverage_cells(level))


class CascadeMaze(GridDomain, MazeDomain):
    """The registered maze (DR: 13 x 13, up to 60 walls) at CASCADE's horizon (default 250
    steps); coverage counts every free cell."""

    def __init__(self, max_steps: int | None = None):
        super().__init__(TrainConfig(max_episode_steps=max_steps or 250))
        self.max_steps = self.env_params.max_steps
        v = self.env_params.view_size
        self.obs_dim = v * v * 3 + 4

    def sample_level(self, key: jax.Array) -> Any:
        s, u = self.cfg.maze_size, self.cfg.ued
        return sample_dr(key, height=s, width=s, max_walls=u.max_walls)

    def obs_vec(self, obs: Any) -> jax.Array:
        d = jax.nn.one_hot(obs.agent_dir, 4)
        return jnp.concatenate([obs.image.reshape(-1), d]).astype(jnp.uint8)


class _CascadeMiniGrid(GridDomain):
    """A registered MiniGrid domain (official layouts), MiniGrid's horizon by default; coverage
    counts the cells reachable from the start through doors (a cell behind a wall is no
    state)."""

    N_OBJ, N_STATE = 11, 3  # MiniGrid's OBJECT_TO_IDX (unseen .. agent) and STATE_TO_IDX
    minigrid: str

    def __init__(self, max_steps: int | None = None):
        super().__init__(TrainConfig())
        if max_steps is not None:
            self.env_params = mg.check_params(max_steps, self.env_params.view_size)
        self.max_steps = self.env_params.max_steps
        v = self.env_params.view_size
        self.obs_dim = v * v * (self.N_OBJ + self.N_STATE) + 4

    def sample_level(self, key: jax.Array) -> mg.MiniGridLevel:
        return mg.DOMAINS[self.minigrid].sample(key)

    def obs_vec(self, obs: Any) -> jax.Array:
        # MiniGrid's (object, colour, state) view as one-hots of object and state. Colour is
        # dropped: in these two domains it only tells doors apart, and never changes what an
        # action does.
        obj = jax.nn.one_hot(obs.image[..., 0], self.N_OBJ)
        state = jax.nn.one_hot(obs.image[..., 2], self.N_STATE)
        d = jax.nn.one_hot(obs.agent_dir, 4)
        return jnp.concatenate([obj.reshape(-1), state.reshape(-1), d]).astype(jnp.uint8)

    def coverage_cells(self, level: mg.MiniGridLevel) -> jax.Array:
        return mg.reachable_cells(level)


class CascadeFourRooms(_CascadeMiniGrid, FourRoomsDomain):
    """The registered ``minigrid-fourrooms``, explored."""


class CascadeMultiRoom(_CascadeMiniGrid, MultiRoomDomain):
    """The registered ``minigrid-multiroom``, explored."""


GRIDS: dict[str, type[GridDomain]] = {
    "maze": CascadeMaze,
    "fourrooms": CascadeFourRooms,
    "multiroom": CascadeMultiRoom,
}
"""CASCADE's ``--env`` names of the grids, each a registered domain adapted by
:class:`GridDomain`. The walker (DeepMind Control, a host environment) has its own program,
:mod:`openended.worldmodels.cascade_walker`."""


def make_domain(name: str, max_steps: int | None = None) -> GridDomain:
    """The grid ``name`` (a key of :data:`GRIDS`) at episode length ``max_steps``."""
    if name not in GRIDS:
        raise ValueError(f"--env {name!r} is no grid; allowed: {', '.join(GRIDS)}")
    return GRIDS[name](max_steps)


# -- the program -------------------------------------------------------------------------------


class GridProgram(CascadeProgram):
    """A grid's jitted collection, state coverage and zero-shot test around the shared
    learners."""

    def __init__(self, cfg: CascadeConfig):
        self.domain = d = make_domain(cfg.env, cfg.max_steps)
        super().__init__(cfg, d.obs_dim, d.num_actions, continuous=False)
        self.tasks = ("reward",)  # the zero-shot tasks: the grids' one reward
        self.collect = jax.jit(self._collect_impl, static_argnames=("steps", "per_level"))
        self.zero_shot = jax.jit(self._zero_shot_impl, static_argnames=("n_reward", "n_task"))
        self.coverage_counts = jax.jit(self._coverage_counts_impl, static_argnames="eps")
        # held-out levels: drawn once from a key independent of the seed
        self.eval_levels = jax.jit(d.sample, static_argnums=1)(
            jax.random.key(2**31 - 1), max(cfg.eval_levels, 1)
        )

    # -- collection in the real environment -----------------------------------------------

    def _collect_impl(self, model, actors, key, random, *, steps: int, per_level: int):
        """Run the frozen policies (or uniform actions, where ``random``) for ``steps`` steps
        in each of ``num_envs`` envs on fresh levels (``per_level`` 0), or on the held-out
        levels: ``per_level`` rows per level, row e run by policy e mod B. ``random`` is traced,
        so deployment 0 and the rest share one compilation."""
        cfg, dom, rssm = self.cfg, self.domain, self.world.rssm
        env, params = dom.env, dom.env_params
        pop = jax.tree.leaves(actors)[0].shape[0]  # explorers, or 1 task policy
        fixed = per_level > 0
        if fixed:
            n_lv = self.eval_levels.agent_pos.shape[0]
            levels = jax.tree.map(lambda x: jnp.repeat(x, per_level, 0), self.eval_levels)
            who = jnp.tile(jnp.arange(per_level) % pop, n_lv)
            n = n_lv * per_level
        else:
            n = cfg.num_envs
            levels = None
            who = jnp.arange(n) // (n // pop)
        my_actor = jax.tree.map(lambda p: p[who], actors)

        def one_env(actor, level, k):
            k_lvl, k_reset, k_run = jax.random.split(k, 3)

            def new_level(kk):
                return level if fixed else dom.sample_level(kk)

            obs, st = env.reset_to_level(k_reset, new_level(k_lvl), params)
            carry = (
                st, dom.obs_vec(obs), jnp.int32(0), jnp.float32(0), jnp.bool_(False),
                jnp.bool_(True), jnp.bool_(False), initial_state(rssm.cfg),
            )  # fmt: skip

            def step(c, kk):
                st, ov, pa, r, term, first, done, h = c
                k_obs, k_act, k_env, k_lv, k_rs = jax.random.split(kk, 5)
                rec = {
                    "obs": ov, "prev_action": pa, "reward": r, "terminal": term,
                    "is_first": first, "pos": dom.position(st),
                }  # fmt: skip
                k_act, k_uniform = jax.random.split(k_act)
                embed = rssm.encode(model, ov.astype(jnp.float32))
                h, _ = rssm.obs_step(model, h, pa, embed, first, k_obs)
                action = jnp.where(
                    random,
                    jax.random.randint(k_uniform, (), 0, dom.num_actions),
                    self.explorers.act(actor, feat(h), k_act),
                )
                obs2, st2, r2, d2, info = env.step(k_env, st, action, params)
                obs0, st0 = env.reset_to_level(k_rs, new_level(k_lv), params)
                stepped = (st2, dom.obs_vec(obs2), action.astype(jnp.int32),
                           r2.astype(jnp.float32), jnp.asarray(info["solved"], bool),
                           jnp.bool_(False), jnp.asarray(d2, bool))  # fmt: skip
                reset = (st0, dom.obs_vec(obs0), jnp.int32(0), jnp.float32(0),
                         jnp.bool_(False), jnp.bool_(True), jnp.bool_(False))  # fmt: skip
                nxt = jax.tree.map(lambda a, b: jnp.where(done, a, b), reset, stepped)
                return (*nxt, h), rec

            _, recs = jax.lax.scan(step, carry, jax.random.split(k_run, steps))
            return recs

        keys = jax.random.split(key, n)
        if fixed:
            return jax.vmap(one_env)(my_actor, levels, keys)
        return jax.vmap(lambda a, k: one_env(a, None, k))(my_actor, keys)

    def _coverage_counts_impl(self, pos, is_first, *, eps: int) -> dict[str, jax.Array]:
        """Cells visited in the first episode of each of the ``[levels * eps, T]`` held-out
        records (``pos``, ``is_first`` from :meth:`_collect_impl` with ``per_level=eps``), per
        episode and per level (the union), by :func:`openended.envs.minigrid.coverage` over the
        domain's coverage cells; each level's number of coverage cells; and each explorer's
        visit counts ``[B, H, W]`` on level 0."""
        levels, pop = self.eval_levels, self.cfg.population
        n_lv, t = pos.shape[0] // eps, pos.shape[1]
        pos = pos.reshape(n_lv, eps, t, 2)
        first = (jnp.cumsum(is_first, 1) == 1).reshape(n_lv, eps, t)  # the first episode
        cells = jax.vmap(self.domain.coverage_cells)(levels)

        def count(level, where, p, ok):
            c = mg.coverage(level, p, ok, cells=where)
            return jnp.sum(c.visited & c.reachable)

        per_episode = jax.vmap(jax.vmap(count, (None, None, 0, 0)))(levels, cells, pos, first)
        union = jax.vmap(count)(levels, cells, pos, first)
        level0, cells0 = jax.tree.map(lambda x: x[0], (levels, cells))
        mine = (jnp.arange(eps) % pop)[None, :] == jnp.arange(pop)[:, None]  # [B, eps]
        visits = jax.vmap(
            lambda m: mg.coverage(level0, pos[0], first[0] & m[:, None], cells=cells0).counts
        )(mine)
        return {
            "episode": per_episode,
            "union": union,
            "cells": jnp.sum(cells, (1, 2)),
            "visits": visits,
        }

    def coverage(
        self, model, actors, key, random: bool
    ) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
        """State coverage of the deployment's policies: ``coverage_episodes`` episodes per
        held-out level, episode e run by explorer e mod B, so every method spends the same real
        episodes (P2E's one explorer runs them all). ``coverage`` is the union's share of the
        coverage cells (:meth:`GridDomain.coverage_cells`), ``coverage_per_explorer`` one
        episode's, both averaged over levels on the host in float64. Also the visit counts
        ``[B, H, W]`` of each explorer on held-out level 0 (figure 6.2 right) and its wall map."""
        cfg = self.cfg
        if cfg.eval_levels == 0:
            return {}, None
        eps = cfg.coverage_episodes
        recs = self.collect(model, actors, key, jnp.bool_(random), steps=self.domain.max_steps + 1,
                            per_level=eps)  # fmt: skip
        n = jax.device_get(self.coverage_counts(recs["pos"], recs["is_first"], eps=eps))
        union, single = 0.0, 0.0
        for lv in range(cfg.eval_levels):
            for e in range(eps):
                single += n["episode"][lv, e] / n["cells"][lv]
            union += n["union"][lv] / n["cells"][lv]
        walls = np.asarray(self.domain.walls(jax.tree.map(lambda x: x[0], self.eval_levels)))
        metrics = {
            "coverage": float(union / cfg.eval_levels),
            "coverage_per_explorer": float(single / (eps * cfg.eval_levels)),
        }
        return metrics, {"walls": walls, "visits": np.asarray(n["visits"], np.int32)}

    # -- zero-shot evaluation -------------------------------------------------------------

    def _task_target(self, batch: dict[str, jax.Array], task: jax.Array) -> jax.Array:
        """The reward labels of the zero-shot task in a batch (the grids have one task)."""
        del task
        return batch["reward"]

    def _zero_shot_impl(self, wm, data, filled, key, *, n_reward: int, n_task: int):
        """The task policy, tested on the held-out levels (one episode each)."""
        k_f, k_e = jax.random.split(key)
        actor, metrics = self._fit_task_impl(
            wm, data, filled, k_f, jnp.int32(0), n_reward=n_reward, n_task=n_task
        )
        recs = self._collect_impl(
            wm["model"], actor, k_e, jnp.bool_(False),
            steps=self.domain.max_steps + 1, per_level=1,
        )  # fmt: skip
        first = jnp.cumsum(recs["is_first"], 1) == 1
        ret = jnp.sum(recs["reward"] * first, 1)
        success, mean = jnp.mean(ret > 0), jnp.mean(ret)
        return {"zero_shot_success": success, "zero_shot_return": mean, **metrics}

    # -- what the job calls ---------------------------------------------------------------

    def empty_data(self, streams: int, steps: int) -> dict[str, np.ndarray]:
        """Room for ``streams`` streams of ``steps`` steps (observations are binary: uint8)."""
        n, t = streams, steps
        return {
            "obs": np.zeros((n, t, self.domain.obs_dim), np.uint8),
            "prev_action": np.zeros((n, t), np.int32),
            "reward": np.zeros((n, t), np.float32),
            "terminal": np.zeros((n, t), bool),
            "is_first": np.zeros((n, t), bool),
        }

    def collect_deployment(self, model, actors, key, random: bool) -> dict[str, np.ndarray]:
        """One deployment's streams ``[num_envs, T]`` on the host."""
        new = self.collect(
            model, actors, key, jnp.bool_(random), steps=self.steps_per_env, per_level=0
        )
        return {k: v for k, v in jax.device_get(new).items() if k in DATA_KEYS}

    def data_metrics(self, new: dict[str, np.ndarray]) -> dict[str, Any]:
        """What a deployment's data shows: episodes, and those that found the reward."""
        return {
            "episodes": int(np.sum(new["is_first"])),
            "rewarding_episodes": int(np.sum(new["reward"] > 0)),
        }

    def zero_shot_eval(self, wm, data, filled, key, n_reward: int, n_task: int) -> dict[str, float]:
        zs = self.zero_shot(wm, data, filled, key, n_reward=n_reward, n_task=n_task)
        return {k: float(v) for k, v in jax.device_get(zs).items()}
