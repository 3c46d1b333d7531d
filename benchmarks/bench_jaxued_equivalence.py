"""Our mazes against JaxUED's own training loop, at equal student PPO updates and equal JAX.

JaxUED's ``examples/maze_dr.py``, ``maze_plr.py`` and ``maze_plr.py --use_accel`` (its
repository at 0f8f128, in ``.venv-jaxued`` on our JAX; ``make peers JAXUED_REPO=PATH``) against
ours at ``--preset jaxued`` (DR, Robust PLR, ACCEL: its PLR and ACCEL are robust by default),
each stopped at the same number of student PPO updates, 3 seeds a side (ours as one seed
group). Both sides are evaluated by one evaluator, ours: JaxUED's saved parameters are loaded
into our network (:mod:`openended.ued.jaxued_params`) and played on the eight named held-out
mazes JaxUED evaluates on, at its 250-step horizon. Before any learning curve is read, every
JaxUED run's last parameters are played by both evaluators (JaxUED's own ``evaluate_rnn`` and
ours, same levels and episode count) and the two must agree (``agreement.json``).

The verdict is an equivalence test against a margin fixed before any run (:data:`MARGIN`): the
difference of the final IQMs (ours minus JaxUED, over seeds x levels) has a 95% bootstrap CI,
and the two are *equivalent* if that CI lies inside [-MARGIN, MARGIN], *different* if it lies
wholly outside, and *undecided* otherwise (with 3 seeds a side the CI is often that wide).

At 500 updates both sides solve almost none of the held-out mazes (DR: IQM 0 on both), so the
held-out verdict cannot tell a bug from a budget there. A second measure, added on 2026-12-24
after the DR runs and before any PLR or ACCEL run (the held-out verdict above stays the
primary one, its margin unchanged), compares where both sides do learn: the solved rate on
:data:`TRAIN_LEVELS` levels of the training generator both sides use (JaxUED's: 25 walls drawn
with replacement), the same levels for every run, played by our evaluator at the 250-step
horizon (``train_levels.json`` beside each run's ``eval.json``; also among the solvable levels
only). Its difference of means over runs gets the same CI, margin and verdict words.

Units, each resumable and skipped when its results are in ``--root`` (committed):

- ``ours:ALGO``: the 3 seeds as one seed group under ``--work`` (resumes from its checkpoint),
  copied without checkpoints to ``ROOT/ours/ALGO-sN/`` (with ``train_levels.json``), and
  ``ROOT/ours/ALGO-timing.json``.
- ``jaxued:ALGO:SEED``: ``benchmarks/peers/jaxued_maze_run.py`` in JaxUED's venv (a run that
  stopped part-way starts again), then our evaluator on its saved parameters:
  ``ROOT/jaxued/ALGO-sN/{curve.json, eval.json, agreement.json, jaxued_eval.json, run.json,
  train_levels.json}``.
- ``levels:ALGO``: ``train_levels.json`` for the finished runs that lack it, from the
  parameters still in ``--work`` (runs finished before the measure existed).

Each unit runs as its own process under ``flock --lock`` (the machine's heavy-job lock), so
other benchmarks interleave between units. Units go algorithm by algorithm (``--algos``, DR
first: the cheapest, so one algorithm is complete on both sides first), ours then JaxUED's
seeds. After the units, ``ROOT/summary.json`` and ``ROOT/curves.png`` are rebuilt from every
unit complete so far.

    .venv/bin/python benchmarks/bench_jaxued_equivalence.py --jaxued-repo /tmp/h39/jaxued-src
    .venv/bin/python benchmarks/bench_jaxued_equivalence.py --report-only
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(0, str(REPO / "benchmarks" / "peers"))
# the levels JaxUED's side evaluates (its eval_levels default, in its order): one list for both
from jaxued_reference import LEVELS  # noqa: E402  (numpy only at import; no JaxUED needed)

MARGIN = 0.1
"""Equivalence margin on the solved rate (IQM over seeds x levels), fixed before running."""
OURS = {"dr": "dr", "plr": "robust-plr", "accel": "accel"}  # JaxUED's name -> ours
# Training steps per jitted interval of JaxUED's loop: DR steps are PPO updates, so DR stops
# exactly on the curve points; PLR/ACCEL stop up to this many steps past a point.
WINDOW = {"dr": 50, "plr": 10, "accel": 10}
SALT_CURVE = 7_919  # ours: experiment.TrainJob.curve's key, fold_in(seed, SALT_CURVE + updates)
TRAIN_LEVELS = 1000
"""Levels of the training generator in the second measure (one draw, shared by every run)."""
TRAIN_LEVEL_KEY = 20_261_224  # the draw's key; each run plays them with fold_in(seed, SALT)
SALT_TRAIN_PLAY = 3_301
LEVELS_FILE = "train_levels.json"


def our_config(args: argparse.Namespace, algo: str, seed: int = 0):
    from openended.ued.config import TrainConfig

    return TrainConfig.from_preset(
        "jaxued",
        algo=OURS[algo],
        seed=seed,
        total_updates=args.updates,
        eval_suite=LEVELS,
        curve_every=args.curve_every,
        curve_episodes=args.curve_episodes,
        eval_episodes=args.eval_episodes,
        log_every=10,
        checkpoint_every=2,
    )


def group_work(args: argparse.Namespace, algo: str) -> Path:
    seeds = "-".join(map(str, args.seeds))
    return args.work / "ours" / f"{algo}-g{seeds}-u{args.updates}"


def ours_done(args: argparse.Namespace, algo: str) -> bool:
    root = args.root / "ours"
    return (root / f"{algo}-timing.json").exists() and all(
        (root / f"{algo}-s{s}" / "eval.json").exists() for s in args.seeds
    )


def jaxued_done(args: argparse.Namespace, algo: str, seed: int) -> bool:
    d = args.root / "jaxued" / f"{algo}-s{seed}"
    return all((d / f).exists() for f in ("curve.json", "eval.json", "agreement.json"))


def training_levels(domain: Any) -> tuple[Any, np.ndarray]:
    """The second measure's levels, drawn by ``domain`` (the jaxued preset's generator, which
    every algorithm of the preset shares, as both sides train on it), and which of them are
    solvable (a path from agent to goal)."""
    import jax

    levels = domain.sample(jax.random.PRNGKey(TRAIN_LEVEL_KEY), TRAIN_LEVELS)
    solvable = np.asarray(domain.measures(levels)["shortest_path"]) >= 0
    return levels, solvable


def train_level_eval(cfg: Any, domain: Any, net: Any, seed: int, params: Any) -> dict:
    """One run's final parameters on the shared training-generator levels (``cfg``, ``domain``
    and ``net`` as :func:`jaxued_evaluator` gives them)."""
    import jax

    from openended.ued.heldout import episode_fn

    levels, solvable = training_levels(domain)
    play = episode_fn(net, domain.env, domain.env_params, cfg.max_episode_steps, False)
    key = jax.random.fold_in(jax.random.PRNGKey(seed), SALT_TRAIN_PLAY)
    res = jax.device_get(play(params, levels, key)[0])
    solved = np.asarray(res["solved"], bool)
    return {
        "levels": TRAIN_LEVELS,
        "generator": f"{cfg.ued.generator}, {cfg.ued.max_walls} walls, side {cfg.maze_size}",
        "level_key": TRAIN_LEVEL_KEY,
        "horizon": cfg.max_episode_steps,
        "solvable": int(solvable.sum()),
        "solved_rate": float(solved.mean()),
        "solved_rate_solvable": float(solved[solvable].mean()),
        "return_mean": float(np.mean(res["return"])),
        "evaluator": "ours (openended.ued.heldout.episode_fn), one episode a level",
    }


def levels_missing(args: argparse.Namespace, algo: str) -> list[tuple[str, int]]:
    """(side, seed) of the finished runs without ``train_levels.json``."""
    out = []
    for s in args.seeds:
        if (args.root / "ours" / f"{algo}-s{s}" / "eval.json").exists():
            out.append(("ours", s))
        if jaxued_done(args, algo, s):
            out.append(("jaxued", s))
    return [
        (side, s) for side, s in out if not (_run_root(args, side, algo, s) / LEVELS_FILE).exists()
    ]


def _run_root(args: argparse.Namespace, side: str, algo: str, seed: int) -> Path:
    return args.root / side / f"{algo}-s{seed}"


def final_params(args: argparse.Namespace, side: str, algo: str, seed: int) -> Any:
    """A finished run's last parameters from ``--work`` (ours: the group's checkpoint of that
    seed; JaxUED's: its last saved file)."""
    from openended import runs

    if side == "ours":
        from openended.ued.experiment import restore_run
        from openended.ued.seed_group import seed_dir

        _, _, state = restore_run(seed_dir(group_work(args, algo), seed))
        return state.train_state.params
    work = args.work / "jaxued" / f"{algo}-s{seed}"
    run = runs.read_json(work / "run.json")
    return load_jaxued(work / run["saved"][-1]["file"], our_config(args, algo, seed).lstm_cell)


