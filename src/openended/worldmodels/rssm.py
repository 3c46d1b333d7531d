"""A DreamerV2-style recurrent state-space model (RSSM), as pure functions over flax params.

The model (thesis appendix D.2; Hafner et al. 2021) keeps a deterministic recurrent state h_t
and a stochastic state z_t of ``stoch`` categorical variables with ``classes`` classes each:

    recurrent model      h_t = GRU(h_{t-1}, dense(z_{t-1}, a_{t-1}))
    posterior            z_t ~ q(z_t | h_t, embed(o_t))
    prior                z_t ~ p(z_t | h_t)
    heads on [h_t, z_t]  observation (MSE), reward (MSE), discount (Bernoulli logit)

Samples of z use straight-through gradients (the one-hot sample plus ``probs - sg(probs)``).
The loss is DreamerV2's: reconstruction + reward + discount negative log-likelihoods and the
KL balanced between posterior and prior, ``balance * KL(sg(q) || p) + (1 - balance) *
KL(q || sg(p))`` with balance 0.8, so the prior moves towards the posterior faster than the
posterior is regularised towards the prior.

Sequence conventions (DreamerV2's): step t of a sequence holds the observation o_t, the action
``prev_action_t`` that led to it (zero at an episode's first step), the reward received on
arriving at o_t, whether o_t is terminal, and ``is_first_t``. Where ``is_first`` is set the
recurrent state and previous action are zeroed, so one sequence may span several episodes.

Actions are discrete (an index, read as a one-hot) or continuous (a vector in [-1, 1], read as
it is): ``continuous`` says which, and ``num_actions`` is the number of actions or the vector's
size (:func:`encode_action`).

Observations are flat float vectors (a domain turns its observation into one; the maze's 5x5x3
view plus a one-hot direction is 79 numbers), so the encoder and decoder are MLPs rather than
DreamerV2's CNNs for 64x64 images.

Sizes. DreamerV2's published defaults are deter = hidden = 1024, 32 x 32 classes, and 4 x 400
MLPs for encoder, decoder and heads. They are config fields here; the defaults are sized for
the 2-core CPU this project is developed on (deter 128, 16 x 16 classes, 2 x 128 MLPs); use
:func:`dreamerv2_sizes` for the published ones.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from openended.rl.mlp import MLP

Params = Any


@dataclass(frozen=True)
class RSSMConfig:
    deter: int = 128
    """Size of the deterministic GRU state h_t (DreamerV2: 1024)."""
    stoch: int = 16
    """Number of categorical variables in z_t (DreamerV2: 32)."""
    classes: int = 16
    """Classes per categorical variable (DreamerV2: 32)."""
    hidden: int = 128
    """Width of the dense layers around the GRU and before the prior/posterior (1024)."""
    embed: int = 128
    """Size of the observation embedding."""
    mlp: tuple[int, ...] = (128, 128)
    """Hidden layers of encoder, decoder, reward and discount heads (DreamerV2: 4 x 400)."""
    kl_balance: float = 0.8
    kl_free: float = 0.0
    """Free nats on the (mean over the batch) KL; DreamerV2's default is 0."""
    kl_scale: float = 1.0
    reward_scale: float = 1.0
    discount_scale: float = 1.0
    lr: float = 1e-4
    """DreamerV2 model optimiser: adam, lr 1e-4, eps 1e-5, gradient clip 100."""
    eps: float = 1e-5
    clip: float = 100.0

    def validate(self) -> None:
        for name in ("deter", "stoch", "classes", "hidden", "embed"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"rssm.{name}={v!r} must be a positive integer")
        if not 0.0 <= self.kl_balance <= 1.0:
            raise ValueError(f"rssm.kl_balance={self.kl_balance} must be in [0, 1]")
        if self.lr <= 0:
            raise ValueError(f"rssm.lr={self.lr} must be positive")

    @property
    def feat_size(self) -> int:
        return self.deter + self.stoch * self.classes


def dreamerv2_sizes(cfg: RSSMConfig | None = None) -> RSSMConfig:
    """The published DreamerV2 sizes (for a machine that can afford them)."""
    return dataclasses.replace(
        cfg or RSSMConfig(), deter=1024, stoch=32, classes=32, hidden=1024, embed=400,
        mlp=(400, 400, 400, 400),
    )  # fmt: skip


class RSSMState(NamedTuple):
    deter: jax.Array  # [..., deter]
    stoch: jax.Array  # [..., stoch, classes], a one-hot sample (straight-through)
    logits: jax.Array  # [..., stoch, classes]


def feat(state: RSSMState) -> jax.Array:
    """The model state [h_t, z_t] that every head, actor and critic reads."""
    return jnp.concatenate([state.deter, state.stoch.reshape(*state.stoch.shape[:-2], -1)], -1)


