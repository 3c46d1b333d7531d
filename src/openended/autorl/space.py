"""Search spaces: continuous (optionally log-scale) and categorical hyperparameters.

A population's hyperparameters are a dict of arrays, one entry per name, each of shape ``[B]``:
floats for continuous ones, integer choice indices for categorical ones. That dict is the
``hparams`` pytree the trainers take, so it goes straight into ``vmap``. Schedulers work in the
unit cube: ``to_unit`` maps each continuous value to ``[0, 1]`` (linearly, or in log space for
``log=True``), ``from_unit`` maps back.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Continuous:
    name: str
    low: float
    high: float
    log: bool = False

    def __post_init__(self) -> None:
        lo, hi = self.low, self.high
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"hyperparameter {self.name!r}: bounds ({lo}, {hi}) must be finite")
        if not lo < hi:
            raise ValueError(f"hyperparameter {self.name!r}: low={lo} must be < high={hi}")
        if self.log and lo <= 0:
            raise ValueError(
                f"hyperparameter {self.name!r}: log-scale bounds must be > 0, got low={lo}"
            )


@dataclass(frozen=True)
class Categorical:
    name: str
    choices: tuple[Any, ...]

    def __post_init__(self) -> None:
        if len(self.choices) < 1:
            raise ValueError(f"hyperparameter {self.name!r}: needs at least one choice")
        if len(set(map(str, self.choices))) != len(self.choices):
            raise ValueError(f"hyperparameter {self.name!r}: duplicate choices {self.choices}")
        object.__setattr__(self, "choices", tuple(self.choices))


Param = Continuous | Categorical


class SearchSpace:
    """An ordered set of hyperparameters; continuous ones first in ``continuous``."""

    def __init__(self, params: Sequence[Param]):
        names = [p.name for p in params]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"duplicate hyperparameter names: {dup}")
        if not params:
            raise ValueError("a search space needs at least one hyperparameter")
        self.params = tuple(params)
        self.continuous = tuple(p for p in params if isinstance(p, Continuous))
        self.categorical = tuple(p for p in params if isinstance(p, Categorical))
        self.names = tuple(names)

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any]) -> SearchSpace:
        """``{"lr": (1e-5, 1e-3, "log"), "clip": (0.1, 0.5), "opt": ["adam", "sgd"]}``:
        a tuple is a continuous range (add ``"log"`` for log scale), a list the choices."""
        out: list[Param] = []
        for name, v in spec.items():
            if isinstance(v, (Continuous, Categorical)):
                out.append(v)
            elif isinstance(v, list):
                out.append(Categorical(name, tuple(v)))
            elif isinstance(v, tuple) and len(v) in (2, 3):
                log = len(v) == 3 and v[2] == "log"
                if len(v) == 3 and v[2] not in ("log", "linear"):
                    raise ValueError(f"hyperparameter {name!r}: scale {v[2]!r} not log|linear")
                out.append(Continuous(name, float(v[0]), float(v[1]), log))
            else:
                raise ValueError(
                    f"hyperparameter {name!r}: expected (low, high[, 'log']) or a list of "
                    f"choices, got {v!r}"
                )
        return cls(out)

    @property
    def dim(self) -> int:
        return len(self.continuous)

    @property
    def num_choices(self) -> tuple[int, ...]:
        return tuple(len(p.choices) for p in self.categorical)

    @property
    def num_joint(self) -> int:
        """Number of joint category combinations (the arms of the bandit)."""
        return int(np.prod(self.num_choices)) if self.categorical else 1

    def __getitem__(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(f"unknown hyperparameter {name!r}; the space has {list(self.names)}")

    def check_names(self, names: Sequence[str]) -> None:
        unknown = sorted(set(names) - set(self.names))
        missing = sorted(set(self.names) - set(names))
        if unknown or missing:
            raise ValueError(
                f"hyperparameter names do not match the search space {list(self.names)}: "
                f"unknown {unknown}, missing {missing}"
            )

    # -- unit cube ---------------------------------------------------------------------------

    def to_unit(self, hp: Mapping[str, Any]) -> np.ndarray:
        """``[B, dim]`` continuous values in the unit cube."""
        cols = []
        for p in self.continuous:
            v = np.asarray(hp[p.name], np.float64)
            if p.log:
                u = (np.log(v) - math.log(p.low)) / (math.log(p.high) - math.log(p.low))
            else:
                u = (v - p.low) / (p.high - p.low)
            cols.append(np.clip(u, 0.0, 1.0))
        n = self.batch_size(hp)
        return np.stack(cols, -1) if cols else np.zeros((n, 0))

    def from_unit(self, u: np.ndarray) -> dict[str, np.ndarray]:
        u = np.clip(np.asarray(u, np.float64), 0.0, 1.0)
        out = {}
        for i, p in enumerate(self.continuous):
            if p.log:
                v = np.exp(math.log(p.low) + u[:, i] * (math.log(p.high) - math.log(p.low)))
            else:
                v = p.low + u[:, i] * (p.high - p.low)
            out[p.name] = np.clip(v, p.low, p.high).astype(np.float32)
        return out

    def categories(self, hp: Mapping[str, Any]) -> np.ndarray:
        """``[B, m]`` choice indices."""
        n = self.batch_size(hp)
        cols = [np.asarray(hp[p.name], np.int32) for p in self.categorical]
        return np.stack(cols, -1) if cols else np.zeros((n, 0), np.int32)

    def joint_index(self, cats: np.ndarray) -> np.ndarray:
        """Flatten ``[B, m]`` category indices into one arm index per agent."""
        if not self.categorical:
            return np.zeros(len(cats), np.int32)
        return np.ravel_multi_index(tuple(np.asarray(cats).T), self.num_choices).astype(np.int32)

    def from_joint(self, idx: np.ndarray) -> np.ndarray:
        if not self.categorical:
            return np.zeros((len(idx), 0), np.int32)
        return np.stack(np.unravel_index(np.asarray(idx), self.num_choices), -1).astype(np.int32)

    def combine(self, unit: np.ndarray, cats: np.ndarray) -> dict[str, np.ndarray]:
        hp = self.from_unit(unit)
        for i, p in enumerate(self.categorical):
            hp[p.name] = np.asarray(cats[:, i], np.int32)
        return {name: hp[name] for name in self.names}

    def batch_size(self, hp: Mapping[str, Any]) -> int:
        self.check_names(list(hp))
        sizes = {np.shape(hp[n])[0] if np.ndim(hp[n]) else 1 for n in self.names}
        if len(sizes) != 1:
            raise ValueError(f"hyperparameter arrays differ in length: {sizes}")
        return sizes.pop()

    def validate(self, hp: Mapping[str, Any]) -> None:
        """Values in bounds and category indices valid, with an error naming the first bad one."""
        self.batch_size(hp)
        for p in self.continuous:
            v = np.asarray(hp[p.name], np.float64)
            # An absolute slack on the bounds' scale: a relative factor like low * (1 - 1e-6)
            # moves a negative bound inward and would reject the bound itself.
            tol = 1e-6 * max(abs(p.low), abs(p.high))
            bad = ~np.isfinite(v) | (v < p.low - tol) | (v > p.high + tol)
            if np.any(bad):
                raise ValueError(
                    f"hyperparameter {p.name!r}={v[bad][0]} outside [{p.low}, {p.high}]"
                )
        for p in self.categorical:
            v = np.asarray(hp[p.name])
            bad = (v < 0) | (v >= len(p.choices))
            if np.any(bad):
                raise ValueError(
                    f"hyperparameter {p.name!r}: index {v[bad][0]} not in 0..{len(p.choices) - 1}"
                )

    # -- sampling and display ----------------------------------------------------------------

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """``n`` configurations, uniform in the unit cube (log-uniform for log-scale ones)."""
        cats = (
            np.stack([rng.integers(0, len(p.choices), n) for p in self.categorical], -1)
            if self.categorical
            else np.zeros((n, 0), np.int32)
        )
        return self.combine(rng.uniform(size=(n, self.dim)), cats)

    def describe(self, hp: Mapping[str, Any], b: int) -> dict[str, Any]:
        """Agent ``b``'s configuration with category names instead of indices."""
        out: dict[str, Any] = {}
        for p in self.params:
            v = np.asarray(hp[p.name])[b]
            out[p.name] = p.choices[int(v)] if isinstance(p, Categorical) else float(v)
        return out

    def to_json(self) -> list[dict[str, Any]]:
        out = []
        for p in self.params:
            if isinstance(p, Continuous):
                out.append({"name": p.name, "low": p.low, "high": p.high, "log": p.log})
            else:
                out.append({"name": p.name, "choices": [str(c) for c in p.choices]})
        return out
