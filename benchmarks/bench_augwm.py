"""AugWM vs MOPO trained on the same local datasets, zero-shot over a mass x damping grid.

Thesis table 6.2 layout (one row per dataset kind), on the JAX Pendulum with physical
parameters: datasets are made once (seed 0) with our SAC agent; for every seed and kind one
ensemble is trained and shared by MOPO and AugWM (DAS), so the two differ only in the
augmentation and the context. Each policy is evaluated on the 7 x 7 grid of mass and damping
scales 0.25..1.75 (5 episodes per cell); AugWM estimates its context online (Algorithm 12).
Ablations evaluate the same AugWM policies with z fixed to 1 and with a wide test range.

Resumable: every finished run directory is skipped; ``--max-minutes`` stops starting new runs
so one invocation stays short. Run under the heavy lock:

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_augwm.py --max-minutes 9
    python benchmarks/bench_augwm.py --report-only
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import jax  # noqa: E402

from common import REPO, machine_info, print_table, t_interval  # noqa: E402

jax.config.update("jax_compilation_cache_dir", str(Path.home() / ".cache" / "openended-jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

from openended.rl.sac import SACConfig  # noqa: E402
from openended.runs import read_json, write_json  # noqa: E402
from openended.worldmodels.ensemble import EnsembleConfig  # noqa: E402
from openended.worldmodels.evaluate import ContextConfig, evaluate_grid  # noqa: E402
from openended.worldmodels.experiment import (  # noqa: E402
    EvalConfig,
    OfflineRunConfig,
    restore_offline,
    train_offline,
)
from openended.worldmodels.offline import OfflineConfig  # noqa: E402

OUT = REPO / "benchmarks" / "results" / "augwm"
KINDS = ("random", "medium", "mixed", "medium-expert")
# Thesis table D.4 (HalfCheetah): MOPO's (h, lambda) per dataset kind.
H_LAMBDA = {"random": (5, 0.5), "medium": (1, 1.0), "mixed": (5, 1.0), "medium-expert": (5, 1.0)}


def collect_datasets(args) -> Path:
    ds = OUT / "datasets"
    if (ds / "collect.json").exists():
        return ds
    from openended.worldmodels.cli import data_main

    rc = data_main(
        [
            "collect",
            "--out",
            str(ds),
            "--size",
            str(args.size),
            "--train-steps",
            str(args.train_steps),
            "--snapshot-every",
            "2000",
        ]
    )
    if rc:
        raise SystemExit(rc)
    return ds


def run_config(args, kind: str, seed: int, aug: str, model_from: Path | None) -> OfflineRunConfig:
    h, lam = H_LAMBDA[kind]
    return OfflineRunConfig(
        dataset=OUT / "datasets" / f"{kind}.npz",
        seed=seed,
        ensemble=EnsembleConfig(hidden=(200, 200), max_epochs=args.model_epochs),
        offline=OfflineConfig(
            augmentation=aug,
            horizon=h,
            penalty=lam,
            rollout_batch=1000,
            updates_per_epoch=250,
            epochs=args.epochs,
            sac=SACConfig(hidden=(128, 128)),
        ),
        eval=EvalConfig(context=ContextConfig(min_steps=50)),
        log_every=10,
        checkpoint_every=10,
        model_from=model_from,
    )


ABLATIONS = {
    "AugWM z=1": None,  # the same policy, context fixed to ones (no adaptation)
    "AugWM wide": ContextConfig(z_low=0.5, z_high=1.5, min_steps=50),
}


def ablate(run_dir: Path, cfg: OfflineRunConfig) -> dict:
    path = run_dir / "ablations.json"
    if path.exists():
        return read_json(path)
    state, model, env, base = restore_offline(run_dir, cfg)
    ev, out = cfg.eval, {}
    for name, ctx in ABLATIONS.items():
        if ctx is None:
            # z = 1 everywhere: the context estimate never starts (k beyond the horizon)
            ctx = ContextConfig(min_steps=10**9)
        grid = evaluate_grid(
            jax.random.fold_in(jax.random.key(cfg.seed), 3),
            env,
            base,
            ev.mass_scales,
            ev.damping_scales,
            ev.episodes,
            ev.horizon,
            state.sac.actor.params,
            state.sac.actor.apply_fn,
            model,
            ctx,
        )
        out[name] = {"mean_return": float(grid.mean()), "returns": grid.tolist()}
    write_json(path, out)
    return out


def train_all(args) -> None:
    t0 = time.time()
    collect_datasets(args)
    for seed in range(args.seeds):
        for kind in KINDS:
            mopo_dir = OUT / "runs" / kind / f"mopo_s{seed}"
            aug_dir = OUT / "runs" / kind / f"augwm_s{seed}"
            for aug, d, mf in (("none", mopo_dir, None), ("das", aug_dir, mopo_dir)):
                if (d / "eval.json").exists():
                    continue
                if (time.time() - t0) / 60 > args.max_minutes:
                    print(f"time budget of {args.max_minutes} min used; rerun to continue")
                    return
                cfg = run_config(args, kind, seed, aug, mf)
                print(f"== {kind} seed {seed} {'MOPO' if aug == 'none' else 'AugWM'}")
                ts = time.time()
                train_offline(cfg, d, resume=(d / "config.json").exists(), log=lambda s: None)
                ret = read_json(d / "eval.json")["mean_return"]
                print(f"   {time.time() - ts:.0f} s, mean return {ret:.1f}")
            if (aug_dir / "eval.json").exists():
                ablate(aug_dir, run_config(args, kind, seed, "das", mopo_dir))


def report(args) -> dict:
    from scipy import stats

    rows, table, grids = [], {}, {}
    for kind in KINDS:
        res = {"MOPO": [], "AugWM": [], "AugWM z=1": [], "AugWM wide": []}
        for seed in range(args.seeds):
            base = OUT / "runs" / kind
            m, a = base / f"mopo_s{seed}" / "eval.json", base / f"augwm_s{seed}" / "eval.json"
            if not (m.exists() and a.exists()):
                continue
            em, ea = read_json(m), read_json(a)
            res["MOPO"].append(em["mean_return"])
            res["AugWM"].append(ea["mean_return"])
            if seed == 0:
                grids[kind] = {
                    "MOPO": em["grid"],
                    "AugWM (DAS)": ea["grid"],
                    "change": {"MOPO": em["change"], "AugWM (DAS)": ea["change"]},
                }
            ab = base / f"augwm_s{seed}" / "ablations.json"
            if ab.exists():
                for k, v in read_json(ab).items():
                    res[k].append(v["mean_return"])
        if not res["MOPO"]:
            continue
        p = (
            float(stats.ttest_ind(res["AugWM"], res["MOPO"], equal_var=False).pvalue)
            if len(res["MOPO"]) > 1
            else float("nan")
        )
        table[kind] = {
            k: {"runs": v, "mean_ci": t_interval(np.asarray(v))} for k, v in res.items() if v
        }
        table[kind]["welch_p_augwm_vs_mopo"] = p
        fmt = lambda k: (
            f"{table[kind][k]['mean_ci'][0]:.0f} "
            f"[{table[kind][k]['mean_ci'][1]:.0f}, {table[kind][k]['mean_ci'][2]:.0f}]"
            if k in table[kind]
            else "-"
        )
        rows.append(
            [
                kind,
                len(res["MOPO"]),
                fmt("MOPO"),
                fmt("AugWM"),
                f"{p:.3f}",
                fmt("AugWM z=1"),
                fmt("AugWM wide"),
            ]
        )
    print_table(
        ["dataset", "seeds", "MOPO", "AugWM (DAS)", "Welch p", "AugWM z=1", "AugWM wide"], rows
    )
    from openended.worldmodels.plots import plot_change, plot_grid

    for kind, g in grids.items():
        plot_grid(OUT / f"grid_{kind}.png", {"MOPO": g["MOPO"], "AugWM (DAS)": g["AugWM (DAS)"]})
        plot_change(OUT / f"change_{kind}.png", g["change"])
    ds = (
        read_json(OUT / "datasets" / "collect.json")
        if (OUT / "datasets" / "collect.json").exists()
        else {}
    )
    summary = {
        "table": table,
        "dataset_policy_returns": ds.get("policy_returns"),
        "machine": machine_info(),
        "args": vars(args),
    }
    write_json(OUT / "summary.json", summary)
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--model-epochs", type=int, default=20)
    ap.add_argument("--size", type=int, default=20000)
    ap.add_argument("--train-steps", type=int, default=20000)
    ap.add_argument("--max-minutes", type=float, default=9.0)
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    if not args.report_only:
        train_all(args)
    report(args)


if __name__ == "__main__":
    main()
