"""Per-level scores (regret estimates) from a rollout, for PLR's curator and ACCEL's fitness.

All inputs are time-major ``[T, N]`` (N levels, usually one per environment), all functions are
jittable and return ``f32[N]``. In a replay rollout the environment restarts on the same level
after each episode, so a column may hold several episodes separated by ``dones``.

- ``pvl``: positive value loss, thesis eq. 4.1: mean over t of max(GAE_t, 0).
- ``maxmc``: mean over t of (highest return ever seen on the level - V_t).
- ``regret``: true regret, optimal return minus the mean return achieved.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from openended.rl.gae import gae

__all__ = [
    "SCORE_METHODS",
    "episode_returns",
    "gae",
    "max_mc",
    "mean_episode_return",
    "paired_regret",
    "positive_value_loss",
    "score_levels",
    "true_regret",
]

SCORE_METHODS = ("pvl", "maxmc", "regret")


def _episode_time_mean(x: jax.Array, dones: jax.Array) -> jax.Array:
    """Mean over episodes of each episode's time average of ``x``.

    The trailing unfinished episode counts as an episode: its GAE is bootstrapped and still
    informative, and counting it means a column with no finished episode scores its time mean
    rather than an arbitrary sentinel.
    """
    x = jnp.asarray(x, jnp.float32)
    d = jnp.asarray(dones).astype(bool)

    def step(carry, inp):
        seg_sum, seg_len, total, count = carry
        xt, dt = inp
        seg_sum, seg_len = seg_sum + xt, seg_len + 1.0
        total = jnp.where(dt, total + seg_sum / seg_len, total)
        count = count + dt
        seg_sum, seg_len = jnp.where(dt, 0.0, seg_sum), jnp.where(dt, 0.0, seg_len)
        return (seg_sum, seg_len, total, count), None

    zeros = jnp.zeros(x.shape[1:], jnp.float32)
    (seg_sum, seg_len, total, count), _ = lax.scan(step, (zeros, zeros, zeros, zeros), (x, d))
    tail = seg_len > 0
    total = jnp.where(tail, total + seg_sum / jnp.maximum(seg_len, 1.0), total)
    count = count + tail
    return total / jnp.maximum(count, 1.0)


def positive_value_loss(
    advantages: jax.Array,
    dones: jax.Array | None = None,
    *,
    per_episode: bool = False,
) -> jax.Array:
    """Positive value loss (thesis eq. 4.1), f32[N].

    By default the mean over all T steps of the rollout of ``max(A_t, 0)``, with ``A`` the GAE
    advantages (the discounted sum of TD errors in eq. 4.1). With ``per_episode=True`` each
    episode (split at ``dones``, the trailing unfinished one included) is time-averaged first and
    the episodes are averaged, so long and short episodes of the level weigh the same.
    """
    positive = jnp.maximum(jnp.asarray(advantages, jnp.float32), 0.0)
    if not per_episode:
        return positive.mean(axis=0)
    if dones is None:
        raise ValueError("positive_value_loss: per_episode=True needs dones")
    return _episode_time_mean(positive, dones)


def max_mc(
    values: jax.Array,
    max_return: jax.Array,
    dones: jax.Array | None = None,
    *,
    per_episode: bool = False,
) -> jax.Array:
    """MaxMC, f32[N]: mean over t of ``max_return - V_t``.

    ``max_return[n]`` is the highest return ever seen on level n; keep it as a running max per
    buffer slot, folding in :func:`episode_returns`' third output after each rollout.
    ``per_episode`` averages per episode first, as in :func:`positive_value_loss`.
    """
    gap = jnp.asarray(max_return, jnp.float32)[None] - jnp.asarray(values, jnp.float32)
    if not per_episode:
        return gap.mean(axis=0)
    if dones is None:
        raise ValueError("max_mc: per_episode=True needs dones")
    return _episode_time_mean(gap, dones)


def episode_returns(rewards: jax.Array, dones: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Undiscounted returns of the episodes that finished inside the rollout.

    Returns ``(sum f32[N], count i32[N], max f32[N])`` over completed episodes; the max is
    ``-inf`` where none completed, so ``jnp.maximum(running_max, max)`` leaves a running max as
    it was. The trailing unfinished episode is not counted: its return is not known yet.
    """
    r = jnp.asarray(rewards, jnp.float32)
    d = jnp.asarray(dones).astype(bool)

    def step(carry, inp):
        running, total, count, best = carry
        rt, dt = inp
        running = running + rt
        total = jnp.where(dt, total + running, total)
        count = count + dt.astype(jnp.int32)
        best = jnp.where(dt, jnp.maximum(best, running), best)
        return (jnp.where(dt, 0.0, running), total, count, best), None

    zeros = jnp.zeros(r.shape[1:], jnp.float32)
    init = (zeros, zeros, jnp.zeros(r.shape[1:], jnp.int32), jnp.full(r.shape[1:], -jnp.inf))
    (_, total, count, best), _ = lax.scan(step, init, (r, d))
    return total, count, best


