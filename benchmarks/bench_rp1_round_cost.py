"""Where an RP1 round's time goes on HalfCheetah, and what ``ensemble.max_grad_steps`` saves.

Two parts, each resumable (finished pieces are skipped, results written atomically as they go
to ``benchmarks/results/rp1_round_cost.json``):

- ``rounds``: one RP1 run of the HalfCheetah benchmark's config (``bench_rp1.py --task
  halfcheetah --max-samples 3000 --alpha 0.0005``) to ``--real-steps``, with the seconds of each
  phase of every round (ensemble fit, PPO inside the model, real collection, feedback, evaluation).
- ``fit``: at each data size n of ``--sizes``, one RP1-style round of the ensemble alone: a model
  fitted on the first n - 3000 uniform-random HalfCheetah transitions is warm-started on the
  first n, once with the default config (50 epochs at most, holdout early stopping) and once with
  ``max_grad_steps``; reported are the fit seconds, epochs, gradient steps, elite holdout MSE and
  the RMSE on the next 3000 transitions (what RP1's feedback measures).
- ``chain``: the capped ensemble as a capped run would have it at the largest size: warm-started
  round after round on 1000 + 3000 k transitions, then scored like ``fit`` (the ``fit`` part's
  capped model had only one capped fit before it, so it understates the cap's model quality).

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_rp1_round_cost.py \
        --parts rounds fit chain --sizes 30000 100000 --max-grad-steps 2000
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import jax  # noqa: E402

from common import REPO, machine_info, print_table  # noqa: E402

jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "openended-jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import dataclasses  # noqa: E402

import numpy as np  # noqa: E402

from openended.runs import read_json, write_json  # noqa: E402
from openended.worldmodels.ensemble import EnsembleConfig, model_rmse, train_ensemble  # noqa: E402
from openended.worldmodels.rp1 import RP1Config, run_rp1  # noqa: E402

OUT = REPO / "benchmarks" / "results" / "rp1_round_cost.json"
ROUND = 3000  # real steps per round in the HalfCheetah benchmark (the thesis' default)
# The ensemble these costs were measured with (RP1Config's default before issue 14, now the
# thesis' 2 x 1024 of table D.2); pinned so the recorded numbers stay reproducible.
MEASURED_ENSEMBLE = EnsembleConfig(
    num_members=5, num_elites=5, hidden=(200, 200), activation="relu", max_epochs=50
)


def load() -> dict:
    return read_json(OUT) if OUT.exists() else {}


def save(res: dict) -> None:
    res["machine"] = machine_info()
    write_json(OUT, res)


def rounds_part(args, res: dict) -> None:
    if "rounds" in res:
        return
    from openended.envs.mujoco import MujocoDynamicsEnv, termination_fn

    cfg = RP1Config(
        total_steps=args.real_steps,
        max_samples=ROUND,
        alpha=0.0005,
        ensemble=MEASURED_ENSEMBLE,
        model_envs=64,
        velocity_state=False,
    )
    env = MujocoDynamicsEnv("halfcheetah", seed=0)
    out = run_rp1(cfg, env, None, termination_fn("halfcheetah"), episode_steps=100)
    res["rounds"] = [
        {
            "data_before": r["real_steps"] - r["new_samples"],
            "ensemble_grad_steps": r["ensemble_grad_steps"],
            **r["phase_seconds"],
        }
        for r in out["rounds"]
    ]
    save(res)


def random_cheetah(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    from openended.envs.mujoco import MujocoDynamicsEnv

    env = MujocoDynamicsEnv("halfcheetah", seed=seed)
    rng = np.random.default_rng(seed)
    out = {k: [] for k in ("obs", "action", "reward", "next_obs")}
    ep = 0
    while len(out["obs"]) < n:
        obs = env.reset(seed=ep)
        for _ in range(100):
            a = rng.uniform(-1, 1, env.act_dim).astype(np.float32)
            nxt, r, term, trunc = env.step(a)
            for k, v in zip(out, (obs, a, r, nxt), strict=True):
                out[k].append(v)
            obs = nxt
            if term or trunc:
                break
        ep += 1
    return {k: np.asarray(v[:n], np.float32) for k, v in out.items()}


def fit_part(args, res: dict) -> None:
    fits = res.setdefault("fit", {})
    todo = [n for n in args.sizes if str(n) not in fits]
    if not todo:
        return
    data = random_cheetah(max(todo) + ROUND)
    base = MEASURED_ENSEMBLE
    capped = dataclasses.replace(base, max_grad_steps=args.max_grad_steps)
    cut = lambda n: [data[k][:n] for k in ("obs", "action", "reward", "next_obs")]
    for n in todo:
        key = jax.random.key(n)
        # the previous round's model (its own fit capped too, to keep this part short)
        prev, _ = train_ensemble(jax.random.fold_in(key, 0), *cut(n - ROUND), capped)
        new = [data[k][n : n + ROUND] for k in ("obs", "action", "reward", "next_obs")]
        row = {}
        for name, cfg in (("default", base), (f"max_grad_steps={args.max_grad_steps}", capped)):
            t = time.perf_counter()
            model, info = train_ensemble(jax.random.fold_in(key, 1), *cut(n), cfg, init=prev)
            jax.block_until_ready(model.params)
            elite_mse = np.asarray(info["holdout_mse"])[info["elites"]]
            row[name] = {
                "seconds": time.perf_counter() - t,
                "epochs": info["epochs"],
                "grad_steps": info["grad_steps"],
                "elite_holdout_mse": float(elite_mse.mean()),
                "rmse_next_3000": model_rmse(model, *new),
            }
            print(n, name, row[name], flush=True)
        fits[str(n)] = row
        save(res)


def chain_part(args, res: dict) -> None:
    """The capped ensemble as a capped RP1 run would have it: warm-started round after round
    (1000 + 3000 k transitions) up to the largest size, then scored like ``fit``."""
    if "chain" in res:
        return
    n_max = max(args.sizes)
    data = random_cheetah(n_max + ROUND)
    cfg = dataclasses.replace(MEASURED_ENSEMBLE, max_grad_steps=args.max_grad_steps)
    cut = lambda a, b: [data[k][a:b] for k in ("obs", "action", "reward", "next_obs")]
    model, per_round = None, []
    for n in range(1000, n_max + 1, ROUND):
        t = time.perf_counter()
        model, info = train_ensemble(jax.random.key(n), *cut(0, n), cfg, init=model)
        jax.block_until_ready(model.params)
        per_round.append([n, time.perf_counter() - t, info["grad_steps"]])
    elite_mse = np.asarray(info["holdout_mse"])[info["elites"]]
    res["chain"] = {
        "max_grad_steps": args.max_grad_steps,
        "rounds": per_round,
        "total_fit_seconds": sum(r[1] for r in per_round),
        "final": {
            "n": per_round[-1][0],
            "elite_holdout_mse": float(elite_mse.mean()),
            "rmse_next_3000": model_rmse(model, *cut(n, n + ROUND)),
        },
    }
    save(res)


def report(res: dict) -> None:
    if "rounds" in res:
        keys = ["model_fit", "policy", "collect", "feedback", "eval"]
        print_table(
            ["data before", "grad steps", *keys],
            [
                [r["data_before"], r["ensemble_grad_steps"], *(f"{r[k]:.1f}" for k in keys)]
                for r in res["rounds"]
            ],
        )
    rows = []
    for n, row in res.get("fit", {}).items():
        for name, v in row.items():
            rows.append(
                [n, name, f"{v['seconds']:.1f}", v["epochs"], v["grad_steps"],
                 f"{v['elite_holdout_mse']:.4f}", f"{v['rmse_next_3000']:.4f}"]
            )  # fmt: skip
    if rows:
        print_table(["n", "fit", "s", "epochs", "steps", "holdout mse", "rmse next"], rows)
    if "chain" in res:
        c = res["chain"]
        print(
            f"chain of {len(c['rounds'])} capped rounds to n = {c['final']['n']}: "
            f"{c['total_fit_seconds']:.0f} s of fitting; final {c['final']}"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    parts = ["rounds", "fit", "chain"]
    ap.add_argument("--parts", nargs="+", default=parts, choices=parts)
    ap.add_argument("--real-steps", type=int, default=10_000)
    ap.add_argument("--sizes", type=int, nargs="+", default=[30_000, 100_000])
    ap.add_argument("--max-grad-steps", type=int, default=2000)
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    res = load()
    if not args.report_only:
        if "rounds" in args.parts:
            rounds_part(args, res)
        if "fit" in args.parts:
            fit_part(args, res)
        if "chain" in args.parts:
            chain_part(args, res)
    report(res)


if __name__ == "__main__":
    main()