def encode_action(action: jax.Array, num_actions: int, continuous: bool) -> jax.Array:
    """An action as the networks read it: the one-hot of an index, or the vector itself."""
    return action.astype(jnp.float32) if continuous else jax.nn.one_hot(action, num_actions)


class _Net(nn.Module):
    cfg: RSSMConfig
    obs_dim: int
    num_actions: int
    continuous: bool = False

    def setup(self) -> None:
        c = self.cfg
        self.encoder = MLP(c.mlp, c.embed, activation=nn.elu)
        self.img_in = nn.Dense(c.hidden)
        self.gru = nn.GRUCell(c.deter)
        self.img_out = nn.Dense(c.hidden)
        self.prior_head = nn.Dense(c.stoch * c.classes)
        self.obs_out = nn.Dense(c.hidden)
        self.post_head = nn.Dense(c.stoch * c.classes)
        self.decoder = MLP(c.mlp, self.obs_dim, activation=nn.elu)
        self.reward_head = MLP(c.mlp, 1, activation=nn.elu)
        self.discount_head = MLP(c.mlp, 1, activation=nn.elu)

    def encode(self, obs: jax.Array) -> jax.Array:
        return self.encoder(obs)

    def img_logits(self, state: RSSMState, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """One step of the recurrent model and the prior: (h_t, prior logits)."""
        c = self.cfg
        z = state.stoch.reshape(*state.stoch.shape[:-2], -1)
        a = encode_action(action, self.num_actions, self.continuous)
        x = nn.elu(self.img_in(jnp.concatenate([z, a], -1)))
        deter, _ = self.gru(state.deter, x)
        logits = self.prior_head(nn.elu(self.img_out(deter)))
        return deter, logits.reshape(*logits.shape[:-1], c.stoch, c.classes)

    def post_logits(self, deter: jax.Array, embed: jax.Array) -> jax.Array:
        c = self.cfg
        logits = self.post_head(nn.elu(self.obs_out(jnp.concatenate([deter, embed], -1))))
        return logits.reshape(*logits.shape[:-1], c.stoch, c.classes)

    def heads(self, f: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        return self.decoder(f), self.reward_head(f)[..., 0], self.discount_head(f)[..., 0]

    def __call__(self, obs: jax.Array, action: jax.Array) -> Any:
        # touches every submodule once, for init
        c = self.cfg
        batch = obs.shape[:-1]
        state = initial_state(c, batch)
        deter, _ = self.img_logits(state, action)
        logits = self.post_logits(deter, self.encode(obs))
        return self.heads(feat(state._replace(deter=deter, logits=logits)))


def initial_state(cfg: RSSMConfig, batch: tuple[int, ...] = ()) -> RSSMState:
    z = jnp.zeros((*batch, cfg.stoch, cfg.classes), jnp.float32)
    return RSSMState(jnp.zeros((*batch, cfg.deter), jnp.float32), z, z)


def sample_stoch(key: jax.Array, logits: jax.Array) -> jax.Array:
    """A one-hot sample of each categorical with straight-through gradients to the logits."""
    probs = jax.nn.softmax(logits, -1)
    idx = jax.random.categorical(key, logits, -1)
    onehot = jax.nn.one_hot(idx, logits.shape[-1], dtype=probs.dtype)
    return onehot + probs - jax.lax.stop_gradient(probs)


class RSSM:
    """The RSSM's functions for one config, observation size and action count. Every method
    is pure (params in, arrays out), jittable and vmappable."""

    def __init__(self, cfg: RSSMConfig, obs_dim: int, num_actions: int, continuous: bool = False):
        cfg.validate()
        self.cfg, self.obs_dim, self.num_actions = cfg, obs_dim, num_actions
        self.continuous = continuous
        self.net = _Net(cfg, obs_dim, num_actions, continuous)
        self.optimizer = optax.chain(
            optax.clip_by_global_norm(cfg.clip), optax.adam(cfg.lr, eps=cfg.eps)
        )

    def init(self, key: jax.Array) -> Params:
        return self.net.init(key, jnp.zeros((1, self.obs_dim)), self.zero_action((1,)))

    def zero_action(self, batch: tuple[int, ...]) -> jax.Array:
        """The "no previous action" of an episode's first step."""
        if self.continuous:
            return jnp.zeros((*batch, self.num_actions), jnp.float32)
        return jnp.zeros(batch, jnp.int32)

    def encode(self, params: Params, obs: jax.Array) -> jax.Array:
        return self.net.apply(params, obs, method=_Net.encode)

    def img_step(
        self, params: Params, state: RSSMState, action: jax.Array, key: jax.Array
    ) -> RSSMState:
        """The prior step: h_t from (h, z, a) of the previous step, z_t sampled from p(z|h_t)."""
        deter, logits = self.net.apply(params, state, action, method=_Net.img_logits)
        return RSSMState(deter, sample_stoch(key, logits), logits)

    def obs_step(
        self,
        params: Params,
        state: RSSMState,
        prev_action: jax.Array,
        embed: jax.Array,
        is_first: jax.Array,
        key: jax.Array,
    ) -> tuple[RSSMState, RSSMState]:
        """The filtering step: (posterior, prior) at t given the state at t-1 and o_t's embed."""
        keep = (~is_first)[..., None].astype(jnp.float32)
        state = RSSMState(state.deter * keep, state.stoch * keep[..., None], state.logits)
        first = is_first[..., None] if self.continuous else is_first
        prev_action = jnp.where(first, 0, prev_action)
        k_prior, k_post = jax.random.split(key)
        prior = self.img_step(params, state, prev_action, k_prior)
        logits = self.net.apply(params, prior.deter, embed, method=_Net.post_logits)
        post = RSSMState(prior.deter, sample_stoch(k_post, logits), logits)
        return post, prior

    def observe(
        self,
        params: Params,
        obs: jax.Array,
        prev_action: jax.Array,
        is_first: jax.Array,
        key: jax.Array,
        start: RSSMState | None = None,
    ) -> tuple[RSSMState, RSSMState]:
        """Posterior and prior over time-major sequences ``obs[T, B, obs_dim]``."""
        embed = self.encode(params, obs)
        start = initial_state(self.cfg, obs.shape[1:-1]) if start is None else start
        keys = jax.random.split(key, obs.shape[0])

        def step(state, xs):
            e, a, first, k = xs
            post, prior = self.obs_step(params, state, a, e, first, k)
            return post, (post, prior)

        _, (post, prior) = jax.lax.scan(step, start, (embed, prev_action, is_first, keys))
        return post, prior

    def imagine(
        self,
        params: Params,
        policy: Callable[[jax.Array, jax.Array], jax.Array],
        start: RSSMState,
        key: jax.Array,
        horizon: int,
    ) -> tuple[RSSMState, jax.Array]:
        """Roll the prior forward ``horizon`` steps from ``start`` (batch ``[N]``) under
        ``policy(feat, key) -> action``. Returns the states ``[horizon + 1, N]`` (the start
        first) and the actions ``[horizon, N]`` (action t leads from state t to t + 1)."""

        def step(state, k):
            k_act, k_img = jax.random.split(k)
            action = policy(feat(state), k_act)
            nxt = self.img_step(params, state, action, k_img)
            return nxt, (nxt, action)

        _, (states, actions) = jax.lax.scan(step, start, jax.random.split(key, horizon))
        states = jax.tree.map(lambda s0, s: jnp.concatenate([s0[None], s]), start, states)
        return states, actions

    def heads(self, params: Params, f: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(observation mean, reward mean, discount logit) from features."""
        return self.net.apply(params, f, method=_Net.heads)

    def loss(
        self, params: Params, batch: dict[str, jax.Array], key: jax.Array
    ) -> tuple[jax.Array, tuple[RSSMState, dict[str, jax.Array]]]:
        """DreamerV2's world-model loss on a time-major batch (``obs``, ``prev_action``,
        ``reward``, ``terminal``, ``is_first``, each ``[T, B, ...]``)."""
        c = self.cfg
        post, prior = self.observe(
            params, batch["obs"], batch["prev_action"], batch["is_first"], key
        )
        obs_hat, reward_hat, disc_logit = self.heads(params, feat(post))
        recon = 0.5 * jnp.sum((obs_hat - batch["obs"]) ** 2, -1).mean()
        reward = 0.5 * jnp.mean((reward_hat - batch["reward"]) ** 2)
        cont = 1.0 - batch["terminal"].astype(jnp.float32)
        discount = optax.sigmoid_binary_cross_entropy(disc_logit, cont).mean()
        sg = jax.lax.stop_gradient
        kl_prior = categorical_kl(sg(post.logits), prior.logits).mean()
        kl_post = categorical_kl(post.logits, sg(prior.logits)).mean()
        kl_value = categorical_kl(post.logits, prior.logits).mean()
        # free nats on the batch mean, as DreamerV2's free_avg
        kl = c.kl_balance * jnp.maximum(kl_prior, c.kl_free) + (1 - c.kl_balance) * jnp.maximum(
            kl_post, c.kl_free
        )
        total = recon + c.reward_scale * reward + c.discount_scale * discount + c.kl_scale * kl
        metrics = {
            "model_loss": total,
            "recon": recon,
            "reward_loss": reward,
            "discount_loss": discount,
            "kl": kl_value,
        }
        return total, (post, metrics)


def categorical_kl(logits_p: jax.Array, logits_q: jax.Array) -> jax.Array:
    """KL(p || q) of the factorised categoricals, summed over the ``stoch`` variables."""
    lp = jax.nn.log_softmax(logits_p, -1)
    lq = jax.nn.log_softmax(logits_q, -1)
    return jnp.sum(jnp.exp(lp) * (lp - lq), axis=(-2, -1))
