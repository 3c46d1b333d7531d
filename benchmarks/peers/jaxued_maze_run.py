"""One JaxUED maze run (DR, PLR or ACCEL) to a number of student PPO updates, saving its
agent's parameters along the way. Runs in ``.venv-jaxued``, not ours.

Loads ``examples/maze_dr.py`` (DR) or ``examples/maze_plr.py`` (PLR; ``--use_accel`` for
ACCEL) and calls its ``main`` with its own argparse defaults (so the learning rate still anneals
over its default 30k updates), changing only: ``seed``, ``eval_freq`` (training steps per
jitted interval), one evaluation attempt per interval, wandb disabled and no wandb media.

Its checkpointing is replaced by a recorder: the example calls ``setup_checkpointing(config,
train_state, ...)`` once with its initial state and ``checkpoint_manager.save(...)`` after every
interval; the recorder keeps each interval's counters and wall-clock time (after blocking on
the parameters), writes the parameters (``params/u<updates>.npz``) at update 0 and at the
first interval past every ``--curve-every`` PPO updates, and stops the run at the first
interval with at least ``--updates``. A PPO update is a DR step for DR; for PLR and ACCEL,
which are robust at these defaults (no gradient on new or edited levels), a replay step. So DR
stops exactly at ``--updates``, PLR and ACCEL up to ``--window`` past it (the JSON says where).

At the end, JaxUED's own outputs for the last parameters (``jaxued_reference.reference``:
its trajectories and its ``evaluate_rnn`` solved rates) go to ``OUT/jaxued_eval.json``, the
counters and timings to ``OUT/run.json``.

    .venv-jaxued/bin/python benchmarks/peers/jaxued_maze_run.py EXAMPLES_DIR --algo accel \\
        --seed 0 --updates 500 --curve-every 50 --window 10 --out DIR
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from jaxued_example import load_example, quiet_wandb
from jaxued_reference import LEVELS, flatten, reference, save_npz

EXAMPLE = {"dr": "maze_dr.py", "plr": "maze_plr.py", "accel": "maze_plr.py"}


class Done(Exception):
    """Raised from the recorder to stop the example's loop at the target update count."""


class Recorder:
    """Stands in for the example's orbax CheckpointManager (its ``save`` gets the train
    state after every interval)."""

    def __init__(self, algo: str, out: str, target: int, every: int, initial) -> None:
        self.algo, self.out, self.target, self.every = algo, out, target, every
        self.rows: list[dict] = []
        self.saved: list[dict] = []
        self.t0 = time.perf_counter()
        self.final = None
        os.makedirs(os.path.join(out, "params"), exist_ok=True)
        self._write(initial, 0, 0)
        self.next = every

    def counters(self, ts) -> dict[str, int]:
        if self.algo == "dr":
            n = int(ts.update_count)
            return {"new": n, "replay": 0, "edit": 0, "updates": n, "train_steps": n}
        c = {
            "new": int(ts.num_dr_updates),
            "replay": int(ts.num_replay_updates),
            "edit": int(ts.num_mutation_updates),
        }
        return {**c, "updates": c["replay"], "train_steps": sum(c.values())}

    def _write(self, ts, updates: int, steps: int) -> None:
        name = f"u{updates:05d}.npz"
        save_npz(os.path.join(self.out, "params", name), flatten(ts.params))
        self.saved.append({"updates": updates, "train_steps": steps, "file": f"params/{name}"})

    def save(self, step, *args, **kwargs) -> bool:
        import jax

        ts = args[0] if args else kwargs["args"].item
        jax.block_until_ready(ts.params)
        row = {"interval": int(step), "t": time.perf_counter() - self.t0, **self.counters(ts)}
        self.rows.append(row)
        print(f"[jaxued {self.algo}] {row}", flush=True)
        if row["updates"] >= self.next or row["updates"] >= self.target:
            self._write(ts, row["updates"], row["train_steps"])
            self.next = (row["updates"] // self.every + 1) * self.every
        if row["updates"] >= self.target:
            self.final = ts
            raise Done
        return True

    def wait_until_finished(self) -> None:
        pass


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("examples", help="jaxued's examples/ folder")
    ap.add_argument("--algo", choices=sorted(EXAMPLE), required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--updates", type=int, default=500, help="student PPO updates")
    ap.add_argument("--curve-every", type=int, default=50)
    ap.add_argument("--window", type=int, default=10, help="training steps per interval")
    ap.add_argument("--check-episodes", type=int, default=200)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    os.environ["WANDB_MODE"] = "disabled"
    os.environ.setdefault("WANDB_SILENT", "true")

    mod, config = load_example(os.path.join(args.examples, EXAMPLE[args.algo]), "jaxued_maze")
    quiet_wandb(mod)
    config.update(
        seed=args.seed,
        eval_freq=args.window,
        eval_num_attempts=1,
        checkpoint_save_interval=1,
        run_name=f"{args.algo}-s{args.seed}",
        mode="train",
    )
    if args.algo != "dr":
        config["use_accel"] = args.algo == "accel"
        if config["exploratory_grad_updates"]:
            raise SystemExit("expected robust PLR/ACCEL (exploratory_grad_updates off)")
    if config["num_updates"] * config["num_minibatches"] < args.updates:
        raise SystemExit(f"its default num_updates {config['num_updates']} is below --updates")

    box: dict = {}

    def setup_checkpointing(cfg, train_state, env, env_params):
        box["rec"] = Recorder(args.algo, args.out, args.updates, args.curve_every, train_state)
        return box["rec"]

    mod.setup_checkpointing = setup_checkpointing
    load_start = list(os.getloadavg())
    t0 = time.perf_counter()
    try:
        mod.main(config, project="bench")
    except Done:
        pass
    rec = box["rec"]
    if rec.final is None:
        raise SystemExit("the example's loop ended before --updates PPO updates")
    seconds = time.perf_counter() - t0
    import jax

    check = reference(
        mod, jax.device_get(rec.final.params), LEVELS, args.check_episodes, 48, args.seed
    )
    check["params"] = rec.saved[-1]["file"]
    rollout = config["num_train_envs"] * config["num_steps"]
    result = {
        "algo": args.algo,
        "seed": args.seed,
        "example": EXAMPLE[args.algo],
        "config": {k: v for k, v in config.items() if isinstance(v, (int, float, str, bool))},
        "env_steps_per_train_step": rollout,
        "updates": rec.rows[-1]["updates"],
        "train_steps": rec.rows[-1]["train_steps"],
        "env_steps": rec.rows[-1]["train_steps"] * rollout,
        "intervals": rec.rows,
        "saved": rec.saved,
        "process_s": seconds,
        "load_avg_1_5_15": {"start": load_start, "end": list(os.getloadavg())},
        "jax": jax.__version__,
    }
    for name, obj in (("jaxued_eval.json", check), ("run.json", result)):
        tmp = os.path.join(args.out, name + ".tmp")
        with open(tmp, "w") as f:
            json.dump(obj, f)
        os.replace(tmp, os.path.join(args.out, name))
    print(json.dumps({k: result[k] for k in ("algo", "seed", "updates", "train_steps")}))
    print("jaxued solved", json.dumps(check["solved_rate"]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
