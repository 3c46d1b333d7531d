"""ALP-GMM: a teacher for continuous level parameters (Portelas et al., 2019; thesis ch. 4's
BipedalWalker baseline).

The teacher keeps every level it proposed with the return the student got on it. A new
level's *absolute learning progress* is ``|r_new - r_old|``, ``r_old`` being the return on the
nearest earlier level in parameter space: where the student's return changes, it is learning.
Every ``fit_rate`` levels, Gaussian mixtures with 2..``max_k`` components are fitted to the
most recent ``fit_rate`` points of ``[params, ALP]`` and the one with the lowest AIC is kept.
Levels are then drawn by picking a component with probability proportional to its mean ALP and
sampling the parameters from it (clipped to the bounds); a fraction ``random_ratio`` of levels,
and all of them until the first fit, are uniform in the bounds.

It runs on the host (numpy + scikit-learn) between rollouts: the fits are a few ms for a few
hundred points, and the student's rollouts dominate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from openended.checks import check_integers


@dataclass(frozen=True)
class ALPGMMConfig:
    """Defaults are Portelas et al.'s (TeachMyAgent)."""

    fit_rate: int = 250
    """Levels between two fits; also the window of recent points each fit sees."""
    random_ratio: float = 0.2
    max_k: int = 11
    seed: int = 0


class ALPGMM:
    def __init__(self, low: np.ndarray, high: np.ndarray, cfg: ALPGMMConfig | None = None):
        self.cfg = cfg = cfg or ALPGMMConfig()
        self.low = np.asarray(low, np.float64)
        self.high = np.asarray(high, np.float64)
        if self.low.ndim != 1 or self.low.shape != self.high.shape:
            raise ValueError(
                f"low and high must be 1-D of one length, got {self.low.shape}, {self.high.shape}"
            )
        if not np.all(self.high > self.low):
            bad = np.nonzero(~(self.high > self.low))[0].tolist()
            raise ValueError(f"need high > low in every dimension; not so in dimensions {bad}")
        check_integers((("fit_rate", cfg.fit_rate), ("max_k", cfg.max_k)), 2)
        if not 0.0 <= cfg.random_ratio <= 1.0:
            raise ValueError(f"random_ratio={cfg.random_ratio} is invalid: allowed [0, 1]")
        self.rng = np.random.default_rng(cfg.seed)
        self.params: list[np.ndarray] = []  # every level proposed and played, in order
        self.returns: list[float] = []
        self.alps: list[float] = []
        self.gmm = None
        self._since_fit = 0

    @property
    def dim(self) -> int:
        return self.low.shape[0]

    def _uniform(self, n: int) -> np.ndarray:
        return self.rng.uniform(self.low, self.high, (n, self.dim))

    def sample(self, n: int = 1) -> np.ndarray:
        """``n`` level parameter vectors, float64[n, dim]."""
        if self.gmm is None:
            return self._uniform(n)
        out = self._uniform(n)
        use_gmm = self.rng.uniform(size=n) >= self.cfg.random_ratio
        k = int(use_gmm.sum())
        if k:
            alp_means = np.maximum(self.gmm.means_[:, -1], 0.0)
            p = alp_means / alp_means.sum() if alp_means.sum() > 0 else None
            comps = self.rng.choice(len(alp_means), size=k, p=p)
            d = self.dim
            draws = np.stack(
                [
                    self.rng.multivariate_normal(
                        self.gmm.means_[c, :d], self.gmm.covariances_[c][:d, :d]
                    )
                    for c in comps
                ]
            )
            # Back from the unit cube the mixture is fitted in.
            out[use_gmm] = self.low + draws * (self.high - self.low)
        return np.clip(out, self.low, self.high)

    def _unit(self, x: np.ndarray) -> np.ndarray:
        return (x - self.low) / (self.high - self.low)

    def update(self, params: np.ndarray, returns: np.ndarray) -> None:
        """Record the returns the student got on levels ``params`` (float[n, dim], float[n])."""
        params = np.atleast_2d(np.asarray(params, np.float64))
        returns = np.atleast_1d(np.asarray(returns, np.float64))
        if params.shape != (returns.shape[0], self.dim):
            raise ValueError(
                f"params of shape {params.shape} and returns of shape {returns.shape} do not "
                f"match: need [n, {self.dim}] and [n]"
            )
        if not np.all(np.isfinite(returns)):
            raise ValueError("returns must be finite")
        for p, r in zip(params, returns):
            if self.params:
                past = self._unit(np.asarray(self.params))
                nearest = int(np.argmin(np.sum((past - self._unit(p)) ** 2, axis=1)))
                alp = abs(r - self.returns[nearest])
            else:
                alp = 0.0
            self.params.append(p)
            self.returns.append(float(r))
            self.alps.append(alp)
            self._since_fit += 1
            if self._since_fit >= self.cfg.fit_rate:
                self._fit()
                self._since_fit = 0

    def state_dict(self) -> dict:
        """Everything :meth:`sample` and :meth:`update` read, as plain data (for checkpoints)."""
        return {
            "rng": self.rng.bit_generator.state,
            "params": np.asarray(self.params, np.float64).reshape(-1, self.dim),
            "returns": np.asarray(self.returns, np.float64),
            "alps": np.asarray(self.alps, np.float64),
            "since_fit": self._since_fit,
            "gmm": None
            if self.gmm is None
            else {"means": self.gmm.means_, "covariances": self.gmm.covariances_},
        }

    def load_state_dict(self, d: dict) -> None:
        self.rng.bit_generator.state = d["rng"]
        self.params = list(np.asarray(d["params"], np.float64))
        self.returns = [float(r) for r in d["returns"]]
        self.alps = [float(a) for a in d["alps"]]
        self._since_fit = int(d["since_fit"])
        # Sampling reads only the fitted means and covariances; the next fit replaces them.
        g = d["gmm"]
        self.gmm = None if g is None else _Mixture(g["means"], g["covariances"])

    def _fit(self) -> None:
        from sklearn.mixture import GaussianMixture

        w = self.cfg.fit_rate
        x = np.concatenate(
            [self._unit(np.asarray(self.params[-w:])), np.asarray(self.alps[-w:])[:, None]], 1
        )
        best, best_aic = None, np.inf
        for k in range(2, min(self.cfg.max_k, len(x) - 1) + 1):
            gmm = GaussianMixture(
                n_components=k, covariance_type="full", random_state=self.cfg.seed
            ).fit(x)
            aic = gmm.aic(x)
            if aic < best_aic:
                best, best_aic = gmm, aic
        self.gmm = best


@dataclass(frozen=True)
class _Mixture:
    """The parts of a fitted ``GaussianMixture`` that :meth:`ALPGMM.sample` uses."""

    means_: np.ndarray
    covariances_: np.ndarray
