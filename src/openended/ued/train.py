"""DR, PLR, Robust PLR and ACCEL on mazes, as one jitted training step (thesis Alg. 5 and 6).

Every training step runs exactly one rollout of ``num_envs x num_steps`` environment steps and
is one of three kinds:

- NEW: levels from the generator are rolled out and scored, and enter the buffer if their score
  is high enough. Robust PLR and ACCEL do *not* train on these rollouts (the thesis'
  stop-gradient: it is what makes the student's equilibrium minimax regret); DR and PLR do.
- REPLAY: levels sampled from the buffer by score and staleness are rolled out, the student
  trains on them with PPO, and their scores are refreshed.
- EDIT (ACCEL only, always right after a REPLAY): the replayed levels are edited, the children
  rolled out without training, scored, and inserted like new levels.

The choice between NEW and REPLAY is a Bernoulli(replay_prob) draw once the buffer holds
``min_fill`` of its capacity. The kinds differ in the levels they play and in what they do with
the rollout, so a step is a ``lax.switch`` that picks the levels, one rollout, one PPO update
(under ``lax.cond`` where some kinds do not train) and a ``lax.switch`` that scores and curates:
the whole loop (sample or replay or edit, rollout, PPO update, score, buffer update) is a single
jitted function with one rollout and one update in it, and ``train_chunk`` scans it for
``log_every`` steps.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from flax.training.train_state import TrainState

from openended.envs.wrappers import AutoReplay
from openended.rl.networks import ActorCritic
from openended.rl.ppo import (
    PPOConfig,
    compute_advantages,
    make_optimizer,
    ppo_update,
    reset_carry,
    rollout,
    rollout_on_levels,
)
from openended.rl.sharding import shard_envs
from openended.ued import buffer as lb
from openended.ued.config import TrainConfig
from openended.ued.curriculum import EDIT as EDIT  # the kinds, re-exported for callers
from openended.ued.curriculum import KINDS, NEW, REPLAY, Curriculum, offer, rescore
from openended.ued.domain import OPTIMAL_RETURN, SHORTEST_PATH, Domain, make_domain
from openended.ued.scores import episode_returns, max_mc, positive_value_loss, true_regret

BRANCH_NAMES = KINDS


@struct.dataclass
class UEDState:
    train_state: TrainState
    buffer: lb.LevelBuffer
    key: jax.Array
    iteration: jax.Array  # training steps done (one rollout each)
    grad_updates: jax.Array  # PPO updates done (one per training rollout)
    last_branch: jax.Array
    replay_levels: Any  # the levels of the last REPLAY step: ACCEL's parents
    replay_easy: jax.Array  # return minus score of those levels: the "easy" criterion


@struct.dataclass
class LearnedEditorState(UEDState):
    """ACCEL with a learned editor: the editor's PPO state rides along."""

    editor: TrainState = None  # type: ignore[assignment]


EDITOR_METRICS = ("editor/return", "editor/loss_total", "editor/loss_policy", "editor/loss_value")


def level_complexity(levels: Any, max_steps: int) -> dict[str, jax.Array]:
    """The maze measures (:func:`openended.ued.domains.maze_measures`), for PAIRED's designs."""
    from openended.ued.domains import maze_measures

    return maze_measures(levels, max_steps)


def chunk_to_updates(
    train_step: Any, state: Any, n: int, max_updates: jax.Array
) -> tuple[Any, dict[str, jax.Array]]:
    """``n`` training steps, where a step taken once ``state.grad_updates`` reaches
    ``max_updates`` leaves the state as it is: a run budgeted in PPO updates stops at exactly
    that many, whatever mix of training and non-training steps its curriculum takes. The
    metrics' ``active`` is 0 on those steps."""

    def run(s: Any) -> tuple[Any, dict[str, jax.Array]]:
        s, m = train_step(s)
        return s, {**m, "active": jnp.ones((), jnp.float32)}

    def skip(s: Any) -> tuple[Any, dict[str, jax.Array]]:
        shapes = jax.eval_shape(run, s)[1]
        return s, jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)

    def body(s: Any, _: Any) -> tuple[Any, dict[str, jax.Array]]:
        return jax.lax.cond(s.grad_updates < max_updates, run, skip, s)

    return jax.lax.scan(body, state, None, length=n)


