"""TV.EXP3.M's weight update (thesis Algorithm 13, steps 4-6) as a plain Python loop.

The bandit tests compare ``openended.autorl.bandits.exp3_update`` and the schedulers that call it
with this, so that no expected weight is computed by the code under test. gamma and alpha are
recomputed here from the thesis' formulas rather than read from ``Exp3Config``.
"""

from __future__ import annotations

import math

import numpy as np


def exp3_update_loop(weights, num_arms, plays, horizon, played, gains, p, s0) -> np.ndarray:
    """The normalised weights after one round: importance-weighted gain ``g_c / p_c`` for each
    played arm, ``w_c exp(k gamma ghat_c / C)`` outside the capped set ``S0`` (``w_c`` inside it),
    plus the share ``e alpha / C * sum_j w_j`` for every arm."""
    c_, k, t = num_arms, plays, horizon
    gamma = min(1.0, math.sqrt(c_ * math.log(c_ / k) / ((math.e - 1) * k * t)))
    alpha = 1.0 / t
    w = [float(x) for x in weights]
    total = sum(w)
    new = []
    for c in range(c_):
        ghat = min(max(float(gains[c]), 0.0), 1.0) / float(p[c]) if played[c] else 0.0
        grown = w[c] if s0[c] else w[c] * math.exp(k * gamma * ghat / c_)
        new.append(grown + math.e * alpha / c_ * total)
    s = sum(new)
    return np.array([x / s for x in new])
