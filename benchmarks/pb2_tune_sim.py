"""Tune's asynchronous PBT without Tune: drive a PBT-family scheduler's own ``on_trial_add`` /
``on_trial_result`` / ``choose_trial_to_run`` with a small event loop, to study in seconds what
``bench_pb2_tune.py`` measures in minutes.

The schedulers are the real objects (Ray's ``PB2`` and ``PopulationBasedTraining``, our
``make_ray_scheduler``); only Tune's controller and trials are stand-ins. Trials are the same toy
as ``bench_pb2_tune.toy_trainable`` (``bench_pb2_toy.step``, noise seeded by seed, lr and
iteration). Each running trial delivers a result every ``1 + U(0, jitter)`` time units; the
driver handles results in time order; a paused trial restarts ``restart`` units later (Tune's
actor restart + checkpoint restore), from the clone's checkpoint after an exploit. Every explore
decision is logged with the clone's accuracy, the chosen lr and the lr the toy rewards most at
that accuracy (``bench_pb2_toy.optimal_lr``), so decision quality can be compared directly.

Methods: every one of ``bench_pb2_tune.METHODS`` (described in that file's docstring).

    PYTHONPATH=src .venv/bin/python benchmarks/pb2_tune_sim.py --seeds 10 --methods ray ours
"""

from __future__ import annotations

import argparse
import heapq
import json
import logging
import tempfile
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np

import bench_pb2_tune
from bench_pb2_toy import optimal_lr, step

LO, HI = 1e-4, 2e-2
POP, INTERVAL, STEPS = 4, 5, 200
OUT = Path(__file__).resolve().parent / "results" / "pb2_tune_sim.json"


class FakeTrial:
    """The attributes of ``ray.tune.experiment.Trial`` that PBT and PB2 touch."""

    def __init__(self, i: int, config: dict, logdir: str) -> None:
        self.trial_id = f"t{i}"
        self.experiment_tag = str(i)
        self.config = dict(config)
        self.status = "RUNNING"
        self.evaluated_params: dict = {}
        self.last_result: dict = {}
        self.checkpoint = None
        self.local_experiment_path = self.local_dir = logdir
        self.temporary_state = SimpleNamespace(saving_to=None)
        self.run_metadata = SimpleNamespace(
            checkpoint_manager=SimpleNamespace(
                checkpoint_config=SimpleNamespace(num_to_keep=None),
                _latest_checkpoint_result=None,
            )
        )
        self.state = {"acc": 0.0, "it": 0}

    def __str__(self) -> str:
        return self.trial_id

    def is_finished(self) -> bool:
        return self.status == "TERMINATED"

    def set_config(self, config: dict) -> None:
        self.config = config

    def set_experiment_tag(self, tag: str) -> None:
        self.experiment_tag = tag


class FakeController:
    search_alg = None

    def __init__(self, trials: list[FakeTrial]) -> None:
        self.trials = trials

    def get_trials(self) -> list[FakeTrial]:
        return self.trials

    def get_live_trials(self) -> list[FakeTrial]:
        return [t for t in self.trials if not t.is_finished()]

    def _schedule_trial_save(self, trial: FakeTrial, result: dict | None = None) -> dict:
        return dict(trial.state)  # the toy checkpoints its whole state at every ready step

    def pause_trial(self, trial: FakeTrial, should_checkpoint: bool = True) -> None:
        trial.status = "PAUSED"


def scheduler(method: str, seed: int, **kw):
    return bench_pb2_tune.scheduler(method, seed, log_config=False, **kw)


def expected_gain(acc: float, lr: float) -> float:
    """The toy's expected accuracy change per step at ``acc`` with ``lr`` (noise has mean 0)."""
    opt = float(optimal_lr(np.array([acc]))[0])
    q = max(lr, opt) / min(lr, opt)
    return 0.5 / q if q < 3 else (-(q - 3) * 0.5 if lr > opt else 0.0)