def play_levels(owner: Any, params: Any, levels: Any, key: jax.Array, ppo: PPOConfig) -> tuple:
    """One rollout of ``owner``'s student (its ``cfg``, ``net``, ``env``, ``env_params``) on
    ``levels``, with GAE; data parallel over the local devices when ``cfg.shard_envs`` (a no-op
    on one). The buffer trainers and PAIRED's students play through it."""
    if owner.cfg.shard_envs:
        levels = shard_envs(levels)
    env, n = owner.env, owner.cfg.num_steps
    return rollout_on_levels(key, params, owner.net, env, owner.env_params, levels, n, ppo)


def check_domain(domain: Domain, cfg: TrainConfig) -> None:
    """Refuse a domain that cannot run ``cfg``'s curriculum, naming what it lacks."""
    if getattr(domain, "host_side", False):
        raise ValueError(
            f"domain {domain.name!r} is host-side (a Python simulator); the jitted trainer needs "
            "a Domain whose env steps inside jit"
        )
    if cfg.ued.generator not in domain.generators:
        raise ValueError(
            f"ued.generator={cfg.ued.generator!r} is invalid: allowed "
            f"{' | '.join(domain.generators)} on env {domain.name!r}"
        )
    if cfg.ued.score == "regret" and OPTIMAL_RETURN not in domain.measure_names:
        raise ValueError(
            f"ued.score='regret' is invalid on env {domain.name!r}: its measures have no "
            f"{OPTIMAL_RETURN!r}; allowed pvl | maxmc"
        )
    if cfg.algo == "accel" and cfg.ued.editor == "random" and not domain.provides("mutate"):
        raise ValueError(
            f"algo='accel' with ued.editor='random' needs domain {domain.name!r} to define "
            "mutate(key, levels, num_edits); allowed ued.editor='none' without it"
        )
    if cfg.algo == "accel" and cfg.ued.editor == "learned" and domain.name not in ("maze", "lava"):
        raise ValueError(f"ued.editor='learned' is invalid on env {domain.name!r}: maze | lava")


def _pick(flag: jax.Array, a: Any, b: Any) -> Any:
    """``a`` where ``flag``, else ``b``, leaf by leaf (a traced choice between two pytrees)."""
    return jax.tree.map(lambda x, y: jnp.where(flag, x, y), a, b)


def _masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    return jnp.sum(jnp.where(mask, x, 0.0)) / jnp.maximum(jnp.sum(mask), 1)


