"""DvD-TD3 vs TD3 with the same number of actors on the deceptive point maze (dense reward).

Both: 5 actors, each with its own twin critic, one shared replay buffer, `--steps` environment
steps per actor (1000 random warm-up), TD3 defaults with 64x64 networks and batch 128. DvD-TD3
adds -lam * log det K of the actors' actions on the batch states to the joint actor loss
(lam 0.5); TD3 is the same code with lam = 0. Reported over seeds: the final deterministic
return (mean and best over the 5 actors), whether any actor reaches the goal, and the
population diversity det K on 20 fixed probe states. Resumable: one JSON per (method, seed)
under benchmarks/results/dvd_td3/.

    flock /tmp/oe-heavy.lock env PYTHONPATH=src python benchmarks/bench_dvd_td3.py --seeds 3
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS_DIR, machine_info  # noqa: E402
from openended.atomic import atomic_write_text  # noqa: E402
from openended.diversity import dvd_td3 as dt  # noqa: E402

OUT = RESULTS_DIR / "dvd_td3"
METHODS = {"td3": 0.0, "dvd_td3": 0.5}


def run_one(method: str, seed: int, steps: int) -> dict:
    algo = dt.DvDTD3(dt.DvDTD3Config(lam=METHODS[method], seed=seed, total_steps=steps))
    state = algo.init(jax.random.PRNGKey(seed))
    t0 = time.time()
    chunk = 1000
    curve = []
    probe = dt.probe_states(jax.random.PRNGKey(12345))
    for _ in range(steps // chunk):
        state, m = algo.run(state, chunk)
        ev = algo.evaluate(state, probe)
        curve.append(
            {
                "step": int(state.step),
                "return_mean": float(ev["return_mean"]),
                "return_max": float(ev["return_max"]),
                "diversity": float(ev["diversity"]),
            }
        )
    return {
        "method": method,
        "seed": seed,
        "steps_per_actor": int(state.step),
        "seconds": time.time() - t0,
        "final": curve[-1],
        "reached_final": bool(ev["reached_any"]),
        "reached_train": bool(np.asarray(state.reached).any()),
        "returns": np.asarray(ev["returns"]).tolist(),
        "curve": curve,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10_000)
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    for seed in range(args.seeds):
        for method in METHODS:
            path = OUT / f"{method}-s{seed}-n{args.steps}.json"
            if path.exists():
                continue
            row = run_one(method, seed, args.steps)
            atomic_write_text(path, json.dumps(row) + "\n")
            f = row["final"]
            print(
                f"{method:8s} seed {seed}: return mean {f['return_mean']:.1f} max "
                f"{f['return_max']:.1f} det K {f['diversity']:.3f} goal {row['reached_final']} "
                f"({row['seconds']:.0f}s)",
                flush=True,
            )
    rows = [json.loads(p.read_text()) for p in sorted(OUT.glob(f"*-n{args.steps}.json"))]
    rows = [r for r in rows if r["seed"] < args.seeds]
    summary = {}
    for method in METHODS:
        r = [x for x in rows if x["method"] == method]
        if not r:
            continue

        def ms(v):
            v = np.asarray(v, float)
            return [float(v.mean()), float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0]

        summary[method] = {
            "runs": len(r),
            "return_mean": ms([x["final"]["return_mean"] for x in r]),
            "return_max": ms([x["final"]["return_max"] for x in r]),
            "diversity": ms([x["final"]["diversity"] for x in r]),
            "reached_final": ms([x["reached_final"] for x in r]),
            "seconds": float(np.mean([x["seconds"] for x in r])),
        }
    atomic_write_text(
        OUT / f"summary-n{args.steps}.json",
        json.dumps({"summary": summary, "machine": machine_info()}, indent=2) + "\n",
    )
    for method, s in summary.items():
        print(
            f"{method:8s} runs {s['runs']}  return mean {s['return_mean'][0]:.1f} ± "
            f"{s['return_mean'][1]:.1f}  max {s['return_max'][0]:.1f} ± {s['return_max'][1]:.1f}"
            f"  det K {s['diversity'][0]:.3f} ± {s['diversity'][1]:.3f}  goal "
            f"{s['reached_final'][0]:.2f}"
        )


if __name__ == "__main__":
    main()
