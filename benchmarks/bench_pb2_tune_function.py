"""Ray's own ``pbt_function`` toy through ``tune.Tuner``: our drop-in PB2 and PBT against Ray's,
each script written the way Ray's docs write it (metric and mode in ``TuneConfig``).

The trainable is ``ray.tune.examples.pbt_function.pbt_function``, imported from the installed
Ray (accuracy grows fastest when lr tracks an optimum that moves with the accuracy; Gaussian
noise; a trial stops itself when the accuracy passes 200). Population 4 (one trial per initial
lr, the same 4 lrs for every method of a seed, drawn from the seed), ready and checkpointed
every 5 iterations, 100 iterations, lr in [1e-4, 0.02], quantile 25%, 0.5 CPU per trial on
``ray.init(num_cpus=2)``, ``reuse_actors=True``.

- ``ours-pb2``: ``openended.autorl.ray_tune.PB2(hyperparam_bounds={"lr": [1e-4, 0.02]})``
- ``ray-pb2``: ``ray.tune.schedulers.PB2`` with the same arguments
- ``ours-pbt``: ``openended.autorl.ray_tune.PBT(hyperparam_mutations={"lr": tune.uniform(..)})``
- ``ray-pbt``: ``ray.tune.schedulers.PopulationBasedTraining`` with the same arguments
- ``ours-pb2-fullfit``: ``ours-pb2`` with every GP refit as long as the first (4 starts of 60
  Adam steps), to see what the cheaper refits cost
- ``ours-pb2-fastrefit``: ``ours-pb2`` with the refits of 2026-12-17's first sitting (every
  refit 2 starts of 10 steps, no full refits; ``gp_full_refit_growth=None``)

Score: the best trial's final accuracy. The trainable draws its noise from the unseeded global
generators in each actor, so a seed fixes the initial lrs and the schedulers' seeds, not the
run; differences are paired by seed. Results go to ``benchmarks/results/pb2_tune_function.json``
or ``--out`` (finished pairs are skipped, so rerunning adds seeds).

    flock /tmp/oe-heavy.lock env PYTHONPATH=src .venv/bin/python \\
        benchmarks/bench_pb2_tune_function.py --seeds 10
"""

from __future__ import annotations

import json
import random
import time
from pathlib import Path

import numpy as np

from bench_pb2_tune import bootstrap_ci, run_resumable, seed_args

OUT = Path(__file__).resolve().parent / "results" / "pb2_tune_function.json"
LO, HI = 1e-4, 0.02
POP, INTERVAL, STEPS = 4, 5, 100
METHODS = ("ours-pb2", "ray-pb2", "ours-pbt", "ray-pbt", "ours-pb2-fullfit", "ours-pb2-fastrefit")
PAIRS = (
    ("ours-pb2", "ray-pb2"),
    ("ours-pbt", "ray-pbt"),
    ("ours-pb2", "ray-pbt"),
    ("ours-pb2-fullfit", "ours-pb2"),
    ("ours-pb2-fullfit", "ray-pb2"),
    ("ours-pb2", "ours-pb2-fastrefit"),
    ("ours-pb2-fastrefit", "ray-pb2"),
)


