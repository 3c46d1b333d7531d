"""Ray Tune's PB2 against our PB2, both as Ray Tune schedulers, on Ray's ``pbt_function`` toy.

``bench_pb2_toy.py`` calls Ray's PB2 numerics inside our synchronous loop. This one runs both
schedulers the way a Ray user would: ``tune.Tuner`` with a checkpointing function trainable,
trials as actors, exploit as a checkpoint restore, asynchronous ready steps (``synch=False``).

- ``ray``: ``ray.tune.schedulers.PB2`` (Ray's own class, unchanged);
- ``ours``: ``openended.autorl.ray_tune.make_ray_scheduler("pb2", ...)`` (its default
  ``query_context="clone-score"``: the GP is asked at the clone's current score);
- ``ours-last-start``: the same with ``query_context="last-start"`` (asked at the start score
  of the clone's last interval, as Ray's PB2 does; see ray_tune.py);
- ``ray-pbt``: ``ray.tune.schedulers.PopulationBasedTraining``, for reference, with
  ``hyperparam_mutations={"lr": tune.uniform(LO, HI)}`` (before 2026-12-17 it passed
  ``[LO, HI]``, which Ray's PBT reads as the two choices {LO, HI}; no result of it was recorded).
- ``ray-std``: Ray's ``PB2`` with one change, its UCB adding kappa times the posterior standard
  deviation instead of the variance (the defect in docs/peers.md), to measure what that defect does.
- ``ray-noise``: Ray's ``PB2`` with one change, a learned observation-noise variance
  (scikit-learn's ``WhiteKernel`` added to its kernel) where Ray fits a noise-free GP
  (``alpha=1e-10``), as ours does.
- ``ours-lownoise``: ours with the GP's noise variance bounded to [1e-6, 1e-4] (``gp_noise``),
  so it nearly interpolates the data as Ray's does.

Same objective as ``bench_pb2_toy.py`` (accuracy grows fastest when lr tracks an optimum that
moves with the accuracy; noise), 4 trials, ready every 5 iterations, quantile 25%, 200
iterations, lr in [1e-4, 2e-2], the same 4 initial learning rates per seed for every method
(a grid drawn from the seed). The objective's noise is seeded by (seed, lr, iteration), so two
trials at the same lr and iteration draw the same noise; Ray delivers results asynchronously,
so a seed does not fix a run exactly. Score: the best trial's final accuracy. Results go to
``benchmarks/results/pb2_tune.json``; finished (method, seed) pairs are skipped, so the
command can be rerun to add seeds (``--first-seed`` runs a slice of them).

    flock /tmp/oe-heavy.lock env PYTHONPATH=src .venv/bin/python benchmarks/bench_pb2_tune.py \
        --seeds 5
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "pb2_tune.json"
LO, HI = 1e-4, 2e-2
POP, INTERVAL, STEPS = 4, 5, 200
METHODS = ("ray", "ours", "ours-last-start", "ray-pbt", "ray-std", "ray-noise", "ours-lownoise")


def toy_trainable(config: dict) -> None:
    """One trial: ``bench_pb2_toy.step``, checkpointed every ready step."""
    from ray import tune

    from bench_pb2_toy import step  # the same objective, one trial at a time

    state = {"acc": 0.0, "it": 0}
    ckpt = tune.get_checkpoint()
    if ckpt is not None:
        with ckpt.as_directory() as d, open(os.path.join(d, "state.json")) as f:
            state = json.load(f)
    lr = float(config["lr"])
    while state["it"] < STEPS:
        rng = np.random.default_rng([config["seed"], int(lr * 1e9), state["it"]])
        state["acc"] = float(step(np.array([state["acc"]]), np.array([lr]), rng)[0])
        state["it"] += 1
        metrics = {"mean_accuracy": state["acc"], "lr": lr}
        if state["it"] % INTERVAL == 0:
            with tempfile.TemporaryDirectory() as d:
                with open(os.path.join(d, "state.json"), "w") as f:
                    json.dump(state, f)
                tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(d))
        else:
            tune.report(metrics)


def _ucb_std(m, m1, x, fixed, kappa=None):  # noqa: ANN001, ANN202
    """Ray's ``pb2_utils.UCB`` with the standard deviation where it adds the variance."""
    beta_t = 0.2 + max(0, np.log(0.4 * m.X_train_.shape[0]))
    kappa = np.sqrt(beta_t) if kappa is None else kappa
    xtest = np.concatenate((fixed.reshape(-1, 1), np.array(x).reshape(-1, 1))).T
    try:
        mean = m.predict(xtest)[0]
    except ValueError:
        mean = -9999
    try:
        _, std = m1.predict(xtest, return_std=True)
        sd = std[0]
    except ValueError:
        sd = 0
    return mean + kappa * sd


