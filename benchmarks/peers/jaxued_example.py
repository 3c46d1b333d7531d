"""Load one of JaxUED's example scripts as a module, with its own argparse defaults.

JaxUED's algorithms live in single-file examples (``examples/maze_dr.py``, ``maze_plr.py``)
outside its package. The peer drivers here import such a file by path and run its ``main``
from outside, so none of its code is copied. Runs in ``.venv-jaxued``, not ours.
"""

from __future__ import annotations

import importlib.util
import sys
from types import ModuleType
from typing import Any


def load_example(path: str, name: str = "jaxued_example") -> tuple[ModuleType, dict[str, Any]]:
    """The example at ``path`` as a module, and the config its ``__main__`` block would build
    from an empty command line (its defaults)."""
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up there
    # The example parses its defaults at the bottom under __main__; run that block with no
    # arguments of ours, but stop before it calls main.
    src = open(path).read()
    argv, sys.argv = sys.argv, [path]  # its parser reads sys.argv: give it none of ours
    head, sep, _ = src.partition("    # wandb.login()")
    if not sep:
        raise SystemExit(f"{path}: unexpected layout (no '# wandb.login()' line)")
    guard = 'if __name__=="__main__":'
    if guard not in head:
        raise SystemExit(f"{path}: unexpected layout (no {guard!r} line)")
    try:
        exec(compile(head.replace(guard, "if True:"), path, "exec"), mod.__dict__)
    finally:
        sys.argv = argv
    if "config" not in mod.__dict__:
        raise SystemExit(f"{path}: could not build its config from its argparse block")
    return mod, dict(mod.config)


def quiet_wandb(mod: ModuleType) -> None:
    """No wandb media: nothing is uploaded, and encoding videos is host work that the training
    loop itself does not need (the jitted rendering inside its step still runs)."""
    mod.wandb.Image = lambda *a, **k: None
    mod.wandb.Video = lambda *a, **k: None