def write_train_levels(args: argparse.Namespace, algo: str) -> None:
    """The ``levels:ALGO`` unit: the second measure for finished runs that lack it."""
    from openended import runs

    missing = levels_missing(args, algo)
    if not missing:
        return
    cfg, domain, net = jaxued_evaluator(args, algo, args.seeds[0])  # the seed only names the run
    for side, s in missing:
        try:
            params = final_params(args, side, algo, s)
        except (FileNotFoundError, runs.RunDirError) as e:
            print(f"[levels] {side} {algo} s{s}: parameters gone from --work ({e})", flush=True)
            continue
        result = train_level_eval(cfg, domain, net, s, params)
        runs.write_json(_run_root(args, side, algo, s) / LEVELS_FILE, result)
        print(f"[levels] {side} {algo} s{s}: {result['solved_rate']:.3f}", flush=True)


# -- our side ------------------------------------------------------------------------------------


def group_timing(work: Path, seeds: list[int]) -> dict[str, Any]:
    """Env steps/s of the whole group from its seeds' metrics: the first chunk (compilation)
    left out; the time between chunks (the learning-curve points) kept in, as in JaxUED's
    intervals, which include its evaluation."""
    from openended.ued.seed_group import seed_dir

    rows = [
        json.loads(line)
        for line in (seed_dir(work, seeds[0]) / "metrics.jsonl").read_text().splitlines()
    ]
    train = [r for r in rows if "steps_per_s" in r]
    first, last = train[0], train[-1]
    steps = (last["env_steps"] - first["env_steps"]) * len(seeds)
    seconds = last["time_s"] - first["time_s"]
    return {
        "seeds": seeds,
        "updates": last["grad_updates"],
        "env_steps_per_seed": last["env_steps"],
        "steady_env_steps": steps,
        "steady_seconds": seconds,
        "env_steps_per_s": steps / seconds if seconds > 0 else None,
        "total_seconds": last["time_s"],
        "load_avg_1_5_15_at_end": list(os.getloadavg()),
        "note": "time_s after the first chunk (compile) to the last; curve evaluation included",
    }


