"""``openended cascade``: reward-free, deployment-efficient exploration (thesis 6.2.3).

One chunk of the driver is one deployment:

    collect   the frozen explorers (uniform random actions in deployment 0 and for Random) act
              in ``num_envs`` copies of the real environment, filtering their observations
              through the RSSM, for ``deployment_size`` transitions split evenly across the
              explorers; every episode is a fresh procedurally generated level
    coverage  the same frozen policies on each held-out level, ``coverage_episodes`` episodes
              per level shared by the explorers (the same number for every method)
    model     ``model_steps`` updates of the RSSM and the ensemble on all deployments' data
    explore   ``explorer_steps`` updates of the B explorers in imagination (eq. 6.9); none for
              Random

so a deployment's explorers are the ones trained after the previous deployment and nothing is
updated while they collect. The checkpoint after each deployment holds the model, the
explorers and the data, so ``--resume`` continues at the next deployment; a copy of the world
model goes to ``deployments/<d>/world_model.msgpack``.

Domains are one small table (:data:`DOMAINS`): MiniGrid FourRooms and MultiRoom-N4-S5 (the
thesis' "Exploring Worlds", ``envs/minigrid.py``) and the UED maze.
Data layout: streams ``[num_envs * deployments, T]`` (T = deployment_size / num_envs) in
DreamerV2's step convention (see :mod:`openended.worldmodels.rssm`); observations are stored
as uint8 (each domain's observation vector is binary).
"""

from __future__ import annotations

import dataclasses
import functools
import io
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import flax.linen as nn
import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import optax

from openended import driver, runs
from openended.atomic import atomic_write_bytes
from openended.rl.mlp import MLP
from openended.worldmodels.cascade import (
    DisagreementConfig,
    ExplorerConfig,
    Explorers,
    WorldModel,
    cascade_mask,
    objective_weights,
)
from openended.worldmodels.rssm import RSSMConfig, feat, initial_state

# -- domains -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Domain:
    """What the deployment loop needs of an environment family."""

    env: Any
    params: Any
    sample_level: Callable[[jax.Array], Any]
    """A fresh training level (procedural generation)."""
    obs_vec: Callable[[Any], jax.Array]
    """The observation as a flat binary vector (stored as uint8)."""
    obs_dim: int
    num_actions: int
    position: Callable[[Any], jax.Array]
    """The agent's cell ``int32[2]`` in an env state, for state coverage."""
    walls: Callable[[Any], jax.Array]
    """A level's wall map ``bool[H, W]`` (cells indexed like :attr:`position`), for pictures."""
    free_cells: Callable[[Any], jax.Array]
    """Number of cells an agent could occupy in a level (coverage's denominator)."""
    max_steps: int


def _maze(max_steps: int) -> Domain:
    from openended.envs.maze import Maze, MazeParams
    from openended.envs.maze_gen import sample_dr

    env = Maze()
    params = MazeParams(max_steps=max_steps)
    v = params.view_size

    def obs_vec(obs):
        d = jax.nn.one_hot(obs.agent_dir, 4)
        return jnp.concatenate([obs.image.reshape(-1), d]).astype(jnp.uint8)

    return Domain(
        env=env,
        params=params,
        sample_level=sample_dr,
        obs_vec=obs_vec,
        obs_dim=v * v * 3 + 4,
        num_actions=env.num_actions,
        position=lambda s: s.agent_pos,
        walls=lambda lv: lv.wall_map,
        free_cells=lambda lv: jnp.sum(~lv.wall_map),
        max_steps=max_steps,
    )


