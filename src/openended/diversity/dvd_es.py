"""DvD-ES (thesis eqs. 5.8-5.9) with plain ES and novelty search as baselines, all jitted.

A population of M deterministic policies (flat parameter vectors) is trained jointly. Each
iteration samples k antithetic Gaussian perturbations per agent, g_i^m. Agent m's reward signal
for perturbation i is R(theta^m + sigma g_i^m) - R(theta^m - sigma g_i^m); the diversity signal of
perturbation *index* i is shared by the whole population (eq. 5.8):
Div(theta^1 +- sigma g_i^1, ..., theta^M +- sigma g_i^M) = det K of their behavioural
embeddings (actions on states sampled from the previous iteration's trajectories). The update of
eq. 5.9 mixes the two signals with lambda_t:

    theta^m <- theta^m + eta / (k sigma) sum_i [(1 - lambda) R_i^m + lambda Div(i)] g_i^m,

each signal standardised over i (fitness shaping, as the original) and the step taken by Adam.
lambda_t is chosen every iteration by a Thompson-sampling bandit over {0, 0.5}: each arm is a
Beta-Bernoulli whose success is "the population's best reward improved" (as the original).

Plain ES is the same update with lambda = 0 (a test checks the two agree exactly). Novelty
search (NS-ES) replaces the reward with the novelty of a perturbed policy: the mean distance of
its behaviour descriptor (final position) to its nearest neighbours in an archive of past ones.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from openended.diversity import dvd
from openended.envs import point_maze as pm
from openended.rl.optim import build_optimizer

METHODS = ("dvd", "es", "ns")
LAMBDA_ARMS = (0.0, 0.5)


@dataclass(frozen=True)
class DvDESConfig:
    method: str = "dvd"
    """dvd (DvD-ES), es (M independent ES agents) or ns (novelty search, NS-ES)."""
    num_agents: int = 5
    num_pairs: int = 16
    """k antithetic perturbation pairs per agent per iteration."""
    sigma: float = 0.1
    lr: float = 0.05
    num_embed_states: int = 20
    length_scale: float = 1.0
    """RBF length scale per embedding coordinate: the kernel uses length_scale * sqrt(l) for
    an embedding of l numbers, so its values do not vanish as the number of states grows."""
    embed_zscore: bool = True
    """Z-score each embedding coordinate across the population before the kernel."""
    adaptive_lambda: bool = True
    """Thompson sampling over LAMBDA_ARMS; otherwise lambda is fixed at `lam`."""
    lam: float = 0.5
    bandit_discount: float = 0.9
    """Each iteration the bandit's Beta counts decay towards the prior by this factor, so it
    can leave lambda = 0 once plain ES stops improving (the problem is non-stationary)."""
    hidden: int = 16
    ns_neighbours: int = 10
    ns_archive: int = 2048
    init_scale: float = 0.5
    """Std of the initial weights (the biases start at zero)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        for name in ("num_agents", "num_pairs", "num_embed_states", "hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.method == "dvd" and self.num_agents < 2:
            raise ValueError("DvD needs num_agents >= 2 (diversity of one policy is constant)")
        if self.sigma <= 0 or self.lr <= 0 or self.length_scale <= 0:
            raise ValueError("sigma, lr and length_scale must be > 0")
        if self.ns_archive < self.ns_neighbours:
            raise ValueError(
                f"ns_archive ({self.ns_archive}) must be >= ns_neighbours ({self.ns_neighbours})"
            )
        if not 0.0 < self.bandit_discount <= 1.0:
            raise ValueError(f"bandit_discount must be in (0, 1], got {self.bandit_discount}")
        if not 0.0 <= self.lam <= 1.0:
            raise ValueError(f"lam must be in [0, 1], got {self.lam}")


# -- the policy: a tanh MLP over a flat parameter vector ------------------------------------


def num_params(obs_dim: int, act_dim: int, hidden: int) -> int:
    return obs_dim * hidden + hidden + hidden * act_dim + act_dim


def policy_apply(flat: jax.Array, obs: jax.Array, obs_dim: int, act_dim: int, hidden: int):
    """a = tanh(W2 tanh(W1 o + b1) + b2), for one observation or a batch [..., obs_dim]."""
    i = 0
    w1 = flat[i : i + obs_dim * hidden].reshape(obs_dim, hidden)
    i += obs_dim * hidden
    b1 = flat[i : i + hidden]
    i += hidden
    w2 = flat[i : i + hidden * act_dim].reshape(hidden, act_dim)
    i += hidden * act_dim
    b2 = flat[i : i + act_dim]
    return jnp.tanh(jnp.tanh(obs @ w1 + b1) @ w2 + b2)


def init_params(key: jax.Array, cfg: DvDESConfig, obs_dim: int, act_dim: int) -> jax.Array:
    n = num_params(obs_dim, act_dim, cfg.hidden)
    w = jax.random.normal(key, (cfg.num_agents, n)) * cfg.init_scale
    # Zero the biases so the initial population is centred (the weights break symmetry).
    mask = jnp.ones(n)
    b1 = obs_dim * cfg.hidden
    mask = mask.at[b1 : b1 + cfg.hidden].set(0.0).at[n - act_dim :].set(0.0)
    return w * mask


# -- state and the jitted step ------------------------------------------------------------


@struct.dataclass
class ESState:
    params: jax.Array  # [M, P]
    opt_state: Any
    key: jax.Array
    embed_states: jax.Array  # [n_embed, obs_dim]
    bandit: jax.Array  # [arms, 2] Beta (alpha, beta)
    best_reward: jax.Array
    lam: jax.Array
    archive: jax.Array  # [cap, 2] behaviour descriptors for NS
    archive_size: jax.Array
    iteration: jax.Array


def _standardise(x: jax.Array, axis: int) -> jax.Array:
    return (x - x.mean(axis, keepdims=True)) / (x.std(axis, keepdims=True) + 1e-8)


class PopulationES:
    """The three population methods on the point maze (or any env with the same interface)."""

    def __init__(self, cfg: DvDESConfig, env: pm.PointMaze | None = None):
        self.cfg = cfg
        self.env = env or pm.PointMaze()
        self.obs_dim, self.act_dim = self.env.obs_dim, self.env.action_dim
        self.num_params = num_params(self.obs_dim, self.act_dim, cfg.hidden)
        self.opt = build_optimizer(cfg.lr)
        self.step = jax.jit(self._step)
        self.evaluate = jax.jit(self._evaluate)
        self._run = jax.jit(self._scan, static_argnums=1)

    def policy(self, flat: jax.Array, obs: jax.Array) -> jax.Array:
        return policy_apply(flat, obs, self.obs_dim, self.act_dim, self.cfg.hidden)

    def init(self, key: jax.Array) -> ESState:
        k_init, k_run = jax.random.split(key)
        params = init_params(k_init, self.cfg, self.obs_dim, self.act_dim)
        # Until trajectories exist, embed on the start state plus small jitter.
        jitter = 0.05 * jax.random.normal(k_run, (self.cfg.num_embed_states, self.obs_dim))
        return ESState(
            params=params,
            opt_state=self.opt.init(params),
            key=k_run,
            embed_states=self.env.start + jitter,
            bandit=jnp.ones((len(LAMBDA_ARMS), 2)),
            best_reward=jnp.float32(-jnp.inf),
            lam=jnp.float32(self.cfg.lam if not self.cfg.adaptive_lambda else 0.0),
            archive=jnp.zeros((self.cfg.ns_archive, 2)),
            archive_size=jnp.int32(0),
            iteration=jnp.int32(0),
        )

    # Rollouts of a batch of parameter vectors [..., P].
    def _rollouts(self, params: jax.Array):
        flat = params.reshape(-1, self.num_params)
        pos, ret, reached = jax.vmap(lambda p: pm.rollout(self.env, self.policy, p))(flat)
        lead = params.shape[:-1]
        return (
            pos.reshape(*lead, *pos.shape[1:]),
            ret.reshape(lead),
            reached.reshape(lead),
        )

    def embeddings(self, params: jax.Array, states: jax.Array) -> jax.Array:
        return dvd.embed(self.policy, params, states)

    def diversity(self, emb: jax.Array) -> jax.Array:
        scale = self.cfg.length_scale * jnp.sqrt(emb.shape[-1])
        return dvd.diversity(emb, scale, self.cfg.embed_zscore)

    def _evaluate(self, state: ESState) -> dict[str, jax.Array]:
        pos, ret, reached = self._rollouts(state.params)
        emb = self.embeddings(state.params, state.embed_states)
        return {
            "reward_mean": ret.mean(),
            "reward_max": ret.max(),
            "reached_any": reached.any(),
            "reached_frac": reached.mean(),
            "diversity": self.diversity(emb),
            "final_pos_spread": dvd.mean_pairwise_distance(pos[:, -1]),
            "positions": pos,
            "rewards": ret,
        }

    def _novelty(self, bd: jax.Array, archive: jax.Array, size: jax.Array) -> jax.Array:
        """Mean distance to the k nearest archived descriptors (all of them while few)."""
        d = jnp.linalg.norm(bd[..., None, :] - archive, axis=-1)
        valid = jnp.arange(archive.shape[0]) < size
        d = jnp.where(valid, d, jnp.inf)
        k = self.cfg.ns_neighbours
        nearest = -jax.lax.top_k(-d, k)[0]
        counted = jnp.minimum(size, k)
        finite = jnp.where(jnp.arange(k) < counted, nearest, 0.0)
        return finite.sum(-1) / jnp.maximum(counted, 1)

    def _step(self, state: ESState) -> tuple[ESState, dict[str, jax.Array]]:
        cfg = self.cfg
        m, k, p = cfg.num_agents, cfg.num_pairs, self.num_params
        key, k_eps, k_lam, k_emb = jax.random.split(state.key, 4)

        # Choose lambda for this iteration (Thompson sampling over the two arms).
        samples = jax.random.beta(k_lam, state.bandit[:, 0], state.bandit[:, 1])
        arm = jnp.argmax(samples)
        lam = jnp.asarray(LAMBDA_ARMS)[arm] if cfg.adaptive_lambda else jnp.float32(cfg.lam)
        if cfg.method != "dvd":
            lam = jnp.float32(0.0)

        eps = jax.random.normal(k_eps, (m, k, p))
        plus = state.params[:, None] + cfg.sigma * eps
        minus = state.params[:, None] - cfg.sigma * eps
        both = jnp.stack([plus, minus])  # [2, M, k, P]
        pos, ret, reached = self._rollouts(both)  # pos [2, M, k, T+1, 2]

        if cfg.method == "ns":
            bd = pos[..., -1, :]
            nov = self._novelty(bd, state.archive, state.archive_size)
            signal = _standardise(nov[0] - nov[1], axis=1)  # [M, k]
        else:
            signal = _standardise(ret[0] - ret[1], axis=1)
        if cfg.method == "dvd":
            # Eq. 5.8: one diversity per perturbation index i, over the whole population.
            emb_fn = jax.vmap(lambda prm: self.embeddings(prm, state.embed_states), in_axes=1)
            div = jax.vmap(self.diversity)
            d_plus, d_minus = div(emb_fn(plus)), div(emb_fn(minus))  # [k]
            d_signal = _standardise(d_plus - d_minus, axis=0)
            signal = (1.0 - lam) * signal + lam * d_signal[None, :]

        # Eq. 5.9 (ascent), as a descent direction for the optimiser.
        grad = -jnp.einsum("mk,mkp->mp", signal, eps) / (k * cfg.sigma)
        upd, opt_state = self.opt.update(grad, state.opt_state, state.params)
        params = optax.apply_updates(state.params, upd)

        # Observe the new population: reward for the bandit, states for the next embedding.
        new_pos, new_ret, new_reached = self._rollouts(params)
        best = new_ret.max()
        improved = (best > state.best_reward).astype(jnp.float32)
        bandit = state.bandit
        if cfg.method == "dvd" and cfg.adaptive_lambda:
            bandit = 1.0 + cfg.bandit_discount * (bandit - 1.0)
            bandit = bandit.at[arm].add(jnp.array([improved, 1.0 - improved]))
        flat_states = new_pos[:, 1:].reshape(-1, self.obs_dim)
        idx = jax.random.choice(k_emb, flat_states.shape[0], (cfg.num_embed_states,), False)
        embed_states = flat_states[idx]

        archive, size = state.archive, state.archive_size
        if cfg.method == "ns":
            cap = archive.shape[0]
            slot = (size + jnp.arange(m)) % cap
            archive = archive.at[slot].set(new_pos[:, -1])
            size = jnp.minimum(size + m, cap)

        emb = self.embeddings(params, embed_states)
        metrics = {
            "reward_mean": new_ret.mean(),
            "reward_max": best,
            "reached_any": new_reached.any(),
            "lambda": lam,
            "diversity": self.diversity(emb),
            "perturbed_reached_any": reached.any(),
        }
        new_state = ESState(
            params=params,
            opt_state=opt_state,
            key=key,
            embed_states=embed_states,
            bandit=bandit,
            best_reward=jnp.maximum(best, state.best_reward),
            lam=lam,
            archive=archive,
            archive_size=size,
            iteration=state.iteration + 1,
        )
        return new_state, metrics

    def run(self, state: ESState, iterations: int) -> tuple[ESState, dict[str, jax.Array]]:
        """`iterations` steps inside one jit (lax.scan); returns stacked metrics."""
        return self._run(state, iterations)

    def _scan(self, state: ESState, iterations: int):
        return jax.lax.scan(lambda s, _: self._step(s), state, None, length=iterations)


def replace(cfg: DvDESConfig, **kw: Any) -> DvDESConfig:
    return dataclasses.replace(cfg, **kw)
