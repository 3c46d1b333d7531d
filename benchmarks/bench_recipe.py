"""The recipe's ladder (thesis 7.1 on table 6.2's protocol) at equal real transitions.

Rows, each a set of ``openended recipe`` flags over the same preset, so every row collects the
same real transitions (``rounds x collect_steps``; random explorers, CASCADE's from round 2 in
the recipe row) and trains the same population of SAC agents for the same updates; the
evaluated agent is always the one with the best validation score (the fixed validation
contexts in imagination):

    mopo         --worlds none                                  (z = 1, no context)
    augwm        --worlds augwm                                 (z per transition, the thesis)
    dr-worlds    --worlds per-episode --curriculum dr           (a world per episode, uniform)
    curriculum   --worlds per-episode --curriculum plr|accel    (--curriculum-row)
    tuning       the curriculum row with --tune pb2             (lr and MOPO's lambda)
    recipe       the tuning row with --collect cascade          (CASCADE's explorers collect
                                                                 from round 2; opt-in: name it
                                                                 in --rows)

The ``benchmark`` preset is HalfCheetah-v5 on thesis table 6.2's 7 x 7 mass x damping grid
(``--preset tiny`` is the JAX Pendulum). Scores per test-grid cell are the zero-shot return
normalised by D4RL's HalfCheetah reference returns (random -280.18, expert 12135.0: 0 is a
random policy, 1 the expert), or on the Pendulum by its bounds (``1 + return / (max_cost x
horizon)``, clipped to [0, 1]: the fraction of the largest possible cost avoided); they are the
input of ``openended.evaluate.stats`` (IQM, probability of improvement over the AugWM row,
stratified bootstrap CIs over seeds and cells); Welch's t-test on the per-seed grid means
beside them. ``ladder.png`` has the per-round curves: zero-shot return and the model's error
on held-out dynamics per row (mean over seeds, their range shaded), the contexts the
curriculum rows trained on, and PB2's lr and lambda schedules.

Resumable: each (row, seed) is a run directory under ``benchmarks/results/recipe/<preset>/``;
a finished one is skipped, an unfinished one resumed, ``--max-runs`` / ``--max-minutes`` stop
starting new ones, and rows go one after the other (all seeds of a row first), so whole rows
land first. One run at a time under the heavy lock:

    flock /tmp/heavy.lock nice -n 10 .venv/bin/python benchmarks/bench_recipe.py --max-runs 1
    .venv/bin/python benchmarks/bench_recipe.py --report-only
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import REPO, machine_info, print_table  # noqa: E402
from openended import driver  # noqa: E402
from openended.runs import MetricsLog, read_json, write_json  # noqa: E402
from openended.worldmodels.recipe import RecipeConfig, RecipeJob, preset_config  # noqa: E402

OUT = REPO / "benchmarks" / "results" / "recipe"
ROWS = ("augwm", "mopo", "dr-worlds", "curriculum", "tuning")  # the reference row first
# the stretch row, run only when named (--rows recipe): the first five are the default ladder
ALL_ROWS = (*ROWS, "recipe")
# The Pendulum's largest cost per step: angle pi, speed at the limit 8, torque 2.
MAX_COST = math.pi**2 + 0.1 * 8.0**2 + 0.001 * 2.0**2
# D4RL's reference returns for HalfCheetah (its normalised score: 0 random, 100 expert)
CHEETAH_RANDOM, CHEETAH_EXPERT = -280.178953, 12135.0
# thesis table 6.2, HalfCheetah from random data, mean +- std over 5 seeds (grid mean return)
THESIS = {"mopo": "2303 +- 112", "augwm": "2818 +- 197"}


def row_config(base: RecipeConfig, row: str, curriculum: str, seed: int) -> RecipeConfig:
    flags = {
        "mopo": {"worlds": "none"},
        "augwm": {"worlds": "augwm"},
        "dr-worlds": {"worlds": "per-episode", "curriculum": "dr"},
        "curriculum": {"worlds": "per-episode", "curriculum": curriculum},
        "tuning": {"worlds": "per-episode", "curriculum": curriculum, "tune": "pb2"},
        "recipe": {
            "worlds": "per-episode",
            "curriculum": curriculum,
            "tune": "pb2",
            "collect": "cascade",
        },
    }[row]
    return dataclasses.replace(base, seed=seed, **flags).validate()


def normalised(returns: np.ndarray, base: RecipeConfig) -> np.ndarray:
    r = np.asarray(returns, float)
    if base.task == "halfcheetah":
        # D4RL's references are 1000-step returns
        scale = base.eval.horizon / 1000
        return (r - CHEETAH_RANDOM * scale) / ((CHEETAH_EXPERT - CHEETAH_RANDOM) * scale)
    return np.clip(1.0 + r / (MAX_COST * base.eval.horizon), 0.0, 1.0)


def run_all(args, base: RecipeConfig, root: Path) -> None:
    t0, started = time.perf_counter(), 0
    for row in args.rows:
        for seed in args.seeds:
            out = root / f"{row}-s{seed}"
            if (out / "eval.json").exists():
                continue
            if (time.perf_counter() - t0) / 60 > args.max_minutes or started >= args.max_runs:
                print("--max-minutes / --max-runs reached; rerun to continue")
                return
            cfg = row_config(base, row, args.curriculum, seed)
            print(f"{row} seed {seed} -> {out}", flush=True)
            started += 1
            driver.run(RecipeJob(cfg), out, resume=(out / "config.json").exists(), progress=False)


def report(args, base: RecipeConfig, root: Path) -> dict:
    from scipy import stats as sps

    from openended.evaluate import stats

    scores, means, done = {}, {}, {}
    for row in args.rows:
        evs = [root / f"{row}-s{s}" / "eval.json" for s in args.seeds]
        evs = [read_json(p) for p in evs if p.exists()]
        if not evs:
            continue
        grid = np.stack([np.ravel(e["grid"]["returns"]) for e in evs])
        scores[row] = normalised(grid, base)
        means[row] = grid.mean(1)
        done[row] = len(evs)
    if not scores:
        raise SystemExit(f"no finished runs under {root}")
    agg = stats.aggregate_scores(scores)
    ref = "augwm"
    pairs = [(r, ref) for r in scores if r != ref and ref in scores]
    poi = stats.probability_of_improvement(scores, pairs) if pairs else {}
    table, rows = {}, []
    for row in scores:
        iqm = agg[row]["iqm"]
        entry = {
            "seeds": done[row],
            "mean_return": float(means[row].mean()),
            "iqm": [iqm["point"], *iqm["ci"]],
        }
        if (row, ref) in poi:
            p = poi[(row, ref)]
            entry["poi_vs_augwm"] = [p["point"], *p["ci"]]
            if done[row] > 1 and done[ref] > 1:
                w = sps.ttest_ind(means[row], means[ref], equal_var=False)
                entry["welch_vs_augwm"] = [float(w.statistic), float(w.pvalue)]
        table[row] = entry
        if base.task == "halfcheetah" and row in THESIS:
            entry["thesis_table_6_2"] = THESIS[row]
        p = entry.get("poi_vs_augwm")
        rows.append(
            [
                row,
                done[row],
                f"{entry['mean_return']:.1f}",
                f"{iqm['point']:.3f} [{iqm['ci'][0]:.3f}, {iqm['ci'][1]:.3f}]",
                "-" if p is None else f"{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]",
                "-"
                if "welch_vs_augwm" not in entry
                else f"t {entry['welch_vs_augwm'][0]:.2f}, p {entry['welch_vs_augwm'][1]:.3f}",
                entry.get("thesis_table_6_2", "-"),
            ]
        )
    head = ["row", "seeds", "mean return", "IQM [95% CI]", "P(row > AugWM)", "Welch", "thesis"]
    print_table(head, rows)
    result = {
        "preset": args.preset,
        "task": base.task,
        "rounds": base.rounds,
        "real_steps_per_run": base.rounds * base.collect_steps,
        "sac_updates_per_agent": base.rounds * base.epochs_per_round * base.updates_per_epoch,
        "population": base.population,
        "curriculum_row": args.curriculum,
        "rows": table,
        "per_round": per_round(args, root),
        "machine": machine_info(),
    }
    write_json(root / "summary.json", result)
    plot_ladder(result["per_round"], (base.z_low, base.z_high), root / "ladder.png")
    return result


def per_round(args, root: Path) -> dict:
    """Per row, over its finished seeds: each round's zero-shot return and held-out model
    error, the contexts trained on (summed histograms) and the tuned schedules."""
    out = {}
    for row in args.rows:
        runs = [root / f"{row}-s{s}" for s in args.seeds]
        logs = [MetricsLog(r).read() for r in runs if (r / "eval.json").exists()]
        if not logs:
            continue
        out[row] = {
            "zero_shot": [[x["zero_shot/mean_return"] for x in log] for log in logs],
            "model_rmse": [[x["model/heldout_dynamics_rmse"] for x in log] for log in logs],
            "z_hist": np.sum([x["curriculum/z_hist"] for log in logs for x in log], 0).tolist(),
            "replay_rate": [[x.get("curriculum/replay", 0.0) for x in log] for log in logs],
            "lr": [[v for x in log for v in x["tune/lr"]] for log in logs],
            "penalty": [[v for x in log for v in x["tune/penalty"]] for log in logs],
        }
    return out


def plot_ladder(curves: dict, z_range: tuple[float, float], path: Path) -> None:
    from openended.evaluate.plots import new_figure, save_figure

    fig = new_figure(18, 4)
    ax = fig.subplots(1, 4)
    for row, c in curves.items():
        for i, key in enumerate(("zero_shot", "model_rmse")):
            y = np.asarray(c[key], float)
            x = np.arange(1, y.shape[1] + 1)
            ax[i].plot(x, y.mean(0), marker="o", label=f"{row} ({len(y)})")
            ax[i].fill_between(x, y.min(0), y.max(0), alpha=0.15)
        if sum(c["z_hist"]) and row not in ("mopo", "augwm"):
            h = np.asarray(c["z_hist"], float)
            edges = np.linspace(*z_range, len(h) + 1)
            ax[2].plot((edges[1:] + edges[:-1]) / 2, h / h.sum(), marker=".", label=row)
    tune = curves.get("tuning")
    if tune:
        lam = ax[3].twinx()
        for s, (lr, pen) in enumerate(zip(tune["lr"], tune["penalty"], strict=True)):
            lr, pen = np.asarray(lr), np.asarray(pen)
            for b in range(lr.shape[1]):
                ax[3].plot(lr[:, b], color=f"C{s}", alpha=0.7)
                lam.plot(pen[:, b], color=f"C{s}", ls=":", alpha=0.7)
        lam.set_ylabel("lambda (dotted)")
    ax[0].set(title="zero-shot mean return (real test grid)", xlabel="round")
    ax[1].set(title="model RMSE on held-out dynamics", xlabel="round")
    ax[2].set(title="contexts trained on (share per z bin)", xlabel="z (every coordinate)")
    ax[3].set(title="PB2 per agent, colour = seed", xlabel="interval", yscale="log")
    ax[3].set_ylabel("lr (solid)")
    for a in ax[:3]:
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7)
    save_figure(fig, path)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="benchmark", choices=("tiny", "benchmark"))
    ap.add_argument("--rounds", type=int, default=None, help="override the preset's rounds")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--rows", nargs="+", default=list(ROWS), choices=ALL_ROWS)
    ap.add_argument("--curriculum", default="plr", choices=("plr", "accel"))
    ap.add_argument("--max-minutes", type=float, default=math.inf)
    ap.add_argument("--max-runs", type=int, default=10**9, help="runs to start in this call")
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args(argv)
    base = preset_config(args.preset)
    if args.rounds is not None:
        base = dataclasses.replace(base, rounds=args.rounds)
    root = OUT / (args.preset if args.rounds is None else f"{args.preset}-r{args.rounds}")
    if not args.report_only:
        run_all(args, base, root)
    report(args, base, root)


if __name__ == "__main__":
    main()
