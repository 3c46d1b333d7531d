"""Approximate Ridge Rider: Lanczos from Hessian-vector products, and the digits experiment."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.diversity import ridge_rider as rr


def test_lanczos_extreme_eigenpairs_match_numpy():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(60, 60))
    a = (a + a.T) / 2
    w_ref, v_ref = np.linalg.eigh(a)
    w, v = rr.lanczos(lambda x: jnp.asarray(a, jnp.float32) @ x, jnp.ones(60), 40)
    w, v = np.asarray(w), np.asarray(v)
    np.testing.assert_allclose(w[:2], w_ref[:2], rtol=1e-3, atol=1e-3)
    assert abs(v[:, 0] @ v_ref[:, 0]) > 0.999
    np.testing.assert_allclose(w[-1], w_ref[-1], rtol=1e-3)


def test_hvp_matches_hessian():
    f = lambda t: jnp.sum(jnp.sin(t) * t[::-1]) + jnp.sum(t**4)
    t = jnp.linspace(-1.0, 1.0, 7)
    v = jnp.arange(7.0)
    np.testing.assert_allclose(
        np.asarray(jax.jit(rr.hvp, static_argnums=0)(f, t, v)),
        np.asarray(jax.jit(jax.hessian(f))(t) @ v),
        rtol=1e-5,
        atol=1e-5,
    )


def test_lanczos_ridge_rider_matches_exact_on_fig_5_3_surface():
    from openended.diversity.tree_mdp import surface_loss as f

    base = rr.RidgeRiderConfig(alpha_max=0.5, alpha_min=1e-4, max_ride_steps=200, iterations=5000)
    exact = rr.ridge_rider(f, jnp.zeros(2), base)
    approx = rr.ridge_rider(
        f, jnp.zeros(2), rr.replace(base, hessian="lanczos", lanczos_iters=2, n_ridges=2)
    )
    key = lambda res: sorted(tuple(np.round(r.theta_end, 2)) for r in res.rides if r.is_minimum)
    assert key(approx) == key(exact) and len(key(exact)) == 4


def test_digits_saddle_and_lanczos_curvature():
    pytest.importorskip("sklearn", reason="the digits data set ships with scikit-learn")
    from openended.diversity import digits as dg

    hidden = 4
    data = dg.load_digits()
    theta0 = dg.saddle(data, hidden)
    f = lambda t: dg.loss_fn(t, data.x_train, data.y_train, hidden)
    assert float(jnp.linalg.norm(jax.grad(f)(theta0))) < 1e-5
    w_exact = np.linalg.eigvalsh(np.asarray(jax.jit(jax.hessian(f))(theta0)))
    v0 = jnp.asarray(np.random.default_rng(0).normal(size=theta0.shape[0]), jnp.float32)
    w, _ = rr.lanczos(lambda v: rr.hvp(f, theta0, v), v0, 20)
    assert w_exact[0] < -0.1 and float(w[0]) == pytest.approx(w_exact[0], rel=1e-3)
    # The most negative eigenvalue repeats once per hidden unit (permutation symmetry).
    assert np.sum(np.abs(w_exact - w_exact[0]) < 1e-4) == hidden


@pytest.mark.slow
def test_digits_rides_give_distinct_accurate_solutions():
    pytest.importorskip("sklearn", reason="the digits data set ships with scikit-learn")
    from openended.diversity import digits as dg

    hidden = 4
    data = dg.load_digits()
    theta0 = dg.saddle(data, hidden)
    args = (data.x_train, data.y_train)
    loss = lambda t, x, y: dg.loss_fn(t, x, y, hidden)
    g = jax.grad(lambda t: loss(t, *args))(theta0)
    assert float(jnp.linalg.norm(g)) < 1e-5  # a saddle: zero gradient ...
    w_exact = np.linalg.eigvalsh(np.asarray(jax.hessian(lambda t: loss(t, *args))(theta0)))
    assert w_exact[0] < -0.1  # ... with negative curvature
    cfg = rr.RidgeRiderConfig(
        hessian="lanczos",
        lanczos_iters=12,
        n_ridges=2,
        alpha_max=1.0,
        alpha_min=1e-2,
        improve_tol=1e-4,
        max_ride_steps=10,
        polish_steps=150,
        polish_lr=0.5,
        max_depth=1,
        neg_tol=1e-4,
        degenerate_tol=0.05,
        iterations=2000,
    )
    res = rr.ridge_rider(loss, theta0, cfg, args=args)
    # Lanczos found the most negative eigenvalue of the full Hessian.
    first = [r for r in res.rides if r.fingerprint == ((0, 1),)][0]
    assert first.steps >= 1
    sols = np.stack(res.solutions)
    accs = [float(dg.accuracy(jnp.asarray(s), data.x_test, data.y_test, hidden)) for s in sols]
    assert min(accs) > 0.8
    dis = dg.disagreement(sols, data.x_test, hidden)
    fps = [r.fingerprint[0] for r in res.rides]
    # +e and -e of one ridge are the same network up to the tanh sign symmetry ...
    for i, (rank, sign) in enumerate(fps):
        if sign == 1 and (rank, -1) in fps:
            assert dis[i, fps.index((rank, -1))] < 0.01
    # ... while different ridges lead to networks that disagree on some test digits.
    ranks = {rank: i for i, (rank, sign) in enumerate(fps) if sign == 1}
    assert len(ranks) >= 2
    pairs = [dis[ranks[a], ranks[b]] for a in ranks for b in ranks if a < b]
    assert max(pairs) > 0.01
