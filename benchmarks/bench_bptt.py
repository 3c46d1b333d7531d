"""PPO update time against the truncated-BPTT chunk length, at the maze peers' size.

One rollout batch (``--num-envs`` x 256 steps, LSTM 256, table B.7's PPO: 5 epochs, 1
minibatch) is collected once; then the jitted ``ppo_update`` runs on it with
``ppo.bptt_chunk`` L = 256 (the exact update, also what 0 gives), 64 and 32, each timed over
``--reps`` calls after a warm-up, all in this one process. The update's sequential loop is 256 /
L times shorter; the work per step grows by the same factor.

    .venv/bin/python benchmarks/bench_bptt.py --reps 5
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time

import jax

from openended.rl.ppo import ppo_update, rollout_on_levels
from openended.ued.config import TrainConfig
from openended.ued.train import UEDTrainer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--lengths", type=int, nargs="+", default=[0, 256, 64, 32])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--out", default="")
    args = ap.parse_args()

    cfg = TrainConfig.from_preset("thesis", algo="dr", num_envs=args.num_envs, curve_every=0)
    cfg = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, bptt_chunk=cfg.num_steps))
    tr = UEDTrainer(cfg)
    state = tr.init(jax.random.PRNGKey(0))
    levels = tr.generate(jax.random.PRNGKey(1))
    roll = jax.jit(
        lambda p, lv, k: rollout_on_levels(
            k, p, tr.net, tr.env, tr.env_params, lv, cfg.num_steps, cfg.ppo
        )
    )
    batch = jax.block_until_ready(roll(state.train_state.params, levels, jax.random.PRNGKey(2)))
    results = {}
    for length in args.lengths:
        ppo = dataclasses.replace(cfg.ppo, bptt_chunk=length)
        update = jax.jit(lambda ts, k, b, ppo=ppo: ppo_update(k, ts, *b, ppo))
        t0 = time.perf_counter()
        jax.block_until_ready(update(state.train_state, jax.random.PRNGKey(3), batch))
        compile_s = time.perf_counter() - t0
        times = []
        for r in range(args.reps):
            t0 = time.perf_counter()
            jax.block_until_ready(update(state.train_state, jax.random.PRNGKey(4 + r), batch))
            times.append(time.perf_counter() - t0)
        times.sort()
        results[length] = {
            "median_s": times[len(times) // 2],
            "min_s": times[0],
            "compile_s": compile_s,
        }
        print(
            f"L={length:>3}: update {results[length]['median_s']:.3f} s "
            f"(median of {args.reps}), compile {compile_s:.1f} s",
            flush=True,
        )
    base = results[args.lengths[0]]["median_s"]
    for length, r in results.items():
        print(f"L={length:>3}: {base / r['median_s']:.2f}x the speed of L={args.lengths[0]}")
    meta = {
        "machine": platform.processor() or platform.machine(),
        "devices": [str(d) for d in jax.devices()],
        "jax": jax.__version__,
        "num_envs": args.num_envs,
        "num_steps": cfg.num_steps,
        "date": time.strftime("%Y-%m-%d %H:%M"),
    }
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"meta": meta, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
