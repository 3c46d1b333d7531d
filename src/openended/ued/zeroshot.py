"""Zero-shot evaluation of a maze policy on the held-out suite.

Each suite level is played for ``episodes`` episodes (procedural levels get a fresh layout per
episode) up to that level's stated horizon, with actions sampled from the policy. Solved rate is
the primary metric: returns depend on the horizon, so they are not comparable across peers that
use other horizons (250 vs 450 steps).
"""

from __future__ import annotations

from functools import cache, partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.envs import maze as mz
from openended.envs.maze_suite import ALIASES, DEFAULT_SUITE, SUITE, get_suite_entry


def _check_names(names: list[str]) -> None:
    unknown = [n for n in names if n not in SUITE and n not in ALIASES]
    if unknown:
        raise ValueError(f"unknown suite levels {unknown}; allowed: {sorted(SUITE)}")


@cache
def _episode_fn(net: Any, horizon: int, record: bool, env_name: str = "maze"):
    """A jitted function playing a batch of levels for one episode each."""
    if env_name == "lava":
        from openended.envs import lava

        env, params = lava.Lava(), lava.LavaParams(max_steps=horizon)
    else:
        env, params = mz.Maze(), mz.MazeParams(max_steps=horizon)

    def play(net_params: Any, levels: mz.MazeLevel, key: jax.Array):
        n = levels.agent_pos.shape[0]
        obs, state = jax.vmap(env.reset_to_level, (0, 0, None))(
            jax.random.split(key, n), levels, params
        )
        hidden = net.initial_hidden(n)

        def step(carry, k):
            obs, state, hidden, start, finished, ret, length, solved = carry
            hidden, logits, _ = net.apply(
                net_params, hidden, jax.tree.map(lambda a: a[None], obs), start[None]
            )
            action = jax.random.categorical(k, logits[0])
            obs2, state2, reward, done, info = jax.vmap(env.step, (0, 0, 0, None))(
                jax.random.split(k, n), state, action, params
            )
            live = ~finished
            ret = ret + jnp.where(live, reward, 0.0)
            length = length + live.astype(jnp.int32)
            solved = solved | (live & info["solved"])
            finished = finished | done
            out = state if record else None
            carry = (obs2, state2, hidden, jnp.zeros(n, bool), finished, ret, length, solved)
            return carry, out

        z = jnp.zeros(n)
        init = (
            obs,
            state,
            hidden,
            jnp.ones(n, bool),
            jnp.zeros(n, bool),
            z,
            jnp.zeros(n, jnp.int32),
            jnp.zeros(n, bool),
        )
        carry, states = jax.lax.scan(step, init, jax.random.split(key, horizon))
        _, _, _, _, _, ret, length, solved = carry
        return {"return": ret, "length": length, "solved": solved}, states

    return jax.jit(play)


def evaluate_suite(
    net: Any,
    net_params: Any,
    key: jax.Array,
    names: list[str] | tuple[str, ...] | None = None,
    episodes: int = 10,
) -> dict[str, dict[str, float]]:
    """Per-level solved rate, mean return and length, and the levels' mean optimal return."""
    names = list(names) if names else list(DEFAULT_SUITE)
    _check_names(names)
    if episodes < 1:
        raise ValueError(f"episodes={episodes} is invalid: need at least 1")
    out: dict[str, dict[str, float]] = {}
    for name in names:
        entry = get_suite_entry(name)
        k_lvl, k_play, key = jax.random.split(key, 3)
        levels = jax.vmap(entry.sample)(jax.random.split(k_lvl, episodes))
        res, _ = _episode_fn(net, entry.max_steps, False)(net_params, levels, k_play)
        res = jax.device_get(res)
        opt = jax.device_get(
            jax.vmap(partial(mz.optimal_return, max_steps=entry.max_steps))(levels)
        )
        out[name] = {
            "solved_rate": float(np.mean(res["solved"])),
            "return_mean": float(np.mean(res["return"])),
            "length_mean": float(np.mean(res["length"])),
            "optimal_return": float(np.mean(opt)),
            "episodes": episodes,
            "horizon": entry.max_steps,
        }
    return out


