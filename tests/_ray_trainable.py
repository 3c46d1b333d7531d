"""A tiny checkpointing Tune trainable for tests/test_autorl_ray.py (numpy and Ray only)."""

from __future__ import annotations

import json
import os
import tempfile

import numpy as np
from ray import tune

STEPS = 6  # 3 ready steps at the tests' perturbation_interval=2


def trainable(config: dict) -> None:
    """Ray's pbt_function idea: accuracy grows fastest when lr tracks a moving optimum."""
    state = {"step": 0, "acc": 0.0, "owner": tune.get_context().get_trial_id(), "restores": 0}
    ckpt = tune.get_checkpoint()
    if ckpt is not None:
        with ckpt.as_directory() as d, open(os.path.join(d, "state.json")) as f:
            loaded = json.load(f)
        state.update(loaded, restores=loaded["restores"] + 1)
    while state["step"] < STEPS:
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
