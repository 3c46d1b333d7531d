"""Time-varying Gaussian processes for PB2 (thesis eqs. 3.2, 3.5, 3.6), in JAX.

Inputs are continuous features ``x`` scaled to the unit cube, the round index ``t`` (an integer
count of ready steps, *not* rescaled: scaling time to [0, 1] would keep the time kernel above
``sqrt(1 - eps)`` forever, so the model could never forget) and integer categories ``c``.

Kernels (``kind``):

- ``"tv_se"``: ``k_xt = s1 * exp(-|x - x'|^2 / (2 l^2)) * (1 - eps1)^(|t - t'| / 2)``
  (eq. 3.2 with an ARD squared exponential; ``l`` is a length scale, so the thesis' ``l`` in
  eq. 2.19 is our ``l^2``);
- ``"tv_mixed"``: ``(1 - lam) (k_xt + k_ct) + lam k_xt k_ct`` (eq. 3.6) with the time-varying
  overlap kernel ``k_ct = s2 / m * sum_j [c_j = c'_j] * (1 - eps2)^(|t - t'| / 2)`` (eq. 3.5).

All kernel hyperparameters, the noise variance included, are fitted by maximising the log
marginal likelihood with autodiff gradients (the public PB2 code's hand-written gradients are
wrong), from several random starts, each bounded by a sigmoid transform. Data arrays are padded
to a fixed capacity with a mask, so a growing data set recompiles only when it doubles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from openended.rl.optim import build_optimizer

KINDS = ("tv_se", "tv_mixed")
JITTER = 1e-6  # relative to the mean kernel diagonal; added to K, never to the data


class GPData(NamedTuple):
    """A padded data set: rows with ``mask == False`` are ignored everywhere."""

    x: jax.Array  # [n, d] float, continuous inputs in [0, 1]
    t: jax.Array  # [n] float, round index
    c: jax.Array  # [n, m] int, categories (m may be 0)
    y: jax.Array  # [n] float, targets (standardised by the caller)
    mask: jax.Array  # [n] bool


class KernelParams(NamedTuple):
    """Constrained kernel hyperparameters."""

    lengthscale: jax.Array  # [d]
    signal_var: jax.Array  # s1
    eps: jax.Array  # time forgetting of the continuous kernel, in (0, 1)
    cat_var: jax.Array  # s2
    eps_cat: jax.Array  # time forgetting of the categorical kernel
    lam: jax.Array  # sum/product mixing weight of eq. 3.6
    noise_var: jax.Array


@dataclass(frozen=True)
class GPBounds:
    """Box for every hyperparameter (``y`` standardised, ``x`` in the unit cube)."""

    lengthscale: tuple[float, float] = (0.03, 10.0)
    signal_var: tuple[float, float] = (0.05, 20.0)
    eps: tuple[float, float] = (1e-4, 0.9)
    cat_var: tuple[float, float] = (0.05, 20.0)
    eps_cat: tuple[float, float] = (1e-4, 0.9)
    lam: tuple[float, float] = (0.0, 1.0)
    noise_var: tuple[float, float] = (1e-3, 2.0)

    def __post_init__(self) -> None:
        for name in KernelParams._fields:
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"GPBounds.{name}=({lo}, {hi}): need low < high")
            if name in _LOG_SCALED and lo <= 0:
                raise ValueError(f"GPBounds.{name}=({lo}, {hi}): need low > 0 (log scale)")
            if name in ("eps", "eps_cat", "lam") and not (0 <= lo and hi <= 1):
                raise ValueError(f"GPBounds.{name}=({lo}, {hi}): must lie in [0, 1]")


_LOG_SCALED = ("lengthscale", "signal_var", "cat_var", "noise_var", "eps", "eps_cat")


# -- kernels ---------------------------------------------------------------------------------


def time_kernel(t1: jax.Array, t2: jax.Array, eps: jax.Array) -> jax.Array:
    """``(1 - eps)^(|t1 - t2| / 2)`` for all pairs, via log1p for accuracy at small eps."""
    dt = jnp.abs(t1[:, None] - t2[None, :])
    return jnp.exp(0.5 * dt * jnp.log1p(-eps))


def se_kernel(x1: jax.Array, x2: jax.Array, lengthscale: jax.Array, var: jax.Array) -> jax.Array:
    z1, z2 = x1 / lengthscale, x2 / lengthscale
    sq = jnp.sum(z1**2, -1)[:, None] + jnp.sum(z2**2, -1)[None, :] - 2.0 * z1 @ z2.T
    return var * jnp.exp(-0.5 * jnp.maximum(sq, 0.0))


def overlap_kernel(c1: jax.Array, c2: jax.Array, var: jax.Array) -> jax.Array:
    """Eq. 3.5: ``var / m * (number of categorical dimensions that agree)``."""
    m = c1.shape[-1]
    if m == 0:
        return jnp.zeros((c1.shape[0], c2.shape[0]))
    same = (c1[:, None, :] == c2[None, :, :]).astype(jnp.float32)
    return var * same.sum(-1) / m


def kernel(
    p: KernelParams, kind: str, a: tuple[jax.Array, ...], b: tuple[jax.Array, ...]
) -> jax.Array:
    """Cross-covariance between point sets ``a = (x, t, c)`` and ``b``."""
    (xa, ta, ca), (xb, tb, cb) = a, b
    k_xt = se_kernel(xa, xb, p.lengthscale, p.signal_var) * time_kernel(ta, tb, p.eps)
    if kind == "tv_se":
        return k_xt
    if kind != "tv_mixed":
        raise ValueError(f"unknown GP kernel kind {kind!r}; expected one of {KINDS}")
    k_ct = overlap_kernel(ca, cb, p.cat_var) * time_kernel(ta, tb, p.eps_cat)
    return (1.0 - p.lam) * (k_xt + k_ct) + p.lam * k_xt * k_ct


def _gram(p: KernelParams, kind: str, data: GPData) -> jax.Array:
    """Noisy kernel matrix with jitter; padded rows/columns become the identity."""
    pts = (data.x, data.t, data.c)
    k = kernel(p, kind, pts, pts)
    m = data.mask.astype(k.dtype)
    k = k * m[:, None] * m[None, :]
    jitter = JITTER * jnp.sum(jnp.diag(k)) / jnp.maximum(jnp.sum(m), 1.0)
    return k + jnp.diag(m * (p.noise_var + jitter) + (1.0 - m))


@partial(jax.jit, static_argnames="kind")
def log_marginal_likelihood(p: KernelParams, kind: str, data: GPData) -> jax.Array:
    """``log N(y | 0, K + noise I)`` over the unmasked points."""
    chol = jnp.linalg.cholesky(_gram(p, kind, data))
    y = jnp.where(data.mask, data.y, 0.0)
    alpha = jax.scipy.linalg.cho_solve((chol, True), y)
    n = jnp.sum(data.mask)
    return (
        -0.5 * jnp.dot(y, alpha)
        - jnp.sum(jnp.log(jnp.diag(chol)))
        - 0.5 * n * jnp.log(2.0 * jnp.pi)
    )


class Posterior(NamedTuple):
    params: KernelParams
    data: GPData
    chol: jax.Array
    alpha: jax.Array


@partial(jax.jit, static_argnames="kind")
def condition(p: KernelParams, kind: str, data: GPData) -> Posterior:
    chol = jnp.linalg.cholesky(_gram(p, kind, data))
    y = jnp.where(data.mask, data.y, 0.0)
    return Posterior(p, data, chol, jax.scipy.linalg.cho_solve((chol, True), y))


@partial(jax.jit, static_argnames="kind")
def predict(
    post: Posterior, kind: str, x: jax.Array, t: jax.Array, c: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Posterior mean and variance of the latent function (no observation noise) at queries."""
    d = post.data
    ks = kernel(post.params, kind, (x, t, c), (d.x, d.t, d.c)) * d.mask[None, :]
    mean = ks @ post.alpha
    v = jax.scipy.linalg.solve_triangular(post.chol, ks.T, lower=True)
    prior = jnp.diag(kernel(post.params, kind, (x, t, c), (x, t, c)))
    return mean, jnp.maximum(prior - jnp.sum(v**2, 0), 1e-12)


