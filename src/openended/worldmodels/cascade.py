"""CASCADE's objectives and its population of explorers (thesis section 6.2.3, appendix D.2).

Read top to bottom:

1. **InfoGain** (:class:`Disagreement`): Plan2Explore's ensemble of one-step models from
   (h_t, z_t, a_t) to the next stochastic state z_{t+1}, trained alongside the RSSM on posterior
   features and otherwise unused. The intrinsic reward of an imagined step is the variance of
   the members' predictions, averaged over the predicted dimensions.
2. **PopDiv** (:func:`popdiv`): eq. 6.8's surrogate, the mean squared distance between the
   final deterministic latent h_H of an explorer's imagined trajectory and the final latents of
   the imagined trajectories of explorers 1..i-1, normalised by 1 / (|D| - 1). Which earlier
   explorers an explorer sees is a mask (:func:`cascade_mask`), so all B explorers train in one
   vmapped program and the greedy cascade is expressed by the mask, the other explorers' latents
   held under stop-gradient.
3. **Explorers** (:class:`Explorers`): B DreamerV2 actor-critics trained in imagination on
   ``lam * PopDiv + (1 - lam) * InfoGain`` (eq. 6.9): lambda-returns over the imagined horizon
   with the model's predicted discounts, a critic regressed on them against a slow target
   critic, and a REINFORCE actor with the slow critic as baseline and an entropy bonus
   (DreamerV2's choices for discrete actions); with continuous actions a tanh-Gaussian actor
   that backpropagates the returns through the imagined dynamics (DreamerV2's choice there).
   PopDiv, a property of a whole trajectory, is paid at the last imagined step; InfoGain at
   every step, so the sum over the trajectory is eq. 6.9's InfoGain(pi).
   **Two objectives** (``OBJECTIVES``). ``thesis`` is the above, eq. 6.8 and 6.9 as written.
   ``divwm`` is what the thesis' code (ainomearod/divwm, on DreamerV2) computes, the one behind
   its figures: InfoGain is the members' standard deviation, and PopDiv
   (:func:`knn_popdiv`) pays every imagined state the mean Euclidean distance to its 5
   nearest deterministic states among the earlier explorers' trajectories from 10 sampled
   starts. The same lambda weighs terms of very different sizes in the two (the thesis'
   squared 128-d distances are hundreds of times its variance).
4. **Lemma 8, exactly** (:func:`tabular_information_gain`): the joint information gain of a set
   of deterministic policies over a posterior of deterministic tabular models, the entropy of
   the tuple of their final states, and the greedy cascade that maximises it one policy at a
   time.

Hyperparameters default to DreamerV2's and Plan2Explore's published values (danijar/dreamerv2
``configs.yaml``: imagination horizon 15, discount 0.99, lambda 0.95, actor lr 8e-5, critic lr
2e-4, entropy 2e-3, slow critic copied every 100 updates; Plan2Explore: 10 members, lr 3e-4)
except the network widths, which are sized for a CPU (table D.3's ensemble is 4 x 400).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from openended.rl.gaussian import gaussian_entropy
from openended.rl.mlp import MLP
from openended.rl.sac import Actor, sac_act
from openended.worldmodels.rssm import RSSM, RSSMState, encode_action, feat

Params = Any

METHODS = ("cascade", "p2e", "pp2e", "random")
OBJECTIVES = ("thesis", "divwm")
"""How InfoGain and PopDiv are computed: the thesis' equations (6.8, 6.9) or the thesis' code,
divwm (:meth:`Explorers.rewards`)."""


# -- InfoGain: the latent disagreement ensemble -------------------------------------------------


@dataclass(frozen=True)
class DisagreementConfig:
    members: int = 10
    """Ensemble size (table D.3, Plan2Explore: 10)."""
    hidden: tuple[int, ...] = (128, 128)
    """Hidden layers of each member (table D.3: 4 x 400)."""
    lr: float = 3e-4
    eps: float = 1e-5
    clip: float = 100.0

    def validate(self) -> None:
        if self.members < 2:
            raise ValueError(
                f"disagreement.members={self.members}: the variance across members needs at least 2"
            )


SPREADS = ("variance", "std")


def member_spread(var: jax.Array, statistic: str = "variance") -> jax.Array:
    """InfoGain's per-step reward from the members' (population) variance ``var[..., D]`` of
    each predicted dimension: the variance itself (eq. 6.9) or the standard deviation
    (``"std"``, divwm's), mean over the dimensions. Shared by :class:`Disagreement` (the RSSM's
    latent ensemble) and the recipe's explorers on the probabilistic ensemble."""
    if statistic not in SPREADS:
        raise ValueError(f"statistic {statistic!r} unknown; allowed: {', '.join(SPREADS)}")
    if statistic == "std":
        # sqrt's gradient is infinite at 0 (members that agree): where the variance is 0
        # the spread is 0 and so is its gradient (continuous actions backprop through it)
        pos = var > 0
        var = jnp.where(pos, jnp.sqrt(jnp.where(pos, var, 1.0)), 0.0)
    return var.mean(-1)


