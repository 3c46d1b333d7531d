"""Experiment trackers fed by the driver, so every command has them: ``--log tensorboard`` and
``--log wandb``.

Each tracker gets what ``metrics.jsonl`` gets, row by row, at the row's ``progress`` (the
budget units done) as its step: every number in the row (nested dicts flattened with ``/``;
strings and lists are left to ``metrics.jsonl``). It also gets the run's config (TensorBoard: as
text and as hyperparameters; W&B: as the run config) and, at the end, the run's pictures
(``*.png`` and ``*.gif`` in the run directory and ``plots/``).

- **TensorBoard** writes event files into ``RUN_DIR/tensorboard/`` with ``tensorboardX``: it
  needs only numpy and protobuf (TensorBoard's own writers come with TensorFlow or PyTorch).
  ``tensorboard --logdir RUN_DIR/tensorboard`` shows them. A resumed run writes into the same
  folder and tells TensorBoard to drop what was logged past the checkpoint it resumed from
  (``purge_step``), so the curves match ``metrics.jsonl``. PNGs are logged as images (GIFs
  would need moviepy for TensorBoard's video summaries; they stay in the run directory).
- **Weights & Biases** logs into ``RUN_DIR/wandb/``, offline unless this machine is logged in
  (``WANDB_API_KEY`` or a ``wandb login`` in ``~/.netrc``) or ``WANDB_MODE`` says otherwise;
  ``wandb sync RUN_DIR/wandb/offline-run-*`` uploads an offline run later. The project is
  ``$WANDB_PROJECT`` (default ``openended``), the run's name the run directory's name, its
  group the command. The W&B run id is kept in ``RUN_DIR/trackers.json``, so a resumed run
  continues the same W&B run. Every key is plotted against ``progress``.

A resumed run keeps the trackers it was started with (``trackers.json``) and adds any that
``--log`` names now. A tracker that cannot start (its package missing, no disk) or that fails
later prints one line and is dropped; training never stops for it.
"""

from __future__ import annotations

import json
import netrc
import os
import secrets
import string
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from openended import runs

TRACKERS = ("tensorboard", "wandb")
STATE_FILE = "trackers.json"
TB_DIR = "tensorboard"
EXTRA = {"tensorboard": ("tensorboardX", "tensorboard"), "wandb": ("wandb", "wandb")}
"""Tracker -> (the package it imports, the extra that installs it)."""


def scalars(row: dict[str, Any], prefix: str = "") -> dict[str, float]:
    """The numbers of a metrics row, nested dicts flattened to ``a/b`` keys (``progress``, the
    step, is left out)."""
    out: dict[str, float] = {}
    for k, v in row.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(scalars(v, key + "/"))
        elif isinstance(v, bool):
            out[key] = float(v)
        elif isinstance(v, (int, float)) and key != "progress":
            out[key] = float(v)
        elif hasattr(v, "shape") and getattr(v, "shape", None) == () and hasattr(v, "item"):
            item = v.item()
            if isinstance(item, (int, float, bool)):
                out[key] = float(item)
    return out


def pictures(run_dir: Path) -> list[Path]:
    """The run's pictures: ``*.png`` / ``*.gif`` in the run directory and under ``plots/``."""
    run_dir = Path(run_dir)
    found = [p for ext in ("png", "gif") for p in run_dir.glob(f"*.{ext}")]
    found += [p for ext in ("png", "gif") for p in (run_dir / "plots").rglob(f"*.{ext}")]
    return sorted(set(found))


def _flat_config(d: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flat_config(v, f"{prefix}{k}."))
        return out
    key = prefix[:-1]
    if isinstance(d, (bool, int, float, str)):
        out[key] = d
    else:
        out[key] = json.dumps(d)
    return out


def wandb_logged_in() -> bool:
    """Whether W&B could log online without asking: an API key in the environment or a
    ``wandb login`` entry in the netrc file."""
    if os.environ.get("WANDB_API_KEY"):
        return True
    host = os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai").split("://")[-1]
    host = host.split("/")[0].split(":")[0]
    try:
        path = os.environ.get("NETRC") or None
        return netrc.netrc(path).authenticators(host) is not None
    except (OSError, netrc.NetrcParseError):
        return False


