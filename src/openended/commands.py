"""The one CLI shape every run command shares, over :mod:`openended.driver`.

``openended <command> --out DIR [--seed N] [--resume] [--no-progress] [--no-evaluate]
[--log tensorboard|wandb ...] [<budget flag>] [config flags]``: the config's fields are
top-level flags and its nested groups keep their prefixes (``--ppo.lr``,
``--ued.replay-prob``, ``--model.hidden``). With ``--resume`` the saved config is the default of
every flag, so a flag given now that differs from the saved value is refused by the driver,
naming it, unless it is the budget. ``--log`` starts experiment trackers
(:mod:`openended.tracking`).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from openended import driver, runs


def make_command(config_cls: type, default: Any, doc: str, out_default: Path | None = None) -> type:
    """A tyro command dataclass: ``--out``, the config's flags, ``--resume`` and switches."""
    out_help = "Run directory; it must not exist yet unless --resume is given."
    out_field: tuple = ("out", Annotated[Path, tyro.conf.arg(help=out_help)])
    if out_default is not None:
        out_field = (*out_field, out_default)
    fields = [
        out_field,
        (
            "config",
            Annotated[config_cls, tyro.conf.arg(name="")],
            dataclasses.field(default_factory=lambda: default),
        ),
        (
            "resume",
            Annotated[
                bool,
                tyro.conf.arg(
                    help="Continue the run in --out from its last "
                    "checkpoint with its saved config; only the budget may "
                    "change (raised to extend a finished run)."
                ),
            ],
            False,
        ),
        ("progress", Annotated[bool, tyro.conf.arg(help="Show a progress bar.")], True),
        (
            "evaluate",
            Annotated[
                bool,
                tyro.conf.arg(
                    help="Evaluate and write eval.json, plots and the "
                    "report when the budget is reached."
                ),
            ],
            True,
        ),
        (
            "log",
            Annotated[
                tuple[Literal["tensorboard", "wandb"], ...],
                tyro.conf.arg(
                    help="Experiment trackers that get every metrics line, the config and the "
                    "pictures: tensorboard (event files in --out/tensorboard; pip install "
                    "'openended[tensorboard]'), wandb (Weights & Biases, offline unless logged "
                    "in; pip install 'openended[wandb]'). A resumed run keeps its trackers."
                ),
            ],
            (),
        ),
    ]
    cls = dataclasses.make_dataclass("Command", fields)
    cls.__doc__ = doc
    return cls


def saved_config(config_cls: type, out: Path) -> Any:
    path = Path(out) / "config.json"
    if not path.exists():
        raise runs.RunDirError(
            f"--resume given but {out} holds no run (no config.json); start a new run without "
            "--resume"
        )
    return driver.config_from_json(config_cls, runs.read_json(path)["config"])


def parse(
    prog: str,
    config_cls: type,
    default: Any,
    doc: str,
    argv: list[str],
    out_default: Path | None = None,
) -> Any:
    """Parse ``argv`` into the command; on ``--resume`` the saved config is the default."""
    command = make_command(config_cls, default, doc, out_default)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--out", type=Path)
    pre.add_argument("--resume", action="store_true")
    known, _ = pre.parse_known_args(argv)
    base = None
    if known.resume and known.out is not None and not {"-h", "--help"} & set(argv):
        base = command(out=known.out, config=saved_config(config_cls, known.out), resume=True)
    return tyro.cli(command, args=argv, default=base, prog=prog)


def run_command(
    prog: str,
    config_cls: type,
    default: Any,
    doc: str,
    make_job: Callable[[Any], driver.Job],
    argv: list[str],
    out_default: Path | None = None,
) -> int:
    """Parse, build the job, run it through the driver, print where the results are.

    Errors in the input or the run directory and non-finite stops are one line on stderr and a
    non-zero exit code (2 for bad input, 1 for a non-finite stop, 130 for Ctrl-C), never a
    traceback.
    """
    try:
        cmd = parse(prog, config_cls, default, doc, argv, out_default)
        job = make_job(cmd.config)
        # messages name the command the user typed (demo runs are train runs, say)
        job.spec = dataclasses.replace(job.spec, command=prog.removeprefix("openended "))
        res = driver.run(
            job,
            cmd.out,
            cmd.resume,
            progress=cmd.progress,
            evaluate=cmd.evaluate,
            track=tuple(cmd.log),
        )
    except (runs.RunDirError, ValueError, FloatingPointError) as e:
        return error_exit(prog, e)
    except KeyboardInterrupt:
        print(
            f"\n{prog}: interrupted; the run directory keeps its last checkpoint", file=sys.stderr
        )
        return 130
    if res.status in ("finished", "complete"):
        line = job.summary(res.result) if res.result else ""
        print(f"run directory: {res.run_dir}" + (f"  ({line})" if line else ""))
        for name in ("eval.json", "report.md"):
            if (res.run_dir / name).exists():
                print(f"  {name}: {res.run_dir / name}")
    return res.exit_code


def error_exit(prog: str, e: BaseException) -> int:
    print(f"{prog}: error: {e}", file=sys.stderr)
    return 1 if isinstance(e, FloatingPointError) else 2
