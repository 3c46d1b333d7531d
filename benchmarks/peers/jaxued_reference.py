"""JaxUED's own outputs for one set of its maze agent's parameters, for our evaluator to match.

Runs in ``.venv-jaxued``. Given JaxUED parameters (an ``.npz`` of ``"params/Conv_0/kernel"``
style keys, as ``jaxued_maze_run.py`` saves them), it writes a JSON of:

- ``trajectories``: on each named level, ``steps`` steps of JaxUED's own environment with
  actions sampled from its network (seeded): the actions, and its network's logits and values
  at every step. Our side replays the actions in our maze and compares logits and values: a
  check of the observation codes, the view layout and the parameter map at once.
- ``solved_rate``: its ``evaluate_rnn`` (the function its examples evaluate with) on each
  level for ``episodes`` episodes, solved where the episode's return is positive, as its
  ``eval`` counts it.

``--fixture OUT.npz`` first rounds the parameters to float16 and saves them there, and computes
everything from the rounded values, so a small committed fixture reproduces the JSON exactly.

    .venv-jaxued/bin/python benchmarks/peers/jaxued_reference.py EXAMPLES_DIR PARAMS.npz OUT.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from types import SimpleNamespace
from typing import Any

import numpy as np

LEVELS = (
    "SixteenRooms",
    "SixteenRooms2",
    "Labyrinth",
    "LabyrinthFlipped",
    "Labyrinth2",
    "StandardMaze",
    "StandardMaze2",
    "StandardMaze3",
)


def nest(flat: dict[str, np.ndarray]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def flatten(tree: Any, prefix: str = "") -> dict[str, np.ndarray]:
    if not isinstance(tree, dict) and not hasattr(tree, "items"):
        return {prefix[:-1]: np.asarray(tree)}
    out: dict[str, np.ndarray] = {}
    for k, v in tree.items():
        out.update(flatten(v, f"{prefix}{k}/"))
    return out


def save_npz(path: str, flat: dict[str, np.ndarray]) -> None:
    tmp = f"{path}.tmp.npz"
    np.savez(tmp, **flat)
    os.replace(tmp, path)


def reference(
    mod: Any, params: Any, levels: tuple[str, ...], episodes: int, steps: int, seed: int
) -> dict[str, Any]:
    """JaxUED's trajectories and solved rates for ``params`` (``mod``: its example module)."""
    import jax
    import jax.numpy as jnp
    from jaxued.environments import Maze
    from jaxued.environments.maze import Level

    env = Maze(max_height=13, max_width=13, agent_view_size=5, normalize_obs=True)
    env_params = env.default_params
    net = mod.ActorCritic(env.action_space(env_params).n)
    agent = SimpleNamespace(apply_fn=net.apply, params=params)
    lv = Level.load_prefabs(list(levels))
    n = len(levels)
    key = jax.random.PRNGKey(seed)

    @jax.jit
    def trajectory(key):
        obs, state = jax.vmap(env.reset_to_level, (0, 0, None))(
            jax.random.split(key, n), lv, env_params
        )

        def step(carry, k):
            obs, state, hidden, done = carry
            x = jax.tree_util.tree_map(lambda a: a[None], (obs, done))
            hidden, pi, value = net.apply(params, x, hidden)
            action = pi.sample(seed=k)[0]
            obs, state, _, done, _ = jax.vmap(env.step, (0, 0, 0, None))(
                jax.random.split(k, n), state, action, env_params
            )
            return (obs, state, hidden, done), (action, pi.logits[0], value[0], done)

        init = (obs, state, mod.ActorCritic.initialize_carry((n,)), jnp.zeros(n, bool))
        _, out = jax.lax.scan(step, init, jax.random.split(key, steps))
        return out

    @jax.jit
    def solved(key):
        def one(k):
            k_reset, k_run = jax.random.split(k)
            obs, state = jax.vmap(env.reset_to_level, (0, 0, None))(
                jax.random.split(k_reset, n), lv, env_params
            )
            _, rewards, lengths = mod.evaluate_rnn(
                k_run,
                env,
                env_params,
                agent,
                mod.ActorCritic.initialize_carry((n,)),
                obs,
                state,
                env_params.max_steps_in_episode,
            )
            mask = jnp.arange(env_params.max_steps_in_episode)[..., None] < lengths
            return (rewards * mask).sum(0) > 0

        return jax.vmap(one)(jax.random.split(key, episodes)).mean(0)

    k_traj, k_eval = jax.random.split(key)
    actions, logits, values, dones = jax.device_get(trajectory(k_traj))
    rates = jax.device_get(solved(k_eval))
    return {
        "levels": list(levels),
        "episodes": episodes,
        "horizon": int(env_params.max_steps_in_episode),
        "seed": seed,
        "solved_rate": {name: float(r) for name, r in zip(levels, rates)},
        "trajectories": {
            "steps": steps,
            "actions": np.asarray(actions).astype(int).tolist(),  # [T, levels]
            "logits": np.asarray(logits).tolist(),  # [T, levels, 7]
            "values": np.asarray(values).tolist(),  # [T, levels]
            "dones": np.asarray(dones).astype(bool).tolist(),
        },
        "jax": jax.__version__,
    }


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("examples", help="jaxued's examples/ folder")
    ap.add_argument("params", help=".npz of 'params/...' keys")
    ap.add_argument("out", help="JSON to write")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--steps", type=int, default=48)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fixture", default=None, help="save float16-rounded params here first")
    args = ap.parse_args()
    from jaxued_example import load_example

    mod, _ = load_example(os.path.join(args.examples, "maze_dr.py"), "jaxued_maze_dr")
    flat = dict(np.load(args.params))
    if args.fixture:
        flat = {k: v.astype(np.float16) for k, v in flat.items()}
        save_npz(args.fixture, flat)
    params = nest({k: v.astype(np.float32) for k, v in flat.items()})
    t = time.perf_counter()
    out = reference(mod, params, LEVELS, args.episodes, args.steps, args.seed)
    out["seconds"] = time.perf_counter() - t
    out["params"] = os.path.basename(args.fixture or args.params)
    tmp = f"{args.out}.tmp"
    with open(tmp, "w") as f:
        json.dump(out, f)
    os.replace(tmp, args.out)
    print(json.dumps(out["solved_rate"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