class TensorBoard:
    name = "tensorboard"

    def __init__(self, run_dir: Path, command: str, config: dict, state: dict, resume_at):
        from tensorboardX import SummaryWriter

        logdir = Path(run_dir) / TB_DIR
        # purge_step: TensorBoard drops events at steps >= it, logged past the checkpoint
        purge = None if resume_at is None else resume_at + 1
        # one event file per invocation (the default name has only the second and the host)
        suffix = f".{os.getpid()}.{0 if resume_at is None else resume_at}"
        self.writer = SummaryWriter(
            str(logdir), purge_step=purge, flush_secs=30, filename_suffix=suffix
        )
        if resume_at is None:
            text = "```json\n" + json.dumps(config, indent=2, default=str) + "\n```"
            self.writer.add_text("config", text, 0)
            self._hparams(_flat_config(config))
        state["logdir"] = TB_DIR

    def _hparams(self, flat: dict[str, Any]) -> None:
        from tensorboardX.summary import hparams

        exp, ssi, sei = hparams(flat, {})
        for summary in (exp, ssi, sei):
            self.writer.file_writer.add_summary(summary)

    def log(self, step: int, values: dict[str, float]) -> None:
        for k, v in values.items():
            self.writer.add_scalar(k, v, step)

    def media(self, step: int, paths: Iterable[Path], run_dir: Path) -> None:
        import imageio.v3 as iio
        import numpy as np

        for p in paths:
            if p.suffix != ".png":
                continue
            img = np.asarray(iio.imread(p))
            if img.ndim == 2:
                img = img[..., None]
            self.writer.add_image(
                str(p.relative_to(run_dir).with_suffix("")), img[..., :3], step, dataformats="HWC"
            )

    def close(self) -> None:
        self.writer.close()


class WandB:
    name = "wandb"

    def __init__(self, run_dir: Path, command: str, config: dict, state: dict, resume_at):
        import wandb

        mode = os.environ.get("WANDB_MODE") or ("online" if wandb_logged_in() else "offline")
        alphabet = string.ascii_lowercase + string.digits  # W&B's own run-id alphabet
        run_id = state.get("id") or "".join(secrets.choice(alphabet) for _ in range(8))
        self.run = wandb.init(
            project=os.environ.get("WANDB_PROJECT", "openended"),
            name=Path(run_dir).resolve().name,
            group=command,
            id=run_id,
            resume="allow",
            dir=str(run_dir),
            config=config,
            mode=mode,
            settings=wandb.Settings(console="off", silent=True),
        )
        self.run.define_metric("progress")
        self.run.define_metric("*", step_metric="progress")
        state.update(id=run_id, project=self.run.project or "", mode=mode)

    def log(self, step: int, values: dict[str, float]) -> None:
        self.run.log({**values, "progress": step})

    def media(self, step: int, paths: Iterable[Path], run_dir: Path) -> None:
        import wandb

        items = {str(p.relative_to(run_dir).with_suffix("")): wandb.Image(str(p)) for p in paths}
        if items:
            self.run.log({**items, "progress": step})

    def close(self) -> None:
        self.run.finish()


KINDS = {"tensorboard": TensorBoard, "wandb": WandB}


class Trackers:
    """The run's trackers; each call is guarded, a failing tracker says so once and is dropped."""

    def __init__(self, prog: str, log: Callable[[str], None]):
        self.prog, self.say, self.active = prog, log, []

    def _drop(self, t: Any, what: str, e: BaseException) -> None:
        self.say(
            f"{self.prog}: --log {t.name}: {what} failed ({type(e).__name__}: {e}); "
            "the run goes on without it"
        )
        if t in self.active:
            self.active.remove(t)

    def log(self, step: int, row: dict[str, Any]) -> None:
        values = scalars(row)
        for t in list(self.active):
            try:
                t.log(step, values)
            except Exception as e:
                self._drop(t, "logging", e)

    def media(self, step: int, run_dir: Path) -> None:
        paths = pictures(run_dir)
        for t in list(self.active):
            try:
                t.media(step, paths, Path(run_dir))
            except Exception as e:
                self._drop(t, "logging pictures", e)

    def close(self) -> None:
        for t in list(self.active):
            try:
                t.close()
            except Exception as e:
                self._drop(t, "closing", e)
        self.active = []


def open_trackers(
    names: Iterable[str],
    run_dir: Path,
    command: str,
    config: dict[str, Any],
    resume_at: int | None,
    log: Callable[[str], None],
) -> Trackers:
    """Start the trackers ``names`` names plus those the run was started with (a resume, at
    ``resume_at`` budget units), and record them in ``trackers.json``."""
    run_dir = Path(run_dir)
    path = run_dir / STATE_FILE
    saved: dict[str, dict] = {}
    if path.exists():
        try:
            saved = runs.read_json(path)
        except (OSError, ValueError):
            saved = {}
    wanted = list(dict.fromkeys([*saved, *names]))
    out = Trackers(f"openended {command}", log)
    for name in wanted:
        if name not in KINDS:
            log(f"openended {command}: --log {name}: unknown tracker (allowed: {TRACKERS})")
            continue
        state = dict(saved.get(name, {}))
        try:
            t = KINDS[name](run_dir, command, config, state, resume_at)
        except ImportError as e:
            pkg, extra = EXTRA[name]
            log(
                f"openended {command}: --log {name}: {pkg} is not installed ({e.name or e}); "
                f"pip install 'openended[{extra}]'. The run goes on without it"
            )
            continue
        except Exception as e:
            log(
                f"openended {command}: --log {name}: could not start ({type(e).__name__}: {e}); "
                "the run goes on without it"
            )
            continue
        out.active.append(t)
        saved[name] = state
    if saved:
        try:
            runs.write_json(path, saved)
        except OSError as e:
            log(f"openended {command}: could not write {path} ({e}); trackers go on")
    return out
