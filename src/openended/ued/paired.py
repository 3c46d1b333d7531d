"""PAIRED and the minimax adversary on mazes, as one jitted training step (thesis ch. 4.2).

A teacher policy builds a batch of levels cell by cell (:mod:`openended.envs.maze_design`),
the students play them, and every agent takes one PPO update:

- **PAIRED** (Dennis et al., 2020): a protagonist and an antagonist student play each level for
  ``num_steps`` steps; the teacher's return is the regret estimate
  ``antagonist return - protagonist return`` (:func:`openended.ued.scores.paired_regret`) and
  the antagonist trains to maximise its own return, i.e. the regret too.
- **minimax**: one student; the teacher's return is minus the student's mean return, so it
  learns to propose the hardest levels it can, solvable or not (the failure mode PAIRED fixes).

The teacher's return is written onto the last design step (the design itself pays nothing), so
its PPO update is the ordinary one on a sparse-reward episode of ``max_walls + 2`` steps.
Nothing is stored between steps except the networks: there is no level buffer. The whole step
(design, student rollouts, regret, three PPO updates) is one function; ``train_chunk`` scans it.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from flax.training.train_state import TrainState

from openended.envs import maze as mz
from openended.envs.maze_design import MazeDesign, check_design_params, design_to_level
from openended.envs.wrappers import AutoReplay
from openended.rl.networks import ActorCritic
from openended.rl.ppo import (
    compute_advantages,
    make_optimizer,
    ppo_update,
    reset_carry,
    rollout,
)
from openended.ued.config import TrainConfig
from openended.ued.domain import make_domain
from openended.ued.scores import (
    completed_return_stats,
    episode_returns,
    paired_regret,
    true_regret,
)
from openended.ued.train import chunk_to_updates, level_complexity, play_levels


@struct.dataclass
class TeacherState:
    train_state: TrainState  # the protagonist: the student that is evaluated
    antagonist: TrainState  # PAIRED only (minimax carries an unused copy)
    teacher: TrainState
    key: jax.Array
    iteration: jax.Array  # training steps done
    grad_updates: jax.Array  # protagonist PPO updates done
    last_levels: mz.MazeLevel  # the latest designed batch (pictures)
    last_scores: jax.Array  # the teacher's return on each of them


def _masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    return jnp.sum(jnp.where(mask, x, 0.0)) / jnp.maximum(jnp.sum(mask), 1)


def _prefixed(prefix: str, losses: dict[str, jax.Array]) -> dict[str, jax.Array]:
    # "loss/value" -> "loss/teacher_value": still under loss/, so the driver's NaN check sees it.
    return {k.replace("/", f"/{prefix}_", 1): v for k, v in losses.items()}


class PAIREDTrainer:
    """PAIRED (``cfg.algo == "paired"``) or the minimax adversary (``"minimax"``)."""

    uses_buffer = False

    def __init__(self, cfg: TrainConfig):
        self.cfg = cfg.validate()
        if cfg.algo not in ("paired", "minimax"):
            raise ValueError(f"PAIREDTrainer runs algo paired | minimax, got {cfg.algo!r}")
        self.paired = cfg.algo == "paired"
        self.domain = make_domain(cfg)  # maze: validate() keeps the teachers there
        self.env = AutoReplay(self.domain.env)
        self.env_params = self.domain.env_params
        self.net = ActorCritic(
            num_actions=cfg.maze_actions,
            encoder="maze",
            recurrent=cfg.network == "lstm",
            hidden_size=cfg.hidden_size,
            cell=cfg.lstm_cell,
        )
        s, p = cfg.maze_size, cfg.paired
        self.design_params = check_design_params(s, s, cfg.ued.max_walls, p.placement)
        self.design = MazeDesign(self.design_params)
        self.teacher_net = ActorCritic(
            num_actions=s * s,
            encoder="grid",
            recurrent=True,
            hidden_size=p.teacher_hidden,
            cell=cfg.lstm_cell,
        )
        self.teacher_ppo = dataclasses.replace(cfg.ppo, ent_coef=p.teacher_ent_coef)
        self.tx = make_optimizer(cfg.ppo)
        self.teacher_tx = make_optimizer(self.teacher_ppo)
        self._compiled_init = jax.jit(self._init)
        self.train_chunk = jax.jit(self._train_chunk, static_argnums=1, donate_argnums=0)
        self.train_chunk_to = jax.jit(
            partial(chunk_to_updates, self.train_step), static_argnums=1, donate_argnums=0
        )

    # -- state ------------------------------------------------------------------------------

    def _noise(self, key: jax.Array, n: int) -> jax.Array:
        return jax.random.normal(key, (n, self.cfg.paired.noise_dim))

    def init(self, key: jax.Array) -> TeacherState:
        # one compiled program, not op-by-op compiles of three networks' initialisers (as
        # UEDTrainer's, built in __init__ in the same way)
        return self._compiled_init(key)

    def _init(self, key: jax.Array) -> TeacherState:
        cfg = self.cfg
        k_pro, k_ant, k_teach, k_state = jax.random.split(key, 4)
        s, n = cfg.maze_size, cfg.num_envs
        example = mz.MazeLevel(
            wall_map=jnp.zeros((1, s, s), bool),
            goal_pos=jnp.zeros((1, 2), jnp.int32),
            agent_pos=jnp.ones((1, 2), jnp.int32),
            agent_dir=jnp.zeros((1,), jnp.int32),
        )
        obs, _ = jax.vmap(self.env.reset_to_level, (0, 0, None))(
            jax.random.split(k_pro, 1), example, self.env_params
        )
        obs = jax.tree.map(lambda a: a[None], obs)
        start = jnp.ones((1, 1), bool)

        def student(k: jax.Array) -> TrainState:
            params = self.net.init(k, self.net.initial_hidden(1), obs, start)
            return TrainState.create(apply_fn=self.net.apply, params=params, tx=self.tx)

        t_obs, _ = jax.vmap(self.design.reset_to_level, (0, 0, None))(
            jax.random.split(k_teach, 1), self._noise(k_teach, 1), self.design_params
        )
        t_obs = jax.tree.map(lambda a: a[None], t_obs)
        t_params = self.teacher_net.init(k_teach, self.teacher_net.initial_hidden(1), t_obs, start)
        teacher = TrainState.create(
            apply_fn=self.teacher_net.apply, params=t_params, tx=self.teacher_tx
        )
        empty = jax.tree.map(lambda x: jnp.repeat(x, n, axis=0), example)
        return TeacherState(
            train_state=student(k_pro),
            antagonist=student(k_ant),
            teacher=teacher,
            key=k_state,
            iteration=jnp.zeros((), jnp.int32),
            grad_updates=jnp.zeros((), jnp.int32),
            last_levels=empty,
            last_scores=jnp.zeros((n,), jnp.float32),
        )

    # -- pieces -----------------------------------------------------------------------------

    def design_levels(self, params: Any, key: jax.Array) -> tuple[mz.MazeLevel, Any]:
        """Run the teacher for one design episode per environment: (levels, its trajectory)."""
        n = self.cfg.num_envs
        k_noise, k_reset, k_roll = jax.random.split(key, 3)
        carry = reset_carry(
            k_reset,
            self.design,
            self.design_params,
            self._noise(k_noise, n),
            self.teacher_net.initial_hidden(n),
        )
        carry, traj, _ = rollout(
            k_roll,
            params,
            self.teacher_net.apply,
            self.design,
            self.design_params,
            carry,
            self.design_params.num_steps,
        )
        return design_to_level(carry.env_state), traj

    def _play(self, params: Any, levels: mz.MazeLevel, key: jax.Array):
        return play_levels(self, params, levels, key, self.cfg.ppo)

    def _update(self, ts: TrainState, key: jax.Array, batch: tuple, ppo_cfg):
        return ppo_update(key, ts, *batch, ppo_cfg)

    def teacher_batch(self, traj: Any, teacher_return: jax.Array) -> tuple:
        """The teacher's PPO batch: its return on the last design step, episode ended there."""
        traj = traj.replace(reward=traj.reward.at[-1].set(teacher_return))
        last_value = jnp.zeros_like(teacher_return)  # the design ended: nothing to bootstrap
        adv, targets = compute_advantages(traj, last_value, self.teacher_ppo)
        return traj, adv, targets

    # -- one step ---------------------------------------------------------------------------

    def train_step(self, state: TeacherState) -> tuple[TeacherState, dict[str, jax.Array]]:
        cfg = self.cfg
        key, k_design, k_pro, k_ant, k_u1, k_u2, k_u3 = jax.random.split(state.key, 7)
        levels, t_traj = self.design_levels(state.teacher.params, k_design)

        pro_batch = self._play(state.train_state.params, levels, k_pro)
        pro_traj = pro_batch[1]
        pro_mean, _ = completed_return_stats(pro_traj.reward, pro_traj.done)
        pro_ts, pro_losses = self._update(state.train_state, k_u1, pro_batch, cfg.ppo)
        metrics: dict[str, jax.Array] = {}
        ant_ts = state.antagonist
        if self.paired:
            ant_batch = self._play(state.antagonist.params, levels, k_ant)
            ant_traj = ant_batch[1]
            regret = paired_regret(
                ant_traj.reward,
                ant_traj.done,
                pro_traj.reward,
                pro_traj.done,
                cfg.paired.antagonist,
            )
            ant_mean, _ = completed_return_stats(ant_traj.reward, ant_traj.done)
            ant_ts, ant_losses = self._update(ant_ts, k_u2, ant_batch, cfg.ppo)
            teacher_return = regret
            metrics.update(_prefixed("antagonist", ant_losses))
            metrics["paired/antagonist_return"] = jnp.mean(ant_mean)
            metrics["paired/antagonist_solved_rate"] = jnp.sum(
                ant_traj.solved & ant_traj.done
            ) / jnp.maximum(jnp.sum(ant_traj.done), 1)
        else:
            regret = jnp.zeros_like(pro_mean)
            teacher_return = -pro_mean

        t_traj, t_adv, t_targets = self.teacher_batch(t_traj, teacher_return)
        t_hidden0 = self.teacher_net.initial_hidden(cfg.num_envs)
        teacher_ts, t_losses = self._update(
            state.teacher, k_u3, (t_hidden0, t_traj, t_adv, t_targets), self.teacher_ppo
        )

        cx = level_complexity(levels, cfg.max_episode_steps)
        done = pro_traj.done
        pro_ret_sum, pro_ret_count, _ = episode_returns(pro_traj.reward, done)
        metrics.update(
            {
                "train/return": jnp.sum(pro_ret_sum) / jnp.maximum(jnp.sum(pro_ret_count), 1),
                "train/solved_rate": jnp.sum(pro_traj.solved & done)
                / jnp.maximum(jnp.sum(done), 1),
                "train/episodes": jnp.sum(done).astype(jnp.float32),
                "train/score": jnp.mean(teacher_return),
                "train/true_regret": jnp.mean(true_regret(cx["optimal_return"], pro_mean)),
                "paired/regret": jnp.mean(regret),
                "paired/teacher_return": jnp.mean(teacher_return),
                "complexity/train_walls": jnp.mean(cx["walls"]),
                "complexity/train_shortest_path": _masked_mean(
                    cx["shortest_path"], cx["shortest_path"] >= 0
                ),
                "complexity/train_solvable": jnp.mean(cx["shortest_path"] >= 0),
                **pro_losses,
                **_prefixed("teacher", t_losses),
                "trained": jnp.ones((), jnp.float32),
                "branch": jnp.zeros((), jnp.float32),
                "lr": jnp.asarray(pro_ts.opt_state[1].hyperparams["learning_rate"], jnp.float32),
            }
        )
        new_state = state.replace(
            train_state=pro_ts,
            antagonist=ant_ts,
            teacher=teacher_ts,
            key=key,
            iteration=state.iteration + 1,
            grad_updates=state.grad_updates + 1,
            last_levels=levels,
            last_scores=teacher_return,
        )
        return new_state, metrics

    def _train_chunk(self, state: TeacherState, n: int) -> tuple[TeacherState, dict]:
        return jax.lax.scan(lambda s, _: self.train_step(s), state, None, length=n)
