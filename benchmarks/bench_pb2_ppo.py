"""PBT vs PB2 vs PB2-Mix vs random search tuning PPO on CartPole-v1 (gymnax), in JAX.

Every run: a population of B in {4, 8} PPO agents (``GymnaxPPO``: 8 envs x 64 steps per
iteration, 4 epochs x 2 minibatches), ready every ``t_ready = 4`` iterations (2048 env steps per
agent), ``--rounds`` ready steps, tuning lr in [1e-4, 1e-2] (log), clip in [0.1, 0.5], entropy
coefficient in [0, 0.05] and the optimizer in {adam, rmsprop, sgd} (switched inside jit). The
same space and seeds for every method. Score: the best agent's final training return (mean
return of the episodes completed in the last interval), as in thesis fig. 3.1. CIs: 95%
stratified bootstrap over seeds (``openended.evaluate.stats``, returns / 500).

Throughput (``--throughput``): the population runner's vmapped interval for B = 8 against B
separate single-agent runs of the same trainer, env steps per second of wall clock, compile
excluded, every call blocked on.

    flock /tmp/oe-heavy.lock .venv/bin/python benchmarks/bench_pb2_ppo.py [--seeds 5]
        [--rounds 15] [--throughput]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from openended.autorl.population import PopulationRunner
from openended.autorl.schedulers import Scheduler, SchedulerConfig
from openended.autorl.space import SearchSpace
from openended.autorl.trainers import GymnaxPPO, GymnaxPPOConfig

OUT = Path(__file__).resolve().parent / "results" / "pb2_ppo.json"
SPACE = {
    "lr": (1e-4, 1e-2, "log"),
    "clip_eps": (0.1, 0.5),
    "ent_coef": (0.0, 0.05),
    "optimizer": ["adam", "rmsprop", "sgd"],
}
METHODS = ("pbt", "pb2", "pb2-mix", "random")
T_READY = 4


def _save(res: dict) -> None:
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_suffix(".tmp")
    tmp.write_text(json.dumps(res, indent=1))
    tmp.replace(OUT)


def one_run(trainer: GymnaxPPO, method: str, pop: int, seed: int, rounds: int) -> dict:
    sch = Scheduler(
        SearchSpace.from_dict(SPACE),
        SchedulerConfig(method=method, population=pop, num_rounds=rounds),
    )
    runner = PopulationRunner(trainer, sch, T_READY)
    t0 = time.perf_counter()
    res = runner.run(jax.random.key(seed), rounds)
    final = np.asarray(res.history[-1].scores)
    return {
        "method": method,
        "population": pop,
        "seed": seed,
        "rounds": rounds,
        "best_final": float(np.nanmax(final)),
        "mean_final": float(np.nanmean(final)),
        "best_curve": [float(np.nanmax(r.scores)) for r in res.history],
        "seconds": time.perf_counter() - t0,
        "env_steps_per_agent": int(res.history[-1].metrics["env_steps"][0]),
    }


def throughput(trainer: GymnaxPPO, pop: int = 8, reps: int = 5) -> dict:
    space = SearchSpace.from_dict(SPACE)
    hp = space.sample(np.random.default_rng(0), pop)
    hpj = {k: jnp.asarray(v, jnp.int32 if k == "optimizer" else jnp.float32) for k, v in hp.items()}
    steps_per_call = T_READY * trainer.cfg.num_envs * trainer.cfg.num_steps

    vm_train = jax.jit(jax.vmap(lambda s, h: trainer.train(s, h, T_READY)))
    states = jax.jit(jax.vmap(trainer.init))(jax.random.split(jax.random.key(0), pop), hpj)
    states, _ = jax.block_until_ready(vm_train(states, hpj))  # compile
    t0 = time.perf_counter()
    for _ in range(reps):
        states, m = vm_train(states, hpj)
        jax.block_until_ready(m)
    vm = pop * steps_per_call * reps / (time.perf_counter() - t0)

    one_train = jax.jit(lambda s, h: trainer.train(s, h, T_READY))
    one_init = jax.jit(trainer.init)
    singles = []
    for b in range(pop):
        h = {k: v[b] for k, v in hpj.items()}
        singles.append((one_init(jax.random.key(b), h), h))
    s0, h0 = singles[0]
    jax.block_until_ready(one_train(s0, h0))  # compile
    t0 = time.perf_counter()
    for _ in range(reps):
        for i, (s, h) in enumerate(singles):
            s, m = one_train(s, h)
            jax.block_until_ready(m)
            singles[i] = (s, h)
    sep = pop * steps_per_call * reps / (time.perf_counter() - t0)
    return {
        "population": pop,
        "vmapped_env_steps_per_s": vm,
        "separate_env_steps_per_s": sep,
        "speedup": vm / sep,
    }


def summarize(res: dict) -> None:
    from openended.evaluate.stats import aggregate_scores

    for pop in sorted({r["population"] for r in res["runs"]}):
        runs = [r for r in res["runs"] if r["population"] == pop]
        scores = {
            m: np.array([[r["best_final"] / 500.0] for r in runs if r["method"] == m])
            for m in METHODS
            if any(r["method"] == m for r in runs)
        }
        agg = aggregate_scores(scores, reps=2000, seed=0)
        print(f"B = {pop}")
        for m, est in agg.items():
            e = est["mean"]
            print(
                f"  {m:8s} n={len(scores[m])}  best-agent final return mean "
                f"{500 * e['point']:.1f} [{500 * e['ci'][0]:.1f}, {500 * e['ci'][1]:.1f}]  IQM "
                f"{500 * est['iqm']['point']:.1f}"
            )


def main() -> None:
    jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "openended-jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--pops", type=int, nargs="+", default=[4, 8])
    ap.add_argument("--throughput", action="store_true")
    ap.add_argument("--summary", action="store_true")
    args = ap.parse_args()
    res = json.loads(OUT.read_text()) if OUT.exists() else {"runs": []}
    if not args.summary:
        trainer = GymnaxPPO(GymnaxPPOConfig(num_envs=8, num_steps=64))
        if args.throughput and "throughput" not in res:
            res["throughput"] = throughput(trainer)
            print(json.dumps(res["throughput"]), flush=True)
            _save(res)
        done = {(r["method"], r["population"], r["seed"]) for r in res["runs"]}
        for pop in args.pops:
            for seed in range(args.seeds):
                for m in METHODS:
                    if (m, pop, seed) in done:
                        continue
                    r = one_run(trainer, m, pop, seed, args.rounds)
                    res["runs"].append(r)
                    print(json.dumps({k: v for k, v in r.items() if k != "best_curve"}), flush=True)
                    _save(res)
    summarize(res)
    if "throughput" in res:
        print("throughput", res["throughput"])


if __name__ == "__main__":
    main()
