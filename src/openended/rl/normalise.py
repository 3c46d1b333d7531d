"""Running normalisation of host-side observations and returns."""

from __future__ import annotations

import numpy as np


class RunningNorm:
    """Normalisation by a running mean and variance (Chan et al.'s parallel update), clipped to
    [-10, 10]: the walker's observations (Kostrikov's PPO does this) and CarRacing's discounted
    returns (dcd's ``normalize_returns``) are scaled by it before PPO sees them."""

    def __init__(self, dim: int):
        self.mean, self.var, self.count = np.zeros(dim), np.ones(dim), 1e-4

    def update(self, x: np.ndarray) -> None:
        m, v, n = x.mean(0), x.var(0), x.shape[0]
        d, tot = m - self.mean, self.count + n
        self.mean = self.mean + d * n / tot
        self.var = (self.var * self.count + v * n + d**2 * self.count * n / tot) / tot
        self.count = tot

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.clip((x - self.mean) / np.sqrt(self.var + 1e-8), -10, 10).astype(np.float32)
