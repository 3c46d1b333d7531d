"""DvD core: kernel, det / log det against numpy, gradients against finite differences, and the
tabular example of thesis fig. 5.2."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import optax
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


# -- thesis fig. 5.2 ------------------------------------------------------------------------
#
# The MDP of fig. 5.2 as the text describes it: from s0, actions -1, 0, 1 (left, down, right)
# lead to s1, s2, s3 at positions x = -1, 0, 1; from there one more action a lands on the
# terminal at x + a in {-2, ..., 2}. Three of the five terminals (x = -2, 0, 2) pay the maximum
# +1, the other two 0, so the deterministic optimal policies are exactly the thesis' phi*
# (embedding [a at s0, a at the second state]). A policy is a softmax over actions at each of
# the four states; its embedding is the expected action at each of the two steps, which is
# [a0, a1] for a deterministic policy.

PHI_STAR = {(-1, -1), (-1, 1), (0, 0), (1, -1), (1, 1)}
_ACTIONS = jnp.array([-1.0, 0.0, 1.0])
_TERMINAL_REWARD = jnp.array([1.0, 0.0, 1.0, 0.0, 1.0])  # x = -2, -1, 0, 1, 2
LAMBDAS = (0.0, 0.1, 1.0, 5.0)
STARTS = 8
STEPS = 1000


def _policy(theta):
    """theta [4, 3] logits -> (expected return, embedding [2], P(terminal) [5])."""
    p = jax.nn.softmax(theta, axis=-1)
    mean_action = p @ _ACTIONS
    # P(terminal x + a) = P(second state at x) * P(a | that state): a 3 x 3 outer product
    # laid onto the 5 terminals by x + a.
    joint = p[0][:, None] * p[1:]
    p_term = jnp.zeros(5).at[jnp.arange(3)[:, None] + jnp.arange(3)[None, :]].add(joint)
    emb = jnp.stack([mean_action[0], p[0] @ mean_action[1:]])
    return p_term @ _TERMINAL_REWARD, emb, p_term


MODES = (False, True, "frozen")  # dvd.STANDARDISE, in the order _ascend stacks them


def _objective(thetas, lam, standardise):
    ret, emb, _ = jax.vmap(_policy)(thetas)
    return ret.sum() + lam * dvd.diversity(emb, 1.0, standardise)


@functools.cache
def _ascend():
    """Adam ascent of sum_i J(theta_i) + lam det K from `STARTS` random populations, for every
    standardisation and lambda: [mode, lambda, start] populations and objectives. One jitted
    call for all of them (the mode is a traced index into the three kernels)."""
    opt = optax.adam(0.1)

    def objective(th, lam, mode):
        objs = jnp.stack([_objective(th, lam, m) for m in MODES])
        return objs[mode]

    grad = jax.grad(lambda th, lam, mode: -objective(th, lam, mode))

    def run(key, lam, mode):
        th = jax.random.normal(key, (5, 4, 3))

        def step(c, _):
            th, s = c
            upd, s = opt.update(grad(th, lam, mode), s, th)
            return (optax.apply_updates(th, upd), s), None

        (th, _), _ = jax.lax.scan(step, (th, opt.init(th)), None, length=STEPS)
        return th, objective(th, lam, mode)

    # one flat batch over (mode, lambda, start), reshaped back
    shape = (len(MODES), len(LAMBDAS), STARTS)
    mode, lam, start = (x.reshape(-1) for x in np.indices(shape))
    keys = jax.random.split(jax.random.PRNGKey(0), STARTS)[start]
    th, obj = jax.jit(jax.vmap(run))(keys, jnp.asarray(LAMBDAS)[lam], jnp.asarray(mode))
    return th.reshape(*shape, *th.shape[1:]), obj.reshape(shape)


def _best_population(standardise, lam):
    """The end population of the start with the highest objective, as (embedding rounded to
    the action grid, embedding, each policy's probability of an optimal terminal)."""
    thetas, objs = _ascend()
    m, i = MODES.index(standardise), LAMBDAS.index(lam)
    best = thetas[m, i, int(jnp.argmax(objs[m, i]))]
    _, emb, p_term = jax.vmap(_policy)(best)
    emb = np.asarray(emb)
    rounded = {tuple(int(v) for v in np.round(e)) for e in emb}
    return rounded, emb, np.asarray(p_term @ _TERMINAL_REWARD)


def test_fig_5_2_det_maximiser_among_grid_populations():
    """Unstandardised, phi* is the unique det-maximiser of all 126 five-subsets of {-1,0,1}^2;
    with per-coordinate z-scores it ties with the '+' shape (a population of suboptimal
    policies), which the optimiser tests below resolve."""
    grid = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)]
    subsets = list(itertools.combinations(grid, 5))
    embs = jnp.asarray(np.array(subsets, np.float32))
    for standardise, top in ((False, 0.5387), (True, 0.7004)):
        dets = np.asarray(jax.vmap(lambda e: dvd.diversity(e, 1.0, standardise))(embs))
        order = np.argsort(-dets)
        assert set(subsets[order[0]]) == PHI_STAR or set(subsets[order[1]]) == PHI_STAR
        assert dets[order[0]] == pytest.approx(top, abs=2e-4)
    dets = np.asarray(jax.vmap(lambda e: dvd.diversity(e, 1.0, False))(embs))
    assert set(subsets[int(np.argmax(dets))]) == PHI_STAR and np.sort(dets)[-2] < 0.33


