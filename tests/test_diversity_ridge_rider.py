"""Ridge Rider: known saddles and minima, the fig. 5.3 surface, archives, fingerprints, MIS."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.diversity import ridge_rider as rr
from openended.diversity import tree_mdp as tm


def quartic(theta):
    """(x^2 - 1)^2 + (y^2 - 1)^2: maximum at 0, saddles at (+-1, 0), (0, +-1), minima at
    (+-1, +-1)."""
    return (theta[0] ** 2 - 1) ** 2 + (theta[1] ** 2 - 1) ** 2


CFG = rr.RidgeRiderConfig(alpha_max=0.5, alpha_min=1e-4, max_ride_steps=200, iterations=5000)


def _near(points, targets, tol):
    return all(min(np.linalg.norm(p - t) for p in points) < tol for t in targets)


@pytest.mark.parametrize("archive", ["bfs", "dfs", "best"])
def test_finds_all_saddles_and_minima_of_a_quartic(archive):
    res = rr.ridge_rider(quartic, jnp.zeros(2), rr.replace(CFG, archive=archive))
    ends = res.end_points
    saddles = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], np.float32)
    minima = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], np.float32)
    assert _near(ends, saddles, 1e-2) and _near(ends, minima, 1e-2)
    # The first-level rides end at saddles (still negative curvature): they branched again.
    first = [r for r in res.rides if len(r.fingerprint) == 1]
    assert len(first) == 4 and not any(r.is_minimum for r in first)
    # Every second-level ride ends at a minimum with no negative curvature left.
    second = [r for r in res.rides if len(r.fingerprint) == 2]
    assert second and all(r.is_minimum for r in second)
    assert _near([r.theta_end for r in second], minima, 1e-2)
    # A child's fingerprint extends its parent's.
    for r in second:
        assert r.fingerprint[:-1] == res.rides[r.parent].fingerprint
    assert res.archive_left == 0 and res.iterations < CFG.iterations


def test_archive_orders():
    order = {}
    for archive in ("bfs", "dfs"):
        res = rr.ridge_rider(quartic, jnp.zeros(2), rr.replace(CFG, archive=archive))
        order[archive] = [len(r.fingerprint) for r in res.rides]
    assert order["bfs"] == sorted(order["bfs"])  # FIFO: level by level
    assert order["dfs"] != sorted(order["dfs"])  # LIFO: dives before finishing level 1
    res = rr.ridge_rider(quartic, jnp.zeros(2), rr.replace(CFG, archive="best", iterations=60))
    assert res.iterations <= 60 + 1


def test_fig_5_3_surface_rr_finds_global_minima_gd_does_not():
    res = rr.ridge_rider(tm.surface_loss, jnp.zeros(2), rr.replace(CFG, record_paths=True))
    ends = [r.theta_end for r in res.rides]
    assert _near(ends, tm.SURFACE_GLOBAL_MINIMA, 1e-2)
    assert _near(ends, tm.SURFACE_LOCAL_MINIMA, 1e-2)
    assert min(r.end_loss for r in res.rides) == pytest.approx(-6.25, abs=1e-3)
    assert all(r.path is not None and len(r.path) == r.steps for r in res.rides)
    # Gradient descent from random points near the origin only reaches the local minima.
    starts = jnp.asarray(np.random.default_rng(0).normal(scale=0.05, size=(32, 2)), jnp.float32)
    gd = np.asarray(jax.vmap(lambda t: rr.gradient_descent(tm.surface_loss, t, 0.05, 2000))(starts))
    assert np.all(np.abs(np.abs(gd[:, 0]) - 1) < 1e-2) and np.all(np.abs(gd[:, 1]) < 1e-2)


def test_random_directions_ablation_runs_and_differs():
    res = rr.ridge_rider(quartic, jnp.zeros(2), rr.replace(CFG, ridges="random", iterations=300))
    assert res.rides and not any(r.is_minimum for r in res.rides)
    assert all(np.isnan(r.eigenvalue) for r in res.rides)


def test_grad_norm_minimisation_finds_a_saddle():
    theta = rr.find_mis(quartic, None, jnp.array([0.9, 0.15]), lam=0.0, steps=3000, lr=1e-2)
    np.testing.assert_allclose(np.asarray(theta), [1.0, 0.0], atol=2e-2)
    w = np.linalg.eigvalsh(np.asarray(jax.hessian(quartic)(theta)))
    assert w[0] < 0 < w[1]  # a strict saddle


def test_mis_of_a_symmetric_tree_is_uniform():
    """A mirror-symmetric tree (leaves palindromic): swapping left and right everywhere is a
    symmetry, and the MIS (grad norm minus entropy) is the uniform policy theta = 0."""
    rewards = np.array([10, -1, -1, 10, 10, -1, -1, 10][::-1] + [10, -1, -1, 10, 10, -1, -1, 10])
    rewards = rewards[:16].astype(np.float32)
    assert np.array_equal(rewards, rewards[::-1])
    loss = tm.tree_loss(rewards)
    start = jnp.asarray(np.random.default_rng(0).normal(scale=0.5, size=15), jnp.float32)
    mis = rr.find_mis(loss, tm.policy_entropy, start, lam=0.5, steps=1500, lr=2e-2)
    np.testing.assert_allclose(np.asarray(mis), 0.0, atol=2e-2)
    # Not an artefact: on an asymmetric tree the same objective (same lambda) does not give
    # the uniform policy.
    skew = tm.tree_loss(np.array([10] + [-1] * 15, np.float32))
    mis2 = rr.find_mis(skew, tm.policy_entropy, start, lam=0.5, steps=1500, lr=2e-2)
    assert np.abs(np.asarray(mis2)).max() > 0.3


def test_tree_loss_and_leaf_accounting():
    rewards = tm.random_tree(np.random.default_rng(3), 3)
    theta = jnp.zeros(7)
    assert float(-tm.tree_loss(rewards)(theta)) == pytest.approx(rewards.mean(), rel=1e-5)
    # A deterministic policy reaching leaf 5 (right, left, right).
    det = np.zeros(7, np.float32)
    det[0], det[2], det[5] = -20, 20, -20
    assert int(tm.reached_leaf(jnp.asarray(det), 3)) == 5
    assert float(-tm.tree_loss(rewards)(jnp.asarray(det))) == pytest.approx(rewards[5], abs=1e-4)
    found, total = tm.positive_leaves_found([det], rewards)
    assert total == int((rewards > 0).sum()) and found == int(rewards[5] > 0)


def test_a_leaf_is_found_only_by_a_policy_that_reaches_it():
    """Strict scoring: a leaf counts when a policy reaches it with probability >= 0.5 (0.9
    side by side). The old rule credited each policy with its most probable leaf, however
    diffuse: the uniform policy (every leaf 1/8) then "found" leaf 0."""
    rewards = np.full(8, tm.NEG_REWARD, np.float32)
    rewards[[0, 5]] = tm.POS_REWARD
    uniform = np.zeros(7, np.float32)
    assert int(tm.reached_leaf(jnp.asarray(uniform), 3)) == 0  # the old rule's pick
    assert tm.positive_leaves_found([uniform], rewards) == (0, 2)
    # towards leaf 5 (right, left, right) with logits of size 1.5: P(leaf 5) = 0.818^3 = 0.55
    soft = np.zeros(7, np.float32)
    soft[0], soft[2], soft[5] = -1.5, 1.5, -1.5
    p5 = float(tm.leaf_probs(jnp.asarray(soft), 3)[5])
    assert 0.5 < p5 < 0.9
    assert tm.positive_leaves_found([uniform, soft], rewards) == (1, 2)
    assert tm.positive_leaves_found([uniform, soft], rewards, threshold=0.9) == (0, 2)
    assert list(tm.leaves_found([uniform, soft, 4 * soft], 3, 0.9)) == [-1, -1, 5]
    with pytest.raises(ValueError, match=r"threshold must be in \[0.5, 1\].*got 0.2"):
        tm.positive_leaves_found([soft], rewards, threshold=0.2)


def test_curvature_tolerance_fits_the_tree_scale():
    """At a near-deterministic optimal policy (|logit| = 6 towards the better subtree at every
    node) the tree's Hessian still has eigenvalues around -1e-4 (unreached subtrees), which the
    old absolute tolerance 1e-6 called negative curvature, so no tree end point was ever a
    minimum; the tolerance scaled by the start's curvature calls it flat."""
    depth = 4
    rewards = tm.random_tree(np.random.default_rng(7), depth)
    n = tm.n_nodes(depth)
    value = np.concatenate([np.zeros(n), rewards])
    best = np.zeros(n, np.float32)
    for i in reversed(range(n)):
        value[i] = max(value[2 * i + 1], value[2 * i + 2])
        best[i] = 6.0 if value[2 * i + 1] >= value[2 * i + 2] else -6.0
    hess = jax.jit(jax.hessian(tm.tree_loss(rewards)))
    # The scale is taken where the search starts: here the uniform policy (the MIS of a
    # symmetric tree; the benchmark's MIS gives the same order, 0.61 on this tree).
    start = jnp.zeros(n)
    cfg = rr.RidgeRiderConfig(hessian="exact")
    state = rr.init_search(tm.tree_loss_fn, start, cfg, args=(jnp.asarray(rewards),))
    w_start = np.linalg.eigvalsh(np.asarray(hess(start)))
    assert state.curvature_tol == pytest.approx(1e-3 * abs(w_start[0]), rel=1e-3)
    w_best = np.linalg.eigvalsh(np.asarray(hess(jnp.asarray(best))))
    assert -state.curvature_tol < w_best[0] < -1e-6


