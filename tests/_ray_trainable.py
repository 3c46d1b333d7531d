"""A tiny checkpointing Tune trainable for tests/test_autorl_ray.py (numpy and Ray only)."""

from __future__ import annotations

import json
import os
import tempfile
import time

import numpy as np
from ray import tune
from ray.tune.trainable import wrap_function

STEPS = 6  # 3 ready steps at the tests' perturbation_interval=2


def trainable(config: dict) -> None:
    """Ray's pbt_function idea: accuracy grows fastest when lr tracks a moving optimum."""
    state = {"step": 0, "acc": 0.0, "owner": tune.get_context().get_trial_id(), "restores": 0}
    ckpt = tune.get_checkpoint()
    if ckpt is not None:
        with ckpt.as_directory() as d, open(os.path.join(d, "state.json")) as f:
            loaded = json.load(f)
        state.update(loaded, restores=loaded["restores"] + 1)
    _wait_for_the_others(config)
    while state["step"] < STEPS:
        if config["lr"] >= config.get("slow_below_lr", 0.0):
            time.sleep(config.get("step_s", 0.0))
        state["step"] += 1
        target = 0.01 * (1 + state["step"] / STEPS)
        bonus = 0.3 if config["opt"] == "b" else 0.0
        acc = max(0.0, 1.0 - abs(np.log10(config["lr"] / target))) + bonus
        state["acc"] += acc * (1.0 - 0.5 * abs(config["mom"] - 0.5))
        with tempfile.TemporaryDirectory() as d:
            with open(os.path.join(d, "state.json"), "w") as f:
                json.dump(state, f)
            tune.report(
                {
                    "score": state["acc"],
                    "step": state["step"],  # the trainable's own count, beside Tune's
                    "owner": state["owner"],
                    "restores": state["restores"],
                    "lr": config["lr"],
                    "mom": config["mom"],
                    "opt": config["opt"],
                },
                checkpoint=tune.Checkpoint.from_directory(d),
            )


BARRIER_TIMEOUT_S = 120.0


def _wait_for_the_others(config: dict) -> None:
    """With ``config["barrier"]`` (a folder), a trial's first start waits until ``population``
    trials have started, so that the paced run below does not depend on how long Ray takes to
    start each actor. A trial that waits :data:`BARRIER_TIMEOUT_S` raises, naming how many
    started: a run where Ray cannot place every trial at once fails instead of hanging."""
    folder = config.get("barrier")
    if folder is None or tune.get_checkpoint() is not None:
        return
    open(os.path.join(folder, tune.get_context().get_trial_id()), "w").close()
    deadline = time.monotonic() + BARRIER_TIMEOUT_S
    while (started := len(os.listdir(folder))) < config["population"]:
        if time.monotonic() > deadline:
            raise RuntimeError(
                f"only {started} of {config['population']} trials started within "
                f"{BARRIER_TIMEOUT_S:.0f} s: Ray could not place them all at once"
            )
        time.sleep(0.02)


class SlowSaves(wrap_function(trainable)):
    """The trainable above whose trials with ``lr < config["slow_below_lr"]`` take
    ``config["save_s"]`` seconds per save, and whose other trials ``config["step_s"]`` per step:
    the slow saver reports first at a sync point and is still saving its pause checkpoint when
    the last trial arrives (tests/test_autorl_ray.py)."""

    def save(self, checkpoint_dir=None):
        if self.config["lr"] < self.config["slow_below_lr"]:
            time.sleep(self.config["save_s"])
        return super().save(checkpoint_dir)