class UEDTrainer:
    """Holds the static parts (config, domain, network); all state is in :class:`UEDState`.

    ``domain`` (default: the registered ``cfg.env``) is any :class:`~openended.ued.domain.Domain`;
    the curriculum needs only its generator, and ACCEL's random editor its ``mutate``."""

    def __init__(self, cfg: TrainConfig, domain: Domain | None = None):
        self.cfg = cfg.validate(check_env=domain is None)
        self.domain = make_domain(cfg) if domain is None else domain
        check_domain(self.domain, cfg)
        self.env = AutoReplay(self.domain.env)
        self.env_params = self.domain.env_params
        self.net = ActorCritic(
            num_actions=self.domain.num_actions,
            encoder=self.domain.encoder,
            recurrent=cfg.network == "lstm",
            hidden_size=cfg.hidden_size,
            cell=cfg.lstm_cell,
        )
        self.tx = make_optimizer(cfg.ppo)
        # One compiled program: run op by op, the network's, optimiser's and buffer's
        # initialisers compile ~150 tiny programs (9.4 CPU s against 5.4 at a test's size on a
        # cold cache), and the compiled init gives the same bits. Built here, as PAIREDTrainer
        # does: a copy of the trainer shares it, and so the program compiled once.
        self._compiled_init = jax.jit(self._init)
        self.curriculum = Curriculum.from_config(cfg.algo, cfg.ued)
        self.uses_buffer = self.curriculum.uses_buffer
        self.train_on_new = self.curriculum.train_on_new
        self.edits = self.curriculum.edits
        self.min_fill_size = self.curriculum.min_fill
        self.learned_editor = self.edits and cfg.ued.editor == "learned"
        if self.learned_editor:
            import dataclasses

            from openended.ued.editor import ToggleEditor

            s = cfg.maze_size
            self.editor_env = ToggleEditor(cfg.env, s, s, cfg.ued.num_edits)
            self.editor_net = ActorCritic(
                num_actions=s * s,
                encoder="grid",
                recurrent=True,
                hidden_size=cfg.ued.editor_hidden,
                cell=cfg.lstm_cell,
            )
            self.editor_ppo = dataclasses.replace(cfg.ppo, ent_coef=cfg.ued.editor_ent_coef)
        self.train_chunk = jax.jit(self._train_chunk, static_argnums=1, donate_argnums=0)
        self.train_chunk_to = jax.jit(
            partial(chunk_to_updates, self.train_step), static_argnums=1, donate_argnums=0
        )

    # -- levels -----------------------------------------------------------------------------

    def generate(self, key: jax.Array, n: int | None = None) -> Any:
        return self.domain.sample(key, self.cfg.num_envs if n is None else n)

    def _empty_levels(self, n: int) -> Any:
        return self.domain.empty_levels(n)

    # -- state ------------------------------------------------------------------------------

    def init(self, key: jax.Array) -> UEDState:
        return self._compiled_init(key)

    def _init(self, key: jax.Array) -> UEDState:
        cfg = self.cfg
        k_net, k_state = jax.random.split(key)
        example = self._empty_levels(1)
        obs, _ = jax.vmap(self.env.reset_to_level, (0, 0, None))(
            jax.random.split(k_net, 1), example, self.env_params
        )
        obs = jax.tree.map(lambda a: a[None], obs)
        params = self.net.init(k_net, self.net.initial_hidden(1), obs, jnp.ones((1, 1), bool))
        ts = TrainState.create(apply_fn=self.net.apply, params=params, tx=self.tx)
        capacity = cfg.ued.buffer_size if self.uses_buffer else 1
        f32 = ((), jnp.float32)
        extras = {"max_return": f32, **{k: f32 for k in self.domain.measure_names}}
        buffer = lb.buffer_init(jax.tree.map(lambda x: x[0], example), capacity, extras)
        n = cfg.num_envs
        fields = dict(
            train_state=ts,
            buffer=buffer,
            key=k_state,
            iteration=jnp.zeros((), jnp.int32),
            grad_updates=jnp.zeros((), jnp.int32),
            last_branch=jnp.asarray(NEW, jnp.int32),
            replay_levels=self._empty_levels(n),
            replay_easy=jnp.zeros((n,), jnp.float32),
        )
        if not self.learned_editor:
            return UEDState(**fields)
        e_obs, _ = jax.vmap(self.editor_env.reset_to_level, (0, 0, None))(
            jax.random.split(k_net, 1), example, None
        )
        e_obs = jax.tree.map(lambda a: a[None], e_obs)
        e_params = self.editor_net.init(
            k_net, self.editor_net.initial_hidden(1), e_obs, jnp.ones((1, 1), bool)
        )
        editor = TrainState.create(
            apply_fn=self.editor_net.apply, params=e_params, tx=make_optimizer(self.editor_ppo)
        )
        return LearnedEditorState(**fields, editor=editor)

    # -- one step ---------------------------------------------------------------------------

    def _rollout(self, params: Any, levels: Any, key: jax.Array, ppo: PPOConfig | None = None):
        return play_levels(self, params, levels, key, self.cfg.ppo if ppo is None else ppo)

    def _update(
        self, state: UEDState, key: jax.Array, batch: tuple, ppo: PPOConfig
    ) -> tuple[TrainState, dict]:
        return ppo_update(key, state.train_state, *batch, ppo)

    def _no_update(
        self, state: UEDState, key: jax.Array, batch: tuple, ppo: PPOConfig
    ) -> tuple[TrainState, dict]:
        shapes = jax.eval_shape(lambda: self._update(state, key, batch, ppo)[1])
        return state.train_state, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    def _score(
        self,
        traj: Any,
        adv: jax.Array,
        mean_return: jax.Array,
        max_return: jax.Array,
        optimal: jax.Array | None,
    ) -> jax.Array:
        kind = self.cfg.ued.score
        if kind == "pvl":
            return positive_value_loss(adv, traj.done)
        if kind == "maxmc":
            return max_mc(traj.value, max_return)
        return true_regret(optimal, mean_return)

    def _play_and_learn(
        self, state: UEDState, plan: dict[str, Any], train: Any, ppo: PPOConfig
    ) -> tuple[TrainState, Any, jax.Array, dict]:
        """The rollout on ``plan``'s levels and, where ``train`` (a bool, or a traced one), the
        PPO update on it: ``(train state, trajectory, advantages, losses)``."""
        k_roll, k_upd = jax.random.split(plan["key"])
        hidden0, traj, adv, targets = self._rollout(
            state.train_state.params, plan["levels"], k_roll, ppo
        )
        batch = (hidden0, traj, adv, targets)
        if isinstance(train, bool):
            ts, losses = (self._update if train else self._no_update)(state, k_upd, batch, ppo)
        else:
            ts, losses = jax.lax.cond(
                train,
                lambda: self._update(state, k_upd, batch, ppo),
                lambda: self._no_update(state, k_upd, batch, ppo),
            )
        return ts, traj, adv, losses

    def _outcome(
        self,
        levels: Any,
        traj: Any,
        adv: jax.Array,
        known: dict | None,
        use_known: jax.Array | None,
        train: Any,
        losses: dict,
    ):
        """A rollout's scores, returns, buffer extras and metrics. ``known`` (the buffer's
        extras of replayed levels) replaces the levels' measures, everywhere or, with
        ``use_known`` (a traced bool: :meth:`merged_step`), where it is true."""
        ret_sum, ret_count, ret_max = episode_returns(traj.reward, traj.done)
        mean_return = jnp.where(ret_count > 0, ret_sum / jnp.maximum(ret_count, 1), 0.0)
        # A rollout may end no episode (num_steps < horizon): episode_returns then gives -inf,
        # and maze returns are >= 0, so 0 is the honest "best return seen so far".
        ret_max = jnp.maximum(ret_max, 0.0)
        if known is None:
            cx = self.domain.measures(levels)
            max_return = ret_max
        elif use_known is None:
            cx = {k: known[k] for k in self.domain.measure_names}
            max_return = jnp.maximum(known["max_return"], ret_max)
        else:
            measured = self.domain.measures(levels)
            cx = {k: jnp.where(use_known, known[k], measured[k]) for k in measured}
            max_return = jnp.where(use_known, jnp.maximum(known["max_return"], ret_max), ret_max)
        scores = self._score(traj, adv, mean_return, max_return, cx.get(OPTIMAL_RETURN))
        extras = {**cx, "max_return": max_return}
        done = traj.done
        metrics = {
            "train/return": jnp.sum(ret_sum) / jnp.maximum(jnp.sum(ret_count), 1),
            "train/solved_rate": jnp.sum(traj.solved & done) / jnp.maximum(jnp.sum(done), 1),
            "train/episodes": jnp.sum(done).astype(jnp.float32),
            "train/score": jnp.mean(scores),
            **{f"complexity/train_{k}": jnp.mean(cx[k]) for k in self.domain.counts},
            **losses,
        }
        if OPTIMAL_RETURN in cx:
            metrics["train/true_regret"] = jnp.mean(true_regret(cx[OPTIMAL_RETURN], mean_return))
        if SHORTEST_PATH in cx:
            path = cx[SHORTEST_PATH]
            metrics["complexity/train_shortest_path"] = _masked_mean(path, path >= 0)
            metrics["complexity/train_solvable"] = jnp.mean(path >= 0)
        ts_metrics = {"trained": jnp.asarray(train, jnp.float32)}
        return scores, mean_return, extras, {**metrics, **ts_metrics}

    def edit_parents(self, easy: jax.Array) -> jax.Array:
        """Which replayed level each of the ``num_envs`` children is edited from."""
        n, u = self.cfg.num_envs, self.cfg.ued
        if u.edit_criterion == "batch":
            return jnp.arange(n)
        easiest = jnp.argsort(-easy)[: u.num_edit_parents]
        return easiest[jnp.arange(n) % u.num_edit_parents]

    def learned_edit(self, params: Any, parents: Any, key: jax.Array) -> tuple[Any, Any]:
        """The learned editor's episode on each parent: (children, its trajectory)."""
        n = self.cfg.num_envs
        k_reset, k_roll = jax.random.split(key)
        carry = reset_carry(
            k_reset, self.editor_env, None, parents, self.editor_net.initial_hidden(n)
        )
        carry, traj, _ = rollout(
            k_roll,
            params,
            self.editor_net.apply,
            self.editor_env,
            None,
            carry,
            self.cfg.ued.num_edits,
        )
        return carry.env_state.level, traj

    def _update_editor(self, state: LearnedEditorState, key: jax.Array, traj: Any, scores):
        """PPO on the editor's episodes, paid the children's scores on their last step."""
        traj = traj.replace(reward=traj.reward.at[-1].set(scores))
        adv, targets = compute_advantages(traj, jnp.zeros_like(scores), self.editor_ppo)
        h0 = self.editor_net.initial_hidden(self.cfg.num_envs)
        ts, losses = ppo_update(key, state.editor, h0, traj, adv, targets, self.editor_ppo)
        metrics = {
            "editor/return": jnp.mean(scores),
            "editor/loss_total": losses["loss/total"],
            "editor/loss_policy": losses["loss/policy"],
            "editor/loss_value": losses["loss/value"],
        }
        return ts, metrics

    # -- the three kinds of step, each as the levels it plays and what it does with the rollout:
    # a pick (levels, the step's key, the buffer after sampling, the sampled slots) and a finish
    # (scores, buffer update). `train_step` switches on the pick and on the finish around one
    # rollout and one PPO update; `_kind_step` is one kind's whole step, for the learned editor
    # (whose edit step trains the editor too) and the seed groups that vmap each kind.

    def _pick_new(self, state: UEDState, key: jax.Array) -> dict[str, Any]:
        k_gen, k_step = jax.random.split(key)
        idx = jnp.zeros((self.cfg.num_envs,), jnp.int32)
        return {"levels": self.generate(k_gen), "key": k_step, "buffer": state.buffer, "idx": idx}

    def _pick_replay(self, state: UEDState, key: jax.Array) -> dict[str, Any]:
        k_sample, k_step = jax.random.split(key)
        buffer, idx, levels = self.curriculum.sample(state.buffer, k_sample, self.cfg.num_envs)
        return {"levels": levels, "key": k_step, "buffer": buffer, "idx": idx.astype(jnp.int32)}

    def _pick_edit(self, state: UEDState, key: jax.Array) -> dict[str, Any]:
        k_edit, k_step, k_upd = jax.random.split(key, 3)
        parents = jax.tree.map(
            lambda x: x[self.edit_parents(state.replay_easy)], state.replay_levels
        )
        editor = self.cfg.ued.editor
        idx = jnp.zeros((self.cfg.num_envs,), jnp.int32)
        plan = {"key": k_step, "buffer": state.buffer, "idx": idx}
        if editor == "none":  # the ablation: as many fresh generator levels instead
            plan["levels"] = self.generate(k_edit)
        elif editor == "learned":
            plan["levels"], plan["editor_traj"] = self.learned_edit(
                state.editor.params, parents, k_edit
            )
            plan["editor_key"] = k_upd
        else:
            plan["levels"] = self.domain.mutate(k_edit, parents, self.cfg.ued.num_edits)
        return plan

    def _finish_offer(self, train: bool) -> Any:
        """NEW's and EDIT's finish: score the levels and offer them to the buffer."""

        def finish(state, plan, ts, traj, adv, losses):
            levels = plan["levels"]
            scores, _, extras, m = self._outcome(levels, traj, adv, None, None, train, losses)
            buffer = state.buffer
            if self.uses_buffer:
                buffer = offer(buffer, levels, scores, extras, self.cfg.ued.refresh_duplicates)
            state = state.replace(train_state=ts, buffer=buffer)
            if "editor_traj" in plan:
                e_ts, e_metrics = self._update_editor(
                    state, plan["editor_key"], plan["editor_traj"], scores
                )
                state = state.replace(editor=e_ts)
                m.update(e_metrics)
            return state, m

        return finish

    def _finish_replay(self, state, plan, ts, traj, adv, losses):
        """REPLAY's finish: rescore the replayed slots (their measures are the buffer's)."""
        levels, buffer, idx = plan["levels"], plan["buffer"], plan["idx"]
        known = jax.tree.map(lambda x: x[idx], buffer.extras)
        scores, mean_return, extras, m = self._outcome(levels, traj, adv, known, None, True, losses)
        buffer = rescore(buffer, idx, scores, {"max_return": extras["max_return"]})
        # "Easy" levels: high return and low estimated regret (thesis line 866, table B.4).
        state = state.replace(replay_levels=levels, replay_easy=mean_return - scores)
        return state.replace(train_state=ts, buffer=buffer), m

    def _kinds(self) -> list[tuple[Any, bool, Any]]:
        """``(pick, trains, finish)`` per kind of step, in the order of NEW, REPLAY, EDIT."""
        kinds = [(self._pick_new, self.train_on_new, self._finish_offer(self.train_on_new))]
        if self.uses_buffer:
            kinds.append((self._pick_replay, True, self._finish_replay))
        if self.edits:
            kinds.append((self._pick_edit, False, self._finish_offer(False)))
        return kinds

    def _kind_step(self, kind: int, state: UEDState, key: jax.Array, ppo: PPOConfig):
        pick, train, finish = self._kinds()[kind]
        plan = pick(state, key)
        ts, traj, adv, losses = self._play_and_learn(state, plan, train, ppo)
        return finish(state, plan, ts, traj, adv, losses)

    @staticmethod
    def _with_editor_metrics(fn: Any) -> Any:
        def wrapped(state: UEDState, key: jax.Array):
            new_state, m = fn(state, key)
            for k in EDITOR_METRICS:
                m.setdefault(k, jnp.zeros((), jnp.float32))
            return new_state, m

        return wrapped

    def choose_branch(self, state: UEDState, key: jax.Array) -> jax.Array:
        """The curriculum's replay decision (:meth:`Curriculum.next_kind`) as a traced int."""
        return self.curriculum.next_kind(
            state.last_branch == REPLAY,
            self.curriculum.can_replay(state.buffer),
            lambda: jax.random.uniform(key) < self.cfg.ued.replay_prob,
        )

    def train_step(
        self, state: UEDState, ppo: PPOConfig | None = None
    ) -> tuple[UEDState, dict[str, jax.Array]]:
        """One step; ``ppo`` (default ``cfg.ppo``) are the student's PPO hyperparameters, whose
        fields may be traced arrays (the learned editor keeps its own).

        The kinds of step differ in the levels they play and in what they do with the rollout,
        not in the rollout: one ``lax.switch`` picks the levels, one rollout and one PPO update
        (under ``lax.cond`` where some kinds do not train) follow, and another ``lax.switch``
        scores and curates. The same operations in the same order as a switch over whole steps
        (:meth:`switched_step`), so the same bits, with one rollout and one update in the
        program instead of one per kind: with the test suite's fast-compile XLA flags, ACCEL's
        step compiles 1.24x and PLR's 2.0x as fast; with XLA's defaults at the thesis preset,
        about as fast (``benchmarks/bench_step_compile.py``)."""
        ppo = self.cfg.ppo if ppo is None else ppo
        if self.learned_editor:  # the editor's episode and update live in the EDIT step
            return self.switched_step(state, ppo)
        key, k_branch, k_step = jax.random.split(state.key, 3)
        branch = self.choose_branch(state, k_branch)
        kinds = self._kinds()
        picks, trains, finishes = zip(*kinds, strict=True)
        if len(kinds) == 1:
            plan = picks[0](state, k_step)
        else:
            plan = jax.lax.switch(branch, picks, state, k_step)
        train = trains[0] if len(set(trains)) == 1 else jnp.asarray(trains)[branch]
        out = self._play_and_learn(state, plan, train, ppo)
        if len(kinds) == 1:
            new_state, m = finishes[0](state, plan, *out)
        else:
            new_state, m = jax.lax.switch(branch, [partial(f, state, plan, *out) for f in finishes])
        return self._step_tail(state, new_state, branch, key, m)

    def switched_step(
        self, state: UEDState, ppo: PPOConfig | None = None
    ) -> tuple[UEDState, dict[str, jax.Array]]:
        """:meth:`train_step` as one ``lax.switch`` over whole steps (:meth:`branches`): the
        same bits, a rollout and update per kind in the program. The learned editor's step."""
        ppo = self.cfg.ppo if ppo is None else ppo
        key, k_branch, k_step = jax.random.split(state.key, 3)
        branch = self.choose_branch(state, k_branch)
        new_state, m = jax.lax.switch(branch, self.branches(ppo), state, k_step)
        return self._step_tail(state, new_state, branch, key, m)

    def branches(self, ppo: PPOConfig) -> list:
        """The kinds of step this curriculum takes, each a whole step, as
        ``(state, key) -> (state, metrics)`` in the order of NEW, REPLAY, EDIT."""
        branches = [partial(self._kind_step, k, ppo=ppo) for k in range(len(self._kinds()))]
        if self.learned_editor:  # every branch reports the editor's metrics (0 off EDIT)
            branches = [self._with_editor_metrics(b) for b in branches]
        return branches

    @property
    def can_merge(self) -> bool:
        """Whether :meth:`merged_step` can stand in for :meth:`train_step` (not with the
        learned editor, whose own PPO update lives in the EDIT branch)."""
        return not self.learned_editor

    def merged_step(
        self, state: UEDState, ppo: PPOConfig | None = None
    ) -> tuple[UEDState, dict[str, jax.Array]]:
        """:meth:`train_step` with the kinds merged: each kind's levels are drawn (cheap), the
        step's own kind picks its levels and keys, and then one rollout, one PPO update (kept
        only where the kind trains), one scoring and the buffer's update follow. Same keys, same
        levels, same numbers as :meth:`train_step`, for seed groups: under ``vmap`` the replay
        decision is per seed, so :meth:`train_step`'s ``lax.switch`` would run every kind's
        rollout (and PLR's two updates) on every step. In three parts, :meth:`merged_plan`,
        the update and :meth:`merged_finish`, so that a group can skip the update on a step
        where none of its seeds trains."""
        ppo = self.cfg.ppo if ppo is None else ppo
        plan = self.merged_plan(state, ppo)
        trained = self._update(state, plan["k_upd"], plan["batch"], ppo)
        return self.merged_finish(state, plan, trained)

    def merged_plan(self, state: UEDState, ppo: PPOConfig | None = None) -> dict[str, Any]:
        """:meth:`merged_step` up to the PPO update: the step's kind, levels and keys, and its
        rollout (``batch``, for ``_update``)."""
        if not self.can_merge:
            raise ValueError("merged_step does not run ued.editor='learned': use train_step")
        ppo = self.cfg.ppo if ppo is None else ppo
        key, k_branch, k_step = jax.random.split(state.key, 3)
        branch = self.choose_branch(state, k_branch)
        # every kind's pick from the same key (the draws train_step's pick makes), then the
        # step's own kind's levels and step key
        kinds = self._kinds()
        picks = [pick(state, k_step) for pick, _, _ in kinds]
        chosen = picks[0]
        for kind in range(1, len(picks)):
            chosen = _pick(branch == kind, picks[kind], chosen)
        plan: dict[str, Any] = {"key": key, "branch": branch, "levels": chosen["levels"]}
        plan["train"] = jnp.asarray([trains for _, trains, _ in kinds])[branch]
        if self.uses_buffer:
            replayed, idx = picks[REPLAY]["buffer"], picks[REPLAY]["idx"]
            known = jax.tree.map(lambda x: x[idx], replayed.extras)
            plan.update(replayed=replayed, idx=idx, known=known)
        k_roll, plan["k_upd"] = jax.random.split(chosen["key"])
        plan["batch"] = self._rollout(state.train_state.params, plan["levels"], k_roll, ppo)
        return plan

    def merged_finish(
        self, state: UEDState, plan: dict[str, Any], trained: tuple[TrainState, dict]
    ) -> tuple[UEDState, dict[str, jax.Array]]:
        """:meth:`merged_step` after the PPO update (``trained``: its train state and losses,
        kept where the step's kind trains): scores, the buffer's update, the counters."""
        u, branch, train, levels = self.cfg.ued, plan["branch"], plan["train"], plan["levels"]
        is_replay = branch == REPLAY
        ts = _pick(train, trained[0], state.train_state)
        losses = {k: jnp.where(train, v, jnp.zeros_like(v)) for k, v in trained[1].items()}
        _, traj, adv, _ = plan["batch"]
        known = plan.get("known")
        use_known = None if known is None else is_replay
        scores, mean_return, extras, m = self._outcome(
            levels, traj, adv, known, use_known, train, losses
        )
        new_state = state.replace(train_state=ts)
        if self.uses_buffer:
            offered = offer(state.buffer, levels, scores, extras, u.refresh_duplicates)
            rescored = rescore(
                plan["replayed"], plan["idx"], scores, {"max_return": extras["max_return"]}
            )
            new_state = new_state.replace(
                buffer=_pick(is_replay, rescored, offered),
                replay_levels=_pick(is_replay, levels, state.replay_levels),
                replay_easy=jnp.where(is_replay, mean_return - scores, state.replay_easy),
            )
        return self._step_tail(state, new_state, branch, plan["key"], m)

    def _step_tail(
        self, state: UEDState, new_state: UEDState, branch: jax.Array, key: jax.Array, m: dict
    ) -> tuple[UEDState, dict[str, jax.Array]]:
        """The buffer's metrics and the counters, after a step of kind ``branch``."""
        buf = new_state.buffer
        m.update(
            {
                "branch": branch.astype(jnp.float32),
                "buffer/size": buf.size.astype(jnp.float32),
                "buffer/score_mean": _masked_mean(buf.scores, buf.filled),
                **{
                    f"complexity/buffer_{k}": _masked_mean(buf.extras[k], buf.filled)
                    for k in self.domain.counts
                },
                "lr": jnp.asarray(
                    new_state.train_state.opt_state[1].hyperparams["learning_rate"], jnp.float32
                ),
            }
        )
        if SHORTEST_PATH in buf.extras:
            path = buf.extras[SHORTEST_PATH]
            m["complexity/buffer_shortest_path"] = _masked_mean(path, buf.filled & (path >= 0))
        new_state = new_state.replace(
            key=key,
            iteration=state.iteration + 1,
            grad_updates=state.grad_updates + m["trained"].astype(jnp.int32),
            last_branch=branch,
        )
        return new_state, m

    def _train_chunk(self, state: UEDState, n: int) -> tuple[UEDState, dict[str, jax.Array]]:
        return jax.lax.scan(lambda s, _: self.train_step(s), state, None, length=n)