# -- fitting ---------------------------------------------------------------------------------


def _bounds_arrays(bounds: GPBounds, dim: int) -> tuple[KernelParams, KernelParams]:
    lo, hi = {}, {}
    for name in KernelParams._fields:
        a, b = getattr(bounds, name)
        if name in _LOG_SCALED:
            a, b = math.log(a), math.log(b)
        shape = (dim,) if name == "lengthscale" else ()
        lo[name], hi[name] = jnp.full(shape, a), jnp.full(shape, b)
    return KernelParams(**lo), KernelParams(**hi)


def constrain(raw: KernelParams, bounds: GPBounds) -> KernelParams:
    """Map unconstrained values into the box (log scale for the positive ones)."""
    lo, hi = _bounds_arrays(bounds, raw.lengthscale.shape[-1])
    out = {}
    for name in KernelParams._fields:
        v = getattr(lo, name) + (getattr(hi, name) - getattr(lo, name)) * jax.nn.sigmoid(
            getattr(raw, name)
        )
        out[name] = jnp.exp(v) if name in _LOG_SCALED else v
    return KernelParams(**out)


def unconstrain(p: KernelParams, bounds: GPBounds) -> KernelParams:
    lo, hi = _bounds_arrays(bounds, p.lengthscale.shape[-1])
    out = {}
    for name in KernelParams._fields:
        v = getattr(p, name)
        v = jnp.log(v) if name in _LOG_SCALED else v
        a, b = getattr(lo, name), getattr(hi, name)
        u = jnp.clip((v - a) / (b - a), 1e-4, 1 - 1e-4)
        out[name] = jnp.log(u) - jnp.log1p(-u)
    return KernelParams(**out)


