"""The optional dependencies each command needs, checked before the command starts.

``openended COMMAND ...`` looks here first (before any run directory is made): a command whose
options need a package that is not installed ends with one line naming the package and the
``pip install 'openended[EXTRA]'`` that brings it, exit code 2. The check finds modules without
importing them (``importlib.util.find_spec``), so it costs nothing when they are there.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
from collections.abc import Callable
from pathlib import Path

# module -> the package pip installs it from
PACKAGES: dict[str, str] = {
    "gymnasium": "gymnasium",
    "Box2D": "box2d",
    "sklearn": "scikit-learn",
    "mujoco": "mujoco",
    "dm_control": "dm-control",
}
UED = [("gymnasium", "ued"), ("Box2D", "ued")]
MUJOCO = [("gymnasium", "mujoco"), ("mujoco", "mujoco")]


def _option(argv: list[str], flag: str, default: str) -> str:
    """``flag``'s value in ``argv``; on ``--resume``, the saved run's value is the default."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument(flag, default=None)
    pre.add_argument("--out", default=None)
    pre.add_argument("--resume", action="store_true")
    known, _ = pre.parse_known_args(argv)
    value = getattr(known, flag.lstrip("-").replace("-", "_"))
    if value is not None:
        return value
    if known.resume and known.out:
        try:
            saved = json.loads((Path(known.out) / "config.json").read_text())["config"]
            return str(saved.get(flag.lstrip("-").replace("-", "_"), default))
        except (OSError, ValueError, KeyError, TypeError):
            pass
    return default


Needs = list[tuple[str, str]]


def _walker(argv: list[str]) -> Needs:
    alp = _option(argv, "--algo", "accel") == "alp-gmm"
    return UED + ([("sklearn", "ued")] if alp else [])


def _rp1(argv: list[str]) -> Needs:
    return [] if _option(argv, "--task", "pendulum") == "pendulum" else MUJOCO


def _cascade(argv: list[str]) -> Needs:
    walker = _option(argv, "--env", "fourrooms") == "walker"
    return [("dm_control", "mujoco"), ("mujoco", "mujoco")] if walker else []


def _recipe(argv: list[str]) -> Needs:
    preset = _option(argv, "--preset", "tiny")
    task = _option(argv, "--task", "halfcheetah" if preset == "benchmark" else "pendulum")
    return MUJOCO if task == "halfcheetah" else []


def _train(argv: list[str]) -> Needs:
    env = _option(argv, "--env", "maze")
    return _walker(argv) if env == "bipedalwalker" else UED if env == "carracing" else []


NEEDS: dict[str, Callable[[list[str]], Needs]] = {
    "train": _train,
    "walker": _walker,
    "carracing": lambda argv: UED,
    "rp1": _rp1,
    "cascade": _cascade,
    "recipe": _recipe,
}
"""Command -> the (module, extra) pairs its options need, from the arguments after the command
name."""


def installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def missing(command: str, argv: list[str]) -> str | None:
    """The one-line message for the first module ``command argv`` needs that is missing, or
    None when everything is there (or when only help is asked for)."""
    if command not in NEEDS or {"-h", "--help"} & set(argv):
        return None
    for module, extra in NEEDS[command](argv):
        if not installed(module):
            package = PACKAGES[module]
            return (
                f"openended {command}: error: this run needs {package} (module {module}), which "
                f"is not installed; install it with: pip install 'openended[{extra}]'"
            )
    return None