def mean_episode_return(rewards: jax.Array, dones: jax.Array) -> jax.Array:
    """f32[N]: mean return of the completed episodes, 0 where none completed."""
    total, count, _ = episode_returns(rewards, dones)
    return total / jnp.maximum(count, 1).astype(jnp.float32)


def true_regret(optimal_return: jax.Array, mean_return: jax.Array) -> jax.Array:
    """f32[N]: optimal return minus the achieved (mean completed-episode) return."""
    return jnp.asarray(optimal_return, jnp.float32) - jnp.asarray(mean_return, jnp.float32)


def completed_return_stats(rewards: jax.Array, dones: jax.Array) -> tuple[jax.Array, jax.Array]:
    """f32[N] mean and max return of the completed episodes, both 0 where none completed."""
    total, count, best = episode_returns(rewards, dones)
    some = count > 0
    mean = jnp.where(some, total / jnp.maximum(count, 1).astype(jnp.float32), 0.0)
    return mean, jnp.where(some, best, 0.0)


def paired_regret(
    antagonist_rewards: jax.Array,
    antagonist_dones: jax.Array,
    protagonist_rewards: jax.Array,
    protagonist_dones: jax.Array,
    antagonist: str = "max",
) -> jax.Array:
    """PAIRED's regret estimate per level, f32[N]: antagonist return minus protagonist return.

    The protagonist's return is the mean over its completed episodes; the antagonist's is the
    best of its completed episodes (``antagonist="max"``, as in Dennis et al.'s implementation:
    the antagonist shows what is achievable) or their mean (``"mean"``). A student that finished
    no episode counts as return 0 (the least a maze or lava episode can pay).
    """
    if antagonist not in ("max", "mean"):
        raise ValueError(f"antagonist={antagonist!r} is invalid: allowed max | mean")
    ant_mean, ant_max = completed_return_stats(antagonist_rewards, antagonist_dones)
    pro_mean, _ = completed_return_stats(protagonist_rewards, protagonist_dones)
    return (ant_max if antagonist == "max" else ant_mean) - pro_mean


def _need(method: str, name: str, value: jax.Array | None) -> jax.Array:
    if value is None:
        raise ValueError(f"score_levels({method!r}) needs {name}")
    return value


def score_levels(
    method: str,
    *,
    advantages: jax.Array | None = None,
    values: jax.Array | None = None,
    rewards: jax.Array | None = None,
    dones: jax.Array | None = None,
    max_return: jax.Array | None = None,
    optimal_return: jax.Array | None = None,
    mean_return: jax.Array | None = None,
    per_episode: bool = False,
) -> jax.Array:
    """Score each of N levels by ``method``, one of ``SCORE_METHODS``; returns f32[N].

    - ``"pvl"``: needs ``advantages`` (and ``dones`` if ``per_episode``).
    - ``"maxmc"``: needs ``values`` and a max return: ``max_return`` (the running max of the
      slot), ``rewards`` and ``dones`` (this rollout's best completed episode), or both, in
      which case their max is used. A level with no return seen at all scores ``-inf``.
    - ``"regret"``: needs ``optimal_return`` and either ``mean_return`` or ``rewards`` and
      ``dones`` (mean completed-episode return, 0 if none completed).
    """
    if method not in SCORE_METHODS:
        raise ValueError(f"score method must be one of {SCORE_METHODS}, got {method!r}")
    if method == "pvl":
        return positive_value_loss(
            _need(method, "advantages", advantages), dones, per_episode=per_episode
        )
    if method == "maxmc":
        values = _need(method, "values", values)
        best = None if max_return is None else jnp.asarray(max_return, jnp.float32)
        if rewards is not None and dones is not None:
            seen = episode_returns(rewards, dones)[2]
            best = seen if best is None else jnp.maximum(best, seen)
        best = _need(method, "max_return, or rewards and dones", best)
        return max_mc(values, best, dones, per_episode=per_episode)
    optimal_return = _need(method, "optimal_return", optimal_return)
    if mean_return is None:
        if rewards is None or dones is None:
            raise ValueError(f"score_levels({method!r}) needs mean_return, or rewards and dones")
        mean_return = mean_episode_return(rewards, dones)
    return true_regret(optimal_return, mean_return)
