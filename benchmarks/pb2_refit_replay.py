"""Why do the Ray adapter's fast GP refits lose decisions? Replay recorded PB2 decisions under
one refit setting at a time.

1. Record: run our drop-in ``PB2`` (default settings) through ``pb2_tune_sim.py``'s event loop
   on the ``pbt_function`` toy at its ``bench_pb2_tune_function.py`` settings (4 trials, ready
   every 5 iterations, 100 iterations, lr in [1e-4, 0.02]) and keep every explore decision's
   inputs: the GP data, the pending points of the round, the clone's score.
2. Replay: for each refit setting (a ``SchedulerConfig`` override), walk the same decisions in
   order, each setting carrying its own warm start from decision to decision, and record
   (a) the log marginal likelihood (LML) its fit reached on the full data, against a reference
   fit of 16 cold starts x 300 Adam steps on the same data; (b) the lr it chose, scored by the
   toy's known expected gain at the clone's accuracy (``pb2_tune_sim.expected_gain``); (c) how
   often the choice is at an lr bound. The UCB search uses the same key for every setting.

Every setting sees the same data, so differences are the fit's alone (not the run's path).

    cd benchmarks && PYTHONPATH=../src:. python pb2_refit_replay.py --seeds 4
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
import warnings
from pathlib import Path

import jax
import numpy as np

import pb2_tune_sim

OUT = Path(__file__).resolve().parent / "results" / "pb2_refit_replay.json"
GOLD = {"n_starts": 8, "steps": 150}
GOLD_EVERY = 3  # the reference fit on every third decision (it costs 30 default refits)
# The Ray adapter's refits of the first sitting, which every setting below starts from.
FIRST_SITTING = {"gp_full_refit_growth": None, "gp_refit_starts": 2, "gp_refit_steps": 10}
# One difference from those at a time (the default: 2 starts x 10 steps, warm, never full).
SETTINGS: dict[str, dict] = {
    "default": {},
    "full-4x60": {"gp_refit_starts": 4, "gp_refit_steps": 60},
    "cold-4x60": {"cold": True},
    "warm-only-1x10": {"gp_refit_starts": 1},
    "warm-only-1x60": {"gp_refit_starts": 1, "gp_refit_steps": 60},
    "2x30": {"gp_refit_steps": 30},
    "4x10": {"gp_refit_starts": 4},
    "warm-only-1x20": {"gp_refit_starts": 1, "gp_refit_steps": 20},
    # Refit schedules: a full refit when the fitted rows grew by the factor, cheap ones between.
    "growth-1.5": {"gp_full_refit_growth": 1.5},  # 2 x 10 between full refits
    "growth-1.5-warm1x20": {
        "gp_full_refit_growth": 1.5,
        "gp_refit_starts": 1,
        "gp_refit_steps": 20,
    },  # the Ray adapter's default since the second sitting
    "growth-1.25-warm1x20": {
        "gp_full_refit_growth": 1.25,
        "gp_refit_starts": 1,
        "gp_refit_steps": 20,
    },
}


def record(seed: int) -> list[dict]:
    """One simulated run of our default PB2; the inputs of every explore decision (cached in
    the temporary folder: a run is deterministic given the seed)."""
    import pickle

    from openended.autorl.ray_tune import _OpenEndedPBT

    cache = Path(tempfile.gettempdir()) / f"pb2_refit_replay_{seed}.pkl"
    if cache.exists():
        return pickle.loads(cache.read_bytes())

    pb2_tune_sim.STEPS = 100  # pbt_function's horizon in bench_pb2_tune_function.py
    log: list[dict] = []
    orig = _OpenEndedPBT._explore_batch

    def spy(self, st, key, cats, round_):  # noqa: ANN001, ANN202
        r, chosen = self._round_batch
        log.append(
            {"st": st, "cats": cats, "round": round_, "chosen": list(chosen) if r == round_ else []}
        )
        return orig(self, st, key, cats, round_)

    _OpenEndedPBT._explore_batch = spy
    try:
        pb2_tune_sim.simulate("ours", seed, warmup=False)
    finally:
        _OpenEndedPBT._explore_batch = orig
    cache.write_bytes(pickle.dumps(log))
    return log


def replay(decisions: list[dict], name: str, override: dict, seed: int) -> list[dict]:
    from openended.autorl import gp
    from openended.autorl.ray_tune import PB2
    from openended.autorl.schedulers import Scheduler, SchedulerConfig

    sched = PB2(
        time_attr="training_iteration",
        metric="m",
        mode="max",
        perturbation_interval=5,
        hyperparam_bounds={"lr": [pb2_tune_sim.LO, pb2_tune_sim.HI]},
        warmup=False,
    )
    over = dict(override)
    cold = over.pop("cold", False)
    # Padding is exact (masked rows are the identity): a smaller minimum only saves time.
    opts = {**sched._opts, "gp_min_capacity": 32, **FIRST_SITTING, **over}
    core = Scheduler(sched.space, SchedulerConfig(population=4, num_rounds=20, **opts))
    fits: list[tuple] = []
    orig_fit = gp.fit

    def spy_fit(key, data, kind="tv_se", bounds=None, warm=None, **kw):  # noqa: ANN001, ANN202
        p, lml = orig_fit(key, data, kind, bounds, warm, **kw)
        fits.append((data, kind, bounds, p, float(lml), warm is not None))
        return p, lml

    gp.fit = spy_fit
    out, warm, full_rows = [], {}, {}
    try:
        for i, d in enumerate(decisions):
            chosen = d["chosen"]
            pending = None
            if chosen:
                pending = (
                    np.array([c[0] for c in chosen]),
                    np.array([c[1] for c in chosen]),
                    np.zeros((len(chosen), 0), np.int32),
                )
            # This setting's own warm start and full-fit row counts, not the recorded run's.
            st = d["st"].replace(gp_warm={} if cold else warm, gp_full_rows=full_rows)
            key = jax.random.fold_in(jax.random.key(seed), i)
            fits.clear()
            st2, unit = core._gp_continuous(st, key, np.array([0]), d["cats"], pending)
            warm, full_rows = st2.gp_warm, st2.gp_full_rows
            lr = pb2_tune_sim.LO + float(unit[0, 0]) * (pb2_tune_sim.HI - pb2_tune_sim.LO)
            acc = float(d["st"].scores[0])
            row = {
                "i": i,
                "n": len(d["st"].data_y),
                "lr": lr,
                "acc": acc,
                "gain": pb2_tune_sim.expected_gain(acc, lr),
                "at_bound": bool(unit[0, 0] < 0.01 or unit[0, 0] > 0.99),
            }
            if fits:
                data, kind, bounds, p, lml, was_warm = fits[-1]
                row.update(
                    lml=lml,
                    warm=was_warm,
                    noise=float(p.noise_var),
                    eps=float(p.eps),
                    signal=float(p.signal_var),
                    ls=[float(v) for v in p.lengthscale],
                )
            out.append(row)
    finally:
        gp.fit = orig_fit
    return out


def gold_lml(decisions: list[dict], seed: int) -> list[float | None]:
    """The reference optimum at every decision: 16 cold starts x 300 steps on its data."""
    from openended.autorl import gp

    rec: list[float | None] = []
    orig_fit = gp.fit

    def spy_fit(key, data, kind="tv_se", bounds=None, warm=None, **kw):  # noqa: ANN001, ANN202
        p, lml = orig_fit(key, data, kind, bounds, None, **GOLD)
        rec.append(float(lml))
        return p, lml

    gp.fit = spy_fit
    try:
        lmls = []
        for i, d in enumerate(decisions):
            if i % GOLD_EVERY:
                lmls.append(None)
                continue
            rec.clear()
            replay_one = replay([d], "gold", {"cold": True}, seed)
            del replay_one
            lmls.append(rec[-1] if rec else None)
    finally:
        gp.fit = orig_fit
    return lmls


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    logging.getLogger("ray.tune").setLevel(logging.WARNING)
    jax.config.update("jax_compilation_cache_dir", "/tmp/jaxcache-wt15")
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    res = json.loads(OUT.read_text()) if OUT.exists() else {}
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        decisions = None
        for name in [*args.settings, "gold"]:
            k = f"{name}-{seed}"
            if k in res:
                continue
            if decisions is None:
                t0 = time.perf_counter()
                decisions = record(seed)
                took = time.perf_counter() - t0
                print(
                    f"seed {seed}: recorded {len(decisions)} decisions in {took:.0f} s", flush=True
                )
            t0 = time.perf_counter()
            if name == "gold":
                res[k] = gold_lml(decisions, seed)
            else:
                res[k] = replay(decisions, name, SETTINGS[name], seed)
            print(
                f"seed {seed} {name}: {len(decisions)} decisions, {time.perf_counter() - t0:.0f} s"
            )
            OUT.write_text(json.dumps(res))
    summarize(res)
    return 0


def summarize(res: dict) -> None:
    seeds = sorted({int(k.rsplit("-", 1)[1]) for k in res if k.startswith("default-")})
    print(f"{len(seeds)} recorded runs; per setting, over all decisions with a GP fit:")
    print("  setting          LML gap to ref (median, 90th pct)  expected gain  at a bound")
    for name in SETTINGS:
        gaps, gains, bounds = [], [], []
        for s in seeds:
            rows, gold = res.get(f"{name}-{s}"), res.get(f"gold-{s}")
            gold = gold or [None] * len(rows or [])
            if rows is None:
                continue
            for r, g in zip(rows, gold):
                gains.append(r["gain"])
                bounds.append(r["at_bound"])
                if "lml" in r and g is not None:
                    gaps.append(g - r["lml"])
        if gains:
            print(
                f"  {name:16s} {np.median(gaps or [np.nan]):8.2f} "
                f"{np.percentile(gaps or [np.nan], 90):8.2f}"
                f"                {np.mean(gains):+.4f}       {np.mean(bounds):.2f}"
            )


if __name__ == "__main__":
    raise SystemExit(main())
