"""AugWM vs MOPO on HalfCheetah-v5 (gymnasium MuJoCo) from a local ``random`` dataset.

A smaller companion of ``bench_augwm.py`` at the thesis' own task: one dataset of uniformly
random actions (our analogue of D4RL's halfcheetah-random), one ensemble per seed shared by
MOPO and AugWM (DAS), MOPO's (h, lambda) = (5, 0.5) for random data (thesis table D.4), and
zero-shot evaluation over the thesis grid of mass and damping scales 0.25..1.75 (horizon
1000, AugWM adapting its context after k = 300 steps, test range [0.93, 1.07], table D.5).

Resumable per stage (model, each policy, each evaluation are files):

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_augwm_cheetah.py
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
)
from openended.worldmodels.offline import (  # noqa: E402
    OfflineConfig,
    dataset_arrays,
    make_epoch_fn,
    offline_init,
)

OUT = REPO / "benchmarks" / "results" / "augwm_cheetah"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--size", type=int, default=20000)
    ap.add_argument("--model-epochs", type=int, default=15)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--horizon", type=int, default=1000)
    ap.add_argument("--grid", type=float, nargs="+", default=list(THESIS_GRID))
    args = ap.parse_args()
    env = MujocoDynamicsEnv("halfcheetah", seed=0)
    ds_path = OUT / "random.npz"
    if not ds_path.exists():
        data = random_dataset(env, args.size, seed=0)
        meta = {
            "env": "halfcheetah",
            "kind": "random",
            "seed": 0,
            "dynamics": {"mass_scale": 1.0, "damping_scale": 1.0},
            "policy": "uniform",
        }
        save_dataset(ds_path, data, meta)
    data, meta = load_dataset(ds_path)
    ecfg = EnsembleConfig(hidden=(200, 200, 200), max_epochs=args.model_epochs)
    rows, results = [], {}
    for seed in range(args.seeds):
        sd = OUT / f"seed{seed}"
        mpath = sd / "model.msgpack"
        t0 = time.time()
        if mpath.exists():
            model = load_model(mpath, env.obs_dim, env.act_dim, ecfg)
        else:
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
        res = {}
        for name, aug in (("MOPO", "none"), ("AugWM (DAS)", "das")):
            cfg = OfflineConfig(
                augmentation=aug,
                horizon=5,
                penalty=0.5,
                rollout_batch=1000,
                updates_per_epoch=250,
                epochs=args.epochs,
                sac=SACConfig(hidden=(256, 256)),
            )
            tag = "mopo" if aug == "none" else "augwm"
            ppath = sd / f"{tag}_state.msgpack"
            state = offline_init(jax.random.key(seed + 100), env.obs_dim, env.act_dim, cfg)
            if ppath.exists():
                state = flax.serialization.from_bytes(state, ppath.read_bytes())
            else:
                t = time.time()
                f = make_epoch_fn(cfg)
                dset = dataset_arrays(data)
                for _ in range(cfg.epochs):
                    state, m = f(state, model, dset)
                print(
                    f"{name} seed {seed}: trained in {time.time() - t:.0f} s, "
                    f"penalty {float(m['imagine/penalty']):.3f}"
                )
                atomic_write_bytes(ppath, flax.serialization.to_bytes(state))
            epath = sd / f"{tag}_eval.json"
            if epath.exists():
                res[name] = read_json(epath)
                continue
            ctx = ContextConfig() if cfg.uses_context else None
            agent = make_agent(
                state.sac.actor.params, state.sac.actor.apply_fn, model if ctx else None, ctx
            )
            t = time.time()
            grid = evaluate_mujoco_grid(
                env, agent, args.grid, args.grid, args.episodes, args.horizon, seed=seed
            )
            res[name] = {
                "mass_scales": args.grid,
                "damping_scales": args.grid,
                "returns": grid.tolist(),
                "mean_return": float(grid.mean()),
                "eval_seconds": time.time() - t,
            }
            write_json(epath, res[name])
        results[seed] = res
        rows.append(
            [seed, f"{res['MOPO']['mean_return']:.0f}", f"{res['AugWM (DAS)']['mean_return']:.0f}"]
        )
    print_table(["seed", "MOPO", "AugWM (DAS)"], rows)
    if 0 in results:
        from openended.worldmodels.plots import plot_grid

        plot_grid(OUT / "grid_random.png", results[0])
    write_json(
        OUT / "summary.json", {"results": results, "machine": machine_info(), "args": vars(args)}
    )


if __name__ == "__main__":
    main()