def simulate(method: str, seed: int, jitter: float = 0.3, restart: float = 2.0, **kw) -> dict:
    """One run of the toy under ``method``; returns the final accuracies and the explore log."""
    from ray.tune.schedulers import TrialScheduler

    sched = scheduler(method, seed, **kw)
    logdir = tempfile.mkdtemp()
    lrs = np.random.default_rng(seed).uniform(LO, HI, POP).tolist()
    trials = [FakeTrial(i, {"lr": lr, "seed": seed}, logdir) for i, lr in enumerate(lrs)]
    ctrl = FakeController(trials)
    for t in trials:
        sched.on_trial_add(ctrl, t)
    clock = np.random.default_rng(10_000 + seed)  # timing only; the objective has its own noise
    queue = [(float(clock.uniform(0, jitter)), i) for i in range(POP)]
    heapq.heapify(queue)
    log = []
    # Log every explore decision (the clone's state is what the new config runs from).
    orig = sched._get_new_config

    def logged(trial, clone):  # noqa: ANN001, ANN202
        cfg, ops = orig(trial, clone)
        acc, lr = clone.state["acc"], float(cfg["lr"])
        log.append(
            {
                "it": clone.state["it"],
                "acc": acc,
                "lr": lr,
                "opt": float(optimal_lr(np.array([acc]))[0]),
                "gain": expected_gain(acc, lr),
            }
        )
        return cfg, ops

    sched._get_new_config = logged
    while queue:
        now, i = heapq.heappop(queue)
        trial = trials[i]
        if trial.status == "PAUSED":  # restarting: restore, then run again
            ckpt = trial.run_metadata.checkpoint_manager._latest_checkpoint_result
            if ckpt is not None:
                trial.state = dict(ckpt.checkpoint)
                trial.run_metadata.checkpoint_manager._latest_checkpoint_result = None
            trial.status = "RUNNING"
            heapq.heappush(queue, (now + 1 + clock.uniform(0, jitter), i))
            continue
        st, lr = trial.state, float(trial.config["lr"])
        rng = np.random.default_rng([seed, int(lr * 1e9), st["it"]])
        st["acc"] = float(step(np.array([st["acc"]]), np.array([lr]), rng)[0])
        st["it"] += 1
        result = {"mean_accuracy": st["acc"], "training_iteration": st["it"], "lr": lr}
        trial.last_result = result
        decision = sched.on_trial_result(ctrl, trial, result)
        if st["it"] >= STEPS and trial.status == "RUNNING":
            trial.status = "TERMINATED"
            sched.on_trial_complete(ctrl, trial, result)
        elif trial.status == "PAUSED" or decision == TrialScheduler.PAUSE:
            trial.status = "PAUSED"
        else:
            heapq.heappush(queue, (now + 1 + clock.uniform(0, jitter), i))
        # Tune restarts paused trials as resources free up (all 4 fit): the scheduler picks.
        while True:
            busy = {j for _, j in queue}
            nxt = sched.choose_trial_to_run(ctrl)
            if nxt is None or trials.index(nxt) in busy:
                break
            heapq.heappush(queue, (now + restart, trials.index(nxt)))
    finals = [t.state["acc"] for t in trials]
    return {
        "method": method,
        "seed": seed,
        "best_final": max(finals),
        "finals": finals,
        "explores": len(log),
        "mean_gain": float(np.mean([e["gain"] for e in log])) if log else float("nan"),
        "at_bound": float(np.mean([e["lr"] < LO * 1.01 or e["lr"] > HI * 0.99 for e in log]))
        if log
        else float("nan"),
        "log": log,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument(
        "--methods",
        nargs="+",
        default=["ray", "ours"],
        choices=list(bench_pb2_tune.METHODS),
    )
    ap.add_argument("--jitter", type=float, default=0.3)
    ap.add_argument("--restart", type=float, default=2.0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    logging.getLogger("ray.tune").setLevel(logging.WARNING)
    import jax

    # The same persistent compilation cache as the tests: GP fits compile once per data size.
    jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "openended-jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    res = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        for m in args.methods:
            t0 = time.perf_counter()
            r = simulate(m, seed, args.jitter, args.restart)
            r["seconds"] = time.perf_counter() - t0
            res.append(r)
            print(
                f"{m:17s} seed {seed}: best {r['best_final']:6.1f}  explores {r['explores']:3d}"
                f"  mean expected gain of explored lr {r['mean_gain']:+.3f}"
                f"  at a bound {r['at_bound']:.2f}"
                f"  ({r['seconds']:.0f} s)",
                flush=True,
            )
    for m in args.methods:
        v = [r["best_final"] for r in res if r["method"] == m]
        g = [r["mean_gain"] for r in res if r["method"] == m]
        ab = [r["at_bound"] for r in res if r["method"] == m]
        print(
            f"{m:17s} n={len(v)} best final {np.mean(v):6.1f}  mean gain {np.nanmean(g):+.3f}"
            f"  explores at a bound {np.nanmean(ab):.2f}"
        )
    if args.out:
        args.out.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