def run_ours(args: argparse.Namespace, algo: str) -> None:
    import dataclasses

    from openended import runs
    from openended.ued.seed_group import seed_dir, train_seeds

    work = group_work(args, algo)
    resume = runs.latest_checkpoint(work) is not None
    if work.exists() and not resume:
        shutil.rmtree(work)
    cfg = our_config(args, algo, args.seeds[0])
    train_seeds(dataclasses.replace(cfg), args.seeds, work, resume, progress=False)
    if not (work / "eval.json").exists():
        raise SystemExit(f"[stopped] {work}; rerun to resume")
    root = args.root / "ours"
    root.mkdir(parents=True, exist_ok=True)
    ignore = shutil.ignore_patterns("checkpoints", "run.lock")
    for seed in args.seeds:
        shutil.copytree(
            seed_dir(work, seed), root / f"{algo}-s{seed}", ignore=ignore, dirs_exist_ok=True
        )
    runs.write_json(root / f"{algo}-timing.json", group_timing(work, list(args.seeds)))
    write_train_levels(args, algo)


# -- JaxUED's side, evaluated by ours -------------------------------------------------------------


def jaxued_evaluator(args: argparse.Namespace, algo: str, seed: int):
    from openended.ued.experiment import make_trainer

    cfg = our_config(args, algo, seed)
    trainer = make_trainer(cfg)
    return cfg, trainer.domain, trainer.net