def _minigrid(name: str, max_steps: int | None) -> Domain:
    from openended.envs import minigrid as mg

    env, params, sample = mg.make_minigrid(name)
    if max_steps is not None:
        params = mg.check_params(max_steps, params.view_size)
    v = params.view_size
    n_obj, n_state = 11, 3  # MiniGrid's OBJECT_TO_IDX (unseen .. agent) and STATE_TO_IDX

    def obs_vec(obs):
        # MiniGrid's (object, colour, state) view as one-hots of object and state. Colour is
        # dropped: in these two domains it only tells doors apart, and never changes what an
        # action does.
        obj = jax.nn.one_hot(obs.image[..., 0], n_obj)
        state = jax.nn.one_hot(obs.image[..., 2], n_state)
        d = jax.nn.one_hot(obs.agent_dir, 4)
        return jnp.concatenate([obj.reshape(-1), state.reshape(-1), d]).astype(jnp.uint8)

    return Domain(
        env=env,
        params=params,
        sample_level=sample,
        obs_vec=obs_vec,
        obs_dim=v * v * (n_obj + n_state) + 4,
        num_actions=env.num_actions,
        position=lambda s: s.agent_pos,
        walls=lambda lv: lv.wall_map,
        # The cells reachable from the start through doors: a cell behind a wall is no state.
        free_cells=lambda lv: jnp.sum(mg.reachable_cells(lv)),
        max_steps=params.max_steps,
    )


# name -> builder(max_steps or None for the domain's default): the JAX grid domains. The walker
# (DeepMind Control, a host environment) has its own program, worldmodels/cascade_walker.py.
DOMAINS: dict[str, Callable[[int | None], Domain]] = {
    "maze": lambda max_steps: _maze(max_steps or 250),
    "fourrooms": lambda max_steps: _minigrid("fourrooms", max_steps),
    "multiroom": lambda max_steps: _minigrid("multiroom", max_steps),
}
ENVS = (*DOMAINS, "walker")

# Table D.3 per environment: (CASCADE weight lambda, deployments, offline model train steps,
# explorer train steps). The maze is FourRooms' stand-in. The walker's lambda is the one for
# random data (0.3 for medium and expert data), and its deployments count the initial dataset
# and the 2 reward-free deployments after it.
TABLE_D3 = {
    "maze": (0.1, 5, 20_000, 10_000),
    "fourrooms": (0.1, 5, 20_000, 10_000),
    "multiroom": (0.3, 5, 20_000, 10_000),
    "walker": (0.1, 3, 5_000, 250),
}


def make_domain(name: str, max_steps: int | None = None) -> Domain:
    if name not in DOMAINS:
        raise ValueError(f"--env {name!r} unknown; allowed: {', '.join(ENVS)}")
    return DOMAINS[name](max_steps)