class Disagreement:
    """``members`` MLPs from ``[feat_t, onehot(a_t)]`` to the flattened z_{t+1}, with distinct
    initialisations, vmapped over members (parameters stacked on a leading axis)."""

    def __init__(
        self,
        cfg: DisagreementConfig,
        feat_size: int,
        target_size: int,
        num_actions: int,
        continuous: bool = False,
    ):
        cfg.validate()
        self.cfg, self.feat_size, self.num_actions = cfg, feat_size, num_actions
        self.continuous = continuous
        self.net = MLP(cfg.hidden, target_size, activation=nn.elu)
        self.optimizer = optax.chain(
            optax.clip_by_global_norm(cfg.clip), optax.adam(cfg.lr, eps=cfg.eps)
        )

    def init(self, key: jax.Array) -> Params:
        x = jnp.zeros((1, self.feat_size + self.num_actions))
        keys = jax.random.split(key, self.cfg.members)
        return jax.vmap(lambda k: self.net.init(k, x))(keys)

    def predict(self, params: Params, f: jax.Array, action: jax.Array) -> jax.Array:
        """Every member's prediction, ``[members, ..., target]``."""
        x = jnp.concatenate([f, encode_action(action, self.num_actions, self.continuous)], -1)
        return jax.vmap(lambda p: self.net.apply(p, x))(params)

    def intrinsic(
        self, params: Params, f: jax.Array, action: jax.Array, statistic: str = "variance"
    ) -> jax.Array:
        """InfoGain's per-step reward: the spread across members, mean over dimensions. The
        spread is the (population) ``"variance"`` of the thesis' eq. 6.9 or the standard
        deviation (``"std"``) divwm computes (its ``expl.py`` line 124: ``std(0).mean(-1)`` over
        the members' predicted means)."""
        if statistic not in SPREADS:
            raise ValueError(f"statistic {statistic!r} unknown; allowed: {', '.join(SPREADS)}")
        # A scan over members keeps one prediction in memory at a time instead of all of them
        # (members x explorers x horizon x starts x target floats is gigabytes at table D.3's
        # sizes). Differences from member 0 make it exactly 0 when the members agree.
        x = jnp.concatenate([f, encode_action(action, self.num_actions, self.continuous)], -1)
        first = self.net.apply(jax.tree.map(lambda p: p[0], params), x)

        def add(acc, p):
            d = self.net.apply(p, x) - first
            return (acc[0] + d, acc[1] + d**2), None

        zero = jnp.zeros_like(first)
        (s1, s2), _ = jax.lax.scan(add, (zero, zero), params)
        m = self.cfg.members
        return member_spread(s2 / m - (s1 / m) ** 2, statistic)

    def loss(
        self,
        params: Params,
        f: jax.Array,
        action: jax.Array,
        target: jax.Array,
        valid: jax.Array | None = None,
    ) -> jax.Array:
        """Each member's MSE on (feat_t, a_t) -> z_{t+1}, summed over members (every member
        sees the same data; their disagreement comes from the initialisations). ``valid``
        masks out rows that are not transitions (t + 1 starts a new episode)."""
        pred = self.predict(params, f, action)
        err = jnp.sum((pred - target[None]) ** 2, -1)  # [members, ...]
        w = jnp.ones(err.shape[1:]) if valid is None else valid.astype(err.dtype)
        return (jnp.sum(err * w, axis=tuple(range(1, err.ndim))) / jnp.maximum(w.sum(), 1)).sum()