def load_jaxued(path: Path, cell: str) -> Any:
    import jax

    from openended.ued.jaxued_params import params_from_jaxued

    return jax.tree.map(jax.numpy.asarray, params_from_jaxued(dict(np.load(path)), cell))


def evaluate_jaxued(args: argparse.Namespace, algo: str, seed: int) -> None:
    """Our evaluator on a finished JaxUED run's saved parameters: the learning curve, the final
    evaluation, and the agreement with JaxUED's own evaluator."""
    import jax

    from openended import runs
    from openended.evaluate.stats import summarize_run_eval
    from openended.ued.experiment import EVAL_KEY_SALT
    from openended.ued.jaxued_params import replay_trajectories, solved_rate_agreement

    work = args.work / "jaxued" / f"{algo}-s{seed}"
    run = runs.read_json(work / "run.json")
    ref = runs.read_json(work / "jaxued_eval.json")
    cfg, domain, net = jaxued_evaluator(args, algo, seed)
    curve = []
    for saved in run["saved"]:
        params = load_jaxued(work / saved["file"], cfg.lstm_cell)
        u = saved["updates"]
        key = jax.random.fold_in(jax.random.PRNGKey(seed), SALT_CURVE + u)
        rates = domain.curve(net, params, key, list(LEVELS), cfg.curve_episodes)
        curve.append({"update": u, "train_steps": saved["train_steps"], **rates})
        curve[-1]["mean"] = float(np.mean([rates[n] for n in LEVELS]))
    final = load_jaxued(work / run["saved"][-1]["file"], cfg.lstm_cell)
    key = jax.random.fold_in(jax.random.PRNGKey(seed), EVAL_KEY_SALT)
    levels = domain.evaluate(net, final, key, list(LEVELS), cfg.eval_episodes)
    result = {
        "horizon": 250,
        "episodes_per_level": cfg.eval_episodes,
        "checkpoint_update": run["updates"],
        "checkpoint_train_steps": run["train_steps"],
        "env_steps": run["env_steps"],
        "levels": levels,
        "aggregate": summarize_run_eval(levels),
        "evaluator": "ours (openended.ued.heldout), JaxUED's parameters via jaxued_params",
    }
    k_check = jax.random.fold_in(key, 1)
    ours = domain.evaluate(net, final, k_check, list(LEVELS), ref["episodes"])
    agreement = {
        "params": run["saved"][-1]["file"],
        "trajectories": replay_trajectories(net, final, ref),
        "solved_rate": solved_rate_agreement(
            {n: ours[n]["solved_rate"] for n in LEVELS}, ref["solved_rate"], ref["episodes"]
        ),
    }
    out = args.root / "jaxued" / f"{algo}-s{seed}"
    out.mkdir(parents=True, exist_ok=True)
    for name in ("run.json", "jaxued_eval.json"):
        shutil.copy(work / name, out / name)
    runs.write_json(out / "agreement.json", agreement)
    runs.write_json(out / "eval.json", result)
    runs.write_json(out / "curve.json", {"levels": list(LEVELS), "points": curve})
    runs.write_json(out / LEVELS_FILE, train_level_eval(cfg, domain, net, seed, final))
    a = agreement["solved_rate"]
    print(
        f"[agreement] jaxued {algo} s{seed}: ours {a['mean_ours']:.3f} vs its evaluate_rnn "
        f"{a['mean_jaxued']:.3f} ({a['episodes']} episodes/level), agree={a['agree']}; "
        f"log-prob diff {agreement['trajectories']['max_abs_logprob_diff']:.1e}",
        flush=True,
    )


def run_jaxued(args: argparse.Namespace, algo: str, seed: int) -> None:
    work = args.work / "jaxued" / f"{algo}-s{seed}"
    if not (work / "run.json").exists():
        if work.exists():  # stopped part-way: JaxUED's loop has no resume, so start again
            shutil.rmtree(work)
        work.parent.mkdir(parents=True, exist_ok=True)
        cmd = [
            str(args.jaxued_python),
            str(REPO / "benchmarks" / "peers" / "jaxued_maze_run.py"),
            str(args.jaxued_repo / "examples"),
            *("--algo", algo, "--seed", str(seed), "--updates", str(args.updates)),
            *("--curve-every", str(args.curve_every), "--window", str(WINDOW[algo])),
            *("--check-episodes", str(args.check_episodes), "--out", str(work)),
        ]
        subprocess.run(cmd, check=True)
    evaluate_jaxued(args, algo, seed)


