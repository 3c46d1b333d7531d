"""Compile time of one UED training step: ``train_step`` (the kinds' levels picked by one
``lax.switch``, one rollout, one PPO update, the kinds' scoring by another ``lax.switch``) against
``switched_step`` (one ``lax.switch`` over whole steps, a rollout and an update per kind), and
that the two give the same bits.

Each measurement is a fresh process (no in-memory or persistent compilation cache, no warm-up
carried over from the other form): it builds the trainer, jits ``lax.scan`` of ``--steps`` steps,
times tracing + lowering and XLA's compile apart, runs the program once and writes every leaf of
the final state and metrics. The forms alternate within a repeat (which goes first alternates
too); the summary is the median over ``--repeats``, and the ratio is switched / train_step.

Sizes: ``test`` (the suite's ACCEL config in tests/test_train.py, compiled with the suite's fast
XLA flags from tests/conftest.py) and ``thesis`` (the thesis preset, XLA's default flags, as a
user compiles it).

    .venv/bin/python benchmarks/bench_step_compile.py [--sizes test thesis] [--repeats 3]
        [--buffer-size N] [--steps 24]

Writes ``benchmarks/results/step_compile/<size>.json`` (``<size>-buffer<N>.json`` with
``--buffer-size``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "benchmarks" / "results" / "step_compile"
FAST_XLA = (
    "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
    " --xla_cpu_use_fusion_emitters=false"
)
FORMS = ("train_step", "switched_step")


def _config(size: str, algo: str, buffer_size: int = 0):

    cfg = _base_config(size, algo)
    if buffer_size:
        cfg = dataclasses.replace(cfg, ued=dataclasses.replace(cfg.ued, buffer_size=buffer_size))
    return cfg


def _base_config(size: str, algo: str):
    from openended.ued.config import TrainConfig, UEDConfig

    if size == "test":
        return TrainConfig(
            algo=algo,
            num_envs=32,
            num_steps=16,
            maze_size=7,
            max_episode_steps=30,
            hidden_size=32,
            ued=UEDConfig(buffer_size=64, min_fill=0.25, max_walls=10, num_edit_parents=4),
        )
    return TrainConfig.from_preset("thesis", algo=algo)


def child(size: str, algo: str, form: str, steps: int, out: str, buffer_size: int) -> None:
    import jax
    import numpy as np

    from openended.ued.train import UEDTrainer

    tr = UEDTrainer(_config(size, algo, buffer_size))
    state = jax.block_until_ready(tr.init(jax.random.PRNGKey(0)))
    step = getattr(tr, form)

    def chunk(s):
        return jax.lax.scan(lambda c, _: step(c), s, None, length=steps)

    t0 = time.perf_counter()
    lowered = jax.jit(chunk).lower(state)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    result = jax.block_until_ready(compiled(state))
    t3 = time.perf_counter()
    leaves = [np.asarray(x) for x in jax.tree.leaves(jax.device_get(result))]
    np.savez(out, *leaves)
    kinds = np.bincount(np.asarray(result[1]["branch"]).astype(int), minlength=3).tolist()
    row = dict(trace_lower_s=t1 - t0, compile_s=t2 - t1, run_s=t3 - t2, kinds=kinds)
    print("BENCH_JSON " + json.dumps(row), flush=True)


def _run_child(size: str, algo: str, form: str, steps: int, out: str, buffer_size: int) -> dict:
    env = dict(os.environ)
    if size == "test":
        env["XLA_FLAGS"] = f"{FAST_XLA} {env.get('XLA_FLAGS', '')}".strip()
    env["JAX_ENABLE_COMPILATION_CACHE"] = "false"
    cmd = [sys.executable, __file__, "--child", size, algo, form, str(steps), out, str(buffer_size)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    for line in proc.stdout.splitlines():
        if line.startswith("BENCH_JSON "):
            return json.loads(line[len("BENCH_JSON ") :])
    raise RuntimeError(f"{size} {algo} {form} failed:\n{proc.stderr[-3000:]}")


def _same_bits(a: str, b: str) -> bool:
    import numpy as np

    with np.load(a) as x, np.load(b) as y:
        return list(x) == list(y) and all(np.array_equal(x[k], y[k]) for k in x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", nargs="+", default=["test", "thesis"], choices=["test", "thesis"])
    ap.add_argument("--algos", nargs="+", default=["accel", "plr", "robust-plr"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--steps", type=int, default=24, help="steps in the scanned chunk")
    ap.add_argument(
        "--buffer-size",
        type=int,
        default=0,
        help="override the level buffer's size (the thesis' 4,000 levels take 63 NEW steps "
        "before the first replay; 64 replays and edits from the second step); writes "
        "<size>-buffer<N>.json",
    )
    args = ap.parse_args()
    if args.repeats < 1 or args.steps < 1 or args.buffer_size < 0:
        ap.error(
            f"--repeats={args.repeats} and --steps={args.steps} must be positive, "
            f"--buffer-size={args.buffer_size} not negative"
        )
    import jax

    OUT.mkdir(parents=True, exist_ok=True)
    for size in args.sizes:
        rows = []
        for algo in args.algos:
            runs: dict[str, list[dict]] = {f: [] for f in FORMS}
            identical = True
            with tempfile.TemporaryDirectory() as tmp:
                for rep in range(args.repeats):
                    order = FORMS if rep % 2 == 0 else FORMS[::-1]
                    files = {}
                    for form in order:
                        files[form] = str(Path(tmp) / f"{form}-{rep}.npz")
                        row = _run_child(
                            size, algo, form, args.steps, files[form], args.buffer_size
                        )
                        runs[form].append(row)
                    identical &= _same_bits(*files.values())
            med = {
                f: {
                    k: statistics.median(r[k] for r in runs[f])
                    for k in ("trace_lower_s", "compile_s", "run_s")
                }
                for f in FORMS
            }
            total = {f: med[f]["trace_lower_s"] + med[f]["compile_s"] for f in FORMS}
            row = dict(
                algo=algo,
                kinds=runs["train_step"][0]["kinds"],
                bit_identical=identical,
                median=med,
                runs=runs,
                ratio_total=total["switched_step"] / total["train_step"],
            )
            rows.append(row)
            t, w = med["train_step"], med["switched_step"]
            print(
                f"{size:6s} {algo:10s} train_step {total['train_step']:6.2f} s "
                f"(compile {t['compile_s']:.2f}, run {t['run_s']:.2f})  switched_step "
                f"{total['switched_step']:6.2f} s (compile {w['compile_s']:.2f}, run "
                f"{w['run_s']:.2f})  ratio {row['ratio_total']:.2f}x  kinds {row['kinds']}  "
                f"same bits: {identical}",
                flush=True,
            )
        meta = dict(
            size=size,
            steps=args.steps,
            repeats=args.repeats,
            jax=jax.__version__,
            date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            machine=f"{os.cpu_count()} CPUs, {os.uname().machine}",
            xla_flags=FAST_XLA if size == "test" else "(defaults)",
            config=dataclasses.asdict(_config(size, args.algos[0], args.buffer_size)),
        )
        name = f"{size}-buffer{args.buffer_size}" if args.buffer_size else size
        tmp = OUT / f".{name}.json.tmp"
        tmp.write_text(json.dumps({**meta, "rows": rows}, indent=1, default=str))
        tmp.replace(OUT / f"{name}.json")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        size, algo, form, steps, out, buffer_size = sys.argv[2:8]
        child(size, algo, form, int(steps), out, int(buffer_size))
    else:
        main()
