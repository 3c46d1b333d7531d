"""Maze env steps/s: ours vs JaxUED's maze, vmapped, random actions, on the same levels.

Both sides run the *same* timing function (:func:`time_env`, below; it uses only JAX APIs that
exist in both jax 0.4.35 and 0.10.x), ours in this process on our JAX, JaxUED's in a subprocess
in ``.venv-jaxued`` on its old JAX. Per side and batch size:

- levels: the eight named 13x13 layouts (SixteenRooms, SixteenRooms2, Labyrinth, Labyrinth2,
  LabyrinthFlipped, StandardMaze, StandardMaze2, StandardMaze3), env ``i`` on layout ``i % 8``.
  Ours are parsed from our suite strings with :func:`openended.envs.maze.parse_level`; JaxUED's
  with its own ``Level.from_str`` on its own ``prefabs`` strings; the script checks that both
  parse to the same walls, goal, start and direction, cell for cell, before timing.
- auto-reset on the same level: ours ``openended.envs.wrappers.AutoReplay``, theirs
  ``jaxued.wrappers.AutoReplayWrapper``; horizon 250 on both.
- random actions uniform over the three maze actions (left, right, forward) on both sides
  (JaxUED's action space is Discrete(7) but actions 3-6 are no-ops in its maze).
- ``steps`` env steps under ``lax.scan`` inside one ``jit``; the observation is carried through
  the scan (so it cannot be dead-code eliminated) and rewards / dones are summed.
- one warm-up call compiles; then best of ``reps`` timed calls, each ``block_until_ready``.

    .venv/bin/python benchmarks/bench_env_steps.py [--batch 1024 4096] [--steps 1000] [--reps 3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

LEVEL_NAMES = (
    "SixteenRooms",
    "SixteenRooms2",
    "Labyrinth",
    "Labyrinth2",
    "LabyrinthFlipped",
    "StandardMaze",
    "StandardMaze2",
    "StandardMaze3",
)
NUM_MAZE_ACTIONS = 3  # left, right, forward: the same three on both sides
HORIZON = 250


# ---------------------------------------------------------------------------------------------
# The timing function both sides run. Keep it to APIs present in jax 0.4.35 and jax 0.10.x.
# ---------------------------------------------------------------------------------------------


def time_env(env, params, levels, batch: int, steps: int, reps: int = 3, seed: int = 0) -> dict:
    """Time ``steps`` vmapped steps of ``batch`` envs with random actions under one jit.

    ``env`` has ``reset_to_level(key, level, params)`` and ``step(key, state, action, params)``
    (both our Maze/AutoReplay and JaxUED's UnderspecifiedEnv do); ``levels`` is a batched level
    pytree whose leading axis indexes layouts; env ``i`` plays layout ``i % n``.
    """
    import jax
    import jax.numpy as jnp

    tree_map = jax.tree_util.tree_map
    n_levels = jax.tree_util.tree_leaves(levels)[0].shape[0]
    idx = jnp.arange(batch) % n_levels
    batch_levels = tree_map(lambda x: jnp.asarray(x)[idx], levels)

    reset = jax.jit(jax.vmap(env.reset_to_level, in_axes=(0, 0, None)))
    key = jax.random.PRNGKey(seed)
    key, k_reset = jax.random.split(key)
    obs0, state0 = reset(jax.random.split(k_reset, batch), batch_levels, params)
    vstep = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def run(state, obs, key):
        def body(carry, _):
            state, obs, key, rew, eps, solved = carry
            key, k_act, k_step = jax.random.split(key, 3)
            action = jax.random.randint(k_act, (batch,), 0, NUM_MAZE_ACTIONS)
            obs, state, reward, done, _ = vstep(
                jax.random.split(k_step, batch), state, action, params
            )
            rew = rew + jnp.sum(reward.astype(jnp.float32))
            eps = eps + jnp.sum(done.astype(jnp.int32))
            solved = solved + jnp.sum((reward > 0).astype(jnp.int32))
            return (state, obs, key, rew, eps, solved), None

        zero_f, zero_i = jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32)
        carry, _ = jax.lax.scan(body, (state, obs, key, zero_f, zero_i, zero_i), None, length=steps)
        return carry

    run = jax.jit(run)
    t0 = time.perf_counter()
    out = jax.block_until_ready(run(state0, obs0, key))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = jax.block_until_ready(run(state0, obs0, key))
        times.append(time.perf_counter() - t0)
    best = min(times)
    _, obs, _, rew, eps, solved = out
    return {
        "batch": batch,
        "steps": steps,
        "env_steps_per_call": batch * steps,
        "compile_and_first_call_s": compile_s,
        "times_s": times,
        "best_s": best,
        "env_steps_per_s": batch * steps / best,
        "episodes": int(eps),
        "solved_episodes": int(solved),
        "reward_sum": float(rew),
        "obs_dtype": str(jax.tree_util.tree_leaves(obs)[0].dtype),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
    }


# ---------------------------------------------------------------------------------------------
# JaxUED side (runs in .venv-jaxued).
# ---------------------------------------------------------------------------------------------

PEER_SNIPPET = r"""
import json, sys, warnings
warnings.filterwarnings("ignore")
sys.path.insert(0, {bench_dir!r})
import numpy as np
import bench_env_steps as b
from jaxued.environments.maze import Maze, Level
from jaxued.environments.maze.level import prefabs
from jaxued.environments.maze.env import EnvParams
from jaxued.wrappers import AutoReplayWrapper

cfg = json.loads({cfg!r})
names = cfg["levels"]
parsed = []
for n in names:
    lv = Level.from_str(prefabs[n])
    parsed.append({{
        "name": n,
        "text": prefabs[n],
        "wall_map": np.asarray(lv.wall_map).astype(int).tolist(),
        "goal_xy": np.asarray(lv.goal_pos).astype(int).tolist(),
        "agent_xy": np.asarray(lv.agent_pos).astype(int).tolist(),
        "agent_dir": int(np.asarray(lv.agent_dir)),
    }})
out = {{"levels": parsed, "results": []}}
if not cfg.get("levels_only"):
    levels = Level.load_prefabs(names)
    env = AutoReplayWrapper(Maze(max_height=13, max_width=13, agent_view_size=5))
    params = EnvParams(max_steps_in_episode=cfg["horizon"])
    for batch in cfg["batches"]:
        out["results"].append(
            b.time_env(env, params, levels, batch, cfg["steps"], cfg["reps"], cfg["seed"])
        )
print("BENCH_JSON " + json.dumps(out), flush=True)
"""


def run_jaxued(cfg: dict, levels_only: bool = False) -> dict:
    from common import run_in_venv

    code = PEER_SNIPPET.format(
        bench_dir=str(Path(__file__).resolve().parent),
        cfg=json.dumps({**cfg, "levels_only": levels_only}),
    )
    return run_in_venv("jaxued", code, timeout=1800)


# ---------------------------------------------------------------------------------------------
# Our side (this process).
# ---------------------------------------------------------------------------------------------


def our_layouts(peer_levels: list[dict]) -> tuple[dict[str, str], str]:
    """Our layout strings for LEVEL_NAMES, and where they came from."""
    try:
        from openended.envs.maze_suite import FIXED_LAYOUTS

        return {n: FIXED_LAYOUTS[n] for n in LEVEL_NAMES}, "openended.envs.maze_suite"
    except Exception as e:  # the suite module is being written: fall back on the peer's strings
        print(f"[warn] openended.envs.maze_suite unusable ({e!r}); parsing JaxUED's strings")
        return {d["name"]: d["text"] for d in peer_levels}, "jaxued prefabs (fallback)"


def check_same_levels(ours: dict[str, str], peer_levels: list[dict]) -> list[str]:
    """Compare our parsed levels with JaxUED's parsed levels cell for cell; return mismatches."""
    import numpy as np

    from openended.envs.maze import parse_level

    bad = []
    for d in peer_levels:
        lv = parse_level(ours[d["name"]])
        same = (
            np.array_equal(np.asarray(lv.wall_map), np.asarray(d["wall_map"], bool))
            # JaxUED stores (x, y) = (col, row); we store (row, col).
            and list(np.asarray(lv.goal_pos)[::-1]) == d["goal_xy"]
            and list(np.asarray(lv.agent_pos)[::-1]) == d["agent_xy"]
            and int(lv.agent_dir) == d["agent_dir"]  # both: 0 east, 1 south, 2 west, 3 north
        )
        if not same:
            bad.append(d["name"])
    return bad


def run_ours(cfg: dict, layouts: dict[str, str]) -> dict:
    from openended.envs.maze import Maze, MazeParams, parse_level, stack_levels
    from openended.envs.wrappers import AutoReplay

    levels = stack_levels([parse_level(layouts[n]) for n in cfg["levels"]])
    env = AutoReplay(Maze())
    params = MazeParams(max_steps=cfg["horizon"], view_size=5)
    results = [
        time_env(env, params, levels, b, cfg["steps"], cfg["reps"], cfg["seed"])
        for b in cfg["batches"]
    ]
    return {"results": results}


def main(argv: list[str] | None = None) -> int:
    from common import append_result, fmt_rate, load_avg, machine_info, print_table

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, nargs="+", default=[1024, 4096])
    p.add_argument("--steps", type=int, default=1000, help="scan length per timed call")
    p.add_argument("--reps", type=int, default=3, help="timed calls; the best is reported")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", choices=["ours", "jaxued"], default=None)
    p.add_argument("--no-save", action="store_true")
    args = p.parse_args(argv)

    cfg = {
        "levels": list(LEVEL_NAMES),
        "batches": args.batch,
        "steps": args.steps,
        "reps": args.reps,
        "seed": args.seed,
        "horizon": HORIZON,
    }
    print("Maze env steps/s, vmapped, random actions (left/right/forward), auto-reset to the")
    print(f"same level, {len(LEVEL_NAMES)} named layouts round-robin, horizon {HORIZON},")
    print(f"{args.steps} steps under lax.scan in one jit, best of {args.reps} after a warm-up.")
    print("  ours:   openended Maze + AutoReplay (.venv)")
    print("  theirs: jaxued Maze + jaxued.wrappers.AutoReplayWrapper (.venv-jaxued)")
    info = machine_info({"ours": (), "jaxued": ("jaxued",)})
    print(
        f"machine: {info['cpu_model']}, {info['usable_cores']} usable cores, "
        f"load {info['load_avg_1_5_15'][0]:.2f}"
    )
    for side, v in info["versions"].items():
        print(f"  {side}: {v}")

    # Levels: fetch JaxUED's parse, compare with ours cell for cell.
    peer_levels = run_jaxued(cfg, levels_only=True)["levels"]
    layouts, source = our_layouts(peer_levels)
    mismatched = check_same_levels(layouts, peer_levels)
    if mismatched:
        print(f"ERROR: our layouts differ from JaxUED's for {mismatched}")
        return 1
    print(f"levels: ours from {source}; identical to JaxUED's Level.from_str cell for cell")

    load_before = load_avg()
    ours = run_ours(cfg, layouts)["results"] if args.only in (None, "ours") else []
    theirs = run_jaxued(cfg)["results"] if args.only in (None, "jaxued") else []
    load_after = load_avg()

    rows, summary = [], []
    for b in args.batch:
        o = next((r for r in ours if r["batch"] == b), None)
        t = next((r for r in theirs if r["batch"] == b), None)
        ratio = o["env_steps_per_s"] / t["env_steps_per_s"] if o and t else None
        rows.append(
            [
                b,
                fmt_rate(o and o["env_steps_per_s"]),
                fmt_rate(t and t["env_steps_per_s"]),
                f"{ratio:.2f}x" if ratio else "-",
                f"{o['episodes']}/{o['solved_episodes']}" if o else "-",
                f"{t['episodes']}/{t['solved_episodes']}" if t else "-",
            ]
        )
        summary.append({"batch": b, "ours": o, "jaxued": t, "ratio_ours_over_jaxued": ratio})
    print()
    print_table(
        [
            "batch",
            "ours steps/s",
            "JaxUED steps/s",
            "ours/JaxUED",
            "ours eps/solved",
            "JaxUED eps/solved",
        ],
        rows,
    )
    print(
        f"load average before/after: {load_before[0]:.2f} / {load_after[0]:.2f} "
        f"(on {info['usable_cores']} cores; others' jobs inflate both sides' times)"
    )

    if not args.no_save:
        path = append_result(
            "env_steps",
            {
                "benchmark": "bench_env_steps",
                "config": cfg,
                "ours_wrapper": "openended.envs.wrappers.AutoReplay",
                "jaxued_wrapper": "jaxued.wrappers.AutoReplayWrapper",
                "level_source_ours": source,
                "machine": info,
                "load_avg_before": load_before,
                "load_avg_after": load_after,
                "results": summary,
                "pid": os.getpid(),
            },
        )
        print(f"wrote {path.relative_to(Path.cwd()) if path.is_relative_to(Path.cwd()) else path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
