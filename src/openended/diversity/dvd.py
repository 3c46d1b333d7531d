"""Diversity via Determinants (thesis sec. 5.3): behavioural embeddings, kernels, det(K).

A policy is represented by what it does on a shared set of states (def. 5 / eq. 5.6): its
embedding is the concatenation of its actions (or action distributions) on those states. The
population's diversity is the determinant of the kernel matrix of the embeddings (eq. 5.4).

Numerics: det(K) of a near-singular K underflows and its gradient through `jnp.linalg.det` is
unstable, so everything goes through a Cholesky factor of `K + jitter * I`:
``log det K = 2 * sum(log diag(L))`` and ``det K = exp(log det K)``. Gradients come from autodiff
(lemma 7: d log det K / dK = K^-1, chained through the kernel and the embedding).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

DEFAULT_JITTER = 1e-6


def embed(
    apply_fn: Callable[[Any, jax.Array], jax.Array], params: Any, states: jax.Array
) -> jax.Array:
    """The behavioural embedding of a population (def. 5): actions on shared states, flattened.

    `params` is a pytree whose leaves carry a leading population axis M; `apply_fn(p, states)`
    maps one member's parameters and states [N, ...] to actions [N, ...]. Returns [M, N * |a|].
    """
    acts = jax.vmap(apply_fn, in_axes=(0, None))(params, states)
    return acts.reshape(acts.shape[0], -1)


STANDARDISE = (False, True, "frozen")
"""Embedding standardisation before the kernel: none, per-coordinate z-scores, or the same
z-scores with the population's mean and variance held constant under differentiation."""


def zscore(emb: jax.Array, eps: float = 1e-8, frozen: bool = False) -> jax.Array:
    """Standardise each embedding coordinate across the population (as the original DvD-ES).

    Coordinates on which every member agrees carry no information about diversity; dividing by
    `sqrt(var + eps)` sends them to zero instead of dividing by zero.

    `frozen`: the same values, but gradients treat the mean and variance as constants. The
    z-scored determinant is invariant to rescaling each coordinate, so its own gradient never
    rewards spreading the population out; on the MDP of thesis fig. 5.2 a gradient ascent of
    reward + lambda det(K) then ends at a population of stochastic policies whose z-scored det
    (0.73) beats the thesis' five distinct optimal policies (0.70), while with frozen
    statistics it ends at those five (tests/test_diversity_dvd.py).
    """
    mu = emb.mean(axis=0, keepdims=True)
    var = emb.var(axis=0, keepdims=True)
    if frozen:
        mu, var = jax.lax.stop_gradient(mu), jax.lax.stop_gradient(var)
    return (emb - mu) / jnp.sqrt(var + eps)


def _standardised(emb: jax.Array, standardise: bool | str) -> jax.Array:
    if isinstance(standardise, str):
        if standardise != "frozen":
            raise ValueError(f"standardise must be one of {STANDARDISE}, got {standardise!r}")
        return zscore(emb, frozen=True)
    return zscore(emb) if standardise else emb


def sq_dists(emb: jax.Array) -> jax.Array:
    """Pairwise squared Euclidean distances [M, M], with an exact zero diagonal."""
    sq = jnp.sum(emb**2, axis=1)
    d2 = sq[:, None] + sq[None, :] - 2.0 * emb @ emb.T
    m = emb.shape[0]
    # The expanded form can go slightly negative; the diagonal is zero by definition.
    return jnp.where(jnp.eye(m, dtype=bool), 0.0, jnp.maximum(d2, 0.0))


def rbf_kernel(emb: jax.Array, length_scale: float | jax.Array = 1.0) -> jax.Array:
    """Squared-exponential kernel matrix (eq. 5.2): exp(-|x_i - x_j|^2 / (2 l^2))."""
    return jnp.exp(-sq_dists(emb) / (2.0 * jnp.asarray(length_scale) ** 2))


def logdet_psd(k: jax.Array, jitter: float = DEFAULT_JITTER) -> jax.Array:
    """log det of a PSD matrix through the Cholesky factor of K + jitter I."""
    m = k.shape[-1]
    chol = jnp.linalg.cholesky(k + jitter * jnp.eye(m, dtype=k.dtype))
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(chol, axis1=-2, axis2=-1)), axis=-1)


def population_kernel(
    emb: jax.Array, length_scale: float | jax.Array = 1.0, standardise: bool | str = True
) -> jax.Array:
    """K of def. 6: the RBF kernel of (optionally z-scored, see `STANDARDISE`) embeddings."""
    return rbf_kernel(_standardised(emb, standardise), length_scale)


def log_diversity(
    emb: jax.Array,
    length_scale: float | jax.Array = 1.0,
    standardise: bool | str = True,
    jitter: float = DEFAULT_JITTER,
) -> jax.Array:
    """log Div = log det K (the objective DvD-TD3 ascends, lemma 7)."""
    return logdet_psd(population_kernel(emb, length_scale, standardise), jitter)


def diversity(
    emb: jax.Array,
    length_scale: float | jax.Array = 1.0,
    standardise: bool | str = True,
    jitter: float = DEFAULT_JITTER,
) -> jax.Array:
    """Div = det K (eq. 5.4), in [0, 1] for an RBF kernel (Hadamard's inequality)."""
    return jnp.exp(log_diversity(emb, length_scale, standardise, jitter))


def mean_pairwise_distance(emb: jax.Array) -> jax.Array:
    """d(Theta) of sec. 5.3.3: (1/n) sum_{i<j} |phi_i - phi_j|, the novelty-style baseline."""
    m = emb.shape[0]
    d = jnp.sqrt(sq_dists(emb))
    return jnp.sum(jnp.triu(d, k=1)) / m
