"""TV.EXP3.M (thesis Algorithm 13) and DepRound (Gandhi et al. 2006) in JAX.

TV.EXP3.M picks ``k`` distinct categories per round from ``C``. Two details the public code gets
wrong and we test:

- The weight cap is *temporary*: when one weight would give an arm a probability above 1, the
  weights at or above a threshold ``nu`` are treated as ``nu`` for this round's probabilities
  only (the set ``S0``); the stored weights are never overwritten with ``nu``.
- DepRound draws exactly ``k`` distinct arms with inclusion probability exactly ``p_i``; it
  does not renormalise ``p`` first.

Weights are kept normalised to sum 1 after each update. Every step of Algorithm 13 is
homogeneous of degree one in the weights (the probabilities use ratios, ``nu`` scales with them,
the share term is proportional to their sum), so this changes nothing but avoids overflow.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

_TOL = 1e-6


# -- DepRound --------------------------------------------------------------------------------


def check_marginals(p: np.ndarray) -> int:
    """Validate DepRound input and return ``k = sum(p)``."""
    p = np.asarray(p, np.float64)
    if p.ndim != 1 or p.size == 0:
        raise ValueError(f"DepRound needs a non-empty vector of probabilities, got shape {p.shape}")
    if np.any(~np.isfinite(p)) or np.any(p < -_TOL) or np.any(p > 1 + _TOL):
        raise ValueError(f"DepRound probabilities must lie in [0, 1], got {p.tolist()}")
    k = float(p.sum())
    if abs(k - round(k)) > 1e-4:
        raise ValueError(f"DepRound probabilities must sum to an integer k, got sum {k}")
    return int(round(k))


@jax.jit
def depround(key: jax.Array, p: jax.Array) -> jax.Array:
    """Dependent rounding: a boolean mask with ``sum(p)`` entries set, ``P(mask_i) = p_i``.

    While two entries ``i, j`` are fractional, with ``a = min(1 - p_i, p_j)`` and
    ``b = min(p_i, 1 - p_j)``: with probability ``b / (a + b)`` move ``a`` from ``j`` to ``i``,
    else move ``b`` from ``i`` to ``j``. Each move keeps the sum and the expectations and makes
    at least one entry integral, so ``C - 1`` moves suffice.
    """
    p = jnp.clip(jnp.asarray(p, jnp.float32), 0.0, 1.0)
    n = p.shape[0]

    def snap(q: jax.Array) -> jax.Array:
        return jnp.where(q < _TOL, 0.0, jnp.where(q > 1.0 - _TOL, 1.0, q))

    def body(_, carry):
        q, key = carry
        key, k_u = jax.random.split(key)
        frac = (q > 0.0) & (q < 1.0)
        # the first two fractional entries (argsort is stable: fractional ones sort first)
        order = jnp.argsort(~frac)
        i, j = order[0], order[1]
        active = jnp.sum(frac) >= 2
        a = jnp.minimum(1.0 - q[i], q[j])
        b = jnp.minimum(q[i], 1.0 - q[j])
        up = jax.random.uniform(k_u) * (a + b) < b
        di = jnp.where(up, a, -b)
        di = jnp.where(active, di, 0.0)
        q = snap(q.at[i].add(di).at[j].add(-di))
        return q, key

    q, _ = jax.lax.fori_loop(0, max(n - 1, 0), body, (snap(p), key))
    # A lone fractional entry can only be float rounding of an integral sum: round it.
    return q > 0.5


def mask_to_arms(mask: np.ndarray) -> np.ndarray:
    return np.flatnonzero(np.asarray(mask))


# -- TV.EXP3.M -------------------------------------------------------------------------------


class Exp3State(NamedTuple):
    weights: jax.Array  # [C], normalised to sum 1
    t: jax.Array  # rounds done


class Exp3Config(NamedTuple):
    num_arms: int  # C
    plays: int  # k (the thesis' B): distinct arms per round, 1 <= k < C
    horizon: int  # T, the number of rounds

    @property
    def gamma(self) -> float:
        c, k, t = self.num_arms, self.plays, self.horizon
        return min(1.0, math.sqrt(c * math.log(c / k) / ((math.e - 1) * k * t)))

    @property
    def alpha(self) -> float:
        return 1.0 / self.horizon

    @property
    def eta(self) -> float:
        g = self.gamma
        return (1.0 / self.plays - g / self.num_arms) / (1.0 - g) if g < 1 else math.inf

    def validate(self) -> Exp3Config:
        if self.num_arms < 2:
            raise ValueError(f"TV.EXP3.M needs at least 2 arms, got {self.num_arms}")
        if not 1 <= self.plays < self.num_arms:
            raise ValueError(
                f"TV.EXP3.M plays k={self.plays} must satisfy 1 <= k < C={self.num_arms}"
            )
        if self.horizon < 1:
            raise ValueError(f"TV.EXP3.M horizon T={self.horizon} must be >= 1")
        return self


def exp3_init(cfg: Exp3Config) -> Exp3State:
    cfg.validate()
    c = cfg.num_arms
    return Exp3State(weights=jnp.full((c,), 1.0 / c), t=jnp.zeros((), jnp.int32))


def capped_weights(w: jax.Array, eta: float) -> tuple[jax.Array, jax.Array]:
    """This round's weights with the cap applied, and the capped set ``S0``.

    If ``max w >= eta * sum w``, find ``nu`` with ``nu / eta = sum_{w >= nu} nu + sum_{w < nu} w``:
    with the top ``j`` weights set to ``nu``, ``nu = eta * rest_j / (1 - j * eta)`` where
    ``rest_j`` is the sum of the others; the right ``j`` is the one whose ``nu`` falls between
    the ``j``-th and ``(j+1)``-th largest weight.
    """
    c = w.shape[0]
    if not math.isfinite(eta):
        return w, jnp.zeros((c,), bool)
    srt = jnp.sort(w)[::-1]
    j = jnp.arange(1, c + 1)
    rest = jnp.sum(w) - jnp.cumsum(srt)
    denom = 1.0 - j * eta
    nu = jnp.where(denom > 0, eta * rest / jnp.where(denom > 0, denom, 1.0), jnp.inf)
    nxt = jnp.concatenate([srt[1:], jnp.zeros((1,))])
    ok = (srt >= nu) & (nu > nxt) & (denom > 0)
    nu_star = jnp.where(jnp.any(ok), nu[jnp.argmax(ok)], jnp.inf)
    need = jnp.max(w) >= eta * jnp.sum(w)
    s0 = need & (w >= nu_star)
    return jnp.where(s0, nu_star, w), s0


def exp3_probabilities(state: Exp3State, cfg: Exp3Config) -> tuple[jax.Array, jax.Array]:
    """Step 1 of Algorithm 13: ``p_c = k ((1 - gamma) w'_c / sum w' + gamma / C)`` with the
    temporarily capped weights ``w'``; returns ``(p, S0)``; ``sum p = k``, each ``p <= 1``."""
    w, s0 = capped_weights(state.weights, cfg.eta)
    g = cfg.gamma
    p = cfg.plays * ((1.0 - g) * w / jnp.sum(w) + g / cfg.num_arms)
    return jnp.clip(p, 0.0, 1.0), s0


