"""MiniGrid FourRooms / MultiRoom env steps/s: a jitted, vmapped random rollout.

``batch`` environments, each on its own level (drawn once, outside the timing), play uniformly
random actions over MiniGrid's 7 for ``steps`` steps under one ``lax.scan`` inside one ``jit``,
restarting on the same level when an episode ends (``AutoReplay``). The observation is carried
through the scan and rewards summed, so nothing is dead code. One warm-up call compiles; the rate
is the best of ``reps`` timed calls. Prints one JSON line per environment.

    nice -n 10 .venv/bin/python benchmarks/bench_minigrid_steps.py [--batch 1024] [--steps 100]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from openended.envs import minigrid as mg
from openended.envs.wrappers import AutoReplay


def time_rollout(name: str, batch: int, steps: int, reps: int, seed: int = 0) -> dict:
    env, params, sample = mg.make_minigrid(name)
    env = AutoReplay(env)
    key = jax.random.key(seed)
    k_levels, k_reset, k_run = jax.random.split(key, 3)
    levels = jax.jit(jax.vmap(sample))(jax.random.split(k_levels, batch))
    reset = jax.jit(jax.vmap(env.reset_to_level, in_axes=(0, 0, None)))
    obs, state = reset(jax.random.split(k_reset, batch), levels, params)
    vstep = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    @jax.jit
    def run(state, obs, key):
        def body(carry, k):
            state, obs, ret, eps = carry
            k_act, k_step = jax.random.split(k)
            action = jax.random.randint(k_act, (batch,), 0, mg.NUM_ACTIONS)
            obs, state, reward, done, _ = vstep(
                jax.random.split(k_step, batch), state, action, params
            )
            return (state, obs, ret + reward.sum(), eps + done.sum()), None

        init = (state, obs, jnp.float32(0), jnp.int32(0))
        (state, obs, ret, eps), _ = jax.lax.scan(body, init, jax.random.split(key, steps))
        return state, obs, ret, eps

    t0 = time.perf_counter()
    jax.block_until_ready(run(state, obs, k_run))
    compile_s = time.perf_counter() - t0
    best = float("inf")
    for r in range(reps):
        t0 = time.perf_counter()
        out = jax.block_until_ready(run(state, obs, jax.random.fold_in(k_run, r)))
        best = min(best, time.perf_counter() - t0)
    return {
        "env": name,
        "batch": batch,
        "steps": steps,
        "env_steps_per_s": batch * steps / best,
        "best_s": best,
        "compile_and_first_s": compile_s,
        "episodes_ended": int(out[3]),
        "device": str(jax.devices()[0]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="+", default=["fourrooms", "multiroom"])
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    for name in args.env:
        print(json.dumps(time_rollout(name, args.batch, args.steps, args.reps)), flush=True)


if __name__ == "__main__":
    main()
