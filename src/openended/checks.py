"""Argument checks shared across the package, with one message format: ``name=value is
invalid: allowed ...`` names the bad value and what is allowed. This module imports nothing
from the package, so environments, networks and trainers can all use it."""

from __future__ import annotations

from numbers import Integral
from typing import Any


def is_integer(value: Any) -> bool:
    """An integer (Python or NumPy) that is not a bool: ``True`` is an ``int`` in Python, but
    a count or size given as ``True`` is a mistake."""
    return isinstance(value, Integral) and not isinstance(value, bool)


def check_integers(values: tuple[tuple[str, Any], ...], minimum: int) -> None:
    """Each ``(name, value)`` must be an integer (not a bool) of at least ``minimum``."""
    for name, v in values:
        if not is_integer(v) or v < minimum:
            raise ValueError(f"{name}={v!r} is invalid: allowed an integer >= {minimum}")