@partial(jax.jit, static_argnames="cfg")
def exp3_select(key: jax.Array, state: Exp3State, cfg: Exp3Config):
    """Step 2: ``k`` distinct arms by DepRound. Returns ``(arms mask, p, S0)``."""
    p, s0 = exp3_probabilities(state, cfg)
    return depround(key, p), p, s0


@partial(jax.jit, static_argnames="cfg")
def exp3_update(
    state: Exp3State,
    cfg: Exp3Config,
    played: jax.Array,
    gains: jax.Array,
    p: jax.Array,
    s0: jax.Array,
) -> Exp3State:
    """Steps 4-6: importance-weighted gains ``g / p`` for the played arms (``gains`` in [0, 1],
    indexed by arm, ignored where not played), exponential update outside ``S0``, and the
    share term ``e alpha / C * sum w`` for every arm (the time-varying part)."""
    w = state.weights
    c, g = cfg.num_arms, cfg.gamma
    ghat = jnp.where(played, jnp.clip(gains, 0.0, 1.0) / jnp.maximum(p, 1e-12), 0.0)
    share = math.e * cfg.alpha / c * jnp.sum(w)
    grow = jnp.where(s0, 1.0, jnp.exp(cfg.plays * g * ghat / c))
    w = w * grow + share
    return Exp3State(weights=w / jnp.sum(w), t=state.t + 1)


def played_probability(p: np.ndarray, n_played: int, cfg: Exp3Config) -> np.ndarray:
    """Probability that each arm was *played* when ``n_played`` of the ``k`` arms DepRound drew
    (a uniformly random subset of them) went to agents: ``p_c * n_played / k``. With every
    drawn arm played that is ``p_c``; with one agent per draw, ``p_c / k``."""
    if not 0 <= n_played <= cfg.plays:
        raise ValueError(f"n_played={n_played} must lie in 0..k={cfg.plays}")
    return np.asarray(p, np.float64) * (max(n_played, 1) / cfg.plays)
