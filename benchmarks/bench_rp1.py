"""Ready Policy One vs greedy vs V+R (thesis table 6.1 layout): JAX Pendulum or a MuJoCo task.

Each method learns an ensemble and a Gaussian PPO policy from scratch; the only differences
are how lambda is chosen (exponential weights / 0 / 0.5), RP1's early stopping of data
collection, and the greedy baseline's collection noise. We report the best evaluation return
reached within each real-step budget (median over seeds, as the thesis) and Welch t-statistics.

Resumable (each run saves its state every round and finished runs are skipped);
``--max-minutes`` bounds one invocation, stopping inside a run after the round that crosses it:

    nice -n 5 env PYTHONPATH=src python benchmarks/bench_rp1.py \
        --task halfcheetah --budgets 4000 10000 --seeds 10 --max-minutes 14   # repeat

``--max-grad-steps N`` caps the ensemble's gradient steps per round (warm-started), which keeps
a round's fit cost flat as the data grows; 2000 leaves every round up to 10^4 real steps
unchanged (they take at most 1600) and is what makes 10^5 runs affordable on a CPU.

Everything not set by a flag is :class:`RP1Config`'s thesis default (reward-variance
information term, eq. D.1 feedback in RMSE units, alpha = delta = 0.0005, 3000 samples per
round at most, Monte-Carlo advantages, ME-TRPO termination after at least 10 updates, the
velocity state, imagined states bounded to the data's range). Two defaults are sized for a
2-core CPU and say so in ``--help``: the ensemble's layers (``--model-hidden``, 200 200; the
thesis 1024 1024) and the policy batch (``--model-envs`` 64 x 100 steps; the thesis 50,000),
with at most ``--max-policy-updates`` 20 updates per round. Results of this objective go to
``results/rp1_<task>_thesis/``; the previous objective's stay where they were.

One-change variants, to find what RP1's win comes from (issue 14), go to ``<dir>_<tag>/`` and
are reported against the untagged runs on the same seeds (Welch's t-test of each variant method
against each base method):

    # (a) the baselines with about RP1's number of policy updates (~900 over their 3 rounds)
    ... --methods greedy vr --min-policy-updates 300 --max-policy-updates 300 --tag upd300
    # (b) RP1's short rounds (early stopping) without the bandit: one fixed lambda
    ... --methods rp1 --lambdas 0 --tag fixlam0
    ... --methods rp1 --lambdas 0.5 --tag fixlam05

MuJoCo tasks (gymnasium, ``openended[mujoco]``) run real episodes of ``--episode-steps`` steps
(100 for HalfCheetah as in the thesis' RP1 setup, which also trains the policy on 100-step
imagined episodes), so returns are on the thesis' table 6.1 scale.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import jax  # noqa: E402

from common import REPO, machine_info, print_table, t_interval  # noqa: E402

jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "openended-jax"))
# Cache every compile, however small: RP1's data grows by one episode a round, so its rounds
# meet new array shapes (before commit 47a06a6 the model fit recompiled ~70 small programs a
# round, ~4 s of a ~7 s fit; since then once per size bucket). The sequence of sizes is the
# same in every seed, so from the second seed on they load from disk (the same executables).
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

import numpy as np  # noqa: E402

from openended.envs.mujoco import TASKS as MUJOCO_TASKS  # noqa: E402
from openended.envs.pendulum import Pendulum, make_params, pendulum_termination  # noqa: E402
from openended.runs import read_json, write_json  # noqa: E402
from openended.worldmodels.rp1 import METHODS, RP1Config, best_at, run_rp1  # noqa: E402

RESULTS = REPO / "benchmarks" / "results"


def out_dir(args) -> Path:
    # the results of the previous objective (all-output disagreement, mixed-unit feedback,
    # delta 0.05, unbounded rollouts) stay in rp1/, rp1_<task>/, rp1_<task>_steps<N>/
    name = "rp1_thesis" if args.task == "pendulum" else f"rp1_{args.task}_thesis"
    if args.max_grad_steps is not None:
        name += f"_steps{args.max_grad_steps}"
    if args.tag:
        name += f"_{args.tag}"
    return RESULTS / name


def base_dir(args) -> Path:
    """The untagged directory a ``--tag`` variant is compared against."""
    return out_dir(argparse.Namespace(**{**vars(args), "tag": ""}))


def config(args, method: str, seed: int) -> RP1Config:
    """RP1Config's thesis defaults, with the benchmark's CPU-sized model and policy batch."""
    base = RP1Config()
    ensemble = dataclasses.replace(
        base.ensemble, hidden=tuple(args.model_hidden), max_grad_steps=args.max_grad_steps
    )
    return RP1Config(
        ensemble=ensemble,
        method=method,
        seed=seed,
        total_steps=max(args.budgets),
        task=args.task,
        init_samples=args.init_samples,
        max_samples=args.max_samples,
        alpha=args.alpha,
        delta=args.delta,
        lambdas=tuple(args.lambdas),
        min_policy_updates=args.min_policy_updates,
        max_policy_updates=args.max_policy_updates,
        model_envs=args.model_envs,
        model_horizon=args.model_horizon,
        episode_steps=args.episode_steps,
        velocity_state=not args.no_velocity_state,
    )


def make_env(args, seed: int):
    """``(env, params, termination_fn, episode_steps)`` for ``run_rp1``."""
    if args.task == "pendulum":
        return Pendulum(), make_params(), pendulum_termination, None
    from openended.envs.mujoco import MujocoDynamicsEnv, termination_fn

    env = MujocoDynamicsEnv(args.task, seed=seed, velocity_state=not args.no_velocity_state)
    return env, None, termination_fn(args.task), config(args, "rp1", seed).episode_steps


def train_all(args) -> None:
    t0 = time.time()
    out = out_dir(args)
    for seed in range(args.seeds):
        for method in args.methods:
            d = out / f"{method}_s{seed}"
            if (d / "result.json").exists():
                continue
            left = args.max_minutes * 60 - (time.time() - t0)
            if left <= 0:
                print(f"time budget of {args.max_minutes} min used; rerun to continue")
                return
            cfg = config(args, method, seed)
            print(f"== {method} seed {seed}")
            env, params, term, episode_steps = make_env(args, seed)
            res = run_rp1(
                cfg,
                env,
                params,
                term,
                run_dir=d,
                episode_steps=episode_steps,
                max_seconds=left,
            )
            if not res["finished"]:
                print(f"time budget of {args.max_minutes} min used inside a run; rerun to resume")
                return
            write_json(d / "result.json", res)


def read_runs(out: Path) -> dict[str, dict[int, list]]:
    """method -> seed -> rounds, for the methods with at least one run in ``out``; a run still
    under way counts for the budgets its rounds have reached."""
    finished: dict[str, dict[int, list]] = {m: {} for m in METHODS}
    for method in METHODS:
        for p in out.glob(f"{method}_s*/result.json"):
            res = read_json(p)
            finished[method][res["config"]["seed"]] = res["rounds"]
        for p in out.glob(f"{method}_s*/metrics.jsonl"):
            seed = read_json(p.parent / "config.json")["config"]["seed"]
            if seed not in finished[method]:
                lines = p.read_text().splitlines()
                finished[method][seed] = [json.loads(x) for x in lines if x.strip()]
    return {m: r for m, r in finished.items() if r}


def variant_report(args) -> None:
    """A ``--tag`` variant (one change to some methods) against the untagged runs, on the seeds
    both have taken to each budget: medians, and Welch's t-test of every variant method against
    every base method."""
    from scipy import stats

    out, base = out_dir(args), read_runs(base_dir(args))
    var = read_runs(out)
    table, rows = {}, []
    for budget in args.budgets:
        reached = lambda runs: {s for s, r in runs.items() if r and r[-1]["real_steps"] >= budget}
        groups = [reached(r) for r in [*base.values(), *var.values()]]
        seeds = sorted(set.intersection(*groups)) if groups else []
        if not seeds:
            continue
        vals = {f"base {m}": [best_at(base[m][s], budget) for s in seeds] for m in base}
        vals |= {f"{args.tag} {m}": [best_at(var[m][s], budget) for s in seeds] for m in var}
        tests = {}
        for vm in var:
            for bm in base:
                a, b = vals[f"{args.tag} {vm}"], vals[f"base {bm}"]
                r = stats.ttest_ind(a, b, equal_var=False) if len(seeds) >= 2 else None
                tests[f"{args.tag} {vm} vs base {bm}"] = (
                    (float(r.statistic), float(r.pvalue)) if r else (float("nan"),) * 2
                )
        table[budget] = {
            "seeds": seeds,
            "best_return": vals,
            "median": {k: float(np.median(v)) for k, v in vals.items()},
            "welch_t_p": tests,
        }
        for name, v in vals.items():
            rows.append([budget, len(seeds), name, f"{np.median(v):.1f}", f"{np.mean(v):.1f}"])
        for name, (t, pv) in tests.items():
            print(f"{budget}: {name}: t {t:.2f}, p {pv:.3f}")
    print_table(["real steps", "seeds", "runs", "median best", "mean best"], rows)
    write_json(
        out / "summary.json",
        {"base": str(base_dir(args).relative_to(REPO)), "table": table, "args": vars(args)},
    )


def report(args) -> None:
    from scipy import stats

    if args.tag:
        variant_report(args)
        return
    out = out_dir(args)
    table, rows = {}, []
    finished = {m: {} for m in METHODS} | read_runs(out)
    for budget in args.budgets:
        # Only seeds that every method has taken to this budget, so that the columns hold the
        # same seeds when the table is made while runs are still going.
        seeds = sorted(
            set.intersection(
                *(
                    {s for s, r in runs.items() if r and r[-1]["real_steps"] >= budget}
                    for runs in finished.values()
                )
            )
        )
        if not seeds:
            continue
        vals = {m: [best_at(finished[m][s], budget) for s in seeds] for m in METHODS}

        def welch(a: str, b: str) -> tuple[float, float]:
            if min(len(vals[a]), len(vals[b])) < 2:
                return float("nan"), float("nan")
            r = stats.ttest_ind(vals[a], vals[b], equal_var=False)
            return float(r.statistic), float(r.pvalue)

        t1, t2 = welch("rp1", "greedy"), welch("rp1", "vr")
        table[budget] = {
            "seeds": seeds,
            "best_return": vals,
            "median": {m: float(np.median(v)) for m, v in vals.items()},
            "mean_ci95": {m: t_interval(v) for m, v in vals.items()},
            "t_rp1_vs_greedy": t1[0],
            "p_rp1_vs_greedy": t1[1],
            "t_rp1_vs_vr": t2[0],
            "p_rp1_vs_vr": t2[1],
        }
        med, ci = table[budget]["median"], table[budget]["mean_ci95"]
        cell = lambda m: f"{med[m]:.1f} ({ci[m][0]:.1f} [{ci[m][1]:.1f}, {ci[m][2]:.1f}])"
        star = lambda t: f"{t[0]:.2f}{'*' if t[1] < 0.05 else ''} (p {t[1]:.2f})"
        rows.append(
            [budget, len(seeds), cell("greedy"), cell("vr"), cell("rp1"), star(t1), star(t2)]
        )
    print_table(["real steps", "seeds", "Greedy", "V+R", "RP1", "T1", "T2"], rows)
    lam_rows, rp1_runs = [], []
    done = {read_json(p)["config"]["seed"] for p in out.glob("rp1_s*/result.json")}
    for seed, rounds in sorted(finished["rp1"].items()):
        rp1_runs.append(rounds)
        lam_rows.append(
            {
                "run": f"rp1_s{seed}",
                "finished": seed in done,
                "lambdas": [r["lambda"] for r in rounds],
                "new_samples": [r["new_samples"] for r in rounds],
                "early_stopped": [r["early_stopped"] for r in rounds],
            }
        )
    samples = {}
    for method in METHODS:
        per_round = [r["new_samples"] for rs in finished[method].values() for r in rs]
        if per_round:
            q = np.percentile(per_round, [0, 25, 50, 75, 100]).tolist()
            samples[method] = {"rounds": len(per_round), "quantiles_0_25_50_75_100": q}
            print(f"{method}: samples per round over {len(per_round)} rounds, quantiles {q}")
    fig61, shares, grid = None, {}, RP1Config().lambdas
    if rp1_runs:
        from openended.worldmodels.plots import plot_lambda_improvement, plot_lambda_shares
        from openended.worldmodels.rp1 import lambda_improvement, lambda_shares

        shares = lambda_shares({r["run"]: r["lambdas"] for r in lam_rows}, grid)
        plot_lambda_shares(out / "lambda_shares.png", shares, grid)
        print_table(
            ["run", "rounds"] + [f"lambda {x:g}" for x in grid],
            [
                [r["run"], len(r["lambdas"])] + [f"{v:.2f}" for v in shares[r["run"]]]
                for r in lam_rows
            ],
        )

        fig61 = lambda_improvement(rp1_runs, grid)
        plot_lambda_improvement(
            out / "lambda_improvement.png", fig61, f"RP1, {len(rp1_runs)} seeds ({args.task})"
        )
        for lam, st in sorted(fig61.items()):
            print(
                f"lambda {lam:g}: mean one-step improvement {st['mean']:.2f} "
                f"(t {st['t']:.2f}, n {st['n']})"
            )
    seconds = {
        p.parent.name: read_json(p)["rounds"][-1]["seconds"]
        for p in sorted(out.glob("*_s*/result.json"))
    }
    first = out / "rp1_s0" / "result.json"
    if first.exists():
        from openended.worldmodels.plots import plot_lambdas

        rounds = read_json(first)["rounds"]
        plot_lambdas(
            out / "lambdas_rp1_s0.png",
            [r["lambda"] for r in rounds],
            np.asarray([r["probs"] for r in rounds]),
            grid,
        )
    write_json(
        out / "summary.json",
        {
            "table": table,
            "rp1_choices": lam_rows,
            "rp1_lambda_shares": {k: v.tolist() for k, v in shares.items()},
            "samples_per_round": samples,
            "figure_6_1": {str(k): v for k, v in (fig61 or {}).items()},
            "seconds_per_run": seconds,
            "machine": machine_info(),
            "args": vars(args),
        },
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--budgets", type=int, nargs="+", default=[5000, 10000])
    d = RP1Config()
    ap.add_argument("--alpha", type=float, default=d.alpha)
    ap.add_argument("--delta", type=float, default=d.delta)
    ap.add_argument("--min-policy-updates", type=int, default=d.min_policy_updates)
    ap.add_argument(
        "--max-policy-updates", type=int, default=20, help="thesis default: none (ours: 100)"
    )
    ap.add_argument("--task", default="pendulum", choices=["pendulum", *MUJOCO_TASKS])
    ap.add_argument(
        "--episode-steps",
        type=int,
        default=None,
        help="real episode length (MuJoCo; default RP1Config's: appendix D.1's per task)",
    )
    ap.add_argument("--init-samples", type=int, default=1000)
    ap.add_argument("--max-samples", type=int, default=d.max_samples)
    ap.add_argument(
        "--model-envs",
        type=int,
        default=64,
        help="imagined episodes per PPO batch (thesis: 500, a 50,000-step batch)",
    )
    ap.add_argument(
        "--model-hidden",
        type=int,
        nargs="+",
        default=[200, 200],
        help="ensemble member layers (thesis table D.2: 1024 1024)",
    )
    ap.add_argument("--no-velocity-state", action="store_true")
    ap.add_argument(
        "--model-horizon",
        type=int,
        default=None,
        help="imagined episode length (default: --episode-steps)",
    )
    ap.add_argument(
        "--max-grad-steps",
        type=int,
        default=None,
        help="cap on ensemble gradient steps per round (results go to <task>_steps<N>/)",
    )
    ap.add_argument("--max-minutes", type=float, default=9.0)
    ap.add_argument(
        "--methods",
        nargs="+",
        default=list(METHODS),
        choices=METHODS,
        help="which methods to train, in this order per seed (the report shows all)",
    )
    ap.add_argument(
        "--lambdas",
        type=float,
        nargs="+",
        default=list(d.lambdas),
        help="RP1's arms; one value is a fixed lambda with early stopping (needs --tag)",
    )
    ap.add_argument(
        "--tag",
        default="",
        help="a one-change variant: results go to <dir>_<tag>/ and the report compares them "
        "with the untagged runs on the same seeds",
    )
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    changed = tuple(args.lambdas) != d.lambdas or args.min_policy_updates != d.min_policy_updates
    if changed and not args.tag:
        ap.error(
            f"--lambdas {args.lambdas} / --min-policy-updates {args.min_policy_updates} differ "
            "from the thesis defaults; give --tag NAME so they do not mix with the default runs"
        )
    if not args.report_only:
        train_all(args)
    report(args)


if __name__ == "__main__":
    main()
