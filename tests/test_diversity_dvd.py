"""DvD core: kernel, det / log det against numpy, gradients against finite differences, and the
tabular example of thesis fig. 5.2."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.diversity import dvd


def _np_kernel(emb, ls, standardise):
    e = np.asarray(emb, np.float64)
    if standardise:
        e = (e - e.mean(0)) / np.sqrt(e.var(0) + 1e-8)
    d2 = ((e[:, None, :] - e[None, :, :]) ** 2).sum(-1)
    return np.exp(-d2 / (2 * ls**2))


@pytest.mark.parametrize("standardise", [False, True])
def test_det_and_logdet_match_numpy(standardise):
    rng = np.random.default_rng(0)
    for m, width, ls in [(3, 4, 1.0), (5, 20, 2.0), (8, 6, 1.5)]:
        emb = rng.normal(size=(m, width)).astype(np.float32)
        k_ref = _np_kernel(emb, ls, standardise)
        k = np.asarray(dvd.population_kernel(jnp.asarray(emb), ls, standardise))
        np.testing.assert_allclose(k, k_ref, rtol=1e-4, atol=1e-5)
        sign, logdet_ref = np.linalg.slogdet(k_ref + 1e-6 * np.eye(m))
        assert sign > 0
        got = float(dvd.log_diversity(jnp.asarray(emb), ls, standardise))
        assert abs(got - logdet_ref) < 1e-3 * max(1.0, abs(logdet_ref))
        det = float(dvd.diversity(jnp.asarray(emb), ls, standardise))
        np.testing.assert_allclose(det, np.linalg.det(k_ref), rtol=1e-3, atol=1e-6)
        assert 0.0 <= det <= 1.0 + 1e-6  # Hadamard: det K <= prod K_ii = 1


def test_identical_policies_have_zero_diversity():
    emb = jnp.ones((4, 6)).at[1].set(2.0)  # rows 0, 2 and 3 coincide
    assert float(dvd.diversity(emb, standardise=False)) < 1e-5
    assert float(dvd.diversity(emb.at[2].set(-1.0).at[3].set(5.0), standardise=False)) > 1e-3


@pytest.mark.parametrize("fn", ["log_diversity", "diversity"])
def test_gradients_match_finite_differences(fn):
    f = getattr(dvd, fn)
    rng = np.random.default_rng(1)
    emb = rng.normal(size=(5, 4))
    with jax.enable_x64(True):
        x = jnp.asarray(emb, jnp.float64)
        g = np.asarray(jax.grad(lambda e: f(e, 1.5, True))(x))
        eps = 1e-5
        num = np.zeros_like(emb)
        for i, j in itertools.product(range(5), range(4)):
            d = np.zeros_like(emb)
            d[i, j] = eps
            hi = float(f(jnp.asarray(emb + d), 1.5, True))
            lo = float(f(jnp.asarray(emb - d), 1.5, True))
            num[i, j] = (hi - lo) / (2 * eps)
    np.testing.assert_allclose(g, num, rtol=1e-4, atol=1e-7)
    assert np.abs(g).max() > 1e-3  # a non-trivial gradient was compared


def test_lemma7_logdet_gradient_is_kinv_chain():
    """d log det K / d emb equals the chain rule through K^-1 (lemma 7), computed by hand."""
    rng = np.random.default_rng(2)
    emb = jnp.asarray(rng.normal(size=(4, 3)))
    with jax.enable_x64(True):
        emb = emb.astype(jnp.float64)
        ls = 1.3
        k = dvd.rbf_kernel(emb, ls)
        kinv = jnp.linalg.inv(k + 1e-6 * jnp.eye(4))
        # dK_ij/dx_i = -K_ij (x_i - x_j) / l^2, symmetric in (i, j).
        diff = emb[:, None, :] - emb[None, :, :]
        dk = -k[:, :, None] * diff / ls**2
        manual = 2.0 * jnp.einsum("ij,ijd->id", kinv, dk)
        auto = jax.grad(lambda e: dvd.log_diversity(e, ls, False))(emb)
        np.testing.assert_allclose(np.asarray(auto), np.asarray(manual), rtol=1e-6, atol=1e-9)


def test_embed_is_actions_on_shared_states():
    w = jnp.arange(6.0).reshape(3, 2)  # 3 linear "policies" a = s @ w_i
    states = jnp.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    emb = dvd.embed(lambda p, s: s @ p, w, states)
    assert emb.shape == (3, 3)
    np.testing.assert_allclose(np.asarray(emb[1]), [2.0, 3.0, 5.0])


def test_fig_5_2_only_phi_star_has_positive_determinant():
    """Thesis sec. 5.3.3: among populations of five optimal policies (multisets of the five
    optimal embeddings), only phi* has det K > 0, while the mean pairwise distance is larger for
    another population, e.g. phi' = {[-1,-1], [-1,1], [1,-1], [1,1], [1,1]}."""
    optimal = [(-1, -1), (-1, 1), (0, 0), (1, -1), (1, 1)]
    phi_star = tuple(optimal)
    pops = list(itertools.combinations_with_replacement(optimal, 5))
    assert len(pops) == 126
    embs = jnp.asarray(np.array(pops, np.float32))
    dets = np.asarray(jax.vmap(lambda e: dvd.diversity(e, 1.0, False))(embs))
    dists = np.asarray(jax.vmap(dvd.mean_pairwise_distance)(embs))
    positive = [p for p, d in zip(pops, dets) if d > 1e-4]
    assert positive == [phi_star]
    assert dets.max() > 0.1 and np.sort(dets)[-2] < 1e-5
    i_star = pops.index(phi_star)
    phi_prime = ((-1, -1), (-1, 1), (1, -1), (1, 1), (1, 1))
    assert dists[pops.index(phi_prime)] > dists[i_star] + 0.1
    assert pops[int(np.argmax(dists))] != phi_star