def _noisy_kernel(**kw):  # noqa: ANN003, ANN202
    """Ray's kernel plus a learned noise variance (Ray's own fits none)."""
    from ray.tune.schedulers.pb2_utils import TV_SquaredExp
    from sklearn.gaussian_process.kernels import WhiteKernel

    return TV_SquaredExp(**kw) + WhiteKernel(noise_level=0.1, noise_level_bounds=(1e-3, 2.0))


def _patched_pb2(name: str, value):  # noqa: ANN001, ANN202
    """``PB2`` whose explore step runs with ``pb2.<name>`` replaced (only during the call)."""
    import ray.tune.schedulers.pb2 as pb2

    class PatchedPB2(pb2.PB2):
        def _get_new_config(self, trial, trial_to_clone):  # noqa: ANN001, ANN202
            orig = getattr(pb2, name)
            setattr(pb2, name, value)
            try:
                return super()._get_new_config(trial, trial_to_clone)
            finally:
                setattr(pb2, name, orig)

    return PatchedPB2


def scheduler(method: str, seed: int, log_config: bool = True, **kw):
    """The scheduler of one method (``kw`` goes to ours; ``log_config=False`` stops Ray's PBT
    family writing a config log per trial, which ``pb2_tune_sim.py``'s fake trials lack)."""
    from ray.tune.schedulers import PopulationBasedTraining
    from ray.tune.schedulers.pb2 import PB2

    common = dict(metric="mean_accuracy", mode="max", perturbation_interval=INTERVAL)
    if method in ("ray", "ray-std", "ray-noise"):
        np.random.seed(seed)  # noqa: NPY002 - Ray's PB2 draws from numpy's global generator
        if method == "ray-std":
            cls = _patched_pb2("UCB", _ucb_std)
        elif method == "ray-noise":
            cls = _patched_pb2("TV_SquaredExp", _noisy_kernel)
        else:
            cls = PB2
        return cls(
            time_attr="training_iteration",
            hyperparam_bounds={"lr": [LO, HI]},
            quantile_fraction=0.25,
            log_config=log_config,
            **common,
        )
    if method == "ray-pbt":
        from ray import tune

        np.random.seed(seed)  # noqa: NPY002
        return PopulationBasedTraining(
            time_attr="training_iteration",
            # A domain, not [LO, HI]: Ray's PBT reads a list as the set of choices {LO, HI}.
            hyperparam_mutations={"lr": tune.uniform(LO, HI)},
            quantile_fraction=0.25,
            log_config=log_config,
            **common,
        )
    from openended.autorl.ray_tune import make_ray_scheduler

    sch = make_ray_scheduler(
        "pb2",
        {"lr": (LO, HI)},
        population=POP,
        num_rounds=STEPS // INTERVAL,
        seed=seed,
        query_context="last-start" if method == "ours-last-start" else "clone-score",
        **({"gp_noise": (1e-6, 1e-4)} if method == "ours-lownoise" else {}),
        **kw,
        **common,
    )
    sch._log_config = log_config
    return sch


