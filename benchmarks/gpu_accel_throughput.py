"""ACCEL training throughput on an accelerator: 32, 256 and 1024 environments (one short call).

For each batch size: the thesis preset (table B.7: 256-step rollouts, LSTM 256, buffer 4000)
with ``num_envs`` environments, the buffer filled past ``min_fill`` first, then ``--steps``
training steps timed (replay, edit and new-level steps as the curriculum draws them). Prints
env steps/s, PPO updates/s and the projected wall time of the thesis' 20k updates (table B.6),
and writes ``--out`` as JSON. Runs on CPU too (use ``--envs 32 --steps 4`` there).

    python benchmarks/gpu_accel_throughput.py --out $OUT/gpu_accel.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

from openended.ued.config import TrainConfig
from openended.ued.train import UEDTrainer

THESIS_UPDATES = 20_000


def measure(num_envs: int, steps: int, bptt: int) -> dict:
    cfg = TrainConfig.from_preset("thesis", algo="accel", num_envs=num_envs, curve_every=0)
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, bptt_chunk=bptt))
    tr = UEDTrainer(cfg)
    state = tr.init(jax.random.PRNGKey(0))
    t0 = time.perf_counter()
    state, _ = tr.train_chunk(state, 1)
    jax.block_until_ready(state)
    compile_1 = time.perf_counter() - t0
    while int(state.buffer.size) < tr.min_fill_size:  # fill: NEW steps only
        state, _ = tr.train_chunk(state, 1)
    t0 = time.perf_counter()
    state, m = tr.train_chunk(state, steps)  # compiles this length once ...
    jax.block_until_ready(state)
    compile_n = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, m = tr.train_chunk(state, steps)  # ... and this is the timed one
    m = jax.device_get(m)
    dt = time.perf_counter() - t0
    updates = float(np.sum(m["trained"]))
    ups = updates / dt
    return {
        "num_envs": num_envs,
        "bptt_chunk": bptt,
        "steps": steps,
        "seconds": dt,
        "env_steps_per_s": steps * num_envs * cfg.num_steps / dt,
        "updates": updates,
        "updates_per_s": ups,
        "projected_hours_20k_updates": THESIS_UPDATES / ups / 3600 if ups else None,
        "compile_s": compile_1 + compile_n,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--envs", type=int, nargs="+", default=[32, 256, 1024])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--bptt", type=int, nargs="+", default=[0], help="bptt_chunk values")
    ap.add_argument("--out", default="")
    args = ap.parse_args()
    meta = {
        "devices": [d.device_kind for d in jax.devices()],
        "jax": jax.__version__,
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    print(meta, flush=True)
    rows = []
    for n in args.envs:
        for bptt in args.bptt:
            r = measure(n, args.steps, bptt)
            rows.append(r)
            print(
                f"envs {n:>5} bptt {bptt:>3}: {r['env_steps_per_s']:,.0f} env steps/s, "
                f"{r['updates_per_s']:.2f} updates/s, 20k updates in "
                f"{r['projected_hours_20k_updates'] or float('nan'):.2f} h "
                f"(compile {r['compile_s']:.0f} s)",
                flush=True,
            )
            if args.out:
                with open(args.out, "w") as f:
                    json.dump({"meta": meta, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
