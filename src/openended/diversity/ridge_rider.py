"""Ridge Rider (thesis sec. 5.4, Algorithm 7), with the full Hessian or matrix-free.

From a saddle (ideally the maximally invariant saddle, MIS), Ridge Rider branches into replicas
that each follow one eigenvector of the Hessian with negative eigenvalue (a "ridge"), in both
directions. A replica steps ``theta <- theta - alpha * e``, recomputes the spectrum, and keeps
following the eigenvector that overlaps most with its previous one (UpdateRidge). The step size
is the largest (halving from twice the previous one) whose new ridge still overlaps the old by at
least ``delta_break`` and which lowers the loss; when no step size above ``alpha_min`` does, the
ride ends (EndRide) and the end point branches again (GetRidges). The search order over the
archive of unexplored ridges is BFS, DFS or best-first (lowest loss first). Each ride carries a
fingerprint: the (eigenvalue rank, sign) chosen at every branching point on its way.

A ride is one jitted `lax.while_loop`; only the archive bookkeeping runs on the host. With
`hessian="exact"` every tried step costs one Hessian plus one `eigh` (O(dim^2) memory, O(dim^3)
time); with `hessian="lanczos"` it costs `lanczos_iters` Hessian-vector products (forward-over-
reverse autodiff, never forming H) and a small tridiagonal eigenproblem, so memory and time grow
linearly with dim. GetRidges then uses block Lanczos (block size N), which, unlike single-vector
Lanczos, also finds repeated eigenvalues (symmetric subtrees make them). `hessian="auto"` (the
default) is exact up to `exact_max_dim` parameters and matrix-free above. `ridges="random"`
replaces the eigenvectors with random unit vectors that are never updated: the thesis'
ablation that shows following the Hessian matters.

The search between rides is an explicit `SearchState` (`init_search`, `ride_next`); a saved one
(`ridge_rider_io`) passed back to `ridge_rider(state=...)` resumes it exactly.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import heapq
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from openended.rl.optim import build_optimizer

ARCHIVES = ("bfs", "dfs", "best")
RIDGE_KINDS = ("hessian", "random")
HESSIAN_MODES = ("auto", "exact", "lanczos")
# Why a ride ended.
END_RIDGE_LOST, END_NO_IMPROVEMENT, END_MAX_STEPS, END_BUDGET, END_POSITIVE = 1, 2, 3, 4, 5
END_REASONS = {
    END_RIDGE_LOST: "ridge lost (overlap < delta_break)",
    END_NO_IMPROVEMENT: "no improvement",
    END_MAX_STEPS: "max ride steps",
    END_BUDGET: "iteration budget spent",
    END_POSITIVE: "curvature no longer negative",
}


@dataclass(frozen=True)
class RidgeRiderConfig:
    n_ridges: int = 6
    """GetRidges: follow the N most negative eigenvalues (each in both directions)."""
    alpha_max: float = 1.0
    """Largest step size tried."""
    alpha_min: float = 1e-3
    """Halving stops below this; the ride then ends."""
    delta_break: float = 0.95
    """EndRide when the best overlap |<e_old, e_new>| falls below this."""
    improve_tol: float = 0.0
    """A step must lower the loss by more than this to count as an improvement."""
    neg_tol: float = 1e-6
    """Eigenvalues below -max(neg_tol, neg_tol_rel * scale) count as negative curvature."""
    neg_tol_rel: float = 1e-3
    """The curvature tolerance relative to the problem's scale: `scale` is |most negative
    eigenvalue| at theta_start (the MIS). An absolute 1e-6 never fits a sigmoid policy, whose
    curvature only decays like exp(-|logit|) towards a deterministic optimum: on the tree MDP no
    end point was ever a minimum, so every ride branched again and the archive grew to thousands
    of ridges. Scaling by the start's curvature makes the test invariant to the loss' units."""
    max_ride_steps: int = 500
    iterations: int = 100_000
    """Total iterations (one per tried step, i.e. per Hessian + eigh, and per GetRidges)."""
    archive: str = "bfs"
    max_depth: int = 64
    max_archive: int = 10_000
    """Keep at most this many unexplored ridges (0: unbounded); beyond it, the entries that
    ChooseFromArchive would pop last are dropped (BFS: the newest, DFS: the oldest, best-first:
    the highest loss) and counted in `SearchState.dropped`. Each entry is a parameter vector, so
    this bounds a search's memory (the thesis has no bound; BFS pushes ~12 ridges per ride and
    pops one)."""
    """Do not branch below this many branching points."""
    end_on_positive_curvature: bool = False
    descent_only: bool = True
    """Away from a saddle (non-zero gradient) only the sign of a ridge that descends to first
    order is explored; at a saddle both signs are (thesis: "from a saddle, one can explore in
    opposite directions along any negative EVec")."""
    descent_tol: float = 1e-6
    ridges: str = "hessian"
    """"hessian" (Ridge Rider) or "random" (random unit vectors, kept fixed along a ride)."""
    polish_steps: int = 0
    """Gradient-descent steps from each ride's end point to the solution it leads to (the
    thesis: once no negative curvature is left, "gradient descent could be performed to find a
    local optimum"). Each step counts one iteration of the budget."""
    polish_lr: float = 1.0
    hessian: str = "auto"
    """"exact": full Hessian and eigh; "lanczos": Hessian-vector products only (the scalable
    version): UpdateRidge uses the Ritz pairs of a Lanczos run started from the old ridge,
    GetRidges those of a block Lanczos run from random vectors; "auto": exact when the problem
    has at most `exact_max_dim` parameters, lanczos otherwise."""
    exact_max_dim: int = 128
    """"auto" switches to matrix-free above this many parameters. Measured on the tree MDP
    (docs/benchmarks.md): below ~100 parameters an exact step is as cheap and resolves
    near-degenerate eigenspaces exactly; at 255 it is already ~50-1000x slower than Lanczos."""
    lanczos_iters: int = 30
    """Lanczos iterations (Hessian-vector products) per UpdateRidge."""
    ridge_blocks: int = 8
    """Block-Lanczos iterations of GetRidges (each n_ridges Hessian-vector products)."""
    degenerate_tol: float = 0.0
    """UpdateRidge treats eigenvalues within this relative distance of the best-overlapping one
    as one eigenspace and follows the projection of the old ridge onto it. Symmetries make
    eigenvalues repeat (sec. 5.4.1); a step splits them slightly and the individual eigenvectors
    rotate arbitrarily inside the space, which a plain max-overlap would call a lost ridge."""
    record_paths: bool = False
    """Keep every accepted point of every ride (for pictures of low-dimensional problems)."""
    seed: int = 0
    """Seeds the random ridges (ridges="random") and the start vectors of the matrix-free
    GetRidges. `openended ridge-rider --problem tree` also draws the tree's leaf rewards from
    it: another seed is another tree."""

    def __post_init__(self) -> None:
        if self.archive not in ARCHIVES:
            raise ValueError(f"archive must be one of {ARCHIVES}, got {self.archive!r}")
        if self.ridges not in RIDGE_KINDS:
            raise ValueError(f"ridges must be one of {RIDGE_KINDS}, got {self.ridges!r}")
        if self.hessian not in HESSIAN_MODES:
            raise ValueError(f"hessian must be one of {HESSIAN_MODES}, got {self.hessian!r}")
        if self.hessian != "exact" and self.lanczos_iters < self.n_ridges:
            raise ValueError(
                f"lanczos_iters ({self.lanczos_iters}) must be >= n_ridges ({self.n_ridges})"
            )
        if self.hessian != "exact" and self.ridge_blocks < 2:
            raise ValueError(f"ridge_blocks must be >= 2, got {self.ridge_blocks}")
        if self.n_ridges < 1:
            raise ValueError(f"n_ridges must be >= 1, got {self.n_ridges}")
        if not 0.0 < self.delta_break <= 1.0:
            raise ValueError(f"delta_break must be in (0, 1], got {self.delta_break}")
        if not 0.0 < self.alpha_min <= self.alpha_max:
            raise ValueError(
                f"need 0 < alpha_min <= alpha_max, got {self.alpha_min}, {self.alpha_max}"
            )
        if self.iterations < 1 or self.max_ride_steps < 1:
            raise ValueError(
                f"iterations ({self.iterations}) and max_ride_steps ({self.max_ride_steps}) "
                "must be >= 1"
            )
        if self.max_archive < 0:
            raise ValueError(f"max_archive must be >= 0 (0: unbounded), got {self.max_archive}")
        if self.neg_tol < 0 or self.neg_tol_rel < 0:
            raise ValueError(
                f"neg_tol ({self.neg_tol}) and neg_tol_rel ({self.neg_tol_rel}) must be >= 0"
            )


@dataclass
class Ride:
    """One followed ridge: where it started and ended, and how it got there."""

    ride_id: int
    parent: int | None
    """The ride whose end point this one branched from (None: branched from the MIS)."""
    fingerprint: tuple[tuple[int, int], ...]
    """(eigenvalue rank, sign) at each branching point, rank 0 = most negative."""
    start_loss: float
    end_loss: float
    eigenvalue: float
    """The ridge's eigenvalue where the ride ended."""
    steps: int
    iterations: int
    reason: str
    theta_end: np.ndarray
    theta_solution: np.ndarray
    """theta_end after `polish_steps` of gradient descent (theta_end itself when 0)."""
    is_minimum: bool = False
    """No eigenvalue below the curvature tolerance at the end point (a local minimum or a flat
    region); False when the budget ran out before the end point's spectrum was computed."""
    path: np.ndarray | None = None


@dataclass
class RidgeRiderResult:
    rides: list[Ride] = field(default_factory=list)
    iterations: int = 0
    archive_left: int = 0
    archive_dropped: int = 0

    @property
    def end_points(self) -> list[np.ndarray]:
        return [r.theta_end for r in self.rides]

    @property
    def solutions(self) -> list[np.ndarray]:
        return [r.theta_solution for r in self.rides]

    @property
    def minima(self) -> list[Ride]:
        return [r for r in self.rides if r.is_minimum]


# -- GetRidges ------------------------------------------------------------------------------


def get_ridges(
    hess: jax.Array, n: int, neg_tol: float = 1e-6
) -> list[tuple[int, int, np.ndarray, float]]:
    """The N most negative eigenpairs of a Hessian, each in both directions.

    Returns (rank, sign, sign * e, eigenvalue) for rank 0 (most negative) upwards; only strictly
    negative eigenvalues (below -neg_tol) are ridges.
    """
    w, v = jnp.linalg.eigh(hess)  # ascending
    return ritz_ridges(np.asarray(w), np.asarray(v), n, neg_tol)


def ritz_ridges(w: np.ndarray, v: np.ndarray, n: int, neg_tol: float = 1e-6):
    """GetRidges from (approximate) eigenpairs given as ascending values and column vectors."""
    out = []
    for rank in range(min(n, len(w))):
        if w[rank] >= -neg_tol:
            break
        for sign in (1, -1):
            out.append((rank, sign, sign * v[:, rank], float(w[rank])))
    return out


def _random_ridges(rng: np.random.Generator, dim: int, n: int):
    out = []
    for rank in range(n):
        u = rng.normal(size=dim)
        u /= np.linalg.norm(u)
        for sign in (1, -1):
            out.append((rank, sign, sign * u, float("nan")))
    return out


# -- Hessian-vector products and Lanczos (the approximate version) -----------------------


def hvp(loss_fn: Callable[[jax.Array], jax.Array], theta: jax.Array, v: jax.Array) -> jax.Array:
    """H(theta) v by forward-over-reverse autodiff, without forming H."""
    return jax.jvp(jax.grad(loss_fn), (theta,), (v,))[1]


def lanczos(
    matvec: Callable[[jax.Array], jax.Array], v0: jax.Array, num_iters: int
) -> tuple[jax.Array, jax.Array]:
    """Ritz values (ascending) and Ritz vectors [dim, num_iters] of a symmetric operator.

    Lanczos with full reorthogonalisation (num_iters is small: the extreme eigenpairs, which are
    the ones Ridge Rider needs, converge first). A breakdown (an invariant subspace found early)
    leaves zero rows, whose Ritz pairs are then spurious zeros; the caller only takes negative
    eigenvalues below a tolerance.
    """
    dim = v0.shape[0]
    q0 = v0 / jnp.linalg.norm(v0)

    def body(carry, i):
        basis, q, q_prev, beta_prev = carry
        w = matvec(q) - beta_prev * q_prev
        a = w @ q
        w = w - a * q
        w = w - basis.T @ (basis @ w)  # full reorthogonalisation (twice is enough)
        w = w - basis.T @ (basis @ w)
        b = jnp.linalg.norm(w)
        q_next = jnp.where(b > 1e-6, w / jnp.maximum(b, 1e-30), 0.0)
        basis = basis.at[i + 1].set(q_next)
        return (basis, q_next, q, b), (a, b)

    basis = jnp.zeros((num_iters + 1, dim), q0.dtype).at[0].set(q0)
    (basis, *_), (alphas, betas) = jax.lax.scan(
        body, (basis, q0, jnp.zeros_like(q0), jnp.float32(0.0)), jnp.arange(num_iters)
    )
    t = jnp.diag(alphas) + jnp.diag(betas[:-1], 1) + jnp.diag(betas[:-1], -1)
    w, s = jnp.linalg.eigh(t)
    ritz = basis[:num_iters].T @ s
    ritz = ritz / jnp.maximum(jnp.linalg.norm(ritz, axis=0, keepdims=True), 1e-30)
    return w, ritz


def _orthonormalise_against(basis: jax.Array, w: jax.Array) -> jax.Array:
    """Columns of w made orthonormal and orthogonal to the (zero-padded) columns of basis."""
    for _ in range(2):  # twice is enough (Kahan / Parlett)
        w = w - basis @ (basis.T @ w)
        w = w - basis @ (basis.T @ w)
        w, _ = jnp.linalg.qr(w)
    return w


def block_lanczos(
    matvec: Callable[[jax.Array], jax.Array], v0: jax.Array, num_blocks: int
) -> tuple[jax.Array, jax.Array]:
    """Ritz values (ascending) and vectors [dim, b * num_blocks] from a block Krylov space.

    Starts from the b columns of v0 [dim, b], applies the operator to b vectors at a time
    (vmapped), keeps the basis fully orthonormal and does Rayleigh-Ritz with the stored
    products (T = Q^T H Q), so no three-term recurrence can lose orthogonality. A block of b
    vectors resolves eigenvalues of multiplicity up to b, which single-vector Lanczos cannot
    (its Krylov space meets each eigenspace in one direction only).
    """
    dim, b = v0.shape
    num_blocks = max(1, min(num_blocks, dim // b))  # the basis cannot outgrow the space
    k = b * num_blocks
    matmat = jax.vmap(matvec, in_axes=1, out_axes=1)
    q0, _ = jnp.linalg.qr(v0)

    def body(carry, i):
        basis, hbasis, q = carry
        hq = matmat(q)
        basis = jax.lax.dynamic_update_slice(basis, q, (0, i * b))
        hbasis = jax.lax.dynamic_update_slice(hbasis, hq, (0, i * b))
        return (basis, hbasis, _orthonormalise_against(basis, hq)), None

    zeros = jnp.zeros((dim, k), q0.dtype)
    (basis, hbasis, _), _ = jax.lax.scan(body, (zeros, zeros, q0), jnp.arange(num_blocks))
    t = basis.T @ hbasis
    w, s = jnp.linalg.eigh((t + t.T) / 2)
    return w, basis @ s


# -- one ride (jitted) ---------------------------------------------------------------------


@functools.lru_cache(maxsize=32)
def _compiled(loss_fn: Callable[..., jax.Array], cfg: RidgeRiderConfig, dim: int):
    """Jitted ride / Hessian / gradient / polish for one loss, shared by every call with the
    same loss function and config (extra loss arguments are traced, so e.g. every tree of one
    depth reuses one compilation)."""
    ride = jax.jit(_make_ride(loss_fn, cfg, dim))
    if cfg.hessian == "lanczos":
        hess = jax.jit(
            lambda t, v0, *args: block_lanczos(
                lambda v: hvp(lambda x: loss_fn(x, *args), t, v), v0, cfg.ridge_blocks
            )
        )
    else:
        hess = jax.jit(jax.hessian(loss_fn))
    grad = jax.jit(jax.grad(loss_fn))
    loss = jax.jit(loss_fn)
    polish = jax.jit(
        lambda t, args: gradient_descent(
            lambda x: loss_fn(x, *args), t, cfg.polish_lr, cfg.polish_steps
        )
    )
    return ride, hess, grad, loss, polish


def _make_ride(loss_fn_args: Callable[..., jax.Array], cfg: RidgeRiderConfig, dim: int):
    def ride_with_args(theta, e, lam, budget, args):
        loss_fn = lambda x: loss_fn_args(x, *args)
        return _ride_body(loss_fn, cfg, dim)(theta, e, lam, budget)

    return ride_with_args


def _ride_body(loss_fn: Callable[[jax.Array], jax.Array], cfg: RidgeRiderConfig, dim: int):
    hess_fn = jax.hessian(loss_fn) if cfg.hessian == "exact" else None
    follow_hessian = cfg.ridges == "hessian"
    path_len = cfg.max_ride_steps if cfg.record_paths else 1

    def update_ridge(theta, e):
        """UpdateRidge: the eigenvector of H(theta) with maximal overlap, sign-aligned to e."""
        if not follow_hessian:
            return e, jnp.float32(jnp.nan), jnp.float32(1.0)
        if cfg.hessian == "lanczos":
            # Lanczos started from the old ridge: the Ritz vector overlapping it most.
            w, v = lanczos(lambda u: hvp(loss_fn, theta, u), e, cfg.lanczos_iters)
        else:
            w, v = jnp.linalg.eigh(hess_fn(theta))
        ov = v.T @ e
        j = jnp.argmax(jnp.abs(ov))
        if cfg.degenerate_tol <= 0:
            return v[:, j] * jnp.sign(ov[j]), w[j], jnp.abs(ov[j])
        near = jnp.abs(w - w[j]) <= cfg.degenerate_tol * jnp.maximum(jnp.abs(w[j]), 1e-6)
        c = jnp.where(near, ov, 0.0)
        proj = v @ c
        norm = jnp.linalg.norm(proj)
        lam = jnp.sum(w * c**2) / jnp.maximum(jnp.sum(c**2), 1e-30)
        return proj / jnp.maximum(norm, 1e-30), lam, norm

    def try_step(theta, e, loss0, alpha, iters, budget):
        """Halve alpha until the step keeps the ridge and lowers the loss, or alpha < min."""

        def body(c):
            alpha, _, _, _, _, _, iters, _ = c
            th = theta - alpha * e
            e_new, lam, ov = update_ridge(th, e)
            loss = loss_fn(th)
            ok = (ov >= cfg.delta_break) & (loss < loss0 - cfg.improve_tol)
            # Keep the ridge diagnosis of the last try for the end reason.
            return (alpha * jnp.where(ok, 1.0, 0.5), th, e_new, lam, ov, loss, iters + 1, ok)

        def cond(c):
            alpha, *_, iters, ok = c
            return (~ok) & (alpha >= cfg.alpha_min) & (iters < budget)

        init = (alpha, theta, e, jnp.float32(0.0), jnp.float32(0.0), loss0, iters, False)
        alpha, th, e_new, lam, ov, loss, iters, ok = jax.lax.while_loop(cond, body, init)
        return alpha, th, e_new, lam, ov, loss, iters, ok

    def ride(theta, e, lam, budget):
        loss0 = loss_fn(theta)
        path = jnp.zeros((path_len, dim), theta.dtype)

        def cond(c):
            return c[-1] == 0

        def body(c):
            theta, e, lam, loss, alpha, iters, steps, path, _ = c
            a_try = jnp.minimum(2.0 * alpha, cfg.alpha_max)
            a_new, th, e_new, lam_new, ov, loss_new, iters, ok = try_step(
                theta, e, loss, a_try, iters, budget
            )
            steps_new = steps + ok.astype(jnp.int32)
            if cfg.record_paths:
                path = jnp.where(ok, path.at[jnp.minimum(steps, path_len - 1)].set(th), path)
            theta = jnp.where(ok, th, theta)
            e = jnp.where(ok, e_new, e)
            lam = jnp.where(ok, lam_new, lam)
            loss = jnp.where(ok, loss_new, loss)
            reason = jnp.int32(0)
            lost = ov < cfg.delta_break
            reason = jnp.where(~ok & lost, END_RIDGE_LOST, reason)
            reason = jnp.where(~ok & ~lost, END_NO_IMPROVEMENT, reason)
            if cfg.end_on_positive_curvature and follow_hessian:
                reason = jnp.where(ok & (lam >= 0), END_POSITIVE, reason)
            reason = jnp.where(
                (reason == 0) & (steps_new >= cfg.max_ride_steps), END_MAX_STEPS, reason
            )
            reason = jnp.where((reason == 0) & (iters >= budget), END_BUDGET, reason)
            return (theta, e, lam, loss, a_new, iters, steps_new, path, reason)

        init = (theta, e, lam, loss0, jnp.float32(cfg.alpha_max / 2), 0, 0, path, jnp.int32(0))
        theta, e, lam, loss, _, iters, steps, path, reason = jax.lax.while_loop(cond, body, init)
        return theta, e, lam, loss0, loss, iters, steps, path, reason

    return ride


# -- the search (Algorithm 7) ---------------------------------------------------------------
#
# The host side of the search is explicit state (`SearchState`: archive, rides so far,
# iteration count, RNG), advanced one ride at a time by `ride_next`. `ridge_rider` runs it to
# the end; passing a saved state back in continues a search exactly where it stopped, so a
# checkpointed run (between rides) gives the same rides as an uninterrupted one.


class _Archive:
    """ChooseFromArchive: FIFO (BFS), LIFO (DFS) or lowest loss first (best-first).

    Entries are (loss, insertion number, item); the insertion number breaks loss ties in
    best-first in push order and lets the exact container order be saved and restored."""

    def __init__(self, kind: str, entries: list | None = None, pushed: int = 0):
        self.kind = kind
        entries = list(entries or [])
        self._q: Any = entries if kind == "best" else collections.deque(entries)
        self._n = pushed

    def push(self, loss: float, item: Any) -> None:
        entry = (loss, self._n, item)
        if self.kind == "best":
            heapq.heappush(self._q, entry)
        else:
            self._q.append(entry)
        self._n += 1

    def truncate(self, cap: int) -> int:
        """Drop the entries that would be popped last until at most `cap` remain."""
        extra = len(self._q) - cap
        if cap <= 0 or extra <= 0:
            return 0
        if self.kind == "best":
            self._q = heapq.nsmallest(cap, self._q)  # sorted, hence already a heap
        else:
            for _ in range(extra):
                # BFS pops from the left, so the newest (right) come last; DFS the reverse.
                self._q.pop() if self.kind == "bfs" else self._q.popleft()
        return extra

    def pop(self) -> Any:
        if self.kind == "best":
            return heapq.heappop(self._q)[2]
        return (self._q.popleft() if self.kind == "bfs" else self._q.pop())[2]

    def entries(self) -> list:
        """The entries in container order (a heap's list order for best-first)."""
        return list(self._q)

    @property
    def pushed(self) -> int:
        return self._n

    def __len__(self) -> int:
        return len(self._q)


@dataclass
class SearchState:
    """Everything Algorithm 7 carries from one ride to the next (host-side, checkpointable
    with `ridge_rider_io`). Archive items are (ridge, eigenvalue, fingerprint, parent):
    a ridge starts at its parent ride's end point, or at `theta_start` when parent is None."""

    config: RidgeRiderConfig
    """The config with `hessian` resolved; a resumed search must use the same one."""
    theta_start: np.ndarray
    start_loss: float
    archive: _Archive
    rides: list[Ride]
    iterations: int
    rng: np.random.Generator
    curvature_tol: float = 0.0
    """Eigenvalues below -curvature_tol are negative curvature (see `neg_tol_rel`)."""
    dropped: int = 0
    """Archived ridges dropped by `max_archive`."""

    def finished(self) -> bool:
        return not len(self.archive) or self.iterations >= self.config.iterations

    def result(self) -> RidgeRiderResult:
        return RidgeRiderResult(list(self.rides), self.iterations, len(self.archive), self.dropped)


class _Problem(NamedTuple):
    """The jitted pieces of one search, with the loss' extra arguments bound."""

    ride: Callable
    ridges_at: Callable[[jax.Array, np.random.Generator, float], tuple[list, float]]
    """GetRidges at theta: (ridges, the smallest eigenvalue found; NaN for random ridges)."""
    polish: Callable[[jax.Array], jax.Array]
    loss: Callable[[jax.Array], jax.Array]


def _problem(loss_fn: Callable[..., jax.Array], cfg: RidgeRiderConfig, dim: int, args: tuple):
    # iterations, seed and archive never enter the compiled code: one compilation for all values.
    ride_c, hess_c, grad_c, loss_c, polish_c = _compiled(
        loss_fn,
        replace(cfg, iterations=1, seed=0, archive="bfs", max_archive=0, neg_tol=0, neg_tol_rel=0),
        dim,
    )

    def ridges_at(theta, rng, tol):
        w_min = float("nan")
        if cfg.ridges == "random":
            out = _random_ridges(rng, dim, cfg.n_ridges)
        elif cfg.hessian == "lanczos":
            v0 = jnp.asarray(rng.normal(size=(dim, cfg.n_ridges)), jnp.float32)
            w, v = (np.asarray(x) for x in hess_c(theta, v0, *args))
            out, w_min = ritz_ridges(w, v, cfg.n_ridges, tol), float(w[0])
        else:
            w, v = (np.asarray(x) for x in jnp.linalg.eigh(hess_c(theta, *args)))
            out, w_min = ritz_ridges(w, v, cfg.n_ridges, tol), float(w[0])
        if cfg.descent_only:
            # The step is theta - alpha * e, which descends to first order iff <g, e> >= 0.
            g = np.asarray(grad_c(theta, *args))
            out = [r for r in out if float(g @ r[2]) >= -cfg.descent_tol]
        # Rides run in float32; casting here keeps every archived ridge in one dtype.
        return [(rank, sign, np.asarray(e, np.float32), lam) for rank, sign, e, lam in out], w_min

    return _Problem(
        ride=lambda th, e, lam, budget: ride_c(th, e, lam, budget, args),
        ridges_at=ridges_at,
        polish=lambda th: polish_c(th, args),
        loss=lambda th: loss_c(th, *args),
    )


def init_search(
    loss_fn: Callable[..., jax.Array],
    theta_start: jax.Array,
    cfg: RidgeRiderConfig = RidgeRiderConfig(),
    args: tuple = (),
) -> SearchState:
    """GetRidges at `theta_start` (the MIS): the state before the first ride."""
    theta_start = jnp.asarray(theta_start, jnp.float32)
    dim = theta_start.shape[0]
    cfg = replace(cfg, hessian=resolve_hessian(cfg, dim))
    prob = _problem(loss_fn, cfg, dim, args)
    rng = np.random.default_rng(cfg.seed)
    start_loss = float(prob.loss(theta_start))
    archive = _Archive(cfg.archive)
    # The curvature scale is the start's (the MIS is where the search's curvature is largest);
    # the ridges kept here use the absolute floor, which the relative tolerance only raises.
    ridges, w_min = prob.ridges_at(theta_start, rng, cfg.neg_tol)
    tol = cfg.neg_tol
    if np.isfinite(w_min):
        tol = max(cfg.neg_tol, cfg.neg_tol_rel * abs(min(w_min, 0.0)))
        ridges = [r for r in ridges if r[3] < -tol]
    for rank, sign, e, lam in ridges:
        archive.push(start_loss, (e, lam, ((rank, sign),), None))
    dropped = archive.truncate(cfg.max_archive)
    return SearchState(cfg, np.asarray(theta_start), start_loss, archive, [], 1, rng, tol, dropped)


def ride_next(loss_fn: Callable[..., jax.Array], state: SearchState, args: tuple = ()) -> Ride:
    """Pop one ridge, ride it, archive its children; `state` is advanced in place."""
    cfg = state.config
    prob = _problem(loss_fn, cfg, state.theta_start.shape[0], args)
    e, lam, fp, parent = state.archive.pop()
    theta = state.theta_start if parent is None else state.rides[parent].theta_end
    left = cfg.iterations - state.iterations
    out = prob.ride(theta, jnp.asarray(e, jnp.float32), jnp.float32(lam), left)
    theta_end, _, lam_end, loss0, loss_end, iters, steps, path, reason = out
    state.iterations += int(iters)
    theta_sol = theta_end
    if cfg.polish_steps:
        theta_sol = prob.polish(theta_end)
        state.iterations += cfg.polish_steps
    children, is_minimum = [], False
    if state.iterations < cfg.iterations:
        children, w_min = prob.ridges_at(theta_end, state.rng, state.curvature_tol)
        state.iterations += 1
        is_minimum = cfg.ridges == "hessian" and bool(w_min >= -state.curvature_tol)
    ride = Ride(
        ride_id=len(state.rides),
        parent=parent,
        fingerprint=fp,
        start_loss=float(loss0),
        end_loss=float(loss_end),
        eigenvalue=float(lam_end),
        steps=int(steps),
        iterations=int(iters),
        reason=END_REASONS.get(int(reason), "?"),
        theta_end=np.asarray(theta_end),
        theta_solution=np.asarray(theta_sol),
        is_minimum=is_minimum,
        path=np.asarray(path[: int(steps)]) if cfg.record_paths else None,
    )
    state.rides.append(ride)
    if len(fp) < cfg.max_depth:
        for rank, sign, e_c, lam_c in children:
            state.archive.push(ride.end_loss, (e_c, lam_c, (*fp, (rank, sign)), ride.ride_id))
        state.dropped += state.archive.truncate(cfg.max_archive)
    return ride


def ridge_rider(
    loss_fn: Callable[..., jax.Array],
    theta_start: jax.Array,
    cfg: RidgeRiderConfig = RidgeRiderConfig(),
    on_ride: Callable[[Ride], None] | None = None,
    args: tuple = (),
    state: SearchState | None = None,
    after_ride: Callable[[SearchState], None] | None = None,
) -> RidgeRiderResult:
    """Run Algorithm 7 from `theta_start` (the MIS) until the archive is empty or the budget
    is spent. `loss_fn(theta, *args)` maps a flat parameter vector to a scalar loss; pass data
    through `args` (not a closure) to reuse compilations across problems of one shape.

    `state`: continue a search from a saved `SearchState` (same loss, args, theta_start and
    config, which are checked) instead of starting afresh. `on_ride(ride)` sees each new ride;
    `after_ride(state)` sees the state once that ride's children are archived, the point at
    which a checkpoint is consistent.
    """
    if state is None:
        state = init_search(loss_fn, theta_start, cfg, args)
    else:
        check_resumable(loss_fn, theta_start, cfg, args, state)
    while not state.finished():
        ride = ride_next(loss_fn, state, args)
        if on_ride is not None:
            on_ride(ride)
        if after_ride is not None:
            after_ride(state)
    return state.result()


def check_resumable(loss_fn, theta_start, cfg, args, state: SearchState) -> None:
    theta_start = np.asarray(theta_start, np.float32)
    cfg = replace(cfg, hessian=resolve_hessian(cfg, theta_start.shape[0]))
    if cfg != state.config:
        diffs = [
            f"{k}: saved {v!r}, given {getattr(cfg, k)!r}"
            for k, v in dataclasses.asdict(state.config).items()
            if getattr(cfg, k) != v
        ]
        raise ValueError(f"cannot resume a Ridge Rider search with another config: {diffs}")
    if theta_start.shape != state.theta_start.shape or not np.array_equal(
        theta_start, state.theta_start
    ):
        raise ValueError("cannot resume a Ridge Rider search from another theta_start")
    dim = theta_start.shape[0]
    loss = float(_problem(loss_fn, cfg, dim, args).loss(jnp.asarray(theta_start)))
    if loss != state.start_loss:
        raise ValueError(
            f"cannot resume: the loss at theta_start is {loss}, the saved search had "
            f"{state.start_loss} (another loss function or other loss arguments?)"
        )


# -- the maximally invariant saddle --------------------------------------------------------


def find_mis(
    loss_fn: Callable[[jax.Array], jax.Array],
    entropy_fn: Callable[[jax.Array], jax.Array] | None,
    theta0: jax.Array,
    lam: float = 1.0,
    steps: int = 2000,
    lr: float = 1e-2,
) -> jax.Array:
    """theta_MIS = argmin |grad L(theta)| - lam * H(pi_theta) (thesis sec. 5.4.1), by Adam.

    With `entropy_fn=None` (or lam=0) this is plain gradient-norm minimisation, which converges
    to a nearby critical point (saddle, maximum or minimum) of L.
    """
    grad_fn = jax.grad(loss_fn)

    def objective(theta):
        g = grad_fn(theta)
        obj = jnp.sqrt(jnp.sum(g**2) + 1e-12)
        if entropy_fn is not None and lam:
            obj = obj - lam * entropy_fn(theta)
        return obj

    opt = build_optimizer(lr)

    @jax.jit
    def run(theta):
        def step(c, _):
            theta, s = c
            g = jax.grad(objective)(theta)
            upd, s = opt.update(g, s, theta)
            return (optax.apply_updates(theta, upd), s), None

        (theta, _), _ = jax.lax.scan(step, (theta, opt.init(theta)), None, length=steps)
        return theta

    return run(jnp.asarray(theta0, jnp.float32))


def gradient_descent(
    loss_fn: Callable[[jax.Array], jax.Array], theta0: jax.Array, lr: float, steps: int
) -> jax.Array:
    """`steps` plain gradient-descent steps (a baseline; vmap it over restarts)."""
    g = jax.grad(loss_fn)

    def step(theta, _):
        return theta - lr * g(theta), None

    return jax.lax.scan(step, theta0, None, length=steps)[0]


def resolve_hessian(cfg: RidgeRiderConfig, dim: int) -> str:
    """The Hessian mode actually used for a problem with `dim` parameters."""
    if cfg.hessian != "auto":
        return cfg.hessian
    return "exact" if dim <= cfg.exact_max_dim else "lanczos"


def replace(cfg: RidgeRiderConfig, **kw: Any) -> RidgeRiderConfig:
    return dataclasses.replace(cfg, **kw)
