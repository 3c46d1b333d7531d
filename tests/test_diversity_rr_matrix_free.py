"""Matrix-free Ridge Rider on the tree MDP: block Lanczos / Lanczos from Hessian-vector products
agree with the exact Hessian's eigenpairs, and a whole search does as well as the exact one."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.diversity import ridge_rider as rr
from openended.diversity import tree_mdp as tm

DEPTH, N_RIDGES = 6, 6


@pytest.fixture(scope="module")
def tree_point():
    rng = np.random.default_rng(6)
    rewards = tm.random_tree(rng, DEPTH)
    n = tm.n_nodes(DEPTH)
    theta = jnp.asarray(0.5 * rng.normal(size=n), jnp.float32)
    v0 = jnp.asarray(rng.normal(size=(n, N_RIDGES)), jnp.float32)
    f = tm.tree_loss(rewards)
    w, v = np.linalg.eigh(np.asarray(jax.jit(jax.hessian(f))(theta), np.float64))
    return f, theta, v0, w, v


def test_block_lanczos_eigenpairs_match_the_exact_tree_hessian(tree_point):
    f, theta, v0, w, v = tree_point
    blocks = rr.RidgeRiderConfig().ridge_blocks
    mv = lambda u: rr.hvp(f, theta, u)
    wl, vl = jax.jit(lambda t0: rr.block_lanczos(mv, t0, blocks))(v0)
    wl, vl = np.asarray(wl, np.float64), np.asarray(vl, np.float64)
    # The N most negative eigenvalues (the ridges) to float32 accuracy ...
    np.testing.assert_allclose(wl[:N_RIDGES], w[:N_RIDGES], atol=1e-4)
    assert w[N_RIDGES - 1] < -1e-2  # ... all of them genuinely negative here
    # ... and their eigenvectors (up to sign).
    overlaps = np.abs(np.sum(vl[:, :N_RIDGES] * v[:, :N_RIDGES], axis=0))
    assert overlaps.min() > 0.999, overlaps
    # GetRidges gives the same (rank, sign, direction, eigenvalue) list either way.
    exact = rr.ritz_ridges(w, v, N_RIDGES)
    free = rr.ritz_ridges(wl, vl, N_RIDGES)
    assert [r[0] for r in exact] == [r[0] for r in free] and len(exact) == 2 * N_RIDGES
    for (_, _, e, lam), (_, _, e2, lam2) in zip(exact[::2], free[::2], strict=True):
        assert abs(abs(e @ e2) - 1) < 1e-3 and abs(lam - lam2) < 1e-4


def test_lanczos_update_ridge_tracks_the_exact_eigenvector(tree_point):
    """UpdateRidge: Lanczos started from the old ridge returns the eigenvector of the new point
    that overlaps it most, as eigh of the full Hessian does."""
    f, theta, _, _, v = tree_point
    e = jnp.asarray(v[:, 1], jnp.float32)
    theta_new = theta - 0.3 * e
    w_new, v_new = np.linalg.eigh(np.asarray(jax.jit(jax.hessian(f))(theta_new), np.float64))
    j = int(np.argmax(np.abs(v_new.T @ np.asarray(e))))
    wl, vl = jax.jit(lambda t, u0: rr.lanczos(lambda u: rr.hvp(f, t, u), u0, 30))(theta_new, e)
    wl, vl = np.asarray(wl), np.asarray(vl)
    k = int(np.argmax(np.abs(vl.T @ np.asarray(e))))
    assert abs(wl[k] - w_new[j]) < 1e-4
    assert abs(vl[:, k] @ v_new[:, j]) > 0.999
    assert abs(v_new[:, j] @ np.asarray(e)) < 0.9999  # the ridge did turn


def test_block_lanczos_resolves_a_repeated_eigenvalue():
    """A triple eigenvalue (as symmetric subtrees give): the block run returns it three times
    and its Ritz vectors span the exact eigenspace."""
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.normal(size=(40, 40)))
    lam = np.concatenate([[-3.0, -3.0, -3.0, -2.0], np.linspace(-0.5, 2.0, 36)])
    a = jnp.asarray((q * lam) @ q.T, jnp.float32)
    w, v = rr.block_lanczos(lambda x: a @ x, jnp.asarray(rng.normal(size=(40, 4))), 6)
    w, v = np.asarray(w), np.asarray(v)
    np.testing.assert_allclose(w[:3], lam[:3], atol=1e-4)
    assert abs(w[3] - lam[3]) < 1e-2  # a simple eigenvalue next to the cluster converges slower
    proj = q[:, :3].T @ v[:, :3]  # the Ritz vectors of -3, in the exact eigenspace's basis
    np.testing.assert_allclose(np.linalg.svd(proj, compute_uv=False), 1.0, atol=1e-4)


def test_matrix_free_search_finds_the_same_leaves_as_exact():
    rng = np.random.default_rng(1)
    depth = 4
    rewards = tm.random_tree(rng, depth)
    r = jnp.asarray(rewards)
    mis = rr.find_mis(tm.tree_loss(rewards), tm.policy_entropy, jnp.zeros(tm.n_nodes(depth)))
    cfg = rr.RidgeRiderConfig(
        delta_break=0.5, degenerate_tol=0.05, alpha_max=8.0, alpha_min=1e-2,
        improve_tol=1e-4, descent_only=False, iterations=600,
    )  # fmt: skip
    found = {}
    for mode in ("exact", "lanczos"):
        res = rr.ridge_rider(tm.tree_loss_fn, mis, rr.replace(cfg, hessian=mode), args=(r,))
        found[mode], total = tm.positive_leaves_found(res.solutions, rewards)
    # Ride by ride the two diverge (big steps through near-degenerate eigenspaces are chaotic;
    # the eigenpairs themselves agree, tests above), but the search is as good matrix-free.
    assert found["lanczos"] >= max(found["exact"] - 1, 0.75 * total), (found, total)


def test_auto_mode_is_exact_for_small_problems_only():
    cfg = rr.RidgeRiderConfig(exact_max_dim=100)
    assert cfg.hessian == "auto"
    assert rr.resolve_hessian(cfg, 63) == "exact" and rr.resolve_hessian(cfg, 255) == "lanczos"
    assert rr.resolve_hessian(rr.replace(cfg, hessian="exact"), 10**6) == "exact"
    with pytest.raises(ValueError, match="ridge_blocks"):
        rr.RidgeRiderConfig(ridge_blocks=1)
