"""CASCADE's explorers for ``openended recipe --collect cascade``: a population trained in the
round's probabilistic ensemble on eq. 6.9 (PopDiv plus InfoGain), then run on the real
training dynamics to collect the round's data.

**Defined on the ensemble, not on an RSSM.** ``openended cascade`` trains its explorers in an
RSSM's latent space (:mod:`openended.worldmodels.cascade`). The recipe already retrains one world
model every round, the ensemble (the MOPO / AugWM one), and that is the model its agents train
in and the data is meant to improve; an RSSM here would be a second model, trained on the same
data only to steer collection, whose uncertainty is about its own latents rather than about the
model the agents use. So the explorers act on the ensemble's imagined states: the state vector
takes the place of the RSSM's deterministic latent, and the ensemble's elites take the place of
Plan2Explore's latent one-step ensemble.

**The objective** is the one ``openended cascade`` defaults to (``--objective divwm``), with
that module's terms:

- InfoGain of an imagined step (s, a): the elites' standard deviation of their predicted mean
  state change, mean over the state dimensions (:func:`cascade.member_spread`, ``"std"``).
  The ensemble's reward column is never read;
- PopDiv: :func:`cascade.knn_popdiv` on the imagined states, the mean Euclidean distance of
  each state an explorer reaches to its ``DIVWM_K`` nearest among the states of the explorers
  before it (:func:`cascade.cascade_mask`: explorer 1 sees no one) on ``DIVWM_SAMPLE`` of the
  batch's start states;
- per step ``(1 - lam) InfoGain + lam PopDiv`` (:func:`cascade.objective_weights`), both
  unnormalised, as divwm.

**The learner is SAC** (:mod:`openended.rl.sac`), as the recipe's agents on the same model:
CASCADE's DreamerV2 actor-critic needs an RSSM's latents and predicted discounts. A round makes
``rollouts`` imagined batches: every explorer imagines ``horizon`` steps (TS-1 sampling of the
elites, the training dynamics: no context) from the same ``starts`` real states (as divwm's
explorers share their starts), the rewards are computed on the whole population's batch, each
explorer's transitions go to its own replay, then each makes ``updates / rollouts`` SAC updates.
Imagined states are clipped onto the real states' box widened by ``MARGIN`` of its width per
side (as RP1 keeps its imagined states in the data's range, :func:`rp1.data_bounds`): the std
grows without bound away from the data, and a rollout that left it would be paid for the
model's divergence, not for what the real dynamics could teach.

**Reward-free**: the explorers are given real states only (start states and the box), never a
real or a predicted reward. **Fresh every round**: initialised from the round's key and trained
in the round's model (itself retrained from scratch each round), so a round needs only the data
and the model, the checkpoint holds no explorer, and a resumed run equals an uninterrupted one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from openended.rl.replay import (
    ReplayBuffer,
    replay_add,
    replay_init,
    replay_sample,
    transition_example,
)
from openended.rl.sac import SACConfig, SACState, sac_act, sac_init, sac_update
from openended.worldmodels.cascade import (
    DIVWM_K,
    DIVWM_SAMPLE,
    cascade_mask,
    knn_popdiv,
    member_spread,
    objective_weights,
)
from openended.worldmodels.ensemble import EnsembleModel, model_step, predict

MARGIN = 0.1
"""Widening of the real states' box per side, as a fraction of its width (a zero width: 0.1)."""


