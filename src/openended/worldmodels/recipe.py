"""The recipe of thesis section 7.1 in one loop: data, a world model, imagined worlds under a
curriculum, self-tuning agents, zero-shot tests on real dynamics.

``openended recipe`` is one driver job whose chunk is one round:

1. **collect**: ``explorers`` explorers gather ``collect_steps`` real transitions on the
   training dynamics (the task's defaults: ``--task pendulum``, the JAX Pendulum of the
   ``tiny`` preset, or ``halfcheetah``, gymnasium MuJoCo's HalfCheetah-v5 of the ``benchmark``
   preset, thesis table 6.2's task; :mod:`openended.worldmodels.recipe_real`). ``--collect
   random``: uniform actions. ``--collect cascade``: from round 2 on, CASCADE's population
   (:mod:`openended.worldmodels.recipe_explore`), trained afresh each round in the last
   round's ensemble on eq. 6.9 with ``openended cascade``'s default objective (divwm's), on
   the ensemble's imagined states rather than an RSSM's latents (the ensemble is the model the
   recipe already trains; an RSSM would be a second one), reward-free (given real states
   only), runs its SAC policies; round 1 is random (there is no model yet). Real data is the
   only expensive thing, and every real step is counted (``real_steps``); nothing else in the
   loop touches the real environment except the evaluation in step 6, whose episodes are the
   benchmark's measurement and never enter the data.
2. **model**: the probabilistic ensemble (:mod:`openended.worldmodels.ensemble`, the MOPO /
   AugWM one) retrained from scratch on all real data so far.
3. **imagined worlds**: a world is the ensemble under a DAS context ``z`` (eq. 6.12: the
   predicted change scaled by ``z``, per state dimension, ``z`` in the training range of
   table D.5). ``--worlds per-episode`` holds ``z`` fixed for a whole imagined episode (a world
   per episode, the new formulation); ``--worlds augwm`` is AugWM as the thesis does it
   (rollouts at ``z = 1``, a fresh ``z`` per sampled SAC transition, as
   :mod:`openended.worldmodels.offline`); ``--worlds none`` is MOPO (``z = 1``, no context).
4. **curriculum**: the UED core (:mod:`openended.ued.curriculum`) chooses the contexts: a
   context vector is a level. ``dr`` draws them uniformly; ``plr`` replays high-scoring ones from
   the level buffer; ``accel`` replays and then edits them (Gaussian steps in ``z``) and, by the
   no-gradient rule, trains only on replayed worlds. The score is the **positive value loss**
   in imagination (PVL, PLR's score and Robust PLR's eq. 4.1): the mean positive GAE advantage
   of the agent's own critic over the world's imagined episodes, with MOPO's penalised reward.
   We chose it because it needs nothing the model cannot give (no optimal return, which an
   imagined world does not know, so no true regret), and because, unlike the imagined return
   itself, it is high where the agent's value estimates are still wrong rather than where the
   model is optimistic.
5. **self-tuning agents**: ``population`` SAC agents with MOPO's penalty train in their worlds
   for ``epochs_per_round`` epochs (each epoch: one imagined batch, ``updates_per_epoch`` SAC
   updates), vmapped in one program. Every ``t_ready`` epochs ``--tune pbt|pb2`` exploits and
   explores (:class:`openended.autorl.schedulers.Scheduler`) the learning rate and MOPO's
   lambda. PB2's objective is **not** the agent's imagined return on its own worlds (a model can
   be exploited, and a curriculum's worlds differ per agent): it is the imagined return, with
   deterministic model steps and a fixed reference penalty ``val_penalty``, of the agent's
   deterministic policy from fixed real start states under a fixed **validation set of
   contexts** drawn once per run, which no curriculum trains on. It costs no real steps.
6. **evaluate**: zero-shot on the real test grid (mass x damping) with the online context
   estimate of Algorithm 12 (:mod:`openended.worldmodels.evaluate`), and the model's one-step
   RMSE on real transitions from held-out dynamics (the grid's other cells), every round.

Every round's decisions are keyed ``fold_in(seed, round)``, so a resumed run equals an
uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from flax.training.train_state import TrainState

from openended import driver
from openended.autorl.population import CHECKPOINT_TYPES, exploit
from openended.autorl.schedulers import Scheduler, SchedulerConfig, SchedulerState
from openended.autorl.space import Continuous, SearchSpace
from openended.rl.gae import gae
from openended.rl.optim import build_optimizer
from openended.rl.replay import (
    ReplayBuffer,
    replay_add,
    replay_init,
    replay_sample,
    transition_example,
)
from openended.rl.sac import SACConfig, SACState, sac_act, sac_init, sac_update
from openended.runs import MetricsLog, RunDirError
from openended.ued import buffer as lb
from openended.ued import curriculum as cc
from openended.worldmodels.augment import augment, sample_z, with_context
from openended.worldmodels.ensemble import (
    EnsembleConfig,
    EnsembleModel,
    ensemble_template,
    model_rmse,
    model_step,
    train_ensemble,
)
from openended.worldmodels.evaluate import THESIS_GRID, ContextConfig, grid_scales
from openended.worldmodels.recipe_explore import CascadeExplorers, RecipeCascade, state_box
from openended.worldmodels.recipe_real import TASKS, make_real

WORLDS = ("per-episode", "augwm", "none")
CURRICULA = ("dr", "plr", "accel")
TUNE = ("none", "pbt", "pb2")
COLLECT = ("random", "cascade")
PRESETS = ("tiny", "benchmark")
TUNABLE = ("lr", "penalty", "entropy", "horizon")
Z_BINS = 10


@dataclass(frozen=True)
class RecipeUED:
    """The curriculum over contexts (``--curriculum plr|accel``); names as ``ued.*`` of train."""

    buffer_size: int = 64
    replay_prob: float = 0.5
    min_fill: float = 0.25
    """Fraction of the buffer that must hold contexts before a replay."""
    prioritization: str = "rank"
    temperature: float = 0.3
    staleness_coef: float = 0.3
    edit_scale: float = 0.1
    """ACCEL's edit: a Gaussian step of this std on every coordinate of z, clipped to range."""
    gae_lambda: float = 0.95
    """GAE lambda of the PVL score."""