# -- config ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CascadeConfig:
    """Reward-free deployments with a population of explorers in a learned world model. The
    defaults are table D.3's MiniGrid protocol (5 deployments of 200k transitions, 20k model and
    10k explorer updates) and DreamerV2's batch of 16 sequences of 50 steps."""

    method: Literal["cascade", "p2e", "pp2e", "random"] = "cascade"
    env: str = "fourrooms"
    """The domain, a key of cascade_run.DOMAINS: fourrooms, multiroom (MiniGrid) or maze."""
    deployments: int | None = None
    """The budget: reward-free deployments, the first one random; default table D.3's for the
    domain (MiniGrid 5; the walker 3: its initial dataset and 2 more)."""
    deployment_size: int = 200_000
    """Transitions collected per deployment (table D.3's batch size), split across explorers."""
    population: int | None = None
    """Explorers B; default 10 (the published CASCADE MiniGrid configs), 1 for P2E."""
    lam: float | None = None
    """CASCADE weight lambda of PopDiv; default table D.3's value for the domain."""
    model_steps: int | None = None
    """World-model (RSSM + ensemble) updates after each deployment; default table D.3's for
    the domain (MiniGrid 20k, walker 5k)."""
    explorer_steps: int | None = None
    """Updates of all explorers in imagination after each deployment; default table D.3's
    (MiniGrid 10k, walker 250)."""
    num_envs: int = 10
    """Parallel environment copies per deployment (a multiple of the population)."""
    batch_size: int = 16
    """Sequences per batch (DreamerV2: 16)."""
    seq_len: int = 50
    """Steps per sequence (DreamerV2: 50)."""
    max_steps: int | None = None
    """Episode length; default the domain's own (the maze: 250)."""
    eval_levels: int = 8
    """Held-out levels for state coverage and zero-shot tests (drawn once, seed-independent);
    the walker: zero-shot test episodes per task."""
    coverage_episodes: int | None = None
    """Episodes per held-out level for state coverage, shared by the explorers (explorer
    e mod B runs episode e); default max(10, B). Methods compared must share it: then each
    spends the same real episodes, whatever its population (P2E's one explorer runs all)."""
    initial_data: str | None = None
    """The walker: a dataset file (``worldmodels.walker_data``: medium or expert) that is
    deployment 0 instead of uniform random actions; it must hold ``num_envs`` streams of
    ``deployment_size / num_envs`` steps. Table D.3's lambda is then 0.3."""
    zero_shot_reward_steps: int = 5_000
    """Updates of the task reward head on the frozen latents, after each deployment."""
    zero_shot_task_steps: int = 10_000
    """Updates of the task policy in imagination (0: no zero-shot evaluation)."""
    zero_shot_every: int = 1
    """Zero-shot test after every K-th deployment (deployment d when d + 1 is a multiple of K)
    and after the last; 1 (the thesis' curves): after each. Skipping one changes nothing
    else in the run (its random keys are its own)."""
    seed: int = 0
    rssm: RSSMConfig = field(default_factory=lambda: RSSMConfig(reward_scale=0.0))
    """Reward-free: the world model's own reward head is off (scale 0), so the latents never
    see rewards; zero-shot evaluation fits a separate head on them."""
    disagreement: DisagreementConfig = field(default_factory=DisagreementConfig)
    explorer: ExplorerConfig = field(default_factory=ExplorerConfig)

    def resolved(self) -> CascadeConfig:
        """The config with ``population`` and ``lam`` filled in, checked."""
        pop = self.population
        if pop is None:
            pop = 1 if self.method == "p2e" else 10
        if self.method == "p2e" and pop != 1:
            raise ValueError(f"--population {pop}: P2E is one explorer; use pp2e for several")
        if self.env not in ENVS:
            raise ValueError(f"--env {self.env!r} unknown; allowed: {', '.join(ENVS)}")
        lam, deployments, model_steps, explorer_steps = TABLE_D3[self.env]
        if self.initial_data is not None:
            lam = 0.3  # table D.3: walker, medium or expert data
        cfg = dataclasses.replace(
            self,
            population=pop,
            lam=lam if self.lam is None else self.lam,
            deployments=deployments if self.deployments is None else self.deployments,
            model_steps=model_steps if self.model_steps is None else self.model_steps,
            explorer_steps=explorer_steps if self.explorer_steps is None else self.explorer_steps,
            coverage_episodes=(
                max(10, pop) if self.coverage_episodes is None else self.coverage_episodes
            ),
        )
        cfg.validate()
        return cfg

    def validate(self) -> None:
        if self.env not in ENVS:
            raise ValueError(f"--env {self.env!r} unknown; allowed: {', '.join(ENVS)}")
        objective_weights(self.method, float(self.lam if self.lam is not None else 0.0))
        if self.initial_data is not None:
            if self.env != "walker":
                raise ValueError(
                    f"--initial-data {self.initial_data!r}: only the walker starts from a "
                    f"dataset (--env {self.env!r} collects deployment 0 with random actions)"
                )
            if not Path(self.initial_data).is_file():
                raise ValueError(f"--initial-data {self.initial_data!r}: no such file")
        for name in (
            "deployments", "deployment_size", "num_envs", "batch_size", "seq_len",
            "zero_shot_every", "coverage_episodes",
        ):  # fmt: skip
            v = getattr(self, name)
            if v is None and name in ("deployments", "coverage_episodes"):
                continue  # filled in by resolved()
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"--{name.replace('_', '-')} {v!r} must be a positive integer")
        for name in (
            "model_steps", "explorer_steps", "eval_levels", "zero_shot_reward_steps",
            "zero_shot_task_steps",
        ):  # fmt: skip
            v = getattr(self, name)
            if v is None and name in ("model_steps", "explorer_steps"):
                continue  # table D.3's, filled in by resolved()
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"--{name.replace('_', '-')} {v!r} must be an integer >= 0")
        pop = self.population or 1
        if pop < 1:
            raise ValueError(f"--population {pop} must be at least 1")
        if self.num_envs % pop:
            raise ValueError(
                f"--num-envs {self.num_envs} must be a multiple of --population {pop} "
                "(each explorer gets the same number of environments)"
            )
        if self.deployment_size % self.num_envs:
            raise ValueError(
                f"--deployment-size {self.deployment_size} must be a multiple of --num-envs "
                f"{self.num_envs}"
            )
        if self.deployment_size // self.num_envs < self.seq_len:
            raise ValueError(
                f"--deployment-size {self.deployment_size} / --num-envs {self.num_envs} = "
                f"{self.deployment_size // self.num_envs} steps per stream is shorter than "
                f"--seq-len {self.seq_len}"
            )