def test_archive_cap_drops_what_would_be_popped_last():
    """BFS with max_archive=3 drops the newest ridges: the first rides are the uncapped
    search's, the archive never holds more than 3, and every drop is counted."""
    full = rr.ridge_rider(quartic, jnp.zeros(2), rr.replace(CFG, max_archive=0))
    sizes = []
    capped = rr.ridge_rider(
        quartic,
        jnp.zeros(2),
        rr.replace(CFG, max_archive=3),
        after_ride=lambda st: sizes.append(len(st.archive)),
    )
    assert max(sizes) <= 3 and capped.archive_dropped > 0 and full.archive_dropped == 0
    assert len(capped.rides) < len(full.rides)  # a dropped ridge takes its subtree with it
    for a, b in zip(capped.rides[:3], full.rides[:3], strict=True):
        assert a.fingerprint == b.fingerprint
        np.testing.assert_allclose(a.theta_end, b.theta_end, atol=1e-6)
    with pytest.raises(ValueError, match="max_archive must be >= 0.*got -1"):
        rr.RidgeRiderConfig(max_archive=-1)


def test_config_validation():
    with pytest.raises(ValueError, match="archive"):
        rr.RidgeRiderConfig(archive="random-walk")
    with pytest.raises(ValueError, match="delta_break"):
        rr.RidgeRiderConfig(delta_break=1.5)
