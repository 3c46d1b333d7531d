"""Where the time of one UED training step goes, at the peers' maze config.

Times (a) the rollout alone (32 envs x 256 steps, LSTM forward + maze step), (b) the PPO update
alone (5 epochs, 1 minibatch over the 8192-step batch), and (c) whole Robust PLR / ACCEL training
steps (all branches, buffer included), and reports whole-step cost per (rollout + share of
update) against the sum of the parts. Also compares LSTM cell implementations and scan unrolling
for the update.

    .venv/bin/python benchmarks/bench_step_breakdown.py [--cells fused,flax,flax-optimized]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

from openended.rl.ppo import ppo_update
from openended.ued.config import TrainConfig, UEDConfig
from openended.ued.train import REPLAY, UEDTrainer


def best_of(fn, reps: int = 3) -> float:
    jax.block_until_ready(fn())  # compile and warm up
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return min(times)


def parts(cfg: TrainConfig) -> dict[str, float]:
    tr = UEDTrainer(cfg)
    state = tr.init(jax.random.PRNGKey(0))
    levels = tr.generate(jax.random.PRNGKey(1))
    roll = jax.jit(lambda p, lv, k: tr._rollout(p, lv, k))
    params = state.train_state.params
    t_roll = best_of(lambda: roll(params, levels, jax.random.PRNGKey(2)))
    batch = roll(params, levels, jax.random.PRNGKey(2))
    upd = jax.jit(lambda ts, k, b: ppo_update(k, ts, *b, cfg.ppo))
    t_upd = best_of(lambda: upd(state.train_state, jax.random.PRNGKey(3), batch))
    return {"rollout_s": t_roll, "update_s": t_upd}


def whole(cfg: TrainConfig, chunks: int = 2) -> dict[str, float]:
    tr = UEDTrainer(cfg)
    state = tr.init(jax.random.PRNGKey(0))
    # Fill the buffer past min_fill first so the timed chunks contain replays.
    state, m = tr.train_chunk(state, cfg.log_every)
    jax.block_until_ready(m)
    t = time.perf_counter()
    n_upd = 0
    for _ in range(chunks):
        state, m = tr.train_chunk(state, cfg.log_every)
        m = jax.device_get(m)
        n_upd += int(np.sum(m["branch"] == REPLAY))
    dt = time.perf_counter() - t
    steps = chunks * cfg.log_every
    return {
        "whole_s": dt,
        "steps": steps,
        "updates": n_upd,
        "env_steps_per_s": steps * cfg.steps_per_iteration / dt,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", default="fused")
    ap.add_argument("--algo", default="accel")
    ap.add_argument("--chunks", type=int, default=2)
    args = ap.parse_args()
    base = TrainConfig(
        algo=args.algo,
        total_steps=10**9,
        log_every=10,
        ued=UEDConfig(buffer_size=4000, min_fill=0.0),
    )
    out = {"jax": jax.__version__, "backend": jax.default_backend(), "results": []}
    for cell in args.cells.split(","):
        cfg = dataclasses.replace(base, lstm_cell=cell)
        p = parts(cfg)
        w = whole(cfg, args.chunks)
        bound = w["steps"] * p["rollout_s"] + w["updates"] * p["update_s"]
        row = {
            "cell": cell,
            **p,
            **w,
            "sum_of_parts_s": bound,
            "overhead_ratio": w["whole_s"] / bound,
        }
        out["results"].append(row)
        print(json.dumps(row))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