def default_params(dim: int, bounds: GPBounds | None = None) -> KernelParams:
    """A neutral starting point: unit variances, length scale 0.5, little forgetting."""
    p = KernelParams(
        lengthscale=jnp.full((dim,), 0.5),
        signal_var=jnp.asarray(1.0),
        eps=jnp.asarray(0.05),
        cat_var=jnp.asarray(1.0),
        eps_cat=jnp.asarray(0.05),
        lam=jnp.asarray(0.5),
        noise_var=jnp.asarray(0.1),
    )
    if bounds is None:
        return p
    return constrain(unconstrain(p, bounds), bounds)


@partial(jax.jit, static_argnames=("kind", "bounds", "n_starts", "steps"))
def _fit(
    key: jax.Array,
    data: GPData,
    warm: KernelParams,
    kind: str,
    bounds: GPBounds,
    n_starts: int,
    steps: int,
    lr: float,
) -> tuple[KernelParams, jax.Array]:
    warm_raw = unconstrain(warm, bounds)
    noise = jax.tree.map(
        lambda a, k: 1.5 * jax.random.normal(k, (n_starts - 1, *a.shape)),
        warm_raw,
        KernelParams(*jax.random.split(key, len(KernelParams._fields))),
    )
    # Start 0 is the warm start (the previous round's fit); the others are random.
    starts = jax.tree.map(lambda w, z: jnp.concatenate([w[None], z]), warm_raw, noise)
    opt = build_optimizer(lr)

    def neg_lml(raw: KernelParams) -> jax.Array:
        return -log_marginal_likelihood(constrain(raw, bounds), kind, data)

    def run(raw: KernelParams) -> tuple[KernelParams, jax.Array]:
        def step(carry, _):
            raw, s = carry
            loss, g = jax.value_and_grad(neg_lml)(raw)
            g = jax.tree.map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
            upd, s = opt.update(g, s)
            return (optax.apply_updates(raw, upd), s), loss

        (raw, _), _ = jax.lax.scan(step, (raw, opt.init(raw)), None, length=steps)
        return raw, -neg_lml(raw)

    raws, lmls = jax.vmap(run)(starts)
    lmls = jnp.where(jnp.isfinite(lmls), lmls, -jnp.inf)
    best = jnp.argmax(lmls)
    return constrain(jax.tree.map(lambda a: a[best], raws), bounds), lmls[best]


def fit(
    key: jax.Array,
    data: GPData,
    kind: str = "tv_se",
    bounds: GPBounds | None = None,
    warm: KernelParams | None = None,
    n_starts: int = 4,
    steps: int = 60,
    lr: float = 0.1,
) -> tuple[KernelParams, jax.Array]:
    """Maximise the log marginal likelihood from ``n_starts`` starts; returns the best fit and
    its log marginal likelihood. ``warm`` (e.g. the previous round's fit) is one of the starts."""
    if kind not in KINDS:
        raise ValueError(f"unknown GP kernel kind {kind!r}; expected one of {KINDS}")
    if n_starts < 1 or steps < 0:
        raise ValueError(f"need n_starts >= 1 and steps >= 0, got {n_starts}, {steps}")
    bounds = bounds or GPBounds()
    dim = data.x.shape[-1]
    warm = default_params(dim, bounds) if warm is None else warm
    # Strongly typed float32: the default start is weakly typed, a previous fit is not, and jit
    # would compile a cold fit and a full refit from a previous optimum separately.
    warm = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), warm)
    return _fit(key, data, warm, kind, bounds, n_starts, steps, lr)


# -- data helpers ----------------------------------------------------------------------------


def capacity_for(n: int, minimum: int = 64) -> int:
    """Padding size: the next power of two, so a growing data set compiles O(log n) times."""
    return max(minimum, 1 << max(0, math.ceil(math.log2(max(n, 1)))))


def make_data(
    x: np.ndarray,
    t: np.ndarray,
    y: np.ndarray,
    c: np.ndarray | None = None,
    capacity: int | None = None,
) -> GPData:
    """Pad host arrays into a :class:`GPData` (``capacity`` defaults to :func:`capacity_for`)."""
    n = len(y)
    x = np.asarray(x, np.float32)
    # (n, d) kept as is: reshape(0, -1) cannot infer d for an empty set of points.
    x = x if x.ndim == 2 and x.shape[0] == n else x.reshape(n, -1)
    if c is None:
        c = np.zeros((n, 0), np.int32)
    else:  # as x: an empty (0, m) set of categories keeps its m
        c = np.asarray(c, np.int32)
        c = c if c.ndim == 2 and c.shape[0] == n else c.reshape(n, -1)
    cap = capacity_for(n) if capacity is None else capacity
    if cap < n:
        raise ValueError(f"capacity {cap} < number of points {n}")

    def pad(a: np.ndarray, fill: float = 0) -> jax.Array:
        out = np.full((cap, *a.shape[1:]), fill, a.dtype)
        out[:n] = a
        return jnp.asarray(out)

    mask = np.zeros(cap, bool)
    mask[:n] = True
    return GPData(
        x=pad(x),
        t=pad(np.asarray(t, np.float32)),
        c=pad(c),
        y=pad(np.asarray(y, np.float32)),
        mask=jnp.asarray(mask),
    )