@dataclass(frozen=True)
class RecipeTune:
    """PBT / PB2 over the learning rate (actor and critic) and MOPO's lambda, and if asked the
    SAC entropy target and the imagined rollout length."""

    params: tuple[Literal["lr", "penalty", "entropy", "horizon"], ...] = ("lr", "penalty")
    """What --tune adapts: lr, penalty (MOPO's lambda), entropy (SAC's target entropy per
    action dimension), horizon (the imagined episode length, at most --horizon: the rollout
    always runs --horizon steps, the array shape, and the steps past an agent's own length are
    masked out of its replay, returns and scores). Untuned ones keep their fixed values."""
    lr_low: float = 1e-4
    lr_high: float = 3e-3
    penalty_low: float = 0.0
    penalty_high: float = 2.0
    entropy_low: float = -2.0
    entropy_high: float = 0.0
    """Bounds of the entropy target per action dimension (SAC's default is -1)."""
    horizon_low: int = 1
    """Shortest tuned rollout; the longest is --horizon."""
    quantile: float = 0.25
    val_contexts: int = 8
    """The fixed validation set: contexts drawn once per run, uniform over the training range."""
    val_starts: int = 8
    """Real start states per validation context (the first collected ones, fixed)."""
    val_horizon: int = 20
    val_penalty: float = 1.0
    """The reference penalty of the validation return, fixed whatever lambda an agent tunes."""


@dataclass(frozen=True)
class RecipeEval:
    mass_scales: tuple[float, ...] = (0.5, 1.0, 1.5)
    damping_scales: tuple[float, ...] = (0.5, 1.0, 1.5)
    """The real test grid (the thesis' is 7 x 7 from 0.25 to 1.75; see the benchmark preset)."""
    episodes: int = 2
    horizon: int = 200
    context: ContextConfig = field(default_factory=lambda: ContextConfig(min_steps=50))
    heldout_steps: int = 200
    """Real transitions (uniform actions) per held-out grid cell for the model's error."""


@dataclass(frozen=True)
class RecipeConfig:
    """One run of the recipe (thesis 7.1): collect, model, curriculum over imagined worlds,
    self-tuning SAC agents, zero-shot tests. The budget is --rounds."""

    preset: Literal["tiny", "benchmark"] = "tiny"
    """tiny (the Pendulum, minutes on 2 CPU cores) | benchmark (HalfCheetah, thesis table
    6.2's protocol at the scale of bench_recipe); it sets the defaults, every other flag
    overrides it."""
    rounds: int = 3
    seed: int = 0
    task: Literal["pendulum", "halfcheetah"] = "pendulum"
    """pendulum (the JAX Pendulum) | halfcheetah (gymnasium MuJoCo HalfCheetah-v5, the mujoco
    extra): the real dynamics, scaled in mass and damping on the test grid."""
    collect: Literal["random", "cascade"] = "random"
    """random (uniform explorers) | cascade (from round 2, CASCADE's explorers trained in the
    last round's ensemble on (1 - lam) InfoGain + lam PopDiv, reward-free; see --cascade.*)."""
    worlds: Literal["per-episode", "augwm", "none"] = "per-episode"
    """per-episode (a z held for a whole imagined episode) | augwm (z per SAC transition, as
    the thesis' AugWM) | none (MOPO: z = 1, no context input)."""
    curriculum: Literal["dr", "plr", "accel"] = "dr"
    """dr | plr | accel over the contexts z (a context is a level; PLR's and ACCEL's score is
    the positive value loss of the agent's critic in the imagined world: an imagined world has
    no known optimal return, and its imagined return is highest where the model is optimistic,
    while PVL is high where the agent's values there are still wrong). per-episode only."""
    tune: Literal["none", "pbt", "pb2"] = "none"
    """none | pbt | pb2 over lr and MOPO's lambda; the objective is the imagined return on a
    fixed validation set of contexts (see --tuning.*), never on the agent's own worlds."""
    population: int = 1
    collect_steps: int = 400
    """Real transitions per round (every one counted)."""
    explorers: int = 2
    """Parallel explorers (random, or CASCADE's population); each collects collect_steps /
    explorers steps a round."""
    max_steps: int = 200
    """Real episode length."""
    epochs_per_round: int = 10
    t_ready: int = 5
    """Epochs between PBT / PB2 decisions (and between validation scores)."""
    horizon: int = 5
    """Imagined episode length (MOPO's h)."""
    penalty: float = 1.0
    """MOPO's lambda of every agent without --tune (with it, each agent's lambda and learning
    rate start uniform over the --tuning.* bounds, the scheduler's initial draw)."""
    worlds_per_epoch: int = 8
    """Contexts (levels) per imagined batch."""
    episodes_per_world: int = 16
    """Imagined episodes from real start states per context and epoch."""
    updates_per_epoch: int = 100
    real_ratio: float = 0.05
    retain_epochs: int = 5
    real_pool: int = 4096
    """Real transitions drawn (with replacement) from all data each round for the agents'
    real share and imagined start states (a fixed shape, so one compile per run)."""
    z_low: float = 0.5
    z_high: float = 1.5
    """Training range of the context (table D.5)."""
    sac: SACConfig = field(default_factory=lambda: SACConfig(hidden=(64, 64), batch_size=128))
    ensemble: EnsembleConfig = field(
        default_factory=lambda: EnsembleConfig(
            num_members=4, num_elites=3, hidden=(64, 64), max_epochs=20
        )
    )
    ued: RecipeUED = field(default_factory=RecipeUED)
    tuning: RecipeTune = field(default_factory=RecipeTune)
    cascade: RecipeCascade = field(default_factory=RecipeCascade)
    """CASCADE's explorers (--collect cascade only)."""
    eval: RecipeEval = field(default_factory=RecipeEval)

    def validate(self) -> RecipeConfig:
        for name, allowed in (
            ("preset", PRESETS),
            ("task", TASKS),
            ("collect", COLLECT),
            ("worlds", WORLDS),
            ("curriculum", CURRICULA),
            ("tune", TUNE),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"--{name} {getattr(self, name)!r} is unknown; allowed: {', '.join(allowed)}"
                )
        if self.curriculum != "dr" and self.worlds != "per-episode":
            raise ValueError(
                f"--curriculum {self.curriculum} needs --worlds per-episode: with --worlds "
                f"{self.worlds} a context is not held for an episode, so it is not a level"
            )
        if self.tune != "none" and self.population < 2:
            raise ValueError(f"--tune {self.tune} needs --population >= 2, got {self.population}")
        positive = (
            "rounds population collect_steps explorers max_steps epochs_per_round t_ready "
            "horizon worlds_per_epoch episodes_per_world updates_per_epoch retain_epochs real_pool"
        ).split()
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')}={getattr(self, name)} must be >= 1")
        if self.collect_steps % self.explorers:
            raise ValueError(
                f"--collect-steps {self.collect_steps} must be a multiple of --explorers "
                f"{self.explorers} (every explorer collects the same number of real steps)"
            )
        if self.epochs_per_round % self.t_ready:
            raise ValueError(
                f"--epochs-per-round {self.epochs_per_round} must be a multiple of --t-ready "
                f"{self.t_ready}"
            )
        if not 0 < self.z_low <= self.z_high:
            raise ValueError(f"context range [{self.z_low}, {self.z_high}] needs 0 < low <= high")
        if self.penalty < 0 or not 0 <= self.real_ratio <= 1:
            raise ValueError(
                f"--penalty {self.penalty} must be >= 0 and --real-ratio {self.real_ratio} in "
                "[0, 1]"
            )
        t = self.tuning
        if not t.params or len(set(t.params)) != len(t.params) or set(t.params) - set(TUNABLE):
            raise ValueError(
                f"--tuning.params {' '.join(t.params)} must name each of {', '.join(TUNABLE)} at "
                "most once, at least one"
            )
        if not 1 <= t.horizon_low <= self.horizon:
            raise ValueError(
                f"--tuning.horizon-low {t.horizon_low} must lie in [1, --horizon {self.horizon}]"
            )
        tuning_space(self)  # raises naming bad bounds
        if min(t.val_contexts, t.val_starts, t.val_horizon) < 1:
            raise ValueError("--tuning.val-contexts, val-starts and val-horizon must be >= 1")
        if self.ued.edit_scale < 0 or not 0 <= self.ued.gae_lambda <= 1:
            raise ValueError("--ued.edit-scale must be >= 0 and --ued.gae-lambda in [0, 1]")
        if self.ued.prioritization not in lb.PRIORITIZATIONS:
            raise ValueError(
                f"--ued.prioritization {self.ued.prioritization!r} is unknown; allowed: "
                f"{', '.join(lb.PRIORITIZATIONS)}"
            )
        if not self.eval.mass_scales or not self.eval.damping_scales or self.eval.episodes < 1:
            raise ValueError(
                "--eval.mass-scales and --eval.damping-scales need values, episodes >= 1"
            )
        if self.collect == "cascade":
            self.cascade.validate(self.explorers)
        self.sac.validate()
        self.ensemble.validate()
        self.eval.context.validate()
        return self

    @property
    def contextual(self) -> bool:
        return self.worlds != "none"


