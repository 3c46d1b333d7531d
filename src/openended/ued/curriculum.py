"""The curriculum core shared by every UED loop: what DR, PLR, Robust PLR and ACCEL decide.

Thesis Algorithms 5 and 6 make the same few decisions whatever the environment, so they live
here once and every loop asks them: the jitted trainer (:mod:`openended.ued.train`, where the
answers are traced arrays), the host curator for Python simulators
(:mod:`openended.ued.host_curator`, CarRacing and BipedalWalker, where they are Python values),
and any trainer a user writes.

- **The replay decision**: a replay once the buffer holds ``min_fill_size`` levels, with
  probability ``replay_prob``; ACCEL edits right after every replay (its parents are the levels
  just replayed).
- **The no-gradient rule** (Robust PLR, ACCEL): the student trains on replayed levels only; DR
  and PLR also train on new ones. Edited levels are never trained on.
- **Replay sampling**: PLR's rank or proportional prioritisation with staleness
  (:func:`openended.ued.buffer.sample`).
- **Curation**: a replayed level's score is refreshed in its slot; a new or edited level is
  offered to the buffer (replace-the-lowest, duplicates refreshed or rejected).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.ued import buffer as lb

NEW, REPLAY, EDIT = 0, 1, 2
KINDS = ("new", "replay", "edit")
BUFFER_ALGOS = ("plr", "robust-plr", "accel")
"""The algorithms that keep a level buffer (DR, ALP-GMM and the teachers keep none)."""


def min_fill_size(min_fill: float, buffer_size: int) -> int:
    """Levels the buffer must hold before a replay: ``ceil(min_fill * buffer_size)``, >= 1."""
    return max(1, int(math.ceil(min_fill * buffer_size)))


@dataclass(frozen=True)
class Curriculum:
    """One algorithm's rules with its curriculum settings (``ued.*``)."""

    algo: str
    replay_prob: float = 0.5
    min_fill: int = 1
    """Levels the buffer must hold before a replay (see :func:`min_fill_size`)."""
    prioritization: str = "rank"
    temperature: float = 0.3
    staleness_coef: float = 0.3

    @classmethod
    def from_config(cls, algo: str, ued: Any) -> Curriculum:
        """From a config's ``ued`` group (any object with ``replay_prob``, ``min_fill``,
        ``buffer_size``, ``temperature``, ``staleness_coef`` and, optionally,
        ``prioritization``, default rank)."""
        return cls(
            algo=algo,
            replay_prob=ued.replay_prob,
            min_fill=min_fill_size(ued.min_fill, ued.buffer_size),
            prioritization=getattr(ued, "prioritization", "rank"),
            temperature=ued.temperature,
            staleness_coef=ued.staleness_coef,
        )

    @property
    def uses_buffer(self) -> bool:
        return self.algo in BUFFER_ALGOS

    @property
    def train_on_new(self) -> bool:
        """Whether the student trains on new levels (DR, PLR) or only scores them."""
        return self.algo in ("dr", "plr")

    @property
    def edits(self) -> bool:
        return self.algo == "accel"

    def can_replay(self, buffer: lb.LevelBuffer) -> jax.Array:
        return buffer.size >= self.min_fill

    def next_kind(self, after_replay: Any, can_replay: Any, coin: Callable[[], Any]) -> Any:
        """NEW, REPLAY or EDIT for the next levels. ``coin()`` is the Bernoulli(replay_prob)
        draw. With Python booleans (a host loop) the coin is drawn only when a replay is
        possible, so a host loop's random stream is consumed only then; with arrays (inside
        jit) the answer is a traced int32."""
        if not self.uses_buffer:
            return NEW if isinstance(can_replay, (bool, np.bool_)) else jnp.asarray(NEW, jnp.int32)
        if isinstance(can_replay, (bool, np.bool_)):
            if self.edits and after_replay:
                return EDIT
            return REPLAY if can_replay and coin() else NEW
        kind = jnp.where(coin() & can_replay, REPLAY, NEW)
        if self.edits:
            kind = jnp.where(after_replay, EDIT, kind)
        return kind.astype(jnp.int32)

    def trains(self, kind: int) -> bool:
        """Whether the student trains on a rollout of this (static) kind."""
        return kind == REPLAY or (kind == NEW and self.train_on_new)

    def sample(
        self, buffer: lb.LevelBuffer, key: jax.Array, n: int
    ) -> tuple[lb.LevelBuffer, jax.Array, Any]:
        """``n`` replay levels: ``(buffer, slots, levels)``."""
        return lb.sample(buffer, key, n, self.prioritization, self.temperature, self.staleness_coef)


def rescore(
    buffer: lb.LevelBuffer,
    slots: jax.Array,
    scores: jax.Array,
    extras: Mapping[str, jax.Array] | None = None,
) -> lb.LevelBuffer:
    """Replayed levels' new scores (and extras) into their slots."""
    return lb.update(buffer, slots, scores, extras)


def offer(
    buffer: lb.LevelBuffer,
    levels: Any,
    scores: jax.Array,
    extras: Mapping[str, jax.Array] | None = None,
    refresh_duplicates: bool = False,
) -> lb.LevelBuffer:
    """New or edited levels offered to the buffer (each enters if its score earns a slot)."""
    return lb.insert(buffer, levels, scores, extras, refresh_duplicates=refresh_duplicates)[0]


def curate(
    buffer: lb.LevelBuffer, levels: Any, slots: np.ndarray, scores: np.ndarray
) -> lb.LevelBuffer:
    """A host batch whose levels are replayed (``slots >= 0``) or new (``-1``): the replayed
    ones rescored, then the new ones offered, in batch order."""
    slots, scores = np.asarray(slots), np.asarray(scores, np.float32)
    replayed = slots >= 0
    if replayed.any():
        buffer = rescore(buffer, jnp.asarray(slots[replayed]), jnp.asarray(scores[replayed]))
    if (~replayed).any():
        new = jnp.asarray(np.asarray(levels)[~replayed], jnp.float32)
        buffer = offer(buffer, new, jnp.asarray(scores[~replayed]))
    return buffer