def scheduler(method: str, seed: int):  # noqa: ANN201
    from ray import tune

    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002 - Ray's schedulers draw from the global generators
    common = dict(time_attr="training_iteration", perturbation_interval=INTERVAL)
    if method == "ours-pb2":
        from openended.autorl.ray_tune import PB2

        return PB2(hyperparam_bounds={"lr": [LO, HI]}, seed=seed, **common)
    if method == "ours-pb2-fullfit":  # every refit as the first fit: 4 starts of 60 steps
        from openended.autorl.ray_tune import PB2

        return PB2(
            hyperparam_bounds={"lr": [LO, HI]},
            seed=seed,
            gp_refit_starts=4,
            gp_refit_steps=60,
            **common,
        )
    if method == "ours-pb2-fastrefit":  # the cheap refits alone
        from openended.autorl.ray_tune import PB2

        return PB2(
            hyperparam_bounds={"lr": [LO, HI]},
            seed=seed,
            gp_full_refit_growth=None,
            gp_refit_starts=2,
            gp_refit_steps=10,
            **common,
        )
    if method == "ray-pb2":
        from ray.tune.schedulers.pb2 import PB2

        return PB2(hyperparam_bounds={"lr": [LO, HI]}, **common)
    if method == "ours-pbt":
        from openended.autorl.ray_tune import PBT

        return PBT(hyperparam_mutations={"lr": tune.uniform(LO, HI)}, seed=seed, **common)
    from ray.tune.schedulers import PopulationBasedTraining

    return PopulationBasedTraining(hyperparam_mutations={"lr": tune.uniform(LO, HI)}, **common)


def one_run(method: str, seed: int, storage: str) -> dict:
    from ray import tune
    from ray.tune.examples.pbt_function import pbt_function

    lrs = np.random.default_rng(seed).uniform(LO, HI, POP).tolist()
    tuner = tune.Tuner(
        tune.with_resources(pbt_function, {"cpu": 0.5}),
        param_space={"lr": tune.grid_search(lrs), "checkpoint_interval": INTERVAL},
        tune_config=tune.TuneConfig(
            scheduler=scheduler(method, seed),
            metric="mean_accuracy",
            mode="max",
            num_samples=1,
            reuse_actors=True,
        ),
        run_config=tune.RunConfig(
            storage_path=storage,
            name=f"{method}-s{seed}",
            stop={"training_iteration": STEPS},
            verbose=0,
        ),
    )
    t0 = time.perf_counter()
    results = tuner.fit()
    seconds = time.perf_counter() - t0
    if results.errors:
        raise RuntimeError(f"{method} seed {seed}: {results.errors}")
    finals = [float(r.metrics["mean_accuracy"]) for r in results]
    return {
        "method": method,
        "seed": seed,
        "best_final": max(finals),
        "finals": finals,
        "iterations": [int(r.metrics["training_iteration"]) for r in results],
        "initial_lrs": lrs,
        "seconds": seconds,
    }


def summarize(res: dict) -> None:
    print(f"pbt_function, {POP} trials, {STEPS} iterations: best trial's final accuracy")
    for m in METHODS:
        v = [r["best_final"] for r in res.values() if r["method"] == m]
        s = [r["seconds"] for r in res.values() if r["method"] == m]
        if v:
            sem = np.std(v, ddof=1) / np.sqrt(len(v)) if len(v) > 1 else float("nan")
            print(
                f"  {m:9s} n={len(v):2d}  {np.mean(v):6.1f} +- {sem:4.1f} (sem)  "
                f"wall per run median {np.median(s):5.0f} s  per seed {[round(x) for x in v]}"
            )
    for a, b in PAIRS:
        seeds = sorted(
            {r["seed"] for r in res.values() if r["method"] == a}
            & {r["seed"] for r in res.values() if r["method"] == b}
        )
        if len(seeds) < 2:
            continue
        d = np.array([res[f"{a}-{s}"]["best_final"] - res[f"{b}-{s}"]["best_final"] for s in seeds])
        lo, hi = bootstrap_ci(d)
        print(
            f"  {a} - {b} over {len(seeds)} paired seeds: {d.mean():+.1f} "
            f"[{lo:+.1f}, {hi:+.1f}] (95% bootstrap CI), higher on {(d > 0).sum()}/{len(seeds)}"
        )


def main() -> int:
    args = seed_args(__doc__, METHODS, list(METHODS[:4]), 10, OUT)
    if args.summary:
        res = json.loads(args.out.read_text()) if args.out.exists() else {}
    else:
        res = run_resumable(args.out, one_run, args.methods, range(args.first_seed, args.seeds))
    summarize(res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
