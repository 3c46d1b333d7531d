"""The PB2 Gaussian process against independent computations (scikit-learn, numpy)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.autorl import gp
from openended.autorl.ucb import beta_t, select_batch

sklearn_gp = pytest.importorskip("sklearn.gaussian_process")
kernels = pytest.importorskip("sklearn.gaussian_process.kernels")


def _toy(n=24, d=2, m=1, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(size=(n, d))
    t = np.repeat(np.arange(n // 4), 4)[:n].astype(float)
    c = rng.integers(0, 3, size=(n, m))
    y = np.sin(6 * x[:, 0]) + 0.3 * t / t.max() + 0.5 * (c[:, 0] == 1) + 0.1 * rng.normal(size=n)
    return x, t, c, (y - y.mean()) / y.std()


def _params(d, **kw):
    base = dict(
        lengthscale=jnp.asarray([0.3, 0.7][:d]),
        signal_var=jnp.asarray(1.3),
        eps=jnp.asarray(0.2),
        cat_var=jnp.asarray(0.8),
        eps_cat=jnp.asarray(0.1),
        lam=jnp.asarray(0.4),
        noise_var=jnp.asarray(0.05),
    )
    base.update(kw)
    return gp.KernelParams(**base)


def test_tv_se_posterior_and_lml_match_sklearn():
    x, t, c, y = _toy()
    p = _params(2)
    data = gp.make_data(x, t, y, c, capacity=32)  # 8 padded rows must be inert
    post = gp.condition(p, "tv_se", data)
    xq = np.random.default_rng(1).uniform(size=(7, 2))
    tq = np.array([0, 1, 2, 5, 6, 7, 9], float)
    mean, var = gp.predict(post, "tv_se", jnp.asarray(xq), jnp.asarray(tq), jnp.zeros((7, 0)))

    # (1 - eps)^(|dt|/2) = exp(-|dt| / L) with L = 2 / -log(1 - eps): a Matern-1/2 kernel on t.
    big = 1e9
    lt = 2.0 / -np.log(1 - 0.2)
    k = (
        kernels.ConstantKernel(1.3, "fixed")
        * kernels.RBF([0.3, 0.7, big], "fixed")
        * kernels.Matern([big, big, lt], "fixed", nu=0.5)
    )
    jitter = gp.JITTER * 1.3
    ref = sklearn_gp.GaussianProcessRegressor(k, alpha=0.05 + jitter, optimizer=None)
    ref.fit(np.c_[x, t], y)
    m_ref, s_ref = ref.predict(np.c_[xq, tq], return_std=True)
    np.testing.assert_allclose(mean, m_ref, atol=2e-4)
    np.testing.assert_allclose(np.sqrt(var), s_ref, atol=2e-4)
    lml = gp.log_marginal_likelihood(p, "tv_se", data)
    np.testing.assert_allclose(lml, ref.log_marginal_likelihood_value_, rtol=1e-4)


def _np_mixed_kernel(p, a, b):
    (xa, ta, ca), (xb, tb, cb) = a, b
    ls = np.asarray(p.lengthscale, np.float64)
    d2 = (((xa[:, None, :] - xb[None, :, :]) / ls) ** 2).sum(-1)
    dt = np.abs(ta[:, None] - tb[None, :])
    kxt = float(p.signal_var) * np.exp(-0.5 * d2) * (1 - float(p.eps)) ** (dt / 2)
    kc = float(p.cat_var) * (ca[:, None, :] == cb[None, :, :]).mean(-1)
    kct = kc * (1 - float(p.eps_cat)) ** (dt / 2)
    lam = float(p.lam)
    return (1 - lam) * (kxt + kct) + lam * kxt * kct


def _np_lml(p, x, t, c, y):
    k = _np_mixed_kernel(p, (x, t, c), (x, t, c))
    k += np.eye(len(y)) * (float(p.noise_var) + gp.JITTER * np.mean(np.diag(k)))
    sign, logdet = np.linalg.slogdet(k)
    return -0.5 * y @ np.linalg.solve(k, y) - 0.5 * logdet - 0.5 * len(y) * np.log(2 * np.pi)


def test_mixed_posterior_matches_numpy():
    x, t, c, y = _toy(m=2)
    p = _params(2)
    post = gp.condition(p, "tv_mixed", gp.make_data(x, t, y, c))
    xq, tq, cq = x[:5] + 0.05, t[:5] + 1, (c[:5] + 1) % 3
    mean, var = gp.predict(post, "tv_mixed", jnp.asarray(xq), jnp.asarray(tq), jnp.asarray(cq))
    k = _np_mixed_kernel(p, (x, t, c), (x, t, c))
    k += np.eye(len(y)) * (0.05 + gp.JITTER * np.mean(np.diag(k)))
    ks = _np_mixed_kernel(p, (xq, tq, cq), (x, t, c))
    kss = _np_mixed_kernel(p, (xq, tq, cq), (xq, tq, cq))
    np.testing.assert_allclose(mean, ks @ np.linalg.solve(k, y), atol=2e-4)
    np.testing.assert_allclose(var, np.diag(kss - ks @ np.linalg.solve(k, ks.T)), atol=2e-4)


def test_lml_gradients_match_finite_differences():
    x, t, c, y = _toy(n=16, m=1)
    data = gp.make_data(x, t, y, c)
    bounds = gp.GPBounds()
    raw = gp.unconstrain(_params(2), bounds)
    grad = jax.grad(
        lambda r: gp.log_marginal_likelihood(gp.constrain(r, bounds), "tv_mixed", data)
    )(raw)

    def f(r):  # float64 numpy reference, through the same bijection
        return _np_lml(gp.constrain(r, bounds), x, t, c, y)

    h = 1e-3
    for name in gp.KernelParams._fields:
        base = np.asarray(getattr(raw, name), np.float64)
        g = np.asarray(getattr(grad, name))
        for idx in np.ndindex(base.shape):
            up, dn = base.copy(), base.copy()
            up[idx] += h
            dn[idx] -= h
            fd = (
                f(raw._replace(**{name: jnp.asarray(up)}))
                - f(raw._replace(**{name: jnp.asarray(dn)}))
            ) / (2 * h)
            assert g[idx] == pytest.approx(fd, rel=2e-2, abs=2e-3), name


def test_fit_improves_lml_and_learns_forgetting():
    rng = np.random.default_rng(0)
    n_rounds, per = 8, 6
    t = np.repeat(np.arange(n_rounds), per).astype(float)
    x = rng.uniform(size=(len(t), 1))
    # The optimum moves every round, so a function of x alone fits badly: eps must grow.
    moving = np.sin(8 * (x[:, 0] - 0.15 * t)) + 0.05 * rng.normal(size=len(t))
    still = np.sin(8 * x[:, 0]) + 0.05 * rng.normal(size=len(t))
    fits = {}
    for name, y in (("moving", moving), ("still", still)):
        data = gp.make_data(x, t, (y - y.mean()) / y.std())
        start = gp.default_params(1)
        p, lml = gp.fit(jax.random.key(0), data, "tv_se")
        assert float(lml) > float(gp.log_marginal_likelihood(start, "tv_se", data)) + 1.0
        fits[name] = p
    assert float(fits["moving"].eps) > 5 * float(fits["still"].eps)
    assert float(fits["still"].noise_var) < 0.05


def test_pending_points_reduce_std_where_they_are():
    x, t, _, y = _toy(n=12, d=1)
    data = gp.make_data(x, t, y)
    p = _params(1, lengthscale=jnp.asarray([0.1]))
    post = gp.condition(p, "tv_se", data)
    pend_x = np.array([[0.5]])
    tq = np.array([t.max() + 1])
    aug = gp.make_data(np.r_[x, pend_x], np.r_[t, tq], np.r_[y, 0.0])
    post_aug = gp.condition(p, "tv_se", aug)
    q = jnp.asarray([[0.5], [0.5 + 0.6]])
    tqq = jnp.asarray([tq[0], tq[0]])
    _, v0 = gp.predict(post, "tv_se", q, tqq, jnp.zeros((2, 0)))
    _, v1 = gp.predict(post_aug, "tv_se", q, tqq, jnp.zeros((2, 0)))
    assert float(v1[0]) < 0.5 * float(v0[0])  # at the pending point
    assert float(v1[1]) == pytest.approx(float(v0[1]), rel=1e-2)  # six length scales away


def test_select_batch_spreads_points_and_beta_schedule():
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 0.3, size=(8, 1))  # data only on the left
    data = gp.make_data(np.c_[x, np.zeros(8)], np.zeros(8), np.zeros(8), capacity=32)
    p = _params(2, lengthscale=jnp.asarray([0.08, 1.0]))
    args = ("tv_se", 1, jnp.zeros((3, 1)), jnp.asarray(1.0), jnp.zeros((3, 0), jnp.int32))
    us, _ = select_batch(jax.random.key(0), p, data, *args, beta_t(20.0))
    us = np.asarray(us)[:, 0]
    assert np.all((us >= 0) & (us <= 1))
    # The mean is flat, so UCB follows the standard deviation: away from the data, and
    # (GP-BUCB) each later point away from the ones already pending.
    assert np.all(us > 0.35)
    assert np.min(np.abs(us[:, None] - us[None, :]) + np.eye(3)) > 0.1
    # With a peaked mean the mean wins: every choice sits near the peak at 0.7.
    xs = np.linspace(0, 1, 30)[:, None]
    peaked = gp.make_data(
        np.c_[xs, np.zeros(30)], np.zeros(30), 3 * np.exp(-((xs[:, 0] - 0.7) ** 2) / 0.005)
    )
    us, _ = select_batch(jax.random.key(1), p, peaked, *args, jnp.asarray(1e-4))
    np.testing.assert_allclose(np.asarray(us)[:, 0], 0.7, atol=0.03)
    assert float(beta_t(20)) == pytest.approx(0.2 + np.log(0.4 * 20), rel=1e-6)
    assert float(beta_t(1)) == pytest.approx(0.1)  # floored where c1 + log(c2 t) < 0.1


def test_bad_bounds_are_rejected():
    with pytest.raises(ValueError, match="lengthscale"):
        gp.GPBounds(lengthscale=(1.0, 0.5))
    with pytest.raises(ValueError, match="noise_var"):
        gp.GPBounds(noise_var=(0.0, 1.0))
    with pytest.raises(ValueError, match="kind"):
        gp.fit(jax.random.key(0), gp.make_data(np.zeros((2, 1)), np.zeros(2), np.zeros(2)), "rbf")