# -- the comparison -------------------------------------------------------------------------------


def final_scores(args: argparse.Namespace, algo: str) -> dict[str, np.ndarray]:
    from openended import runs

    out = {}
    for side, pattern in (("ours", "ours/{a}-s{s}"), ("jaxued", "jaxued/{a}-s{s}")):
        rows = []
        for s in args.seeds:
            path = args.root / pattern.format(a=algo, s=s) / "eval.json"
            if path.exists():
                levels = runs.read_json(path)["levels"]
                rows.append([levels[n]["solved_rate"] for n in LEVELS])
        out[side] = np.asarray(rows)
    return out


def curves(args: argparse.Namespace, algo: str) -> dict[str, list[tuple[list, list]]]:
    from openended import runs

    out: dict[str, list[tuple[list, list]]] = {"ours": [], "jaxued": []}
    for s in args.seeds:
        m = args.root / "ours" / f"{algo}-s{s}" / "metrics.jsonl"
        if m.exists() and (m.parent / "eval.json").exists():
            rows = [json.loads(x) for x in m.read_text().splitlines()]
            pts = [r for r in rows if "curve/update" in r]
            means = [float(np.mean([r[f"curve/{n}"] for n in LEVELS])) for r in pts]
            out["ours"].append(([r["curve/update"] for r in pts], means))
        c = args.root / "jaxued" / f"{algo}-s{s}" / "curve.json"
        if c.exists():
            pts = runs.read_json(c)["points"]
            out["jaxued"].append(([p["update"] for p in pts], [p["mean"] for p in pts]))
    return out


def train_level_summary(args: argparse.Namespace, algo: str) -> dict[str, Any]:
    """The second measure of both sides: per-seed solved rates, the difference of the means
    over runs with its CI (runs resampled, as the primary one), its verdict, and Welch's t."""
    from scipy import stats

    from openended import runs
    from openended.evaluate.stats import aggregate_difference

    out: dict[str, Any] = {"levels": TRAIN_LEVELS}
    for side in ("ours", "jaxued"):
        rows = {}
        for s in args.seeds:
            f = _run_root(args, side, algo, s) / LEVELS_FILE
            if f.exists():
                rows[s] = runs.read_json(f)
        out[side] = {
            k: {s: r[k] for s, r in rows.items()} for k in ("solved_rate", "solved_rate_solvable")
        }
        if rows:
            out["solvable"] = next(iter(rows.values()))["solvable"]
    for k in ("solved_rate", "solved_rate_solvable"):
        x = np.array(list(out["ours"][k].values()))[:, None]
        y = np.array(list(out["jaxued"][k].values()))[:, None]
        if min(len(x), len(y)) >= 2:
            d = aggregate_difference(x, y, "mean", key=f"{algo} train levels {k}: ours - jaxued")
            t = stats.ttest_ind(x[:, 0], y[:, 0], equal_var=False)
            out[f"{k}_difference"] = d
            out[f"{k}_verdict"] = verdict(*d["ci"])
            if min(len(x), len(y)) < len(args.seeds):
                out[f"{k}_verdict"] += f" (partial: ours {len(x)}, jaxued {len(y)} seeds)"
            out[f"{k}_welch"] = {"t": float(t.statistic), "p": float(t.pvalue)}
    return out


def verdict(lo: float, hi: float, margin: float = MARGIN) -> str:
    if -margin <= lo and hi <= margin:
        return "equivalent"
    if lo > margin or hi < -margin:
        return "different"
    return "undecided: the CI is wider than the margin allows"