@pytest.mark.parametrize("lam", [x for x in LAMBDAS if x > 0])
def test_fig_5_2_optimiser_ends_at_the_five_optimal_policies(lam):
    """reward + lam det(K) (the thesis' kernel, no standardisation), optimised from random
    starts, ends at phi*: five distinct deterministic optimal policies."""
    rounded, emb, p_opt = _best_population(False, lam)
    assert rounded == PHI_STAR
    assert np.abs(emb - np.round(emb)).max() < 0.05 and p_opt.min() > 0.99
    assert float(dvd.diversity(jnp.asarray(emb), 1.0, False)) == pytest.approx(0.539, abs=0.01)


def test_fig_5_2_without_diversity_the_optimiser_ends_at_duplicates():
    """lam = 0: every start still solves the task, never as phi*, with det K far below phi*'s
    0.539; in several starts two policies are the same (others mix two optimal policies,
    which the expected-action embedding puts between grid points)."""
    thetas, _ = _ascend()
    duplicated = 0
    for th in thetas[MODES.index(False), LAMBDAS.index(0.0)]:
        _, emb, p_term = jax.vmap(_policy)(th)
        assert np.asarray(p_term @ _TERMINAL_REWARD).min() > 0.99
        rounded = {tuple(int(v) for v in np.round(e)) for e in np.asarray(emb)}
        assert rounded != PHI_STAR and float(dvd.diversity(emb, 1.0, False)) < 0.1
        duplicated += len(rounded) < 5
    assert duplicated >= 3


def test_fig_5_2_zscored_kernel_misleads_the_optimiser_frozen_statistics_fix_it():
    """Per-coordinate z-scoring makes det(K) invariant to rescaling each coordinate, so its
    gradient never rewards spreading out: the optimiser ends at stochastic optimal policies
    whose z-scored det beats phi*'s 0.7004. With the statistics held constant under
    differentiation (standardise="frozen", same values), it ends at phi* again."""
    phi = jnp.asarray(np.array(sorted(PHI_STAR), np.float32))
    det_phi = float(dvd.diversity(phi, 1.0, True))
    assert det_phi == pytest.approx(0.7004, abs=2e-4)
    for lam in (1.0,):
        rounded, emb, p_opt = _best_population(True, lam)
        assert p_opt.min() > 0.99 and rounded != PHI_STAR
        assert float(dvd.diversity(jnp.asarray(emb), 1.0, True)) > det_phi + 0.02
        rounded, emb, p_opt = _best_population("frozen", lam)
        assert rounded == PHI_STAR and p_opt.min() > 0.99
        assert float(dvd.diversity(jnp.asarray(emb), 1.0, True)) == pytest.approx(det_phi, abs=0.01)
    # frozen changes gradients only, never the value
    x = jnp.asarray(np.random.default_rng(5).normal(size=(5, 3)), jnp.float32)
    assert float(dvd.diversity(x, 1.0, "frozen")) == pytest.approx(
        float(dvd.diversity(x, 1.0, True))
    )
    with pytest.raises(ValueError, match="standardise must be one of"):
        dvd.diversity(x, 1.0, "global")
