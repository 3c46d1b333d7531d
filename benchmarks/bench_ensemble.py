"""Ensemble training and model-rollout throughput.

- training: epochs of the probabilistic ensemble (bootstrap minibatches, all members in one
  vmapped step) on ``--n`` transitions; reports member-samples/s (members x samples per second)
  and seconds per epoch, after a warm-up epoch that compiles;
- rollouts: ``model_step`` (every member predicts, a random elite per row is sampled, MOPO
  penalty and disagreement computed) scanned for ``--horizon`` steps over a batch; reports
  imagined transitions/s. Timings block on results before reading the clock.

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_ensemble.py
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from common import append_result, fmt_rate, load_avg, machine_info, print_table  # noqa: E402
from openended.worldmodels.ensemble import EnsembleConfig, model_step, train_ensemble  # noqa: E402

CONFIGS = {
    "MOPO 7x(4x200) swish": EnsembleConfig(),
    "RP1 5x(2x200) relu": EnsembleConfig(
        num_members=5, num_elites=5, hidden=(200, 200), activation="relu"
    ),
}


def data(n: int, obs_dim: int, act_dim: int):
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    act = rng.uniform(-1, 1, (n, act_dim)).astype(np.float32)
    nxt = (
        obs
        + 0.1 * np.tanh(obs @ rng.normal(size=(obs_dim, obs_dim)))
        + 0.05 * act.sum(-1, keepdims=True)
    )
    return obs, act, (obs**2).sum(-1).astype(np.float32), nxt.astype(np.float32)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--obs-dim", type=int, default=17)
    ap.add_argument("--act-dim", type=int, default=6)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--batches", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--horizon", type=int, default=5)
    args = ap.parse_args()
    d = data(args.n, args.obs_dim, args.act_dim)
    rows, results = [], []
    for name, cfg in CONFIGS.items():
        # patience large and improvement 0 so every epoch runs; one warm-up call compiles
        c = EnsembleConfig(**{**cfg.__dict__, "max_epochs": 1, "patience": 10**6})
        train_ensemble(jax.random.key(0), *d, c)
        c = EnsembleConfig(**{**c.__dict__, "max_epochs": args.epochs})
        t = time.perf_counter()
        model, info = train_ensemble(jax.random.key(1), *d, c)
        jax.block_until_ready(model.params)
        dt = (time.perf_counter() - t) / info["epochs"]
        rate = cfg.num_members * info["num_train"] / dt
        results.append(
            {
                "what": "train",
                "config": name,
                "n": args.n,
                "s_per_epoch": dt,
                "member_samples_per_s": rate,
            }
        )
        rows.append(
            [name, f"train on {args.n}", f"{dt:.2f} s/epoch", fmt_rate(rate) + " member-samples/s"]
        )
        for b in args.batches:

            @jax.jit
            def rollout(key, obs):
                def step(o, k):
                    ms = model_step(k, model, o, jnp.zeros((b, args.act_dim)))
                    return ms.next_obs, ms.penalty.mean()

                return jax.lax.scan(step, obs, jax.random.split(key, args.horizon))

            obs = jnp.asarray(d[0][:b]) if b <= args.n else jnp.zeros((b, args.obs_dim))
            jax.block_until_ready(rollout(jax.random.key(0), obs))
            t = time.perf_counter()
            reps = 5
            for i in range(reps):
                jax.block_until_ready(rollout(jax.random.key(i), obs))
            rate = reps * b * args.horizon / (time.perf_counter() - t)
            results.append(
                {
                    "what": "rollout",
                    "config": name,
                    "batch": b,
                    "horizon": args.horizon,
                    "transitions_per_s": rate,
                }
            )
            rows.append([name, f"rollout batch {b}", "-", fmt_rate(rate) + " transitions/s"])
    print_table(["ensemble", "task", "time", "throughput"], rows)
    append_result(
        "ensemble",
        {"results": results, "machine": machine_info(), "load_avg": load_avg(), "args": vars(args)},
    )


if __name__ == "__main__":
    main()