def throughput(args: argparse.Namespace, algo: str) -> dict[str, Any]:
    """Env steps/s of each side from the same runs: ours as the 3-seed group, JaxUED's three
    runs one after another (their steps over their summed steady time), and the ratio."""
    from openended import runs

    out: dict[str, Any] = {}
    t = args.root / "ours" / f"{algo}-timing.json"
    if t.exists():
        out["ours_group"] = runs.read_json(t)
    per_run, steps, secs = [], 0, 0.0
    for s in args.seeds:
        r = args.root / "jaxued" / f"{algo}-s{s}" / "run.json"
        if not r.exists():
            continue
        run = runs.read_json(r)
        iv, rollout = run["intervals"], run["env_steps_per_train_step"]
        n = (iv[-1]["train_steps"] - iv[0]["train_steps"]) * rollout
        dt = iv[-1]["t"] - iv[0]["t"]
        per_run.append(
            {
                "seed": s,
                "env_steps_per_s": n / dt,
                "steady_seconds": dt,
                "load_avg_1_5_15": run.get("load_avg_1_5_15"),
            }
        )
        steps, secs = steps + n, secs + dt
    if per_run:
        out["jaxued_runs"] = per_run
        out["jaxued_aggregate_env_steps_per_s"] = steps / secs
    if "ours_group" in out and len(per_run) == len(args.seeds):
        out["ratio_group_vs_jaxued_runs"] = (
            out["ours_group"]["env_steps_per_s"] / out["jaxued_aggregate_env_steps_per_s"]
        )
    return out


def report(args: argparse.Namespace) -> dict[str, Any]:
    from openended import runs
    from openended.evaluate.stats import (
        aggregate_difference,
        aggregate_scores,
        probability_of_improvement,
    )

    summary: dict[str, Any] = {
        "margin": MARGIN,
        "updates": args.updates,
        "seeds": list(args.seeds),
        "levels": list(LEVELS),
        "eval_episodes": args.eval_episodes,
        "algos": {},
    }
    for algo in args.algos:
        sc = final_scores(args, algo)
        entry: dict[str, Any] = {
            "ours_algo": OURS[algo],
            "seeds_done": {k: int(len(v)) for k, v in sc.items()},
            "throughput": throughput(args, algo),
        }
        agree = []
        for s in args.seeds:
            a = args.root / "jaxued" / f"{algo}-s{s}" / "agreement.json"
            if a.exists():
                g = runs.read_json(a)
                agree.append(
                    {
                        "seed": s,
                        "agree": g["solved_rate"]["agree"],
                        "mean_diff": g["solved_rate"]["mean_diff"],
                        "mean_tolerance": g["solved_rate"]["mean_tolerance"],
                        "max_abs_logprob_diff": g["trajectories"]["max_abs_logprob_diff"],
                    }
                )
        entry["evaluator_agreement"] = agree
        present = {k: v for k, v in sc.items() if len(v)}
        if present:
            agg = aggregate_scores(present)
            entry["iqm"] = {k: agg[k]["iqm"] for k in present}
        if all(len(v) >= 2 for v in sc.values()):
            key = f"{algo}: ours - jaxued"
            d = aggregate_difference(sc["ours"], sc["jaxued"], "iqm", key=key)
            entry["iqm_difference"] = d
            entry["verdict"] = verdict(*d["ci"])
            # With most levels unsolved on both sides at this budget the IQM is often 0 for
            # both; the mean keeps the levels that are solved, so it is reported beside it.
            entry["mean_difference"] = aggregate_difference(
                sc["ours"], sc["jaxued"], "mean", key=key
            )
            entry["verdict_on_mean"] = verdict(*entry["mean_difference"]["ci"])
            poi = probability_of_improvement(sc, [("ours", "jaxued")])
            entry["probability_of_improvement"] = poi[("ours", "jaxued")]
            if min(len(v) for v in sc.values()) < len(args.seeds):
                entry["verdict"] += f" (partial: {entry['seeds_done']} seeds)"
        entry["training_levels"] = train_level_summary(args, algo)
        summary["algos"][algo] = entry
    from common import machine_info

    summary["machine"] = machine_info({"ours": (), "jaxued": ("optax",)})
    runs.write_json(args.root / "summary.json", summary)
    plot(args, args.root / "curves.png")
    return summary


