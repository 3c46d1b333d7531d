"""One compiled UED trainer per config across the runs of a test file.

A trainer (``UEDTrainer``, ``PAIREDTrainer``) holds a config and jitted functions only: every
bit of run state goes through the state it returns, and the budget (``total_steps``,
``total_updates``), the learning curve (``curve_every``, ``curve_episodes``) and the evaluation
(``eval_suite``, ``eval_episodes``) are read by the job, never by the trainer. So a run, its
resume and a resume with a bigger budget can share one trainer and compile once, and a test of
resuming costs the steps it trains rather than another compile of the same program.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest

from openended.ued import experiment


@contextmanager
def shared_trainers(cache: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """While active, ``TrainJob`` gets its trainer from ``cache``, keyed by the config without
    the job-side fields above (a domain instance given to the job bypasses the cache)."""
    real = experiment.make_trainer

    def cached(cfg: Any, domain: Any = None) -> Any:
        if domain is not None:
            return real(cfg, domain)
        job_side = dict(total_steps=None, total_updates=None, curve_every=0, curve_episodes=0)
        job_side.update(eval_suite=(), eval_episodes=0)
        key = repr(dataclasses.replace(cfg, **job_side))
        if key not in cache:
            cache[key] = real(cfg)
        return cache[key]

    mp = pytest.MonkeyPatch()
    mp.setattr(experiment, "make_trainer", cached)
    try:
        yield cache
    finally:
        mp.undo()