def evaluate_lava_suite(
    net: Any,
    net_params: Any,
    key: jax.Array,
    names: list[str] | tuple[str, ...] | None = None,
    episodes: int = 10,
) -> dict[str, dict[str, float]]:
    """:func:`evaluate_suite` for lava grids, on :data:`openended.envs.lava.LAVA_SUITE`."""
    from openended.envs import lava

    names = list(names) if names else list(lava.LAVA_SUITE)
    for name in names:
        lava.get_lava_suite_entry(name)
    if episodes < 1:
        raise ValueError(f"episodes={episodes} is invalid: need at least 1")
    out: dict[str, dict[str, float]] = {}
    for name in names:
        entry = lava.LAVA_SUITE[name]
        k_lvl, k_play, key = jax.random.split(key, 3)
        levels = jax.vmap(entry.sample)(jax.random.split(k_lvl, episodes))
        res, _ = _episode_fn(net, entry.max_steps, False, "lava")(net_params, levels, k_play)
        res = jax.device_get(res)
        opt = jax.vmap(partial(lava.optimal_return, max_steps=entry.max_steps))(levels)
        out[name] = {
            "solved_rate": float(np.mean(res["solved"])),
            "return_mean": float(np.mean(res["return"])),
            "length_mean": float(np.mean(res["length"])),
            "optimal_return": float(np.mean(jax.device_get(opt))),
            "episodes": episodes,
            "horizon": entry.max_steps,
        }
    return out


def record_episode(
    net: Any,
    net_params: Any,
    level: Any,
    horizon: int,
    key: jax.Array,
    env_name: str = "maze",
) -> tuple[Any, dict[str, Any]]:
    """One episode on one level; returns the states up to and including the last one."""
    levels = jax.tree.map(lambda x: jnp.asarray(x)[None], level)
    res, states = _episode_fn(net, horizon, True, env_name)(net_params, levels, key)
    length = int(res["length"][0])
    # states[t] is the state after step t; prepend the start so the GIF shows it.
    if env_name == "lava":
        from openended.envs import lava

        env, params = lava.Lava(), lava.LavaParams(max_steps=horizon)
    else:
        env, params = mz.Maze(), mz.MazeParams(horizon)
    _, start = env.reset_to_level(key, jax.tree.map(lambda x: x[0], levels), params)
    states = jax.tree.map(lambda s: s[:length, 0], states)
    states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), start, states)
    return states, {k: np.asarray(v[0]).item() for k, v in res.items()}


def suite_solved_rates(
    net: Any,
    net_params: Any,
    key: jax.Array,
    names: list[str] | tuple[str, ...] | None,
    episodes: int,
    env_name: str = "maze",
) -> dict[str, float]:
    """Solved rate per suite level, cheaply: the levels sharing a horizon and a grid size play
    as one batch in one jitted call (the learning curves' evaluation, run every few updates)."""
    if env_name == "lava":
        from openended.envs import lava

        names = list(names) if names else list(lava.LAVA_SUITE)
        entries = {n: lava.get_lava_suite_entry(n) for n in names}
    else:
        names = list(names) if names else list(DEFAULT_SUITE)
        _check_names(names)
        entries = {n: get_suite_entry(n) for n in names}
    groups: dict[tuple, list[str]] = {}
    for n in names:
        shape = jax.eval_shape(entries[n].sample, key).wall_map.shape
        groups.setdefault((entries[n].max_steps, shape), []).append(n)
    out: dict[str, float] = {}
    for (horizon, _), group in groups.items():
        k_play = jax.random.fold_in(key, names.index(group[0]) + 10_007)
        levels = [
            jax.vmap(entries[n].sample)(
                jax.random.split(jax.random.fold_in(key, names.index(n) + 1), episodes)
            )
            for n in group
        ]
        batch = jax.tree.map(lambda *xs: jnp.concatenate(xs), *levels)
        res, _ = _episode_fn(net, horizon, False, env_name)(net_params, batch, k_play)
        solved = np.asarray(jax.device_get(res["solved"])).reshape(len(group), episodes)
        out.update({n: float(s.mean()) for n, s in zip(group, solved)})
    return {n: out[n] for n in names}
