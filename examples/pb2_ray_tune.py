"""PB2 as a Ray Tune scheduler on your own function trainable: a Ray PB2 script with one import
changed (``docs/ray_tune.md`` explains the arguments and how our PB2 differs from Ray's).

Ray does the bookkeeping (ranking trials, checkpoints, pausing and restoring a trial on an
exploit); the explore step is ours (the time-varying GP with learned noise, batch GP-UCB). The
trainable saves its state in a checkpoint every step: an exploit restores another trial's
checkpoint into it, with the new hyperparameters in ``config``. Needs ``ray[tune]``
(``pip install 'openended[ray]'``). Run it::

    python examples/pb2_ray_tune.py                  # 50 iterations, 3 min 47 s (busy 2 cores)
    python examples/pb2_ray_tune.py --iterations 10  # 49 s on a busy 2-core CPU
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile

from ray import tune

from openended.autorl.ray_tune import PB2  # was: from ray.tune.schedulers.pb2 import PB2


def train(config):
    """A toy trainable: the score grows fastest when lr is near 0.01 and momentum near 0.5."""
    state = {"step": 0, "score": 0.0}
    ckpt = tune.get_checkpoint()
    if ckpt is not None:  # an exploit restores another trial's checkpoint here
        with ckpt.as_directory() as d, open(os.path.join(d, "state.json")) as f:
            state = json.load(f)
    while True:
        state["step"] += 1
        lr_fit = max(0.0, 1 - abs(math.log10(config["lr"] / 0.01)))
        state["score"] += lr_fit * (1 - abs(config["momentum"] - 0.5))
        with tempfile.TemporaryDirectory() as d:
            with open(os.path.join(d, "state.json"), "w") as f:
                json.dump(state, f)
            tune.report({"score": state["score"]}, checkpoint=tune.Checkpoint.from_directory(d))


def main(argv: list[str] | None = None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=50, help="training_iteration to stop at")
    p.add_argument("--interval", type=int, default=5, help="perturbation_interval")
    p.add_argument("--samples", type=int, default=4, help="trials (the population)")
    p.add_argument("--storage", default=None, help="Tune's storage_path (default ~/ray_results)")
    args = p.parse_args(argv)

    pb2 = PB2(
        time_attr="training_iteration",
        perturbation_interval=args.interval,
        hyperparam_bounds={
            "lr": tune.loguniform(1e-4, 1e-1),  # explored in log space
            "momentum": [0.0, 0.9],  # Ray's PB2 form: [low, high]
        },
        synch=True,  # every ready step ranks the whole population
        seed=0,
    )
    tuner = tune.Tuner(
        # all trials at once on 2 CPUs: no pausing and resuming between them
        tune.with_resources(train, {"cpu": 2 / args.samples}),
        param_space={"lr": tune.loguniform(1e-4, 1e-1), "momentum": tune.uniform(0.0, 0.9)},
        tune_config=tune.TuneConfig(
            metric="score", mode="max", scheduler=pb2, num_samples=args.samples, reuse_actors=True
        ),
        run_config=tune.RunConfig(
            stop={"training_iteration": args.iterations},
            storage_path=None if args.storage is None else os.path.abspath(args.storage),
            verbose=0,
        ),
    )
    results = tuner.fit()
    best = results.get_best_result()
    print(
        f"best: lr {best.config['lr']:.4g}, momentum {best.config['momentum']:.3f}, "
        f"score {best.metrics['score']:.2f}"
    )
    # each trial's history holds its config as it was at each report: its schedule
    df = best.metrics_dataframe
    changes = df.loc[df["config/lr"].diff().fillna(1) != 0, ["training_iteration", "config/lr"]]
    print(
        "the best trial's lr schedule (iteration: lr): "
        + ", ".join(f"{int(i)}: {lr:.3g}" for i, lr in changes.itertuples(index=False))
    )
    return results


if __name__ == "__main__":
    main()
