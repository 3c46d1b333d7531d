"""Approximate Ridge Rider on a small supervised problem: scikit-learn's digits (8x8, 10 classes).

A one-hidden-layer tanh network on standardised pixels, trained by full-batch cross-entropy.
At zero hidden weights (output bias at the log class frequencies) the network sits at a saddle:
the gradient vanishes and the Hessian's cross block between the two layers has negative
eigenvalues, repeated once per hidden unit (the permutation symmetry of sec. 5.4.1). Ridge Rider
with Hessian-vector products and Lanczos follows the negative directions from there; every
ride's end point is then trained to convergence by gradient descent, and the solutions are
compared by how often their test predictions disagree.

Needs scikit-learn (``pip install 'openended[diversity]'``) for the data set, which ships with it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

N_IN, N_OUT = 64, 10


class Digits(NamedTuple):
    x_train: jax.Array
    y_train: jax.Array
    x_test: jax.Array
    y_test: jax.Array


def load_digits(test_fraction: float = 0.25, seed: int = 0) -> Digits:
    try:
        from sklearn.datasets import load_digits as _load
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the digits experiment needs scikit-learn: pip install 'openended[diversity]'"
        ) from e
    data = _load()
    x = data.data.astype(np.float32)
    y = data.target.astype(np.int32)
    perm = np.random.default_rng(seed).permutation(len(y))
    n_test = int(round(test_fraction * len(y)))
    test, train = perm[:n_test], perm[n_test:]
    mu, sd = x[train].mean(0), x[train].std(0) + 1.0  # +1: several pixels are always 0
    x = (x - mu) / sd
    return Digits(
        jnp.asarray(x[train]), jnp.asarray(y[train]), jnp.asarray(x[test]), jnp.asarray(y[test])
    )


def num_params(hidden: int) -> int:
    return N_IN * hidden + hidden + hidden * N_OUT + N_OUT


def unflatten(theta: jax.Array, hidden: int):
    i = 0
    w1 = theta[i : i + N_IN * hidden].reshape(N_IN, hidden)
    i += N_IN * hidden
    b1 = theta[i : i + hidden]
    i += hidden
    w2 = theta[i : i + hidden * N_OUT].reshape(hidden, N_OUT)
    i += hidden * N_OUT
    return w1, b1, w2, theta[i : i + N_OUT]


def logits(theta: jax.Array, x: jax.Array, hidden: int) -> jax.Array:
    w1, b1, w2, b2 = unflatten(theta, hidden)
    return jnp.tanh(x @ w1 + b1) @ w2 + b2


def loss_fn(theta: jax.Array, x: jax.Array, y: jax.Array, hidden: int) -> jax.Array:
    logp = jax.nn.log_softmax(logits(theta, x, hidden))
    return -jnp.mean(jnp.take_along_axis(logp, y[:, None], axis=1))


def saddle(data: Digits, hidden: int) -> jax.Array:
    """All weights zero, output bias at the log class frequencies: gradient exactly zero."""
    freq = np.bincount(np.asarray(data.y_train), minlength=N_OUT) / len(data.y_train)
    theta = np.zeros(num_params(hidden), np.float32)
    theta[-N_OUT:] = np.log(freq)
    return jnp.asarray(theta)


def accuracy(theta: jax.Array, x: jax.Array, y: jax.Array, hidden: int) -> jax.Array:
    return jnp.mean(jnp.argmax(logits(theta, x, hidden), -1) == y)


def disagreement(thetas: np.ndarray, x: jax.Array, hidden: int) -> np.ndarray:
    """Pairwise fraction of inputs on which two solutions predict different classes [n, n]."""
    preds = jax.vmap(lambda t: jnp.argmax(logits(t, x, hidden), -1))(jnp.asarray(thetas))
    return np.asarray(jnp.mean(preds[:, None, :] != preds[None, :, :], axis=-1))