@dataclass(frozen=True)
class RecipeCascade:
    """CASCADE's explorers (``--collect cascade``); the population is ``--explorers``, so random
    and CASCADE collection split a round's real steps the same way. The defaults are small
    (seconds a round on 2 CPU cores) and shared by both presets."""

    lam: float = 0.1
    """PopDiv's weight lambda in [0, 1] (eq. 6.9); table D.3's walker value for random data,
    its continuous-control domain."""
    horizon: int = 10
    """Imagined steps per explorer rollout (DreamerV2's 15 is for an RSSM; the ensemble is
    trained on little data, so shorter)."""
    rollouts: int = 5
    """Imagined batches per round (the intrinsic rewards are computed once per batch)."""
    updates: int = 500
    """SAC updates per explorer per round, a multiple of rollouts (updates / rollouts after
    each batch)."""
    starts: int = 64
    """Real start states per batch, shared by every explorer."""
    sac: SACConfig = field(
        default_factory=lambda: SACConfig(hidden=(64, 64), batch_size=128, init_alpha=0.1)
    )
    """The explorers' SAC; the temperature starts at 0.1 so that the intrinsic reward, not the
    entropy bonus, shapes the policy within a round's few hundred updates."""

    def validate(self, explorers: int) -> None:
        checks = [
            ("lam", 0.0 <= self.lam <= 1.0, "in [0, 1]"),
            ("horizon", self.horizon >= 1, ">= 1"),
            ("rollouts", self.rollouts >= 1, ">= 1"),
            ("updates", self.updates >= 1, ">= 1"),
            ("starts", self.starts >= 1, ">= 1"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"--cascade.{name} {getattr(self, name)} must be {allowed}")
        if self.updates % self.rollouts:
            raise ValueError(
                f"--cascade.updates {self.updates} must be a multiple of --cascade.rollouts "
                f"{self.rollouts} (the same updates after every imagined batch)"
            )
        refs = (self.horizon + 1) * min(DIVWM_SAMPLE, self.starts)
        if refs < DIVWM_K:
            raise ValueError(
                f"--cascade.horizon {self.horizon} and --cascade.starts {self.starts} give each "
                f"explorer {refs} reference states for PopDiv's {DIVWM_K} nearest neighbours; "
                f"need (horizon + 1) x min({DIVWM_SAMPLE}, starts) >= {DIVWM_K}"
            )
        if explorers < 2:
            raise ValueError(
                f"--collect cascade needs --explorers >= 2, got {explorers}: PopDiv compares an "
                "explorer with the ones before it (one explorer is Plan2Explore)"
            )
        self.sac.validate()


def state_box(data: dict[str, np.ndarray]) -> tuple[jax.Array, jax.Array]:
    """The real states' range per dimension (``obs`` and ``next_obs`` only), widened by
    :data:`MARGIN`."""
    states = np.concatenate([data["obs"], data["next_obs"]])
    lo, hi = states.min(0), states.max(0)
    pad = np.where(hi - lo > 0, MARGIN * (hi - lo), MARGIN)
    return jnp.asarray(lo - pad, jnp.float32), jnp.asarray(hi + pad, jnp.float32)


def cascade_reward(
    model: EnsembleModel, states: jax.Array, actions: jax.Array, lam: float, key: jax.Array
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Eq. 6.9's per-step reward of every explorer's imagined rollouts, ``states [B, H + 1, N,
    obs_dim]`` (index 0 the shared starts) and ``actions [B, H, N, act_dim]`` -> ``[B, H, N]``:
    ``(1 - lam) InfoGain(s_t, a_t) + lam PopDiv(s_{t+1})``, PopDiv's reference starts drawn
    with ``key``. Also each term's mean per explorer."""
    w_info, w_div, _ = objective_weights("cascade", lam)
    b, t, n, d = states.shape
    pred = predict(model, states[:, :-1].reshape(-1, d), actions.reshape(b * (t - 1) * n, -1))
    # column 0 is the predicted reward: only the state change (columns 1:) is explored
    var = jnp.var(pred.mean[model.elites][..., 1:], axis=0)
    info = member_spread(var, "std").reshape(b, t - 1, n)
    columns = jax.random.permutation(key, n)[: min(DIVWM_SAMPLE, n)]
    div = knn_popdiv(states, cascade_mask(b), columns, DIVWM_K)
    stats = {"explore/infogain": info.mean((1, 2)), "explore/popdiv": div.mean((1, 2))}
    return w_info * info + w_div * div, stats


class CascadeExplorers:
    """``population`` SAC explorers, stacked on a leading axis; :meth:`train` is jitted."""

    def __init__(self, cfg: RecipeCascade, obs_dim: int, act_dim: int, population: int):
        self.cfg, self.od, self.ad, self.population = cfg, obs_dim, act_dim, population
        self.train = jax.jit(self._train)

    def init(self, key: jax.Array) -> tuple[SACState, ReplayBuffer]:
        c = self.cfg
        example = transition_example(self.od, self.ad)

        def one(k):
            return sac_init(k, self.od, self.ad, c.sac), replay_init(
                example, c.rollouts * c.starts * c.horizon
            )

        return jax.vmap(one)(jax.random.split(key, self.population))

    def imagine(
        self, key: jax.Array, sac: SACState, model: EnsembleModel, starts: jax.Array, box
    ) -> tuple[jax.Array, jax.Array]:
        """Every explorer's rollouts from the same ``starts [N, obs_dim]``: states ``[B, H + 1,
        N, obs_dim]`` (clipped onto ``box``), actions ``[B, H, N, act_dim]``."""
        lo, hi = box

        def one(s: SACState, k):
            def step(obs, kk):
                k_act, k_model = jax.random.split(kk)
                action = sac_act(s.actor.params, s.actor.apply_fn, obs, k_act)
                nxt = jnp.clip(model_step(k_model, model, obs, action).next_obs, lo, hi)
                return nxt, (nxt, action)

            _, (nxt, actions) = jax.lax.scan(step, starts, jax.random.split(k, self.cfg.horizon))
            return jnp.concatenate([starts[None], nxt]), actions

        return jax.vmap(one)(sac, jax.random.split(key, self.population))

    def batch(self, key: jax.Array, sac: SACState, model: EnsembleModel, pool: jax.Array, box):
        """One imagined batch of the population: starts drawn from ``pool``, rollouts, eq.
        6.9's rewards. Returns the transitions ``[B, H, N, ...]`` and the terms' stats."""
        k_start, k_img, k_ref = jax.random.split(key, 3)
        starts = pool[jax.random.randint(k_start, (self.cfg.starts,), 0, pool.shape[0])]
        states, actions = self.imagine(k_img, sac, model, starts, box)
        reward, stats = cascade_reward(model, states, actions, self.cfg.lam, k_ref)
        trans = {
            "obs": states[:, :-1],
            "action": actions,
            "reward": reward,
            "next_obs": states[:, 1:],
            "done": jnp.zeros(reward.shape, bool),  # neither task terminates
        }
        return trans, stats

    def _train(
        self, key: jax.Array, model: EnsembleModel, pool: jax.Array, box
    ) -> tuple[SACState, dict[str, jax.Array]]:
        """Fresh explorers trained for a round in ``model`` from the real states ``pool [P,
        obs_dim]``: the explorers (stacked SAC states) and the round's mean stats per
        explorer."""
        c = self.cfg
        k_init, k_loop = jax.random.split(key)
        sac, replay = self.init(k_init)
        per = c.updates // c.rollouts

        def learn(s: SACState, r: ReplayBuffer, k):
            def update(s, kk):
                k_b, k_u = jax.random.split(kk)
                return sac_update(k_u, s, replay_sample(k_b, r, c.sac.batch_size), c.sac)

            s, m = jax.lax.scan(update, s, jax.random.split(k, per))
            return s, jax.tree.map(jnp.mean, m)

        def rollout(carry, k):
            sac, replay = carry
            k_batch, k_learn = jax.random.split(k)
            trans, stats = self.batch(k_batch, sac, model, pool, box)
            flat = jax.tree.map(lambda x: x.reshape(self.population, -1, *x.shape[3:]), trans)
            replay = jax.vmap(replay_add)(replay, flat)
            sac, m = jax.vmap(learn)(sac, replay, jax.random.split(k_learn, self.population))
            stats["explore/return"] = trans["reward"].sum(1).mean(1)
            return (sac, replay), {
                **stats,
                **{k.replace("sac/", "explore/"): v for k, v in m.items()},
            }

        (sac, _), rows = jax.lax.scan(rollout, (sac, replay), jax.random.split(k_loop, c.rollouts))
        return sac, jax.tree.map(lambda x: x.mean(0), rows)