def one_run(method: str, seed: int, storage: str) -> dict:
    from ray import tune

    lrs = np.random.default_rng(seed).uniform(LO, HI, POP).tolist()
    tuner = tune.Tuner(
        tune.with_resources(toy_trainable, {"cpu": 0.5}),
        param_space={"lr": tune.grid_search(lrs), "seed": seed},
        tune_config=tune.TuneConfig(scheduler=scheduler(method, seed), num_samples=1),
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
    finals = [float(r.metrics["mean_accuracy"]) for r in results]
    iters = [int(r.metrics["training_iteration"]) for r in results]
    if min(iters) < STEPS:
        raise RuntimeError(f"{method} seed {seed}: a trial stopped early at {min(iters)} steps")
    return {
        "method": method,
        "seed": seed,
        "best_final": max(finals),
        "finals": finals,
        "initial_lrs": lrs,
        "seconds": seconds,
    }


def bootstrap_ci(x: np.ndarray, reps: int = 2000) -> tuple[float, float]:
    """95% percentile bootstrap interval of the mean over seeds."""
    rng = np.random.default_rng(0)
    means = rng.choice(x, (reps, len(x))).mean(1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def summarize(res: dict) -> None:
    print(f"best trial's final accuracy after {STEPS} iterations, {POP} trials:")
    by = {m: [r["best_final"] for r in res.values() if r["method"] == m] for m in METHODS}
    for m, v in by.items():
        if v:
            lo, hi = bootstrap_ci(np.asarray(v))
            print(f"  {m:17s} n={len(v)}  mean {np.mean(v):6.1f} [{lo:6.1f}, {hi:6.1f}]")
    for m in ("ours", "ours-last-start"):
        common = sorted(
            set(r["seed"] for r in res.values() if r["method"] == "ray")
            & set(r["seed"] for r in res.values() if r["method"] == m)
        )
        if not common:
            continue
        a = np.array([res[f"{m}-{s}"]["best_final"] for s in common])
        b = np.array([res[f"ray-{s}"]["best_final"] for s in common])
        lo, hi = bootstrap_ci(a - b)
        print(
            f"  {m} / ray over {len(common)} paired seeds: ratio {a.mean() / b.mean():.3f}, "
            f"paired diff {np.mean(a - b):+.1f} [{lo:+.1f}, {hi:+.1f}], higher on "
            f"{int((a > b).sum())}/{len(common)}"
        )


def run_resumable(
    out: Path, one_run: Callable[[str, int, str], dict], methods: list[str], seeds: range
) -> dict:
    """Run every (method, seed) not yet in ``out`` (a JSON dict keyed ``method-seed``), saving
    after each run, so an interrupted command resumes where it stopped. Returns all results."""
    import ray

    res = json.loads(out.read_text()) if out.exists() else {}
    todo = [(m, s) for s in seeds for m in methods if f"{m}-{s}" not in res]
    if not todo:
        return res
    here = Path(__file__).resolve().parent
    path = os.pathsep.join([str(here), str(here.parent / "src")])
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": path, "JAX_PLATFORMS": "cpu"}},
    )
    try:
        with tempfile.TemporaryDirectory() as storage:
            for m, seed in todo:
                res[f"{m}-{seed}"] = r = one_run(m, seed, storage)
                print(json.dumps(r), flush=True)
                out.parent.mkdir(parents=True, exist_ok=True)
                tmp = out.with_suffix(".tmp")
                tmp.write_text(json.dumps(res, indent=1))
                tmp.replace(out)
    finally:
        ray.shutdown()
    return res


def seed_args(
    doc: str, methods: tuple[str, ...], default_methods: list[str], seeds: int, out: Path
) -> argparse.Namespace:
    """The command line both Tune benchmarks take."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=out, help="results file (resumed if present)")
    ap.add_argument("--seeds", type=int, default=seeds)
    ap.add_argument("--first-seed", type=int, default=0, help="run seeds first-seed..seeds-1")
    ap.add_argument("--methods", nargs="+", default=default_methods, choices=methods)
    ap.add_argument("--summary", action="store_true", help="only summarise the saved results")
    return ap.parse_args()


def main() -> int:
    args = seed_args(__doc__, METHODS, list(METHODS), 5, OUT)
    if args.summary:
        res = json.loads(args.out.read_text()) if args.out.exists() else {}
    else:
        res = run_resumable(args.out, one_run, args.methods, range(args.first_seed, args.seeds))
    summarize(res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