# -- the job -----------------------------------------------------------------------------------


@dataclass
class CascadeState:
    train: dict[str, Any]
    """Pytree: ``wm`` (RSSM, ensemble, optimisers) and ``explorers``."""
    data: dict[str, np.ndarray]
    """Host arrays ``[streams, T, ...]``; the first ``deployment * num_envs`` streams are filled."""
    deployment: int
    found: int
    """Rewarding episodes found so far, over all deployments."""


DATA_KEYS = ("obs", "prev_action", "reward", "terminal", "is_first")


class CascadeProgram:
    """The jitted parts of a deployment for one (resolved) config: collection in the real
    environment, state coverage, world-model and explorer training."""

    def __init__(self, cfg: CascadeConfig):
        self.domain = d = make_domain(cfg.env, cfg.max_steps)
        self._build(cfg, d.obs_dim, d.num_actions, continuous=False)
        self.tasks = ("reward",)  # the zero-shot tasks: the grids' one reward
        self.collect = jax.jit(self._collect_impl, static_argnames=("steps", "per_level"))
        self.zero_shot = jax.jit(self._zero_shot_impl, static_argnames=("n_reward", "n_task"))
        # held-out levels: drawn once from a key independent of the seed
        keys = jax.random.split(jax.random.key(2**31 - 1), max(cfg.eval_levels, 1))
        self.eval_levels = jax.jit(jax.vmap(d.sample_level))(keys)

    def _build(self, cfg: CascadeConfig, obs_dim: int, num_actions: int, continuous: bool):
        """The learners every domain shares: world model, explorers, task policy, reward head."""
        self.cfg = cfg
        self.world = WorldModel.create(cfg.rssm, cfg.disagreement, obs_dim, num_actions, continuous)
        self.explorers = Explorers(cfg.explorer, self.world, cfg.population)
        self.w_info, self.w_div, use_mask = objective_weights(cfg.method, cfg.lam)
        pop = cfg.population
        self.mask = cascade_mask(pop) if use_mask else jnp.zeros((pop, pop), bool)
        self.steps_per_env = cfg.deployment_size // cfg.num_envs
        self.train_model = jax.jit(self._train_model_impl, static_argnames="n")
        self.train_explorers = jax.jit(self._train_explorers_impl, static_argnames="n")
        self.task = Explorers(cfg.explorer, self.world, 1)
        self.reward_net = MLP(cfg.rssm.mlp, 1, activation=nn.elu)
        self.reward_opt = self.world.rssm.optimizer
        self.init = jax.jit(
            lambda k_wm, k_ex: {"wm": self.world.init(k_wm), "explorers": self.explorers.init(k_ex)}
        )  # un-jitted, flax's init runs op by op: seconds on a CPU

    def keys(self, seed: int, d: int) -> jax.Array:
        """Deployment d's keys (collect, coverage, model, explorers, zero-shot): a function of
        the seed and d alone, so a resumed run repeats an uninterrupted one."""
        return jax.random.split(jax.random.fold_in(jax.random.key(seed), d + 1), 5)

    # -- collection in the real environment -----------------------------------------------

    def _collect_impl(self, model, actors, key, random, *, steps: int, per_level: int):
        """Run the frozen policies (or uniform actions, where ``random``) for ``steps`` steps
        in each of ``num_envs`` envs on fresh levels (``per_level`` 0), or on the held-out
        levels: ``per_level`` rows per level, row e run by policy e mod B. ``random`` is traced,
        so deployment 0 and the rest share one compilation."""
        cfg, dom, rssm = self.cfg, self.domain, self.world.rssm
        env, params = dom.env, dom.params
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

    def coverage(
        self, model, actors, key, random: bool
    ) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
        """State coverage of the deployment's policies: ``coverage_episodes`` episodes per
        held-out level, episode e run by explorer e mod B, so every method spends the same real
        episodes (P2E's one explorer runs them all). ``coverage`` is the union's share of the
        free cells, ``coverage_per_explorer`` one episode's. Also the visit counts ``[B, H, W]``
        of each explorer on held-out level 0 (figure 6.2 right) and its wall map."""
        cfg = self.cfg
        if cfg.eval_levels == 0:
            return {}, None
        eps, pop = cfg.coverage_episodes, cfg.population
        recs = jax.device_get(
            self.collect(model, actors, key, jnp.bool_(random), steps=self.domain.max_steps + 1,
                         per_level=eps)
        )  # fmt: skip
        first_ep = np.cumsum(recs["is_first"], 1) == 1  # [n, T]: steps of the first episode
        free = np.asarray(jax.jit(jax.vmap(self.domain.free_cells))(self.eval_levels))
        union, single = 0.0, 0.0
        for lv in range(cfg.eval_levels):
            cells = set()
            for e in range(eps):
                r = lv * eps + e
                mine = {tuple(p) for p in recs["pos"][r][first_ep[r]]}
                single += len(mine) / free[lv]
                cells |= mine
            union += len(cells) / free[lv]
        walls = np.asarray(self.domain.walls(jax.tree.map(lambda x: x[0], self.eval_levels)))
        visits = np.zeros((pop, *walls.shape), np.int32)
        for e in range(eps):  # level 0's rows
            pos = recs["pos"][e][first_ep[e]]
            np.add.at(visits[e % pop], (pos[:, 0], pos[:, 1]), 1)
        metrics = {
            "coverage": float(union / cfg.eval_levels),
            "coverage_per_explorer": float(single / (eps * cfg.eval_levels)),
        }
        return metrics, {"walls": walls, "visits": visits}

    # -- training -------------------------------------------------------------------------

    def _sample_batch(self, data, filled, key):
        """DreamerV2's batch: ``batch_size`` random windows of ``seq_len`` steps, time-major;
        the first step of each is treated as an episode start (zero recurrent state)."""
        cfg = self.cfg
        k_s, k_t = jax.random.split(key)
        stream = jax.random.randint(k_s, (cfg.batch_size,), 0, filled)
        start = jax.random.randint(k_t, (cfg.batch_size,), 0, self.steps_per_env - cfg.seq_len + 1)

        def window(x):
            def one(s, t):
                return jax.lax.dynamic_slice_in_dim(x[s], t, cfg.seq_len, 0)

            return jnp.swapaxes(jax.vmap(one)(stream, start), 0, 1)

        batch = {k: window(v) for k, v in data.items()}
        batch["obs"] = batch["obs"].astype(jnp.float32)
        batch["is_first"] = batch["is_first"].at[0].set(True)
        return batch

    def _train_model_impl(self, wm, data, filled, key, *, n: int):
        def step(wm, k):
            k_b, k_m = jax.random.split(k)
            return self.world.train_step(wm, self._sample_batch(data, filled, k_b), k_m)

        wm, metrics = jax.lax.scan(step, wm, jax.random.split(key, n))
        tail = max(1, n // 10)  # the mean over the last tenth of the updates
        return wm, jax.tree.map(lambda m: m[-tail:].mean(), metrics)

    def _starts(self, wm, data, filled, key):
        """Imagination start states: the frozen posterior over a batch, flattened (``[N]``)."""
        k_b, k_o, k_p = jax.random.split(key, 3)
        batch = self._sample_batch(data, filled, k_b)
        post, _ = self.world.rssm.observe(
            wm["model"], batch["obs"], batch["prev_action"], batch["is_first"], k_o
        )
        start = jax.tree.map(lambda x: jax.lax.stop_gradient(x.reshape(-1, *x.shape[2:])), post)
        n_start = self.cfg.explorer.starts
        if 0 < n_start < start.deter.shape[0]:
            pick = jax.random.permutation(k_p, start.deter.shape[0])[:n_start]
            start = jax.tree.map(lambda x: x[pick], start)
        return start, batch, post

    def _train_explorers_impl(self, wm, explorers, data, filled, key, *, n: int):
        objective = self.explorers.objective(wm, self.mask, self.w_info, self.w_div)

        def step(pop, k):
            k_s, k_i = jax.random.split(k)
            start, _, _ = self._starts(wm, data, filled, k_s)
            return self.explorers.train_step(wm, pop, start, k_i, objective)

        explorers, metrics = jax.lax.scan(step, explorers, jax.random.split(key, n))
        tail = max(1, n // 10)
        return explorers, jax.tree.map(lambda m: m[-tail:].mean(0), metrics)

    # -- zero-shot evaluation -------------------------------------------------------------

    def _task_target(self, batch: dict[str, jax.Array], task: jax.Array) -> jax.Array:
        """The reward labels of the zero-shot task in a batch (the grids have one task)."""
        del task
        return batch["reward"]

    def _fit_task_impl(self, wm, data, filled, key, task, *, n_reward: int, n_task: int):
        """The thesis' zero-shot recipe up to the test: reward labels are given, a reward head
        is fitted on the frozen world model's posterior features, and a task policy is trained
        in imagination on it. ``task`` picks the labels (traced: one compilation for all)."""
        sg = jax.lax.stop_gradient
        k_h, k_p, k_r, k_t = jax.random.split(key, 4)
        head = self.reward_net.init(k_h, jnp.zeros((1, self.world.rssm.cfg.feat_size)))

        def head_loss(h, f, r):
            return 0.5 * jnp.mean((self.reward_net.apply(h, f)[..., 0] - r) ** 2)

        def r_step(c, k):
            h, opt = c
            _, batch, post = self._starts(wm, data, filled, k)
            target = self._task_target(batch, task)
            loss, g = jax.value_and_grad(head_loss)(h, sg(feat(post)), target)
            upd, opt = self.reward_opt.update(g, opt, h)
            return (optax.apply_updates(h, upd), opt), loss

        (head, _), losses = jax.lax.scan(
            r_step, (head, self.reward_opt.init(head)), jax.random.split(k_r, n_reward)
        )

        def task_reward(states, actions):
            r = self.reward_net.apply(head, feat(states)[:, 1:])[..., 0]  # reward of t -> t+1
            return r, {"task_return": r.sum(1).mean(1)}

        def t_step(pop, k):
            k_s, k_i = jax.random.split(k)
            start, _, _ = self._starts(wm, data, filled, k_s)
            return self.task.train_step(wm, pop, start, k_i, task_reward)

        task_pop, m = jax.lax.scan(t_step, self.task.init(k_p), jax.random.split(k_t, n_task))
        tail = max(1, n_task // 10)
        metrics = {
            "reward_head_loss": losses[-max(1, n_reward // 10) :].mean(),
            "task_return_imagined": m["task_return"][-tail:].mean(),
        }
        return task_pop["actor"], metrics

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


@functools.lru_cache(maxsize=8)
def program(cfg: CascadeConfig) -> CascadeProgram:
    if cfg.env == "walker":
        from openended.worldmodels.cascade_walker import WalkerProgram

        return WalkerProgram(cfg)
    return CascadeProgram(cfg)


class CascadeJob(driver.Job):
    spec = driver.RunSpec("cascade", budget="deployments", unit="deployments", primary="coverage")
    watch = ("model_loss", "recon", "kl", "ensemble_loss", "actor_loss", "critic_loss")

    def __init__(self, cfg: CascadeConfig):
        self.cfg = cfg = cfg.resolved()
        self.chunk = 1
        # the compiled programs do not depend on the budget or the seed: a resumed run in the
        # same process (tests, sweeps) reuses them
        self.prog = program(dataclasses.replace(cfg, deployments=1, seed=0, zero_shot_every=1))
        self.steps_per_env = self.prog.steps_per_env

    @property
    def label(self) -> str:
        return self.cfg.method  # "p2e seed 2", not "cascade seed 2"

    # -- state ----------------------------------------------------------------------------

    def init(self) -> CascadeState:
        k_wm, k_ex = jax.random.split(jax.random.key(self.cfg.seed))
        return CascadeState(self.prog.init(k_wm, k_ex), self._empty_data(self.budget), 0, 0)

    def _empty_data(self, deployments: int) -> dict[str, np.ndarray]:
        return self.prog.empty_data(deployments * self.cfg.num_envs, self.steps_per_env)

    def progress(self, state: CascadeState) -> int:
        return state.deployment

    def checkpoint(self, state: CascadeState):
        filled = state.deployment * self.cfg.num_envs
        host = {
            "data": {k: v[:filled] for k, v in state.data.items()},
            "deployment": state.deployment,
            "found": state.found,
        }
        return state.train, host

    def restore(self, template: CascadeState, tree, host) -> CascadeState:
        data = self._empty_data(max(self.budget, int(host["deployment"])))
        for k in data:
            saved = np.asarray(host["data"][k])
            data[k][: len(saved)] = saved
        return CascadeState(tree, data, int(host["deployment"]), int(host["found"]))

    def extend(self, state: CascadeState, budget: int) -> CascadeState:
        need = budget * self.cfg.num_envs
        if len(state.data["obs"]) < need:  # a raised budget: room for the new deployments
            data = self._empty_data(budget)
            for k in data:
                data[k][: len(state.data[k])] = state.data[k]
            state = dataclasses.replace(state, data=data)
        return state

    # -- one deployment -------------------------------------------------------------------

    def advance(self, state: CascadeState, limit: int):
        cfg, d = self.cfg, state.deployment
        k_col, k_cov, k_model, k_expl, k_zero = self.prog.keys(cfg.seed, d)
        random = d == 0 or cfg.method == "random"
        train = state.train
        model, actors = train["wm"]["model"], train["explorers"]["actor"]

        t0 = time.perf_counter()
        if d == 0 and cfg.initial_data is not None:
            new, kind = self.prog.initial_dataset(cfg.initial_data)
        else:
            new, kind = self.prog.collect_deployment(model, actors, k_col, random), None
        seconds = {"collect": time.perf_counter() - t0}
        lo, hi = d * cfg.num_envs, (d + 1) * cfg.num_envs
        for k in state.data:
            state.data[k][lo:hi] = new[k]
        cov, heat = self.prog.coverage(model, actors, k_cov, random)
        found = self.prog.data_metrics(new)
        rewarding = found.get("rewarding_episodes", 0)
        row: dict[str, Any] = {
            "deployment": d,
            "policy": f"dataset: {kind}" if kind else ("random" if random else cfg.method),
            "transitions": (d + 1) * cfg.deployment_size,
            **found,
            "rewarding_total": state.found + rewarding,
            **cov,
        }

        data = {k: jnp.asarray(v) for k, v in state.data.items()}
        filled = jnp.int32(hi)
        wm = train["wm"]
        if cfg.model_steps:
            t0 = time.perf_counter()
            wm, m = self.prog.train_model(wm, data, filled, k_model, n=cfg.model_steps)
            m = jax.device_get(m)
            seconds["model"] = time.perf_counter() - t0
            row.update({k: float(v) for k, v in m.items()})
        explorers = train["explorers"]
        if cfg.explorer_steps and cfg.method != "random":
            t0 = time.perf_counter()
            explorers, m = self.prog.train_explorers(
                wm, explorers, data, filled, k_expl, n=cfg.explorer_steps
            )
            m = jax.device_get(m)
            seconds["explorers"] = time.perf_counter() - t0
            for k, v in m.items():
                row[k] = float(np.mean(v))
                if k in ("infogain", "popdiv"):
                    row[f"{k}_per_explorer"] = [float(x) for x in v]
        last = d + 1 == self.budget
        if cfg.zero_shot_task_steps and ((d + 1) % cfg.zero_shot_every == 0 or last):
            t0 = time.perf_counter()
            zs = self.prog.zero_shot_eval(
                wm, data, filled, k_zero, cfg.zero_shot_reward_steps, cfg.zero_shot_task_steps
            )
            row.update(zs)
            seconds["zero_shot"] = time.perf_counter() - t0
        # wall-clock numbers under a timing key, so resumed and uninterrupted logs compare
        row["phase_seconds"] = seconds
        train = {"wm": wm, "explorers": explorers}
        self._save_world_model(d, wm)
        if heat is not None:
            _save_heatmaps(Path(self.run_dir) / "deployments" / f"{d}", heat, row["policy"])
        state = CascadeState(train, state.data, d + 1, state.found + rewarding)
        return state, row

    def _save_world_model(self, d: int, wm: dict[str, Any]) -> None:
        path = Path(self.run_dir) / "deployments" / f"{d}" / "world_model.msgpack"
        path.parent.mkdir(parents=True, exist_ok=True)
        tree = {"model": wm["model"], "ensemble": wm["ensemble"]}
        atomic_write_bytes(path, flax.serialization.to_bytes(jax.device_get(tree)))

    # -- the end --------------------------------------------------------------------------

    def finish(self, run_dir: Path, state: CascadeState) -> dict[str, Any]:
        rows = [r for r in runs.MetricsLog(run_dir).read() if "deployment" in r]
        keys = ["coverage", "coverage_per_explorer", "rewarding_episodes", "rewarding_total"]
        keys += sorted({k for r in rows for k in r if k.startswith(("zero_shot_", "data_"))})
        curve = {k: [r.get(k) for r in rows] for k in keys}
        last = rows[-1] if rows else {}
        return {
            "method": self.cfg.method,
            "env": self.cfg.env,
            "population": self.cfg.population,
            "lam": self.cfg.lam,
            "coverage": last.get("coverage"),
            "rewarding_total": state.found,
            "zero_shot_success": last.get("zero_shot_success"),
            "zero_shot_score": last.get("zero_shot_score"),
            "per_deployment": curve,
        }

    def after_eval(self, run_dir: Path, state: CascadeState, result: dict[str, Any]) -> None:
        from openended.worldmodels.cascade_report import write_cascade_report

        write_cascade_report(run_dir)

    def postfix(self, row):
        out = {}
        if "coverage" in row:
            out["cov"] = f"{row['coverage']:.3f}"
        if "model_loss" in row:
            out["model"] = f"{row['model_loss']:.3g}"
        return out

    def summary(self, result):
        score = result.get("zero_shot_score")
        if isinstance(score, float):  # the walker
            return f"zero-shot score {score:.3f} (mean over stand, walk, run, flip)"
        cov = result.get("coverage")
        cov_s = f"coverage {cov:.3f}, " if isinstance(cov, float) else ""
        return f"{cov_s}rewarding episodes {result.get('rewarding_total')}"


def _save_heatmaps(folder: Path, heat: dict[str, np.ndarray], policy: str) -> None:
    """``coverage.npz`` (visit counts per explorer on held-out level 0, walls) and
    ``coverage.png``, one panel per explorer (figure 6.2 right)."""
    from openended.evaluate.plots import new_figure, save_figure

    folder.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, **heat)
    atomic_write_bytes(folder / "coverage.npz", buf.getvalue())
    visits, walls = heat["visits"], heat["walls"]
    n = len(visits)
    fig = new_figure(1.6 * n + 0.6, 2.0)
    axes = fig.subplots(1, n, squeeze=False)[0]
    for i, ax in enumerate(axes):
        img = np.ma.masked_where(walls | (visits[i] == 0), np.log1p(visits[i]))  # white: unvisited
        ax.imshow(np.where(walls, 1.0, np.nan), cmap="Greys", vmin=0, vmax=1)
        ax.imshow(img, cmap="viridis")
        ax.set_title(f"{policy} {i + 1}", fontsize=7)
        ax.set_xticks([])
        ax.set_yticks([])
    save_figure(fig, folder / "coverage.png")


def cascade_main(argv: list[str]) -> int:
    """``openended cascade``: CASCADE | P2E | PP2E | Random reward-free deployments."""
    from openended.commands import run_command

    doc = (
        "Reward-free, deployment-efficient exploration (thesis 6.2.3): a population of explorers "
        "trained in a DreamerV2-style world model on lam * PopDiv + (1 - lam) * InfoGain "
        "(cascade), InfoGain alone (p2e: one explorer; pp2e: independent explorers), or "
        "uniform random actions (random). The budget is --deployments."
    )
    return run_command("openended cascade", CascadeConfig, CascadeConfig(), doc, CascadeJob, argv)