def tuning_space(cfg: RecipeConfig) -> SearchSpace:
    """The space --tune searches: the --tuning.params, each over its --tuning bounds."""
    t = cfg.tuning
    every = {
        "lr": lambda: Continuous("lr", t.lr_low, t.lr_high, log=True),
        "penalty": lambda: Continuous("penalty", t.penalty_low, t.penalty_high),
        "entropy": lambda: Continuous("entropy", t.entropy_low, t.entropy_high),
        # continuous for the GP; the program rounds it to whole steps
        "horizon": lambda: Continuous("horizon", float(t.horizon_low), float(cfg.horizon)),
    }
    return SearchSpace([every[name]() for name in t.params])


def fixed_hparams(cfg: RecipeConfig, act_dim: int) -> dict[str, np.ndarray]:
    """Every agent's value of each hyperparameter --tune does not adapt."""
    ent = cfg.sac.target_entropy
    return {
        "lr": np.full(cfg.population, cfg.sac.actor_lr),
        "penalty": np.full(cfg.population, cfg.penalty),
        "entropy": np.full(cfg.population, -1.0 if ent is None else ent / act_dim),
        "horizon": np.full(cfg.population, float(cfg.horizon)),
    }


def preset_config(name: str) -> RecipeConfig:
    """The defaults of a preset. ``tiny`` runs on the JAX Pendulum in minutes on 2 CPU cores;
    ``benchmark`` is the setting of ``benchmarks/bench_recipe.py``: HalfCheetah, the thesis' 7 x
    7 test grid, MOPO's random-data hyperparameters, SAC 256 x 2."""
    if name == "tiny":
        return RecipeConfig()
    if name == "benchmark":
        # Thesis table 6.2 on HalfCheetah (random data) at 1% of D4RL's 1M transitions: MOPO's
        # (h, lambda) = (5, 0.5) for random HalfCheetah (table D.4), its real share 0.05, SAC 2 x
        # 256, the context's training range [0.5, 1.5] and test-time k = 300 in [0.93, 1.07]
        # (table D.5), the 7 x 7 mass x damping grid 0.25..1.75 with 1000-step episodes. The
        # ensemble (5 members, 4 elites, 3 x 200) and the SAC updates are what 2 CPU cores
        # allow: docs/benchmarks.md gives the fraction of table D.5's updates.
        return RecipeConfig(
            preset="benchmark",
            task="halfcheetah",
            rounds=2,
            collect_steps=5000,
            explorers=5,
            max_steps=1000,
            population=4,
            epochs_per_round=10,
            t_ready=2,
            updates_per_epoch=100,
            horizon=5,
            penalty=0.5,
            worlds_per_epoch=16,
            episodes_per_world=32,
            real_pool=8192,
            sac=SACConfig(hidden=(256, 256), batch_size=256),
            ensemble=EnsembleConfig(
                num_members=5, num_elites=4, hidden=(200, 200, 200), max_epochs=30
            ),
            ued=RecipeUED(buffer_size=128),
            tuning=RecipeTune(val_horizon=20),
            eval=RecipeEval(
                mass_scales=THESIS_GRID,
                damping_scales=THESIS_GRID,
                episodes=1,
                horizon=1000,
                context=ContextConfig(),
                heldout_steps=200,
            ),
        )
    raise ValueError(f"--preset {name!r} is unknown; allowed: {', '.join(PRESETS)}")


