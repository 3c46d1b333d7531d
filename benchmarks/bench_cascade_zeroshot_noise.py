"""How noisy is the walker's zero-shot test itself? One dataset, several world models, several
zero-shot fits each: the spread the CASCADE comparison's method gaps must beat.

    PYTHONPATH=src nice -n 5 .venv/bin/python benchmarks/bench_cascade_zeroshot_noise.py

The walker comparison (``bench_cascade.py --env walker``) scores each deployment by fitting a
reward head on the frozen world model's latents, training a task policy in imagination and
testing it in real episodes. Its deployment-0 data is the same kind (uniform random actions)
in every seed, yet it scored 0.033, 0.080 and 0.055 in seeds 0-2, while the methods' final gaps
are 0.005-0.017. This script holds the data fixed and splits that spread into its parts:

- the **data**: seed ``--seed``'s deployment 0, collected once exactly as the comparison's runs
  collect it (same keys, same world-model initialisation);
- the **world model**: ``--models`` trainings on that data at the comparison's scale (500
  updates), model 0 with the run's own key and the others with keys folded from it;
- the **zero-shot fit**: ``--fits`` reward-head + task-policy fits per model (500 + 200
  updates, 4 real test episodes per task, the test's start states fixed), fit 0 with the run's
  own key.

Model 0 / fit 0 is the comparison's own deployment-0 evaluation, so its score must equal the
``zero_shot_score`` of deployment 0 in ``walker-random/<method>-s<seed>-D3/metrics.jsonl``
(printed as a check when that file is present). Results go to ``--out`` after every fit, and a
rerun skips the fits already there. Reported: every fit's scores, and over the models whose
fits are all done their mean and range, the pooled within-model and the between-model standard
deviations (a one-way random-effects split), and each task's standard deviation.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bench_cascade import SCALE, config
from common import cpu_model
from openended.atomic import atomic_write_text
from openended.envs.dmc import TASKS
from openended.worldmodels.cascade_run import CascadeConfig, program

ROOT = Path("benchmarks/results/cascade_minigrid/walker-random")


def walker_config(seed: int) -> CascadeConfig:
    """The comparison's walker config: bench_cascade's own, for a Random run at its SCALE."""
    args = argparse.Namespace(env="walker", population=4, lam=None, starts=256, **SCALE["walker"])
    return config("random", seed, args).resolved()


def variance_split(scores: np.ndarray) -> dict[str, float]:
    """One-way random-effects split of ``scores[model, fit]``: the pooled within-model standard
    deviation, and the between-model one from the ANOVA estimator (clipped at 0)."""
    m, f = scores.shape
    within = float(np.mean(np.var(scores, axis=1, ddof=1))) if f > 1 else float("nan")
    means = scores.mean(1)
    between_means = float(np.var(means, ddof=1)) if m > 1 else float("nan")
    between = max(between_means - within / f, 0.0) if f > 1 and m > 1 else float("nan")
    return {
        "within_model_sd": float(np.sqrt(within)),
        "between_model_sd": float(np.sqrt(between)),
        "total_sd": float(np.std(scores, ddof=1)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="whose deployment-0 data (default 0)")
    ap.add_argument("--models", type=int, default=3, help="world-model trainings on the data")
    ap.add_argument("--fits", type=int, default=2, help="zero-shot fits per world model")
    ap.add_argument("--out", type=Path, default=None, help="default ROOT/zeroshot_noise-sSEED.json")
    args = ap.parse_args()
    for name in ("models", "fits"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name} {getattr(args, name)}: must be at least 1")
    out_path = args.out or ROOT / f"zeroshot_noise-s{args.seed}.json"
    cfg = walker_config(args.seed)
    cfg_json = json.loads(json.dumps(dataclasses.asdict(cfg)))
    done: dict = json.loads(out_path.read_text()) if out_path.exists() else {}
    if done and done.get("config") != cfg_json:
        raise SystemExit(f"{out_path} was made with another config; give --out a new path")
    fits: dict[str, dict] = done.get("fits", {})

    def save() -> dict:
        rec = {"config": cfg_json, "machine": cpu_model(), "jax": jax.__version__, "fits": fits}
        models = sorted({int(k.split("/")[0]) for k in fits})
        complete = [m for m in models if all(f"{m}/{j}" in fits for j in range(args.fits))]
        if complete:

            def table(name: str) -> np.ndarray:  # [model, fit]
                return np.asarray(
                    [[fits[f"{m}/{j}"][name] for j in range(args.fits)] for m in complete]
                )

            grid = table("zero_shot_score")
            rec["summary"] = {
                "models": len(complete),
                "fits_per_model": args.fits,
                "mean": float(grid.mean()),
                "min": float(grid.min()),
                "max": float(grid.max()),
                **variance_split(grid),
                "per_task_sd": {t: float(np.std(table(f"zero_shot_{t}"), ddof=1)) for t in TASKS},
            }
        atomic_write_text(out_path, json.dumps(rec, indent=1))
        return rec

    todo = {m: [j for j in range(args.fits) if f"{m}/{j}" not in fits] for m in range(args.models)}
    if any(todo.values()):
        run_fits(cfg, todo, fits, save)
    summary = save().get("summary")
    if summary:
        print(json.dumps(summary, indent=1))
    run0 = ROOT / f"random-s{args.seed}-D3" / "metrics.jsonl"
    if run0.exists() and "0/0" in fits:
        logged = json.loads(run0.read_text().splitlines()[0])["zero_shot_score"]
        got = fits["0/0"]["zero_shot_score"]
        print(f"check: model 0 fit 0 scores {got:.6f}; the comparison's run logged {logged:.6f}")
    return 0


def run_fits(cfg: CascadeConfig, todo: dict[int, list[int]], fits: dict, save) -> None:
    """Collect the seed's deployment-0 data, then train each model in ``todo`` and make its
    missing fits, adding each to ``fits`` and calling ``save`` after it."""
    # the same program, keys and initialisation as the comparison's run of this seed
    prog = program(dataclasses.replace(cfg, deployments=1, seed=0, zero_shot_every=1))
    k_col, _, k_model, _, k_zero = prog.keys(cfg.seed, 0)
    k_wm, k_ex = jax.random.split(jax.random.key(cfg.seed))
    train = prog.init(k_wm, k_ex)
    t0 = time.perf_counter()
    new = prog.collect_deployment(train["wm"]["model"], train["explorers"]["actor"], k_col, True)
    print(f"collected {cfg.deployment_size} random transitions in {time.perf_counter() - t0:.0f} s")
    # the run's buffer: room for all its deployments, deployment 0's streams filled
    buf = prog.empty_data(cfg.deployments * cfg.num_envs, prog.steps_per_env)
    for k in buf:
        buf[k][: cfg.num_envs] = new[k]
    data = {k: jnp.asarray(v) for k, v in buf.items()}
    filled = jnp.int32(cfg.num_envs)

    for m, js in todo.items():
        if not js:
            continue
        t0 = time.perf_counter()
        key_m = k_model if m == 0 else jax.random.fold_in(k_model, m)
        wm, _ = prog.train_model(train["wm"], data, filled, key_m, n=cfg.model_steps)
        model_s = time.perf_counter() - t0
        for j in js:
            t0 = time.perf_counter()
            key_j = k_zero if j == 0 else jax.random.fold_in(k_zero, j)
            zs = prog.zero_shot_eval(
                wm, data, filled, key_j, cfg.zero_shot_reward_steps, cfg.zero_shot_task_steps
            )
            zs["seconds"] = {"model": model_s, "zero_shot": time.perf_counter() - t0}
            fits[f"{m}/{j}"] = zs
            print(
                f"model {m} fit {j}: score {zs['zero_shot_score']:.4f} ("
                + ", ".join(f"{t} {zs[f'zero_shot_{t}']:.3f}" for t in TASKS)
                + f") in {zs['seconds']['zero_shot']:.0f} s",
                flush=True,
            )
            save()


if __name__ == "__main__":
    sys.exit(main())