def plot(args: argparse.Namespace, path: Path) -> None:
    from openended.evaluate.plots import new_figure, save_figure

    fig = new_figure(4.2 * len(args.algos), 3.4)
    for i, algo in enumerate(args.algos):
        ax = fig.add_subplot(1, len(args.algos), i + 1)
        for side, colour in (("ours", "tab:blue"), ("jaxued", "tab:orange")):
            cs = curves(args, algo)[side]
            if not cs:
                continue
            # JaxUED's PLR/ACCEL points sit up to a window past each 50; put them on the grid
            grid = np.arange(0, args.updates + 1, args.curve_every)
            ys = np.array([np.interp(grid, x, y) for x, y in cs])
            label = f"{'ours' if side == 'ours' else 'JaxUED'} ({len(cs)} seeds)"
            ax.plot(grid, ys.mean(0), color=colour, label=label)
            ax.fill_between(grid, ys.min(0), ys.max(0), color=colour, alpha=0.2)
        ax.set_title(f"{algo.upper()} (ours: {OURS[algo]}, jaxued preset)")
        ax.set_xlabel("student PPO updates")
        ax.set_ylim(0, 1)
        if i == 0:
            ax.set_ylabel("solved rate, mean of 8 held-out mazes")
        if ax.lines:
            ax.legend(
                loc="upper left",
                fontsize=8,
                title="mean; band: min-max over seeds",
                title_fontsize=8,
            )
        else:
            ax.text(0.5, 0.5, "not yet run", ha="center", transform=ax.transAxes)
    save_figure(fig, path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--root", type=Path, default=REPO / "benchmarks/results/jaxued_equivalence")
    ap.add_argument("--work", type=Path, default=REPO / "runs/jaxued_equivalence")
    ap.add_argument("--jaxued-repo", type=Path, default=Path("/tmp/h39/jaxued-src"))
    ap.add_argument("--jaxued-python", type=Path, default=REPO / ".venv-jaxued/bin/python")
    ap.add_argument("--algos", nargs="+", default=["dr", "accel", "plr"], choices=list(OURS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--updates", type=int, default=500)
    ap.add_argument("--curve-every", type=int, default=50)
    ap.add_argument("--curve-episodes", type=int, default=20)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--check-episodes", type=int, default=200)
    ap.add_argument("--lock", default="/tmp/heavy.lock", help="'' runs units without a lock")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--unit", default=None, help=argparse.SUPPRESS)  # one unit, in-process
    args = ap.parse_args()

    if args.unit:
        side, algo, *seed = args.unit.split(":")
        if side == "ours":
            run_ours(args, algo)
        elif side == "levels":
            write_train_levels(args, algo)
        else:
            run_jaxued(args, algo, int(seed[0]))
        return 0
    if not args.report_only:
        for algo in args.algos:
            units = [] if ours_done(args, algo) else [f"ours:{algo}"]
            units += [f"jaxued:{algo}:{s}" for s in args.seeds if not jaxued_done(args, algo, s)]
            if not units and levels_missing(args, algo):
                units = [f"levels:{algo}"]
            for unit in units:
                passed = [a for a in sys.argv[1:] if a != "--report-only"]
                cmd = [sys.executable, __file__, *passed, "--unit", unit]
                if args.lock:
                    cmd = ["flock", args.lock, "nice", "-n", "10", *cmd]
                print(f"[unit] {unit}", flush=True)
                if subprocess.run(cmd).returncode:
                    print(f"[stopped] {unit}; rerun the same command to continue", flush=True)
                    return 1
    summary = report(args)
    for algo, e in summary["algos"].items():
        d = e.get("iqm_difference")
        line = f"{algo}: seeds {e['seeds_done']}"
        if d:
            line += f", IQM ours - jaxued {d['point']:+.3f} [{d['ci'][0]:+.3f}, {d['ci'][1]:+.3f}]"
            line += f" -> {e['verdict']}"
        tl = e["training_levels"]
        if "solved_rate_difference" in tl:
            d = tl["solved_rate_difference"]
            line += f"; training levels ours - jaxued {d['point']:+.3f} [{d['ci'][0]:+.3f}, "
            line += f"{d['ci'][1]:+.3f}] -> {tl['solved_rate_verdict']}"
        r = e["throughput"].get("ratio_group_vs_jaxued_runs")
        if r:
            line += f"; group vs JaxUED's runs {r:.2f}x"
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