# -- one agent: SAC, its imagined replay, its curriculum over contexts -------------------------


@struct.dataclass
class Agent:
    sac: SACState
    replay: ReplayBuffer
    """Imagined transitions of the last ``retain_epochs`` epochs (with their context ``z``)."""
    levels: lb.LevelBuffer
    """The curriculum's buffer of contexts (unused by DR)."""
    last_z: jax.Array
    """[worlds_per_epoch, obs_dim]: the contexts of the last epoch (ACCEL edits replayed ones)."""
    last_kind: jax.Array
    key: jax.Array
    """Raw key data, so that checkpoints hold plain arrays; :func:`exploit` keeps each slot's."""


def _with_lr_in_state(ts: TrainState, lr: float) -> TrainState:
    # SAC's optimizers take a fixed learning rate; a tuned one must live in the optimizer state
    # so that one compiled program serves every agent's value (optax.inject_hyperparams)
    tx = build_optimizer(lr, lr_in_state=True)
    ts = TrainState.create(apply_fn=ts.apply_fn, params=ts.params, tx=tx)
    # create's step is a Python 0, a weakly typed leaf; a checkpoint restores a strong int32, and
    # the mismatch made a resumed run trace and compile the population's program again (the
    # lowered program is the same either way)
    return ts.replace(step=jnp.zeros((), jnp.int32))


def _set_lr(sac: SACState, lr: jax.Array) -> SACState:
    def one(ts: TrainState) -> TrainState:
        hp = {**ts.opt_state.hyperparams, "learning_rate": jnp.asarray(lr, jnp.float32)}
        return ts.replace(opt_state=ts.opt_state._replace(hyperparams=hp))

    return sac.replace(actor=one(sac.actor), critic=one(sac.critic))


def policy_input(obs: jax.Array, z: jax.Array, cfg: RecipeConfig) -> jax.Array:
    return jnp.concatenate([obs, z], -1) if cfg.contextual else obs


def imagine_worlds(
    key: jax.Array,
    sac: SACState,
    model: EnsembleModel,
    starts: jax.Array,
    z: jax.Array,
    penalty: jax.Array,
    horizon: int,
    cfg: RecipeConfig,
    deterministic: bool = False,
) -> tuple[dict[str, jax.Array], dict[str, jax.Array]]:
    """Imagined episodes, one per row of ``starts`` [n, obs_dim], each in the world of its
    context ``z`` [n, obs_dim] (DAS: the model's predicted change scaled by z), with MOPO's
    penalised reward. Returns time-major ``[horizon, n, ...]`` transitions and step stats."""

    def step(obs, k):
        k_act, k_model = jax.random.split(k)
        x = policy_input(obs, z, cfg)
        action = sac_act(sac.actor.params, sac.actor.apply_fn, x, k_act, deterministic)
        ms = model_step(k_model, model, obs, action, deterministic=deterministic)
        next_obs = obs + z * (ms.next_obs - obs)
        trans = {
            "obs": obs,
            "action": action,
            "reward": ms.reward - penalty * ms.penalty,
            "next_obs": next_obs,
            "done": jnp.zeros(obs.shape[0], bool),  # neither task terminates (only time limits)
            "z": z,
        }
        return next_obs, (trans, {"model_reward": ms.reward, "penalty": ms.penalty})

    _, (traj, stats) = jax.lax.scan(step, starts, jax.random.split(key, horizon))
    return traj, stats


def state_value(sac: SACState, obs: jax.Array) -> jax.Array:
    """``min_i Q_i(s, tanh(mean(s)))``: the critic's value of the policy's mode."""
    mean, _ = sac.actor.apply_fn(sac.actor.params, obs)
    return sac.critic.apply_fn(sac.critic.params, obs, jnp.tanh(mean)).min(0)


