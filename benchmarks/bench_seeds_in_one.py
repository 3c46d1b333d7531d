"""Seeds in one program: aggregate env steps/s of 2, 3, 4 and 8 ACCEL seeds trained in one
jitted program (``openended train --seeds``) against the same seeds run one after the other.

For each preset (thesis, jaxued) and each measurement, a fresh process builds the trainer at the
preset's full size (32 envs x 256 steps, LSTM 256), runs one chunk of ``--steps`` training steps
to compile and warm up, then times ``--repeats`` more chunks (the throughput is over all of
them). Sequential
single-seed runs take as long as one run per seed, so their aggregate throughput is one seed's
(``mode=single``). ``mode=group`` is the group's default step on a CPU (``unrolled``: every
seed's own step written out in the one program); ``mode=group-vmap`` the default on an
accelerator (``merged_step`` vmapped: one rollout and one PPO update per step whatever each
seed's kind, the update skipped where no seed trains); ``mode=group-switch`` the plain ``vmap`` of
the single run's ``lax.switch``, which under ``vmap`` runs every kind of step (the trap the
merged step avoids; measured at the thesis preset); ``mode=group-shared`` the seeds taking one
kind of step together (``SeedGroupTrainer(shared_schedule=True)``: one branch runs a step, so
ACCEL's new and edit steps take no PPO update, but the seeds' replay decisions are the first
seed's, so a seed is not its single run). Each process also reports its peak RSS
(the single run's is the 1-seed figure), so a user can size a group.

The buffer starts replaying after its first batch of new levels (``ued.min_fill`` =
num_envs / buffer_size) so the timed steps are the steady mix of new, replayed and edited
levels rather than the buffer's fill-up (where ACCEL takes no gradient at all).

Resumable: every measurement is one JSON file under ``benchmarks/results/seeds_in_one/``; a
rerun skips those present (``--force`` redoes them). Run it under the heavy-job lock::

    flock /tmp/heavy.lock nice -n 10 .venv/bin/python benchmarks/bench_seeds_in_one.py
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import REPO, RESULTS_DIR, machine_info  # noqa: E402

OUT = RESULTS_DIR / "seeds_in_one"
PRESETS = ("thesis", "jaxued")
SEEDS = (3, 8, 2, 4)  # 3 first: the target is stated at 3 seeds


def measure(preset: str, mode: str, n: int, steps: int, repeats: int) -> dict:
    """One measurement in this process (the child side)."""
    import jax
    import jax.numpy as jnp

    from openended.ued.config import TrainConfig
    from openended.ued.seed_group import SeedGroupTrainer
    from openended.ued.train import UEDTrainer

    cfg = TrainConfig.from_preset(preset, algo="accel")
    cfg = TrainConfig.from_preset(
        preset, algo="accel", ued__min_fill=cfg.num_envs / cfg.ued.buffer_size
    )
    trainer = UEDTrainer(cfg)
    t0 = time.perf_counter()
    if mode == "single":
        state = trainer.init(jax.random.PRNGKey(0))
        run = trainer.train_chunk
    else:
        group = SeedGroupTrainer(
            trainer,
            tuple(range(n)),
            merged=mode == "group-vmap",
            shared_schedule=mode == "group-shared",
            unrolled=mode == "group",
        )
        state = group.init()
        run = group.train_chunk
    state, m = run(state, steps)
    jax.block_until_ready(m)
    first = time.perf_counter() - t0
    times, kinds = [], []
    for _ in range(repeats):
        t = time.perf_counter()
        state, m = run(state, steps)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t)
        kinds.append(jnp.asarray(m["branch"]).reshape(-1))
    branch = jnp.concatenate(kinds)
    seeds = 1 if mode == "single" else n
    return {
        "preset": preset,
        "mode": mode,
        "seeds": seeds,
        "steps_per_chunk": steps,
        "chunk_s": times,
        "first_chunk_s": first,
        # over all timed chunks, not the fastest: a single run's chunk costs what its mix of
        # training and non-training steps costs, and the fastest would be the luckiest mix
        "env_steps_per_s": seeds * steps * repeats * cfg.steps_per_iteration / sum(times),
        "kinds_timed": {
            k: int(jnp.sum(branch == i)) for i, k in enumerate(("new", "replay", "edit"))
        },
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--presets", nargs="+", default=list(PRESETS))
    p.add_argument("--seeds", nargs="+", type=int, default=list(SEEDS))
    p.add_argument("--switch-at", nargs="*", type=int, default=[3], help="group-switch sizes")
    p.add_argument("--steps", type=int, default=6, help="training steps per timed chunk")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--force", action="store_true")
    p.add_argument("--child", nargs=3, metavar=("PRESET", "MODE", "N"), help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        preset, mode, n = a.child
        print("BENCH_JSON " + json.dumps(measure(preset, mode, int(n), a.steps, a.repeats)))
        return
    OUT.mkdir(parents=True, exist_ok=True)
    # the headline figures first (a sitting cut short still has them): each preset's single
    # run and its groups in --seeds order, then the switch formulation
    plan = [(preset, "single", 1) for preset in a.presets]
    for n in a.seeds:
        plan += [(preset, "group", n) for preset in a.presets if n > 1]
        if n == a.seeds[0]:
            plan += [(a.presets[0], "group-switch", m) for m in a.switch_at]
            plan += [(preset, "group-vmap", n) for preset in a.presets]
            plan += [(preset, "group-shared", n) for preset in a.presets]
    plan += [(preset, "group-shared", n) for n in a.seeds[1:2] for preset in a.presets]
    for preset, mode, n in plan:
        path = OUT / f"{preset}_{mode}_{n}.json"
        if path.exists() and not a.force:
            continue
        cmd = [sys.executable, __file__, "--child", preset, mode, str(n)]
        cmd += ["--steps", str(a.steps), "--repeats", str(a.repeats)]
        t = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
        lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH_JSON ")]
        if proc.returncode or not lines:
            sys.exit(f"{preset} {mode} {n} failed:\n{proc.stderr[-3000:]}")
        row = json.loads(lines[-1].removeprefix("BENCH_JSON "))
        row["wall_s"] = time.perf_counter() - t
        row["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        from openended.atomic import atomic_write_text

        atomic_write_text(path, json.dumps(row, indent=2) + "\n")
        print(f"{preset} {mode} x{n}: {row['env_steps_per_s']:,.0f} env steps/s", flush=True)
    # every preset measured so far, not only this sitting's: the summary is the whole table
    summarize(list(PRESETS))


def summarize(presets: list[str]) -> None:
    rows = {}
    for path in sorted(OUT.glob("*_*_*.json")):
        # a measurement kept beside its re-measurement (NAME_loaded.json: taken on a loaded
        # machine) is history, not a row of the table
        if path.name == "summary.json" or path.stem.endswith("_loaded"):
            continue
        r = json.loads(path.read_text())
        rows[(r["preset"], r["mode"], r["seeds"])] = r
    table = []
    for preset in presets:
        single = rows.get((preset, "single", 1))
        if single is None:
            continue
        base = single["env_steps_per_s"]
        for (pr, mode, n), r in sorted(rows.items(), key=lambda kv: (kv[0][1] != "single", kv[0])):
            if pr != preset:
                continue
            table.append(
                {
                    "preset": preset,
                    "mode": mode,
                    "seeds": n,
                    "env_steps_per_s": r["env_steps_per_s"],
                    "vs_sequential": r["env_steps_per_s"] / base,
                    "peak_rss_mib": r["peak_rss_mib"],
                }
            )
    head = (
        f"{'preset':<8} {'mode':<13} {'seeds':>5} {'env steps/s':>12} {'x seq':>6} {'RSS MiB':>8}"
    )
    print(head)
    for t in table:
        print(
            f"{t['preset']:<8} {t['mode']:<13} {t['seeds']:>5} {t['env_steps_per_s']:>12,.0f} "
            f"{t['vs_sequential']:>6.2f} {t['peak_rss_mib']:>8.0f}"
        )
    from openended.atomic import atomic_write_text

    summary = {"table": table, "machine": machine_info()}
    atomic_write_text(OUT / "summary.json", json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
