"""AugWM vs MOPO on HalfCheetah-v5 (gymnasium MuJoCo): thesis table 6.2's layout and figure 6.8.

The protocol of section 6.3.3 and appendix D.3 on the thesis' own task, from one local
``random`` dataset (uniformly random actions, our analogue of D4RL's halfcheetah-random; 1M
steps in D4RL, ``--size`` here):

- per seed one ensemble, shared by MOPO and AugWM (DAS), so the two differ only in the
  augmentation and the context; MOPO's (h, lambda) = (5, 0.5) for random HalfCheetah data
  (table D.4); the context's training range [0.5, 1.5] and, at test time, k = 300 steps before
  adapting and the test range [0.93, 1.07] (table D.5);
- zero-shot over the thesis' 7 x 7 grid of mass and damping scales 0.25..1.75 (table 6.2: the
  mean over the 49 dynamics; ``--episodes`` per cell, the thesis 5), horizon 1000;
- the two ablations of the Pendulum table on the same AugWM policy: z fixed to 1 (no
  adaptation) and a test range as wide as the training range;
- figure 6.8: 1500-step episodes whose dynamics change to mass x0.75, damping x0.5 after 500
  steps, ``--change-episodes`` each (the thesis: twenty), for MOPO, AugWM and AugWM with z
  fixed to 1 (whether the adaptation after the change comes from the context); Welch's test
  over the seeds' mean returns after the change.

Table D.5 trains MOPO for 400 and AugWM for 900 offline epochs (1000 SAC updates each, MOPO's
epoch); ``--mopo-epochs`` / ``--augwm-epochs`` / ``--updates-per-epoch`` keep that 4:9 ratio at
a budget this CPU affords, and the report says what fraction of the thesis' updates was run.
Welch's t-test over seeds as the thesis reports it (table 6.2: 5 seeds, mean +- 1 std).

Resumable per stage (the model, each policy every ``--checkpoint-epochs``, each evaluation is a
file); ``--max-minutes`` stops before starting a stage once it is used, so repeat the command:

    PYTHONPATH=src nice -n 5 .venv/bin/python benchmarks/bench_augwm_cheetah.py --max-minutes 40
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

import flax.serialization  # noqa: E402

from openended.atomic import atomic_write_bytes  # noqa: E402
from openended.envs.mujoco import MujocoDynamicsEnv  # noqa: E402
from openended.rl.sac import SACConfig  # noqa: E402
from openended.runs import read_json, write_json  # noqa: E402
from openended.worldmodels.data import load_dataset, save_dataset  # noqa: E402
from openended.worldmodels.ensemble import EnsembleConfig, train_ensemble  # noqa: E402
from openended.worldmodels.evaluate import THESIS_GRID, ContextConfig  # noqa: E402
from openended.worldmodels.experiment import load_model, save_model  # noqa: E402
from openended.worldmodels.mujoco_eval import (  # noqa: E402
    evaluate_mujoco_grid,
    make_agent,
    random_dataset,
    run_mujoco_episode,
)
from openended.worldmodels.offline import (  # noqa: E402
    OfflineConfig,
    dataset_arrays,
    make_epoch_fn,
    offline_init,
)

DEFAULT_OUT = REPO / "benchmarks" / "results" / "augwm_cheetah"
OUT = DEFAULT_OUT  # set from --out in main
THESIS_EPOCHS = {"mopo": 400, "augwm": 900}  # table D.5, 1000 updates each
THESIS_UPDATES_PER_EPOCH = 1000
MOPO_H, MOPO_LAMBDA = 5, 0.5  # table D.4, random halfcheetah
# name -> (policy trained with, context at test time; None = no context)
EVALS = {
    "MOPO": ("mopo", None),
    "AugWM (DAS)": ("augwm", ContextConfig()),
    "AugWM z=1": ("augwm", ContextConfig(min_steps=10**9)),  # the estimate never starts
    "AugWM wide": ("augwm", ContextConfig(z_low=0.5, z_high=1.5)),
}
CHANGE = (500, 0.75, 0.5)  # figure 6.8: after 500 steps, mass x0.75, damping x0.5
CHANGE_HORIZON = 1500
CHANGE_EVALS = ("MOPO", "AugWM (DAS)", "AugWM z=1")
CHANGE_TESTS = (("AugWM (DAS)", "MOPO"), ("AugWM (DAS)", "AugWM z=1"), ("AugWM z=1", "MOPO"))


def offline_config(args, tag: str) -> OfflineConfig:
    return OfflineConfig(
        augmentation="none" if tag == "mopo" else "das",
        horizon=MOPO_H,
        penalty=MOPO_LAMBDA,
        rollout_batch=args.rollout_batch,
        updates_per_epoch=args.updates_per_epoch,
        epochs=args.mopo_epochs if tag == "mopo" else args.augwm_epochs,
        sac=SACConfig(hidden=(256, 256)),
    )


class Budget:
    def __init__(self, minutes: float):
        self.t0, self.minutes = time.time(), minutes

    def used(self) -> bool:
        if (time.time() - self.t0) / 60 > self.minutes:
            print(f"time budget of {self.minutes} min used; rerun to continue")
            return True
        return False


def dataset(args, env: MujocoDynamicsEnv) -> dict:
    path = OUT / "random.npz"
    if not path.exists():
        data = random_dataset(env, args.size, seed=0)
        meta = {
            "env": "halfcheetah",
            "kind": "random",
            "seed": 0,
            "dynamics": {"mass_scale": 1.0, "damping_scale": 1.0},
            "policy": "uniform",
        }
        save_dataset(path, data, meta)
    data, meta = load_dataset(path)
    if len(data["obs"]) != args.size:
        raise SystemExit(
            f"--size {args.size} but {path} holds {len(data['obs'])} transitions; "
            "give the same --size or move the directory away"
        )
    return data


def train_policy(args, sd: Path, tag: str, model, data, seed: int, budget: Budget):
    """The trained state, or None if the budget ran out first (progress is kept)."""
    cfg = offline_config(args, tag)
    env_dims = (data["obs"].shape[1], data["action"].shape[1])
    state = offline_init(jax.random.key(seed + 100), *env_dims, cfg)
    path, info_path = sd / f"{tag}_state.msgpack", sd / f"{tag}_train.json"
    info = read_json(info_path) if info_path.exists() else {"epochs_done": 0, "seconds": 0.0}
    if info["epochs_done"] > 0:
        state = flax.serialization.from_bytes(state, path.read_bytes())
    if info["epochs_done"] >= cfg.epochs:
        return state
    f, dset = make_epoch_fn(cfg), dataset_arrays(data)
    while info["epochs_done"] < cfg.epochs:
        if budget.used():
            return None
        t = time.time()
        n = min(args.checkpoint_epochs, cfg.epochs - info["epochs_done"])
        for _ in range(n):
            state, m = f(state, model, dset)
        penalty = float(m["imagine/penalty"])
        if not np.isfinite(penalty):
            raise SystemExit(f"{tag} seed {seed}: non-finite model penalty at epoch {state.epoch}")
        atomic_write_bytes(path, flax.serialization.to_bytes(state))
        info = {
            "epochs_done": info["epochs_done"] + n,
            "seconds": info["seconds"] + time.time() - t,
            "penalty": penalty,
        }
        write_json(info_path, info)
        done, secs = info["epochs_done"], info["seconds"]
        print(f"  {tag} seed {seed}: {done}/{cfg.epochs} epochs, {secs:.0f} s")
    return state


def run_seed(args, env, data, seed: int, budget: Budget) -> bool:
    """Every stage of one seed; False if the budget ran out."""
    sd = OUT / f"seed{seed}"
    ecfg = EnsembleConfig(hidden=tuple(args.model_hidden), max_epochs=args.model_epochs)
    mpath = sd / "model.msgpack"
    if mpath.exists():
        model = load_model(mpath, env.obs_dim, env.act_dim, ecfg)
    else:
        if budget.used():
            return False
        t0 = time.time()
        model, info = train_ensemble(
            jax.random.key(seed),
            data["obs"],
            data["action"],
            data["reward"],
            data["next_obs"],
            ecfg,
        )
        save_model(mpath, model)
        write_json(sd / "model.json", {**info, "seconds": time.time() - t0})
    states = {}
    for tag in ("mopo", "augwm"):
        states[tag] = train_policy(args, sd, tag, model, data, seed, budget)
        if states[tag] is None:
            return False
    for name, (tag, ctx) in EVALS.items():
        epath = sd / f"eval_{tag_of(name)}.json"
        if epath.exists():
            continue
        if budget.used():
            return False
        s, t = states[tag], time.time()
        agent = make_agent(s.sac.actor.params, s.sac.actor.apply_fn, model if ctx else None, ctx)
        grid = evaluate_mujoco_grid(
            env, agent, args.grid, args.grid, args.episodes, args.horizon, seed=seed
        )
        write_json(
            epath,
            {
                "mass_scales": args.grid,
                "damping_scales": args.grid,
                "returns": grid.tolist(),
                "mean_return": float(grid.mean()),
                "eval_seconds": time.time() - t,
            },
        )
        print(f"  {name} seed {seed}: mean return {grid.mean():.1f} ({time.time() - t:.0f} s)")
    # Figure 6.8, plus the z = 1 ablation under the same change: does the adaptation after the
    # change come from the online context or from the policy trained on augmented dynamics?
    cpath = sd / "change.json"
    out = read_json(cpath) if cpath.exists() else {}
    todo = [n for n in CHANGE_EVALS if n not in out]
    if todo and args.change_episodes > 0:
        if budget.used():
            return False
        long_env = MujocoDynamicsEnv("halfcheetah", seed=seed, max_episode_steps=CHANGE_HORIZON)
        for name in todo:
            tag, ctx = EVALS[name]
            s = states[tag]
            agent = make_agent(
                s.sac.actor.params, s.sac.actor.apply_fn, model if ctx else None, ctx
            )
            r = np.stack(
                [
                    run_mujoco_episode(long_env, agent, CHANGE_HORIZON, 10_000 * seed + e, CHANGE)[
                        0
                    ]
                    for e in range(args.change_episodes)
                ]
            )
            out[name] = {
                "change_at": CHANGE[0],
                "mass": CHANGE[1],
                "damping": CHANGE[2],
                "mean_reward": r.mean(0).tolist(),
                "sem_reward": (r.std(0, ddof=1) / np.sqrt(len(r))).tolist()
                if len(r) > 1
                else np.zeros(r.shape[1]).tolist(),
                "returns_before": r[:, : CHANGE[0]].sum(1).tolist(),
                "returns_after": r[:, CHANGE[0] :].sum(1).tolist(),
            }
            write_json(cpath, out)
        long_env.close()
    return True


def tag_of(name: str) -> str:
    return name.lower().replace(" (das)", "").replace(" ", "_").replace("=", "")


def report(args) -> dict:
    from scipy import stats

    res: dict[str, list[float]] = {name: [] for name in EVALS}
    seeds = []
    for seed in range(args.seeds):
        sd = OUT / f"seed{seed}"
        paths = {name: sd / f"eval_{tag_of(name)}.json" for name in EVALS}
        if not all(p.exists() for p in paths.values()):
            continue
        seeds.append(seed)
        for name, p in paths.items():
            res[name].append(read_json(p)["mean_return"])
    table: dict = {"seeds": seeds}
    if seeds:
        for name, v in res.items():
            m, lo, hi = t_interval(v)
            table[name] = {
                "runs": v,
                "mean": m,
                "std": float(np.std(v, ddof=1)) if len(v) > 1 else 0.0,
                "ci95": [lo, hi],
            }
        if len(seeds) > 1:
            for name in ("AugWM (DAS)", "AugWM z=1", "AugWM wide"):
                r = stats.ttest_ind(res[name], res["MOPO"], equal_var=False)
                table[name]["welch_vs_mopo"] = [float(r.statistic), float(r.pvalue)]
            r = stats.ttest_ind(res["AugWM (DAS)"], res["AugWM z=1"], equal_var=False)
            table["AugWM (DAS)"]["welch_vs_z1"] = [float(r.statistic), float(r.pvalue)]
        rows = []
        for name in EVALS:
            e = table[name]
            w = e.get("welch_vs_mopo")
            rows.append(
                [
                    name,
                    len(seeds),
                    f"{e['mean']:.0f} +- {e['std']:.0f}",
                    f"[{e['ci95'][0]:.0f}, {e['ci95'][1]:.0f}]",
                    f"t {w[0]:.2f}, p {w[1]:.3f}" if w else "-",
                ]
            )
        print_table(["method", "seeds", "mean +- std", "95% CI", "Welch vs MOPO"], rows)
    seconds = {}
    for seed in seeds:
        sd = OUT / f"seed{seed}"
        seconds[seed] = {
            "model": read_json(sd / "model.json")["seconds"],
            **{t: read_json(sd / f"{t}_train.json")["seconds"] for t in ("mopo", "augwm")},
        }
    change = {}
    for seed in range(args.seeds):
        p = OUT / f"seed{seed}" / "change.json"
        if p.exists():
            for name, v in read_json(p).items():
                change.setdefault(name, []).append(v)
    fig68 = {}
    if change:
        from openended.worldmodels.plots import plot_change, plot_grid

        # Figure 6.8 pools every episode of every seed (the thesis: twenty).
        for name, vs in change.items():
            mean = np.mean([v["mean_reward"] for v in vs], 0)
            n = args.change_episodes * len(vs)
            sem = np.sqrt(np.mean(np.square([v["sem_reward"] for v in vs]), 0) / len(vs))
            before = [x for v in vs for x in v["returns_before"]]
            after = [x for v in vs for x in v["returns_after"]]
            fig68[name] = {
                "change_at": CHANGE[0],
                "mean_reward": mean.tolist(),
                "sem_reward": sem.tolist(),
                "episodes": n,
                "mean_return_before": float(np.mean(before)),
                "mean_return_after": float(np.mean(after)),
                "seed_mean_return_after": [float(np.mean(v["returns_after"])) for v in vs],
            }
        # Seeds, not episodes, are the independent samples: Welch over per-seed means.
        for name, ref in CHANGE_TESTS:
            if name not in fig68 or ref not in fig68:
                continue
            a, b = fig68[name]["seed_mean_return_after"], fig68[ref]["seed_mean_return_after"]
            if len(a) > 1 and len(a) == len(b):
                r = stats.ttest_ind(a, b, equal_var=False)
                fig68[name]["welch_after_vs_" + tag_of(ref)] = [float(r.statistic), float(r.pvalue)]
        plot_change(OUT / "change_random.png", fig68)
        if seeds:
            s0 = OUT / f"seed{seeds[0]}"
            plot_grid(
                OUT / "grid_random.png",
                {n: read_json(s0 / f"eval_{tag_of(n)}.json") for n in ("MOPO", "AugWM (DAS)")},
            )
        for name, v in fig68.items():
            print(
                f"fig 6.8 {name}: {v['episodes']} episodes, return of steps 0-499 "
                f"{v['mean_return_before']:.0f}, of steps 500-1499 {v['mean_return_after']:.0f}"
                + "".join(
                    f"; after the change vs {k.removeprefix('welch_after_vs_')}: "
                    f"t {tp[0]:.2f}, p {tp[1]:.3f}"
                    for k, tp in v.items()
                    if k.startswith("welch_after_vs_")
                )
            )
    fraction = {
        t: getattr(args, f"{t}_epochs") * args.updates_per_epoch / (e * THESIS_UPDATES_PER_EPOCH)
        for t, e in THESIS_EPOCHS.items()
    }
    summary = {
        "table": table,
        "figure_6_8": {
            k: {kk: vv for kk, vv in v.items() if "reward" not in kk} for k, v in fig68.items()
        },
        "fraction_of_thesis_updates": fraction,
        "dataset_fraction_of_d4rl": args.size / 1_000_000,
        "seconds": seconds,
        "machine": machine_info(),
        "args": vars(args),
    }
    write_json(OUT / "summary.json", summary)
    return summary


# Flags that only bound one invocation or the number of seeds; everything else defines the runs.
_SESSION_FLAGS = ("seeds", "max_minutes", "report_only", "out")


def check_protocol(args) -> None:
    """A results directory holds one protocol: refuse flags that would mix two in it."""
    want = {k: v for k, v in vars(args).items() if k not in _SESSION_FLAGS}
    path = OUT / "protocol.json"
    if path.exists():
        have = read_json(path)
        diff = {k: (have.get(k), v) for k, v in want.items() if have.get(k) != v}
        if diff:
            said = ", ".join(
                f"--{k.replace('_', '-')}: {a} there, {b} now" for k, (a, b) in diff.items()
            )
            raise SystemExit(
                f"{OUT} was made with other settings ({said}); "
                "rerun with the same flags or give a new --out"
            )
    else:
        write_json(path, want)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5, help="table 6.2: 5")
    ap.add_argument("--size", type=int, default=100_000, help="dataset transitions (D4RL: 1M)")
    ap.add_argument("--model-hidden", type=int, nargs="+", default=[200, 200, 200, 200])
    ap.add_argument("--model-epochs", type=int, default=20, help="cap on ensemble epochs")
    ap.add_argument("--mopo-epochs", type=int, default=40, help="table D.5: 400")
    ap.add_argument("--augwm-epochs", type=int, default=90, help="table D.5: 900")
    ap.add_argument(
        "--updates-per-epoch", type=int, default=1000, help="SAC updates per epoch (MOPO: 1000)"
    )
    ap.add_argument("--rollout-batch", type=int, default=5000, help="MOPO: 50,000")
    ap.add_argument("--checkpoint-epochs", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=1, help="episodes per grid cell (D.5: 5)")
    ap.add_argument("--horizon", type=int, default=1000)
    ap.add_argument("--change-episodes", type=int, default=4, help="figure 6.8 episodes per seed")
    ap.add_argument("--grid", type=float, nargs="+", default=list(THESIS_GRID))
    ap.add_argument("--max-minutes", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    global OUT
    OUT = args.out
    for name in (
        "seeds",
        "size",
        "model_epochs",
        "mopo_epochs",
        "augwm_epochs",
        "updates_per_epoch",
        "rollout_batch",
        "checkpoint_epochs",
        "episodes",
        "horizon",
    ):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} {getattr(args, name)}: must be >= 1")
    if not args.report_only:
        check_protocol(args)
        env = MujocoDynamicsEnv("halfcheetah", seed=0)
        data = dataset(args, env)
        budget = Budget(args.max_minutes)
        for seed in range(args.seeds):
            if not run_seed(args, env, data, seed, budget):
                break
    report(args)


if __name__ == "__main__":
    main()