def pvl_scores(
    sac: SACState,
    traj: dict[str, jax.Array],
    worlds: int,
    cfg: RecipeConfig,
    steps: jax.Array | None = None,
) -> jax.Array:
    """Positive value loss per world: the mean of ``max(A_t, 0)`` (GAE over the imagined
    episode, the agent's critic) over the world's episodes and steps. ``traj`` rows are
    world-major (``worlds`` blocks of ``episodes_per_world``). ``steps`` (a tuned horizon, may
    be traced): only the first ``steps`` steps are the episode."""
    h, n = traj["reward"].shape
    x = policy_input(traj["obs"], traj["z"], cfg)
    values = state_value(sac, x.reshape(h * n, -1)).reshape(h, n)
    x_last = policy_input(traj["next_obs"][-1], traj["z"][-1], cfg)
    last = state_value(sac, x_last)
    reward, done = traj["reward"], traj["done"]
    if steps is not None:
        # the episode ends at step steps - 1: bootstrap from the value of the state after it
        # (obs[steps], or the state after the rollout) and cut GAE's recursion there
        t = jnp.arange(h)[:, None]
        end = t == steps - 1
        boot = jnp.where(steps < h, values[jnp.minimum(steps, h - 1)], last)
        reward = reward + jnp.where(end, cfg.sac.gamma * boot, 0.0)
        done = done | end
    adv, _ = gae(reward, values, done, last, cfg.sac.gamma, cfg.ued.gae_lambda)
    pos = jnp.maximum(adv, 0.0)
    if steps is None:
        return pos.reshape(h, worlds, n // worlds).mean((0, 2))
    valid = (jnp.arange(h) < steps)[:, None].astype(pos.dtype)
    per = (pos * valid).reshape(h, worlds, n // worlds).sum((0, 2))
    return per / (steps * (n // worlds))


def _sample_real(key: jax.Array, data: dict[str, jax.Array], n_valid: jax.Array, n: int):
    idx = jax.random.randint(key, (n,), 0, n_valid)
    return {k: v[idx] for k, v in data.items()}


def sac_batch(
    key: jax.Array,
    data: dict[str, jax.Array],
    n_valid: jax.Array,
    replay: ReplayBuffer,
    cfg: RecipeConfig,
) -> dict[str, jax.Array]:
    """``real_ratio`` real transitions (the training dynamics: z = 1) and imagined ones; AugWM
    then draws a z per transition and applies DAS to the whole batch, as offline.mixed_batch."""
    bs = cfg.sac.batch_size
    n_real = int(round(bs * cfg.real_ratio))
    k_real, k_fake, k_z = jax.random.split(key, 3)
    real = _sample_real(k_real, data, n_valid, n_real)
    real["z"] = jnp.ones_like(real["obs"])
    fake = replay_sample(k_fake, replay, bs - n_real)
    batch = jax.tree.map(lambda a, b: jnp.concatenate([a, b.astype(a.dtype)]), real, fake)
    z = batch.pop("z")
    if cfg.worlds == "augwm":
        z = sample_z(k_z, bs, batch["obs"].shape[-1], cfg.z_low, cfg.z_high)
        batch = augment("das", batch, z)
    return with_context(batch, z) if cfg.contextual else batch


class RecipeProgram:
    """The jitted parts of one config (agent init, a PB2 interval of a population, the
    validation objective, CASCADE's explorers) and its real environment (``real``: the
    explorers' real steps and the zero-shot grid, :mod:`openended.worldmodels.recipe_real`)."""

    def __init__(self, cfg: RecipeConfig):
        self.cfg = cfg
        ev = cfg.eval
        self.real = make_real(
            cfg.task, cfg.max_steps, ev.mass_scales, ev.damping_scales, ev.episodes, ev.horizon
        )
        self.od, self.ad = self.real.obs_dim, self.real.act_dim
        self.cur = cc.Curriculum.from_config(cfg.curriculum, cfg.ued)
        self.n_rows = cfg.worlds_per_epoch * cfg.episodes_per_world
        self.tuned = cfg.tuning.params if cfg.tune != "none" else ()
        self.init_agents, self.interval = _population_programs(self)
        self.explorers = None
        if cfg.collect == "cascade":
            self.explorers = CascadeExplorers(cfg.cascade, self.od, self.ad, cfg.explorers)

    # collection

    def collect(
        self, key: jax.Array, model: EnsembleModel | None, data: dict[str, np.ndarray]
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """A round's real transitions on the training dynamics, ``collect_steps`` in all, and
        the explorers' training stats: uniform actions, or (``--collect cascade`` once there
        is a model) CASCADE's explorers trained in ``model`` from the real states of ``data``
        (its ``obs`` and ``next_obs``: the explorers never see a reward)."""
        cfg = self.cfg
        steps = cfg.collect_steps // cfg.explorers
        if self.explorers is None or model is None:
            return self.real.explore(key, np.ones((cfg.explorers, 2)), steps), {}
        k_train, k_real = jax.random.split(jax.random.fold_in(key, 1))
        sac, stats = self.train_explorers(k_train, model, data)
        actor = sac.actor
        new = self.real.collect(k_real, actor.params, actor.apply_fn, steps)
        return new, jax.tree.map(np.asarray, stats)

    def train_explorers(
        self, key: jax.Array, model: EnsembleModel, data: dict[str, np.ndarray]
    ) -> tuple[SACState, dict[str, jax.Array]]:
        """CASCADE's explorers trained afresh in ``model``; of ``data`` they get the states
        only: a fixed-size draw of ``obs`` (start states) and the box of ``obs`` and
        ``next_obs``."""
        k_pool, k_train = jax.random.split(key)
        pool, _ = real_pool(k_pool, {"obs": data["obs"]}, self.cfg.real_pool)
        states = {"obs": data["obs"], "next_obs": data["next_obs"]}
        return self.explorers.train(k_train, model, pool["obs"], state_box(states))

    # agents

    def agent_init(self, key: jax.Array) -> Agent:
        cfg = self.cfg
        k_sac, k_state = jax.random.split(key)
        pod = 2 * self.od if cfg.contextual else self.od
        sac = sac_init(k_sac, pod, self.ad, cfg.sac)
        sac = sac.replace(
            actor=_with_lr_in_state(sac.actor, cfg.sac.actor_lr),
            critic=_with_lr_in_state(sac.critic, cfg.sac.critic_lr),
        )
        vec = jnp.zeros(self.od)
        example = transition_example(self.od, self.ad, z=vec)
        cap = self.n_rows * cfg.horizon * cfg.retain_epochs
        return Agent(
            sac=sac,
            replay=replay_init(example, cap),
            levels=lb.buffer_init(vec, cfg.ued.buffer_size),
            last_z=jnp.ones((cfg.worlds_per_epoch, self.od)),
            last_kind=jnp.int32(cc.NEW),
            key=jax.random.key_data(k_state),
        )

    def contexts(self, agent: Agent, key: jax.Array):
        """The curriculum's decision: the epoch's contexts, their kind and replay slots."""
        cfg, cur, w = self.cfg, self.cur, self.cfg.worlds_per_epoch
        k_coin, k_new, k_rep, k_edit = jax.random.split(key, 4)
        if cfg.worlds != "per-episode":  # AugWM's z comes per transition; MOPO has none
            return agent.levels, jnp.ones((w, self.od)), jnp.int32(cc.NEW), jnp.zeros(w, jnp.int32)
        z_new = jax.random.uniform(k_new, (w, self.od), minval=cfg.z_low, maxval=cfg.z_high)
        if not cur.uses_buffer:
            return agent.levels, z_new, jnp.int32(cc.NEW), jnp.zeros(w, jnp.int32)
        kind = cur.next_kind(
            agent.last_kind == cc.REPLAY,
            cur.can_replay(agent.levels),
            lambda: jax.random.bernoulli(k_coin, cur.replay_prob),
        )
        sampled, slots, z_rep = cur.sample(agent.levels, k_rep, w)
        step = cfg.ued.edit_scale * jax.random.normal(k_edit, (w, self.od))
        z_edit = jnp.clip(agent.last_z + step, cfg.z_low, cfg.z_high)
        z = jnp.select([kind == cc.REPLAY, kind == cc.EDIT], [z_rep, z_edit], z_new)
        levels = jax.tree.map(
            lambda a, b: jnp.where(kind == cc.REPLAY, a, b), sampled, agent.levels
        )
        return levels, z, kind, slots

    def epoch(self, agent: Agent, hp: dict, model: EnsembleModel, data: dict, n_valid):
        """One epoch of one agent: contexts, imagined episodes, scores, curation, SAC updates."""
        cfg, cur = self.cfg, self.cur
        key, k_ctx, k_start, k_img, k_upd = jax.random.split(jax.random.wrap_key_data(agent.key), 5)
        levels, z, kind, slots = self.contexts(agent, k_ctx)
        z_rows = jnp.repeat(z, cfg.episodes_per_world, axis=0)
        starts = _sample_real(k_start, {"obs": data["obs"]}, n_valid, self.n_rows)["obs"]
        traj, stats = imagine_worlds(
            k_img, agent.sac, model, starts, z_rows, hp["penalty"], cfg.horizon, cfg
        )
        # a tuned horizon: the rollout has --horizon steps (the shape), the agent's first h count
        steps = None
        valid = jnp.ones((cfg.horizon, 1))
        if "horizon" in self.tuned:
            steps = jnp.clip(jnp.round(hp["horizon"]).astype(jnp.int32), 1, cfg.horizon)
            valid = (jnp.arange(cfg.horizon) < steps)[:, None].astype(jnp.float32)
        scores = pvl_scores(agent.sac, traj, cfg.worlds_per_epoch, cfg, steps)
        if cur.uses_buffer:
            levels = jax.lax.cond(
                kind == cc.REPLAY,
                lambda b: cc.rescore(b, slots, scores),
                lambda b: cc.offer(b, z, scores),
                levels,
            )
        trains = (kind == cc.REPLAY) | ((kind == cc.NEW) & cur.train_on_new)
        # time-major, so an agent's first h steps are the first h * rows transitions
        flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), traj)
        count = None if steps is None else steps * self.n_rows
        replay = jax.lax.cond(
            trains, lambda r: replay_add(r, flat, count), lambda r: r, agent.replay
        )
        entropy = hp["entropy"] * self.ad if "entropy" in self.tuned else None

        def update(sac, k):
            k_b, k_s = jax.random.split(k)
            batch = sac_batch(k_b, data, n_valid, replay, cfg)
            return sac_update(k_s, sac, batch, cfg.sac, target_entropy=entropy)

        def updates(sac):
            return jax.lax.scan(update, sac, jax.random.split(k_upd, cfg.updates_per_epoch))

        sac = _set_lr(agent.sac, hp["lr"])
        # before any world has been trained on (ACCEL's first, unreplayed epochs) nothing learns
        sac, metrics = jax.lax.cond(
            replay.size > 0,
            updates,
            lambda s: (s, jax.tree.map(jnp.zeros_like, jax.eval_shape(updates, s)[1])),
            sac,
        )
        zc = z.reshape(-1)

        def step_mean(x):  # over an agent's own steps of every episode
            return x.mean() if steps is None else (x * valid).sum() / (steps * x.shape[1])

        row = {
            **jax.tree.map(jnp.mean, metrics),
            "imagine/return": (traj["reward"] * valid).sum(0).mean(),
            "imagine/model_reward": step_mean(stats["model_reward"]),
            "imagine/penalty": step_mean(stats["penalty"]),
            "curriculum/score": scores.mean(),
            "curriculum/replay": (kind == cc.REPLAY).astype(jnp.float32),
            "curriculum/edit": (kind == cc.EDIT).astype(jnp.float32),
            "curriculum/trained": trains.astype(jnp.float32),
            # the contexts trained on (ACCEL's new and edited worlds are only scored)
            "curriculum/z_hist": jnp.histogram(
                zc,
                bins=Z_BINS,
                range=(cfg.z_low, cfg.z_high),
                weights=jnp.full_like(zc, trains.astype(jnp.float32)),
            )[0],
        }
        new = agent.replace(
            sac=sac,
            replay=replay,
            levels=levels,
            last_z=z,
            last_kind=kind,
            key=jax.random.key_data(key),
        )
        return new, row

    def validation(self, sac: SACState, model: EnsembleModel, starts, z_val) -> jax.Array:
        """PB2's objective: the imagined return under the fixed validation contexts."""
        t = self.cfg.tuning
        s = jnp.tile(starts, (t.val_contexts, 1))
        z = jnp.repeat(z_val, t.val_starts, axis=0)
        traj, _ = imagine_worlds(
            jax.random.key(0),
            sac,
            model,
            s,
            z,
            jnp.float32(t.val_penalty),
            t.val_horizon,
            self.cfg,
            deterministic=True,
        )
        return traj["reward"].sum(0).mean()

    def _interval(self, agent, hp, model, data, n_valid, val):
        """``t_ready`` epochs of one agent (vmapped over the population), then its validation
        score, the objective a scheduler receives."""
        agent, rows = jax.lax.scan(
            lambda a, _: self.epoch(a, hp, model, data, n_valid), agent, None, self.cfg.t_ready
        )
        row = jax.tree.map(lambda x: x.mean(0), rows)
        row["curriculum/z_hist"] = rows["curriculum/z_hist"].sum(0)
        row["score"] = self.validation(agent.sac, model, val["starts"], val["z"])
        return agent, row

    def evaluate(self, key: jax.Array, sac: SACState, model: EnsembleModel) -> np.ndarray:
        """Zero-shot mean return per test-grid cell, Algorithm 12's context for z-policies."""
        return self.real.evaluate(
            key, sac, model, self.cfg.eval.context if self.cfg.contextual else None
        )


_POPULATION_PROGRAMS: dict[RecipeConfig, tuple[Any, Any]] = {}


def _population_programs(prog: RecipeProgram) -> tuple[Any, Any]:
    """The population's jitted init and interval, shared by every program whose config differs
    only in what they never read (seed, rounds, how data is collected), so that another run in
    the same process (a benchmark's next seed, the CASCADE row after the tuning row, a test's
    second run) traces and compiles them once. The first such program's bound methods serve."""
    key = dataclasses.replace(prog.cfg, seed=0, rounds=1, collect="random", cascade=RecipeCascade())
    if key not in _POPULATION_PROGRAMS:
        _POPULATION_PROGRAMS[key] = (
            jax.jit(lambda keys: jax.lax.map(prog.agent_init, keys)),
            jax.jit(jax.vmap(prog._interval, (0, 0, None, None, None, None))),
        )
    return _POPULATION_PROGRAMS[key]


def real_pool(key: jax.Array, data: dict[str, np.ndarray], size: int):
    """A fixed-size draw (with replacement) of the real data, the agents' real transitions and
    imagined start states for one round: the population's program then has one shape whatever
    the data's size, so it compiles once per run, not once per round."""
    idx = np.asarray(jax.random.randint(key, (size,), 0, len(data["obs"])))
    return {k: jnp.asarray(v[idx]) for k, v in data.items()}, jnp.int32(size)


# -- the job ------------------------------------------------------------------------------------


@dataclass
class RecipeState:
    round: int
    real_steps: int
    data: dict[str, np.ndarray]
    agents: Any
    model: EnsembleModel | None
    sched: SchedulerState | None
    hparams: dict[str, np.ndarray]
    scores: np.ndarray
    """Each agent's last validation score (the best one is evaluated)."""


class RecipeJob(driver.Job):
    """``openended recipe``: one chunk is one round (collect, model, worlds, tune, evaluate)."""

    spec = driver.RunSpec("recipe", "rounds", "rounds", primary="mean_return")
    watch = ("sac/", "imagine/", "model/", "curriculum/", "score", "explore/")
    host_types = CHECKPOINT_TYPES  # the scheduler state with its bandit and GP parts

    def __init__(self, cfg: RecipeConfig):
        self.cfg = cfg.validate()
        self.prog = RecipeProgram(cfg)
        self.key = jax.random.key(cfg.seed)
        t = cfg.tuning
        self.space = tuning_space(cfg)
        self.fixed = fixed_hparams(cfg, self.prog.ad)
        self.scheduler = None
        if cfg.tune != "none":
            sc = SchedulerConfig(
                method=cfg.tune,
                population=cfg.population,
                quantile=t.quantile,
                num_rounds=cfg.rounds * cfg.epochs_per_round // cfg.t_ready,
            )
            self.scheduler = Scheduler(self.space, sc)
        k_val = jax.random.fold_in(self.key, 11)
        self.z_val = jax.random.uniform(
            k_val, (t.val_contexts, self.prog.od), minval=cfg.z_low, maxval=cfg.z_high
        )
        self._heldout = None

    # state

    def init(self) -> RecipeState:
        cfg = self.cfg
        agents = self.prog.init_agents(
            jax.random.split(jax.random.fold_in(self.key, 1), cfg.population)
        )
        sched, hp = None, dict(self.fixed)
        if self.scheduler is not None:
            sched, tuned = self.scheduler.init(jax.random.fold_in(self.key, 2))
            hp.update(tuned)
        empty = {
            k: np.zeros((0, *s), np.float32)
            for k, s in (
                ("obs", (self.prog.od,)),
                ("action", (self.prog.ad,)),
                ("reward", ()),
                ("next_obs", (self.prog.od,)),
            )
        }
        empty["done"] = np.zeros(0, bool)
        return RecipeState(0, 0, empty, agents, None, sched, hp, np.full(cfg.population, np.nan))

    def progress(self, state: RecipeState) -> int:
        return state.round

    def checkpoint(self, state: RecipeState):
        leaves = lambda t: [np.asarray(a) for a in jax.tree.leaves(t)]
        host = {
            "round": state.round,
            "real_steps": state.real_steps,
            "data": state.data,
            "agents": leaves(state.agents),
            "model": leaves(state.model),
            "sched": state.sched,
            "hparams": state.hparams,
            "scores": state.scores,
        }
        return None, host

    def restore(self, template: RecipeState, tree, host) -> RecipeState:
        def rebuild(like, leaves):
            t_leaves, treedef = jax.tree.flatten(like)
            if len(t_leaves) != len(leaves) or any(
                np.shape(a) != np.shape(b) for a, b in zip(t_leaves, leaves)
            ):
                raise RunDirError("the recipe checkpoint does not match this config")
            return jax.tree.unflatten(
                treedef, [jnp.asarray(a, b.dtype) for a, b in zip(leaves, t_leaves)]
            )

        model = None
        if host["model"]:
            model = rebuild(
                ensemble_template(self.prog.od, self.prog.ad, self.cfg.ensemble), host["model"]
            )
        return RecipeState(
            int(host["round"]),
            int(host["real_steps"]),
            host["data"],
            rebuild(template.agents, host["agents"]),
            model,
            host["sched"],
            {**self.fixed, **host["hparams"]},  # checkpoints before entropy / horizon lack them
            np.asarray(host["scores"]),
        )

    # one round

    def heldout(self) -> dict[str, np.ndarray]:
        """Real transitions on every test-grid cell but the training one (evaluation data,
        never trained on, not counted), drawn once from a fixed key."""
        if self._heldout is None:
            ms, ds = grid_scales(self.cfg.eval.mass_scales, self.cfg.eval.damping_scales)
            keep = ~np.isclose(ms, 1.0) | ~np.isclose(ds, 1.0)
            scales = np.stack([ms[keep], ds[keep]], -1) if keep.any() else np.ones((1, 2))
            self._heldout = self.prog.real.explore(
                jax.random.fold_in(self.key, 12), scales, self.cfg.eval.heldout_steps
            )
        return self._heldout

    def advance(self, state: RecipeState, limit: int):
        cfg, prog, r = self.cfg, self.prog, state.round
        key = jax.random.fold_in(jax.random.fold_in(self.key, 100), r)
        k_col, k_model, k_sched, k_eval, k_pool = jax.random.split(key, 5)
        t0 = time.perf_counter()
        # 1. collect on the training dynamics
        new, explore_stats = prog.collect(k_col, state.model, state.data)
        data = {
            k: np.concatenate([state.data[k], new[k].astype(state.data[k].dtype)])
            for k in state.data
        }
        real_steps = state.real_steps + len(new["obs"])
        t1 = time.perf_counter()
        # 2. the ensemble on all data so far
        model, info = train_ensemble(
            k_model, data["obs"], data["action"], data["reward"], data["next_obs"], cfg.ensemble
        )
        ho = self.heldout()
        err = model_rmse(model, ho["obs"], ho["action"], ho["reward"], ho["next_obs"])
        t2 = time.perf_counter()
        # 3-5. the population in its imagined worlds, PB2 between intervals
        dev, n_valid = real_pool(k_pool, data, cfg.real_pool)
        val = {"starts": jnp.asarray(data["obs"][: cfg.tuning.val_starts]), "z": self.z_val}
        agents, sched, hp = state.agents, state.sched, state.hparams
        intervals, scores = [], state.scores
        for i in range(cfg.epochs_per_round // cfg.t_ready):
            hp_used = {k: np.asarray(v).copy() for k, v in hp.items()}
            hpj = {k: jnp.asarray(v, jnp.float32) for k, v in hp.items()}
            agents, m = prog.interval(agents, hpj, model, dev, n_valid, val)
            m = jax.tree.map(np.asarray, m)
            scores = np.asarray(m["score"], np.float64)
            parents = np.arange(cfg.population)
            if self.scheduler is not None:
                sched, dec = self.scheduler.step(sched, jax.random.fold_in(k_sched, i), scores)
                parents, hp = dec.parents, {**hp, **dec.hparams}
                if np.any(parents != np.arange(cfg.population)):
                    agents = exploit(agents, jnp.asarray(parents))
                    scores = scores[parents]
            intervals.append({"m": m, "hp": hp_used, "parents": parents.tolist()})
        t3 = time.perf_counter()
        # 6. zero-shot on the real test grid, the agent with the best validation score
        best = int(np.nanargmax(np.where(np.isfinite(scores), scores, -np.inf)))
        sac = jax.tree.map(lambda x: x[best], agents.sac)
        grid = prog.evaluate(k_eval, sac, model)
        t4 = time.perf_counter()
        state = RecipeState(r + 1, real_steps, data, agents, model, sched, hp, scores)
        row = self._row(state, info, err, intervals, grid, best, (t0, t1, t2, t3, t4))
        for k, v in explore_stats.items():  # CASCADE's terms, imagined return and SAC stats
            row[k] = float(v.mean())
            row[k.replace("explore/", "explore_each/")] = v.tolist()  # per explorer
        return state, row

    def _row(self, state, info, err, intervals, grid, best, t) -> dict[str, Any]:
        last = intervals[-1]["m"]
        scalar = lambda k: float(np.mean([iv["m"][k] for iv in intervals]))
        keys = [k for k in last if k not in ("score", "curriculum/z_hist")]
        hist = np.sum([iv["m"]["curriculum/z_hist"] for iv in intervals], (0, 1))
        return {
            "iteration": state.round,
            "real_steps": state.real_steps,
            "transitions": len(state.data["obs"]),
            "zero_shot/mean_return": float(grid.mean()),
            "zero_shot/grid": grid.tolist(),
            "model/heldout_dynamics_rmse": err,
            "model/holdout_rmse": float(info["holdout_rmse"]),
            "model/epochs": int(info["epochs"]),
            **{k: scalar(k) for k in keys},
            "score": float(np.nanmax(state.scores)),
            "best_agent": best,
            "curriculum/z_hist": hist.tolist(),
            "tune/scores": [iv["m"]["score"].tolist() for iv in intervals],
            "tune/train_return": [iv["m"]["imagine/return"].tolist() for iv in intervals],
            "tune/lr": [iv["hp"]["lr"].tolist() for iv in intervals],
            "tune/penalty": [iv["hp"]["penalty"].tolist() for iv in intervals],
            "tune/entropy": [iv["hp"]["entropy"].tolist() for iv in intervals],
            "tune/horizon": [iv["hp"]["horizon"].tolist() for iv in intervals],
            "tune/parents": [iv["parents"] for iv in intervals],
            "phase_seconds": {
                "collect": t[1] - t[0],
                "model": t[2] - t[1],
                "agents": t[3] - t[2],
                "evaluate": t[4] - t[3],
            },
        }

    def postfix(self, row):
        return {
            "zero-shot": f"{row['zero_shot/mean_return']:.0f}",
            "model err": f"{row['model/heldout_dynamics_rmse']:.3f}",
        }

    def finish(self, run_dir: Path, state: RecipeState) -> dict[str, Any]:
        rows = MetricsLog(run_dir).read()
        last = rows[-1]
        ev = self.cfg.eval
        return {
            "mean_return": last["zero_shot/mean_return"],
            "real_steps": state.real_steps,
            "grid": {
                "mass_scales": list(ev.mass_scales),
                "damping_scales": list(ev.damping_scales),
                "returns": np.reshape(last["zero_shot/grid"], (len(ev.mass_scales), -1)).tolist(),
            },
            "per_round": {
                "zero_shot_mean_return": [r["zero_shot/mean_return"] for r in rows],
                "model_heldout_dynamics_rmse": [r["model/heldout_dynamics_rmse"] for r in rows],
                "real_steps": [r["real_steps"] for r in rows],
            },
            "best_agent": last["best_agent"],
            "hparams": {k: np.asarray(v).tolist() for k, v in state.hparams.items()},
        }

    def after_eval(self, run_dir: Path, state, result) -> None:
        from openended.worldmodels.recipe_report import write_recipe_report

        write_recipe_report(run_dir)

    def summary(self, result) -> str:
        return (
            f"zero-shot mean return {result['mean_return']:.1f} after "
            f"{result['real_steps']} real steps"
        )


HELP = (
    "The recipe of thesis section 7.1: explorers collect real data on the training dynamics "
    "(random, or with --collect cascade CASCADE's population trained in the last round's "
    "ensemble on (1 - lam) InfoGain + lam PopDiv, reward-free), the ensemble is retrained on "
    "all of it, a population of SAC agents with MOPO's penalty trains in imagined worlds (the "
    "model under a DAS context z), a UED curriculum (dr | plr | accel, the shared core; a "
    "context is a level, scored by the positive value loss of the agent's critic in "
    "imagination) picks the contexts, PBT / PB2 tunes the learning rate and MOPO's lambda on "
    "the imagined return under a fixed validation set of contexts (no real steps), and the "
    "best agent is tested zero-shot on the real mass x damping grid every round. One chunk is "
    "one round (--rounds)."
)


def recipe_main(argv: list[str]) -> int:
    """``openended recipe [--preset tiny|benchmark] --out DIR ...``."""
    import argparse

    from openended import commands

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default="tiny")
    known, _ = pre.parse_known_args(argv)
    try:
        default = preset_config(known.preset)
    except ValueError as e:
        return commands.error_exit("openended recipe", e)
    return commands.run_command("openended recipe", RecipeConfig, default, HELP, RecipeJob, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(recipe_main(sys.argv[1:]))