def transitions(
    post: RSSMState, prev_action: jax.Array, is_first: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The ensemble's training data from a posterior sequence ``[T, B]``: inputs feat_t and the
    action a_t taken at t (stored as ``prev_action_{t+1}``), target the sample z_{t+1}, and
    whether t -> t + 1 is a transition (t + 1 does not start an episode)."""
    f = jax.lax.stop_gradient(feat(post))
    z = jax.lax.stop_gradient(post.stoch).reshape(*post.stoch.shape[:-2], -1)
    return f[:-1], prev_action[1:], z[1:], ~is_first[1:]


# -- the world model: RSSM and ensemble, trained together ----------------------------------------


class WorldModel:
    """An RSSM and its disagreement ensemble, with one jittable training step for both."""

    def __init__(self, rssm: RSSM, disagreement: Disagreement):
        self.rssm, self.disagreement = rssm, disagreement

    @classmethod
    def create(
        cls,
        rssm_cfg,
        dis_cfg: DisagreementConfig,
        obs_dim: int,
        num_actions: int,
        continuous: bool = False,
    ):
        rssm = RSSM(rssm_cfg, obs_dim, num_actions, continuous)
        dis = Disagreement(
            dis_cfg, rssm_cfg.feat_size, rssm_cfg.stoch * rssm_cfg.classes, num_actions, continuous
        )
        return cls(rssm, dis)

    def init(self, key: jax.Array) -> dict[str, Any]:
        k_m, k_e = jax.random.split(key)
        model, ens = self.rssm.init(k_m), self.disagreement.init(k_e)
        return {
            "model": model,
            "model_opt": self.rssm.optimizer.init(model),
            "ensemble": ens,
            "ensemble_opt": self.disagreement.optimizer.init(ens),
        }

    def train_step(
        self, wm: dict[str, Any], batch: dict[str, jax.Array], key: jax.Array
    ) -> tuple[dict[str, Any], dict[str, jax.Array]]:
        (_, (post, metrics)), grads = jax.value_and_grad(self.rssm.loss, has_aux=True)(
            wm["model"], batch, key
        )
        upd, model_opt = self.rssm.optimizer.update(grads, wm["model_opt"], wm["model"])
        model = optax.apply_updates(wm["model"], upd)
        f, a, target, valid = transitions(post, batch["prev_action"], batch["is_first"])
        ens_loss, ens_grads = jax.value_and_grad(self.disagreement.loss)(
            wm["ensemble"], f, a, target, valid
        )
        upd, ens_opt = self.disagreement.optimizer.update(
            ens_grads, wm["ensemble_opt"], wm["ensemble"]
        )
        ens = optax.apply_updates(wm["ensemble"], upd)
        metrics = {**metrics, "ensemble_loss": ens_loss}
        return {
            "model": model,
            "model_opt": model_opt,
            "ensemble": ens,
            "ensemble_opt": ens_opt,
        }, metrics


# -- PopDiv ---------------------------------------------------------------------------------------


def cascade_mask(population: int) -> jax.Array:
    """``mask[i, j]``: explorer i sees explorer j's latents, for j < i (eq. 6.8's greedy order)."""
    return jnp.tril(jnp.ones((population, population), bool), k=-1)


def popdiv(final: jax.Array, mask: jax.Array) -> jax.Array:
    """PopDiv of every imagined trajectory: ``final[B, N, d]`` (each explorer's N final latents),
    ``mask[B, B]``. Entry ``[i, n]`` is

        1 / (|D_i| - 1) * sum_{j : mask[i, j]} sum_m ||final[i, n] - final[j, m]||^2,

    with ``|D_i| = N * #{j : mask[i, j]}`` (the normaliser floored at 1), and 0 for an explorer
    that sees no one. The latents of D are held under stop-gradient. The sum over m expands to
    ``N |x|^2 - 2 x . sum_m y_m + sum_m |y_m|^2``, so the cost is linear in |D|."""
    y = jax.lax.stop_gradient(final)
    n = final.shape[1]
    s1 = y.sum(1)  # [B, d]
    s2 = jnp.sum(y**2, (1, 2))  # [B]
    w = mask.astype(final.dtype)
    seen = w.sum(1)  # [B]
    sq = jnp.sum(final**2, -1)  # [B, N]
    # sum_j w_ij (N |x_in|^2 - 2 x_in . s1_j + s2_j)
    total = seen[:, None] * n * sq - 2 * jnp.einsum("bnd,bd->bn", final, w @ s1) + (w @ s2)[:, None]
    size = seen * n
    return jnp.where(seen[:, None] > 0, total / jnp.maximum(size - 1, 1)[:, None], 0.0)


# divwm's PopDiv (ainomearod/divwm at d14605a, dreamerv2/configs.yaml lines 113-121:
# cascade_metric euclidean, cascade_states all, cascade_feat deter, cascade_k 5, cascade_sample 10)
DIVWM_K = 5
"""Nearest neighbours averaged (``cascade_k``)."""
DIVWM_SAMPLE = 10
"""Imagination starts whose trajectories form the earlier explorers' reference set
(``cascade_sample``)."""


def knn_popdiv(deter: jax.Array, mask: jax.Array, columns: jax.Array, k: int) -> jax.Array:
    """divwm's PopDiv (``expl.py``'s ``get_dists`` and ``get_cascade_states_indiv``): every
    imagined state of explorer i is paid the mean Euclidean distance to its ``k`` nearest
    neighbours among the deterministic states, at every imagined time step (the shared start
    included), of the explorers j with ``mask[i, j]`` on the sampled starts ``columns``.

    ``deter[B, T, N, d]`` (T = H + 1, index 0 the start), ``columns int[S]``; returns
    ``[B, T - 1, N]``: the reward of the transition into state t (DreamerV2 credits the reward
    computed on state t + 1 to the action taken at t). An explorer that sees no one gets 0
    (divwm's first explorer). The reference states are held under stop-gradient."""
    b, t, _, d = deter.shape
    ref = jax.lax.stop_gradient(deter[:, :, columns]).reshape(-1, d)  # [B * T * S, d]
    if k > ref.shape[0] // b:
        raise ValueError(
            f"k={k} nearest neighbours among one explorer's {ref.shape[0] // b} reference states"
        )
    owner = jnp.repeat(jnp.arange(b), ref.shape[0] // b)
    ref_sq = jnp.sum(ref**2, -1)

    def one(x, seen):  # x [T - 1, N, d]: explorer i's states after the start; seen [B]
        # |x - y|^2 expanded, so no [T - 1, N, B * T * S, d] difference tensor is built; the
        # floor keeps sqrt's gradient finite where a state sits on a reference state
        sq = jnp.sum(x**2, -1)[..., None] - 2 * x @ ref.T + ref_sq
        dist = jnp.sqrt(jnp.maximum(sq, 1e-12))
        near = -jax.lax.top_k(jnp.where(seen[owner], -dist, -jnp.inf), k)[0]
        return jnp.where(seen.any(), near.mean(-1), 0.0)

    return jax.lax.map(lambda a: one(*a), (deter[:, 1:], mask))


# -- the explorers ----------------------------------------------------------------------------


@dataclass(frozen=True)
class ExplorerConfig:
    horizon: int = 15
    discount: float = 0.99
    lambda_: float = 0.95
    actor_lr: float = 8e-5
    critic_lr: float = 2e-4
    eps: float = 1e-5
    clip: float = 100.0
    entropy: float = 2e-3
    """Entropy bonus with discrete actions (DreamerV2: 2e-3)."""
    continuous_entropy: float = 1e-4
    """Entropy bonus with continuous actions (DreamerV2's dmc config: 1e-4)."""
    hidden: tuple[int, ...] = (128, 128)
    """Actor and critic hidden layers (DreamerV2: 4 x 400)."""
    slow_every: int = 100
    """Updates between copies of the critic into the slow target critic."""
    starts: int = 0
    """Imagination start states per update, drawn from the batch's posterior states; 0 uses
    all of them (DreamerV2: 16 x 50 = 800). The ensemble's cost is linear in it."""

    def validate(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"explorer.horizon={self.horizon} must be at least 1")
        if not (0 < self.discount <= 1 and 0 <= self.lambda_ <= 1):
            raise ValueError(
                f"explorer.discount={self.discount} must be in (0, 1] and explorer.lambda_="
                f"{self.lambda_} in [0, 1]"
            )
        if self.starts < 0:
            raise ValueError(f"explorer.starts={self.starts} must be >= 0 (0: all)")
        if self.slow_every < 1:
            raise ValueError(f"explorer.slow_every={self.slow_every} must be at least 1")


def lambda_return(
    reward: jax.Array, value: jax.Array, discount: jax.Array, lam: float
) -> jax.Array:
    """TD(lambda) targets over a horizon, time-major: ``reward[H]`` of transitions t -> t + 1,
    ``value[H + 1]`` of the states, ``discount[H]`` (gamma times the continuation of t + 1).
    ``R_t = r_t + d_t ((1 - lam) v_{t+1} + lam R_{t+1})``, bootstrapped by ``R_H = v_H``."""

    def step(nxt, xs):
        r, d, v1 = xs
        ret = r + d * ((1 - lam) * v1 + lam * nxt)
        return ret, ret

    _, rets = jax.lax.scan(step, value[-1], (reward, discount, value[1:]), reverse=True)
    return rets


class Explorers:
    """B actor-critics with parameters stacked on a leading population axis."""

    def __init__(self, cfg: ExplorerConfig, world: WorldModel, population: int):
        cfg.validate()
        if population < 1:
            raise ValueError(f"population={population} must be at least 1")
        self.cfg, self.world, self.population = cfg, world, population
        self.num_actions = world.rssm.num_actions
        self.continuous = world.rssm.continuous
        if self.continuous:
            self.actor = Actor(tuple(cfg.hidden), self.num_actions, activation=nn.elu)
        else:
            self.actor = MLP(cfg.hidden, self.num_actions, activation=nn.elu)
        self.critic = MLP(cfg.hidden, 1, activation=nn.elu)
        self.actor_opt = optax.chain(
            optax.clip_by_global_norm(cfg.clip), optax.adam(cfg.actor_lr, eps=cfg.eps)
        )
        self.critic_opt = optax.chain(
            optax.clip_by_global_norm(cfg.clip), optax.adam(cfg.critic_lr, eps=cfg.eps)
        )

    def init(self, key: jax.Array) -> dict[str, Any]:
        x = jnp.zeros((1, self.world.rssm.cfg.feat_size))

        def one(k):
            k_a, k_c = jax.random.split(k)
            actor, critic = self.actor.init(k_a, x), self.critic.init(k_c, x)
            return {
                "actor": actor,
                "critic": critic,
                "slow_critic": critic,
                "actor_opt": self.actor_opt.init(actor),
                "critic_opt": self.critic_opt.init(critic),
            }

        pop = jax.vmap(one)(jax.random.split(key, self.population))
        return {**pop, "updates": jnp.zeros((), jnp.int32)}

    def act(self, actor: Params, f: jax.Array, key: jax.Array) -> jax.Array:
        """A sampled action: an index, or a tanh-Gaussian vector in [-1, 1]."""
        if self.continuous:
            return sac_act(actor, self.actor.apply, f, key)
        return jax.random.categorical(key, self.actor.apply(actor, f), -1)

    def rewards(
        self,
        ensemble: Params,
        states: RSSMState,
        actions: jax.Array,
        mask: jax.Array,
        w_info: float,
        w_div: float,
        objective: str = "thesis",
        key: jax.Array | None = None,
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """The per-step reward ``w_info * InfoGain + w_div * PopDiv`` for imagined rollouts of
        every explorer: ``states [B, H + 1, N]``, ``actions [B, H, N]`` -> ``[B, H, N]``.

        ``objective`` ``"thesis"`` is eq. 6.9: the ensemble's variance at every step, and
        PopDiv (:func:`popdiv`, squared distances of final states) paid at the last step.
        ``"divwm"`` is the thesis' code: the ensemble's standard deviation, and
        :func:`knn_popdiv` paid at every step, its reference set the trajectories from
        ``DIVWM_SAMPLE`` starts drawn with ``key`` (once per update, shared by the
        explorers). Both terms enter unnormalised: divwm's ``expl_reward_norm`` and
        DreamerV2's ``reward_norm`` have momentum 1.0, which leaves a reward unchanged
        (StreamNorm's magnitude stays at its initial 1; configs.yaml lines 97 and 104), and
        ``expl_intr_scale`` and ``cascade_scale`` are 1.0 (lines 100 and 120)."""
        if objective not in OBJECTIVES:
            raise ValueError(f"objective {objective!r} unknown; allowed: {', '.join(OBJECTIVES)}")
        f = feat(states)
        divwm = objective == "divwm"
        info = self.world.disagreement.intrinsic(
            ensemble, f[:, :-1], actions, "std" if divwm else "variance"
        )
        reward = w_info * info
        if divwm:
            if key is None:
                raise ValueError("the divwm objective samples its reference starts: pass key")
            n = states.deter.shape[2]
            columns = jax.random.permutation(key, n)[: min(DIVWM_SAMPLE, n)]
            div = knn_popdiv(states.deter, mask, columns, DIVWM_K)  # [B, H, N]
            reward = reward + w_div * div
            div_paid = div.sum(1)
        else:
            div = popdiv(states.deter[:, -1], mask)  # [B, N]
            reward = reward.at[:, -1].add(w_div * div)
            div_paid = div
        stats = {
            "infogain": info.sum(1).mean(1),  # InfoGain(pi_i) over the horizon, per explorer
            "popdiv": div_paid.mean(1),  # PopDiv paid per imagined trajectory
        }
        return reward, stats

    def objective(
        self,
        wm: dict[str, Any],
        mask: jax.Array,
        w_info: float,
        w_div: float,
        objective: str = "thesis",
        key: jax.Array | None = None,
    ):
        """The exploration reward (:meth:`rewards`) as a ``reward_fn`` for :meth:`train_step`."""
        return lambda states, actions: self.rewards(
            wm["ensemble"], states, actions, mask, w_info, w_div, objective, key
        )

    def _reinforce_loss(self, ac, slow_critic, f, actions, reward, disc):
        """One explorer's actor and critic losses on its imagined rollout (``f[H + 1, N]``),
        discrete actions: REINFORCE against the slow critic, as DreamerV2 for discrete
        actions."""
        c = self.cfg
        sg = jax.lax.stop_gradient
        v_slow = self.critic.apply(slow_critic, f)[..., 0]
        ret = sg(lambda_return(reward, v_slow, disc, c.lambda_))
        weight = _alive_weight(disc)
        logits = self.actor.apply(ac["actor"], f[:-1])
        logp_all = jax.nn.log_softmax(logits, -1)
        logp = jnp.take_along_axis(logp_all, actions[..., None], -1)[..., 0]
        entropy = -jnp.sum(jnp.exp(logp_all) * logp_all, -1)
        adv = sg(ret - v_slow[:-1])
        actor_loss = -jnp.mean(weight * (logp * adv + c.entropy * entropy))
        v = self.critic.apply(ac["critic"], f[:-1])[..., 0]
        critic_loss = jnp.mean(weight * 0.5 * (v - ret) ** 2)
        return actor_loss + critic_loss, {
            "actor_loss": actor_loss,
            "critic_loss": critic_loss,
            "entropy": entropy.mean(),
            "return": ret[0].mean(),
        }

    def imagine(self, wm: dict[str, Any], pop: dict[str, Any], start: RSSMState, key: jax.Array):
        """Every explorer's imagined rollouts from the same starts: states ``[B, H + 1, N]``,
        actions ``[B, H, N]``. The model's parameters are held fixed; gradients reach the
        actors only through the sampled actions (continuous actions are reparameterised)."""
        rssm = self.world.rssm
        model = jax.lax.stop_gradient(wm["model"])

        def one(actor, k):
            def policy(f, kk):
                return self.act(actor, f, kk)

            return rssm.imagine(model, policy, start, k, self.cfg.horizon)

        keys = jax.random.split(key, self.population)
        return jax.vmap(one)(pop["actor"], keys)

    def _discount(self, wm: dict[str, Any], f: jax.Array) -> jax.Array:
        """gamma times the predicted continuation of every imagined step after the start."""
        _, _, disc_logit = self.world.rssm.heads(jax.lax.stop_gradient(wm["model"]), f[:, 1:])
        return self.cfg.discount * jax.nn.sigmoid(disc_logit)

    def _reinforce_grads(self, wm, pop, start, key, reward_fn):
        states, actions = self.imagine(wm, pop, start, key)
        states = jax.lax.stop_gradient(states)
        reward, stats = reward_fn(states, actions)
        f = feat(states)
        disc = self._discount(wm, f)

        def one(ac, f_i, a_i, r_i, d_i):
            params = {"actor": ac["actor"], "critic": ac["critic"]}
            (_, m), g = jax.value_and_grad(self._reinforce_loss, has_aux=True)(
                params, ac["slow_critic"], f_i, a_i, r_i, d_i
            )
            return g, m

        members = {k: v for k, v in pop.items() if k != "updates"}
        grads, metrics = jax.vmap(one)(members, f, actions, reward, disc)
        return grads, metrics, stats

    def _dynamics_grads(self, wm, pop, start, key, reward_fn):
        """Continuous actions: the actors maximise the lambda-returns by backpropagating
        through the imagined dynamics (DreamerV2's ``actor_grad: dynamics``). The objective of
        the whole population is differentiated at once; every explorer's loss depends on its
        own actor only (PopDiv holds the other explorers' latents under stop-gradient), so the
        gradient of the sum is each explorer's own."""
        c = self.cfg
        sg = jax.lax.stop_gradient
        critic = jax.vmap(lambda p, x: self.critic.apply(p, x)[..., 0])

        def loss(params):
            states, actions = self.imagine(wm, {"actor": params["actor"]}, start, key)
            reward, stats = reward_fn(states, actions)
            f = feat(states)  # [B, H + 1, N, F]
            disc = self._discount(wm, f)
            ret = jax.vmap(lambda r, v, d: lambda_return(r, v, d, c.lambda_))(
                reward, critic(pop["slow_critic"], f), disc
            )
            weight = jax.vmap(_alive_weight)(disc)
            _, log_std = jax.vmap(self.actor.apply)(params["actor"], sg(f[:, :-1]))
            # the pre-squash Gaussian's entropy, a bonus of weight 1e-4 (DreamerV2's dmc value)
            entropy = gaussian_entropy(log_std)
            actor_loss = -jnp.mean(weight * (ret + c.continuous_entropy * entropy), (1, 2))
            v = critic(params["critic"], sg(f[:, :-1]))
            critic_loss = jnp.mean(weight * 0.5 * (v - sg(ret)) ** 2, (1, 2))
            metrics = {
                "actor_loss": actor_loss,
                "critic_loss": critic_loss,
                "entropy": entropy.mean((1, 2)),
                "return": ret[:, 0].mean(-1),
            }
            return jnp.sum(actor_loss + critic_loss), (metrics, stats)

        params = {"actor": pop["actor"], "critic": pop["critic"]}
        grads, (metrics, stats) = jax.grad(loss, has_aux=True)(params)
        return grads, metrics, jax.tree.map(sg, stats)

    def train_step(
        self,
        wm: dict[str, Any],
        pop: dict[str, Any],
        start: RSSMState,
        key: jax.Array,
        reward_fn: Callable[[RSSMState, jax.Array], tuple[jax.Array, dict[str, jax.Array]]],
    ) -> tuple[dict[str, Any], dict[str, jax.Array]]:
        """One update of all B actor-critics from the posterior states ``start[N]`` (frozen
        model) on ``reward_fn(states [B, H + 1, N], actions [B, H, N]) -> (reward [B, H, N],
        stats)``: :meth:`objective` for exploration, a task reward head for zero-shot."""
        grad_fn = self._dynamics_grads if self.continuous else self._reinforce_grads
        grads, metrics, stats = grad_fn(wm, pop, start, key, reward_fn)

        def apply(ac, g):
            upd, a_opt = self.actor_opt.update(g["actor"], ac["actor_opt"], ac["actor"])
            upd_c, c_opt = self.critic_opt.update(g["critic"], ac["critic_opt"], ac["critic"])
            return {
                **ac,
                "actor": optax.apply_updates(ac["actor"], upd),
                "critic": optax.apply_updates(ac["critic"], upd_c),
                "actor_opt": a_opt,
                "critic_opt": c_opt,
            }

        members = {k: v for k, v in pop.items() if k != "updates"}
        members = jax.vmap(apply)(members, grads)
        updates = pop["updates"] + 1
        copy = updates % self.cfg.slow_every == 0
        members["slow_critic"] = jax.tree.map(
            lambda s, n: jnp.where(copy, n, s), members["slow_critic"], members["critic"]
        )
        return {**members, "updates": updates}, {**metrics, **stats}


def _alive_weight(disc: jax.Array) -> jax.Array:
    """Weight of imagined step t: the probability the episode is still running at t."""
    ones = jnp.ones_like(disc[:1])
    return jax.lax.stop_gradient(jnp.cumprod(jnp.concatenate([ones, disc[:-1]]), 0))


def objective_weights(method: str, lam: float) -> tuple[float, float, bool]:
    """(InfoGain weight, PopDiv weight, cascade mask?) of a method: CASCADE weighs eq. 6.9,
    P2E and PP2E maximise InfoGain alone (PP2E's explorers independently)."""
    if method not in METHODS:
        raise ValueError(f"method {method!r} unknown; allowed: {', '.join(METHODS)}")
    if method == "cascade":
        if not 0.0 <= lam <= 1.0:
            raise ValueError(f"--lam {lam} must be in [0, 1]")
        return 1.0 - lam, lam, True
    return 1.0, 0.0, False


# -- Lemma 8, exactly, on tabular models -------------------------------------------------------


def final_states(
    transitions: np.ndarray, policy: np.ndarray, start: int, horizon: int
) -> np.ndarray:
    """Final state of a deterministic policy ``policy[S] -> action`` in every deterministic
    world ``transitions[W, S, A] -> next state``, after ``horizon`` steps from ``start``."""
    s = np.full(transitions.shape[0], start)
    w = np.arange(transitions.shape[0])
    for _ in range(horizon):
        s = transitions[w, s, policy[s]]
    return s


def tabular_information_gain(
    transitions: np.ndarray,
    prior: np.ndarray,
    policies: np.ndarray,
    start: int = 0,
    horizon: int = 1,
) -> float:
    """eq. 6.6 for deterministic tabular worlds and deterministic policies: the conditional
    entropy given the world is 0, so the information gain is the entropy (nats) of the tuple of
    the B policies' final states (Phi(tau) = s_H) under the posterior ``prior[W]`` over worlds.
    ``policies[B, S]``."""
    prior = np.asarray(prior, float)
    if np.any(prior < 0) or not math.isclose(prior.sum(), 1.0, rel_tol=1e-9):
        raise ValueError(f"prior must be a probability vector over the worlds, got {prior}")
    tuples = np.stack([final_states(transitions, p, start, horizon) for p in policies], 1)
    mass: dict[tuple[int, ...], float] = {}
    for t, p in zip(map(tuple, tuples), prior, strict=True):
        mass[t] = mass.get(t, 0.0) + p
    probs = np.array([p for p in mass.values() if p > 0])
    return float(-(probs * np.log(probs)).sum())


def all_deterministic_policies(num_states: int, num_actions: int) -> np.ndarray:
    """Every map from states to actions, ``[A^S, S]``."""
    return np.array(list(itertools.product(range(num_actions), repeat=num_states)))


def greedy_population(
    transitions: np.ndarray, prior: np.ndarray, population: int, start: int = 0, horizon: int = 1
) -> tuple[np.ndarray, float]:
    """The greedy cascade of eq. 6.8 over all deterministic policies: policy i maximises the
    joint information gain given policies 1..i-1 (ties to the first). Returns the policies
    ``[B, S]`` and their joint information gain."""
    cands = all_deterministic_policies(transitions.shape[1], transitions.shape[2])
    chosen: list[np.ndarray] = []
    for _ in range(population):
        gains = [
            tabular_information_gain(transitions, prior, np.stack([*chosen, c]), start, horizon)
            for c in cands
        ]
        chosen.append(cands[int(np.argmax(gains))])
    pols = np.stack(chosen)
    return pols, tabular_information_gain(transitions, prior, pols, start, horizon)
