"""JaxUED's own ACCEL training loop, timed by wall clock. Runs in ``.venv-jaxued``, not ours.

Loads the repository's ``examples/maze_plr.py`` (given by path; it is not part of the ``jaxued``
package) as a module and calls its ``main`` with its own argparse defaults plus ``--use_accel``,
changing only what keeps the run short and offline: ``num_updates``, ``eval_freq`` (the length
of one jitted ``train_and_eval_step``), one evaluation attempt, no checkpoints, wandb disabled.

Its logged ``sps`` divides the *cumulative* step count by one interval's time, so it is not
used. Instead ``wandb.log`` is wrapped to take a wall-clock timestamp as each interval is
logged, and ``train_state_to_log_dict`` to read the interval's counters (DR, replay and
mutation steps; every step is one rollout of ``num_train_envs x num_steps`` env steps, and in
the robust setting only replay steps take a PPO update). Prints one ``BENCH_JSON`` line.

    .venv-jaxued/bin/python benchmarks/peers/jaxued_accel_loop.py EXAMPLE --steps 375 --window 125
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from jaxued_example import load_example, quiet_wandb


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("example", help="path to jaxued's examples/maze_plr.py")
    ap.add_argument("--steps", type=int, default=375, help="training steps (num_updates)")
    ap.add_argument("--window", type=int, default=125, help="steps per jitted interval")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.steps % args.window:
        raise SystemExit(f"--steps {args.steps} must be a multiple of --window {args.window}")
    os.environ["WANDB_MODE"] = "disabled"
    os.environ.setdefault("WANDB_SILENT", "true")

    mod, config = load_example(args.example, "jaxued_maze_plr")
    config.update(
        use_accel=True,
        num_updates=args.steps,
        eval_freq=args.window,
        eval_num_attempts=1,
        checkpoint_save_interval=0,
        seed=args.seed,
        run_name="bench",
        mode="train",
    )

    intervals: list[dict] = []
    counters: list[dict] = []
    real_log_dict = mod.train_state_to_log_dict

    def log_dict(train_state, level_sampler):
        out = real_log_dict(train_state, level_sampler)
        counters.append({k: int(v) for k, v in out["info"].items()})
        return out

    def log(d, *a, **k):
        intervals.append(
            {
                "t": time.perf_counter(),
                "num_updates": int(d["num_updates"]),
                "buffer_size": int(d["level_sampler/size"]),
            }
        )

    real_init = mod.wandb.init

    def init(*a, **k):  # wandb.init rebinds wandb.log to the run's; wrap it after that
        run = real_init(*a, **k)
        mod.wandb.log = log
        return run

    mod.train_state_to_log_dict = log_dict
    mod.wandb.init = init
    quiet_wandb(mod)
    t0 = time.perf_counter()
    mod.main(config, project="bench")
    rollout = config["num_train_envs"] * config["num_steps"]
    rows, prev_t = [], t0
    prev = {"num_dr_updates": 0, "num_replay_updates": 0, "num_mutation_updates": 0}
    for iv, c in zip(intervals, counters):
        steps = {k: c[k] - prev[k] for k in c}
        n = sum(steps.values())
        rows.append(
            {
                "seconds": iv["t"] - prev_t,
                "train_steps": n,
                "env_steps": n * rollout,
                "grad_updates": steps["num_replay_updates"],
                "branches": {
                    "new": steps["num_dr_updates"],
                    "replay": steps["num_replay_updates"],
                    "edit": steps["num_mutation_updates"],
                },
                "buffer_size": iv["buffer_size"],
            }
        )
        prev_t, prev = iv["t"], c
    import jax

    result = {
        "config": {k: v for k, v in config.items() if isinstance(v, (int, float, str, bool))},
        "jax": jax.__version__,
        "intervals": rows,
        "process_s": time.perf_counter() - t0,
    }
    print(os.environ.get("BENCH_JSON_TAG", "BENCH_JSON ") + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
