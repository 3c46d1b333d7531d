"""CASCADE's training throughput: world-model updates/s, explorer updates/s, collection steps/s.

Times the three jitted parts of a deployment (:class:`CascadeProgram`) at a config's sizes,
after one warm-up call each (compilation excluded), and extrapolates the thesis protocol
(table D.3: 5 deployments of 200k transitions, 20k model and 10k explorer updates per
deployment; the first deployment random, so 4 of explorer training), with and without the
zero-shot test after each deployment (5k reward-head and 10k task-policy updates):

    nice -n 10 env PYTHONPATH=src python benchmarks/bench_cascade_throughput.py \
        --population 10 --model-steps 20 --explorer-steps 5 --out benchmarks/results/cascade

``--env walker`` times DeepMind Control's walker instead (host collection; table D.3's walker
protocol: the initial dataset and 2 deployments of 200k, 5k model and 250 explorer updates; the
zero-shot test fits and tests each of the four tasks).

Data is one random deployment of ``--deployment-size`` transitions (training cost does not
depend on how much data there is: batches are 16 x 50 windows).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from openended.worldmodels.cascade import ExplorerConfig
from openended.worldmodels.cascade_run import ENVS, CascadeConfig, CascadeJob

THESIS_DEPLOYMENTS = {"walker": 3}  # table D.3 (the initial dataset and 2); the grids: 5


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="fourrooms", choices=ENVS)
    ap.add_argument("--population", type=int, default=10)
    ap.add_argument("--deployment-size", type=int, default=20_000)
    ap.add_argument("--model-steps", type=int, default=20)
    ap.add_argument("--explorer-steps", type=int, default=5)
    ap.add_argument("--starts", type=int, default=0, help="imagination starts (0: all 800)")
    ap.add_argument("--zero-shot-reward-steps", type=int, default=50)
    ap.add_argument("--zero-shot-task-steps", type=int, default=4)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()

    for name in ("population", "deployment_size", "model_steps", "explorer_steps"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} {getattr(args, name)}: must be >= 1")
    for name in ("zero_shot_reward_steps", "zero_shot_task_steps"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} {getattr(args, name)}: must be >= 1 (timed)")
    cfg = CascadeConfig(
        env=args.env,
        population=args.population,
        deployment_size=args.deployment_size,
        num_envs=args.population,
        deployments=1,
        explorer=ExplorerConfig(starts=args.starts),
    )
    job = CascadeJob(cfg)
    prog = job.prog
    state = job.init()
    train = state.train
    model, actors = train["wm"]["model"], train["explorers"]["actor"]
    key = jax.random.key(0)

    def timed(fn, *a, **kw):
        jax.block_until_ready(fn(*a, **kw))  # compile and warm up
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*a, **kw))
        return out, time.perf_counter() - t0

    new, t_collect = timed(prog.collect_deployment, model, actors, key, False)
    for k in state.data:
        state.data[k][: cfg.num_envs] = new[k]
    data = {k: jnp.asarray(v) for k, v in state.data.items()}
    filled = jnp.int32(cfg.num_envs)
    _, t_model = timed(prog.train_model, train["wm"], data, filled, key, n=args.model_steps)
    # explorer rate from the difference of n and 3n updates, so fixed costs (sampling the start
    # states, the first call's overheads) drop out
    wm, ex = train["wm"], train["explorers"]
    expl = functools.partial(prog.train_explorers, wm, ex, data, filled, key)
    _, t_e1 = timed(expl, n=args.explorer_steps)
    _, t_e3 = timed(expl, n=3 * args.explorer_steps)
    t_expl = (t_e3 - t_e1) / 2

    # zero-shot test (reward head, task policy in imagination, held-out episodes): two task
    # lengths, so the task policy's update rate separates from the fixed part
    zs = functools.partial(prog.zero_shot_eval, train["wm"], data, filled, key)
    r, t = args.zero_shot_reward_steps, args.zero_shot_task_steps
    n_tasks = len(prog.tasks)  # the walker fits and tests 4 tasks
    _, t_zs1 = timed(zs, n_reward=r, n_task=t)
    _, t_zs2 = timed(zs, n_reward=r, n_task=2 * t)
    task_ups = n_tasks * t / max(t_zs2 - t_zs1, 1e-9)
    zs_fixed = max(t_zs1 - n_tasks * t / task_ups, 0.0)  # reward heads + real test episodes

    model_ups = args.model_steps / t_model
    expl_ups = args.explorer_steps / t_expl
    collect_sps = cfg.deployment_size / t_collect
    d = job.cfg
    n_dep = THESIS_DEPLOYMENTS.get(d.env, 5)
    protocol_s = (
        n_dep * d.model_steps / model_ups
        + (n_dep - 1) * d.explorer_steps / expl_ups
        + n_dep * d.deployment_size / collect_sps
    )
    zero_shot_s = (
        n_tasks * d.zero_shot_task_steps / task_ups + zs_fixed * d.zero_shot_reward_steps / r
    )
    res = {
        "device": jax.devices()[0].device_kind,
        "env": d.env,
        "population": d.population,
        "rssm": vars(d.rssm) | {"mlp": list(d.rssm.mlp)},
        "batch": [d.batch_size, d.seq_len],
        "horizon": d.explorer.horizon,
        "starts": d.explorer.starts or d.batch_size * d.seq_len,
        "model_updates_per_s": model_ups,
        "explorer_updates_per_s": expl_ups,
        "collect_steps_per_s": collect_sps,
        "task_policy_updates_per_s": task_ups,
        "zero_shot_fixed_s": {"seconds": zs_fixed, "reward_steps": r},
        "thesis_protocol_hours": protocol_s / 3600,
        "thesis_deployments": n_dep,
        "thesis_protocol_with_zero_shot_hours": (protocol_s + n_dep * zero_shot_s) / 3600,
        "load_average": os.getloadavg(),
    }
    print(json.dumps(res, indent=1))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        tag = f"{res['device'].replace(' ', '_')}_B{d.population}"
        if d.env != "fourrooms":
            tag = f"{d.env}_{tag}"
        (args.out / f"throughput_{tag}.json").write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
