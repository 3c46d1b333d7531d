"""Zero-shot evaluation of a policy on a domain's held-out suite.

Each suite level is played for ``episodes`` episodes (procedural levels get a fresh layout per
episode) up to that level's stated horizon, with actions sampled from the policy. Solved rate is
the primary metric: returns depend on the horizon, so they are not comparable across peers that
use other horizons (250 vs 450 steps). The functions here work on any
:class:`~openended.ued.domain.HeldOutSuite`; ``evaluate_suite`` / ``evaluate_lava_suite`` are the
maze and lava suites' names for them.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.ued.domain import HeldOutSuite


def _suite(env_name: str | HeldOutSuite) -> HeldOutSuite:
    if isinstance(env_name, HeldOutSuite):
        return env_name
    from openended.ued.domains import LAVA_SUITE, MAZE_SUITE

    suites = {"maze": MAZE_SUITE, "lava": LAVA_SUITE}
    if env_name not in suites:
        raise ValueError(f"env_name={env_name!r} is invalid: allowed {' | '.join(suites)}")
    return suites[env_name]


def _check_episodes(episodes: int) -> None:
    if episodes < 1:
        raise ValueError(f"episodes={episodes} is invalid: need at least 1")


@cache
def _episode_fn(net: Any, env: Any, params: Any, horizon: int, record: bool):
    """A jitted function playing a batch of levels for one episode each (cached per network,
    environment, parameters and horizon, so every trainer of a domain shares it)."""

    def play(net_params: Any, levels: Any, key: jax.Array):
        n = jax.tree.leaves(levels)[0].shape[0]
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


def evaluate_heldout(
    suite: HeldOutSuite,
    net: Any,
    net_params: Any,
    key: jax.Array,
    names: list[str] | tuple[str, ...] | None = None,
    episodes: int = 10,
) -> dict[str, dict[str, float]]:
    """Per-level solved rate, mean return and length, and (where the suite knows it) the
    levels' mean optimal return."""
    names = suite.check(names)
    _check_episodes(episodes)
    out: dict[str, dict[str, float]] = {}
    for name in names:
        entry = suite.entry(name)
        k_lvl, k_play, key = jax.random.split(key, 3)
        levels = jax.vmap(entry.sample)(jax.random.split(k_lvl, episodes))
        params = suite.params_for(entry.max_steps)
        play = _episode_fn(net, suite.env, params, entry.max_steps, False)
        res = jax.device_get(play(net_params, levels, k_play)[0])
        out[name] = {
            "solved_rate": float(np.mean(res["solved"])),
            "return_mean": float(np.mean(res["return"])),
            "length_mean": float(np.mean(res["length"])),
        }
        if suite.optimal_return is not None:
            opt = jax.vmap(lambda lv, t=entry.max_steps: suite.optimal_return(lv, t))(levels)
            out[name]["optimal_return"] = float(np.mean(jax.device_get(opt)))
        out[name].update({"episodes": episodes, "horizon": entry.max_steps})
    return out


def evaluate_suite(
    net: Any, net_params: Any, key: jax.Array, names: Any = None, episodes: int = 10
) -> dict[str, dict[str, float]]:
    """:func:`evaluate_heldout` on the maze suite (default: ``DEFAULT_SUITE``)."""
    return evaluate_heldout(_suite("maze"), net, net_params, key, names, episodes)


def evaluate_lava_suite(
    net: Any, net_params: Any, key: jax.Array, names: Any = None, episodes: int = 10
) -> dict[str, dict[str, float]]:
    """:func:`evaluate_heldout` on :data:`openended.envs.lava.LAVA_SUITE`."""
    return evaluate_heldout(_suite("lava"), net, net_params, key, names, episodes)


def record_episode(
    net: Any,
    net_params: Any,
    level: Any,
    horizon: int,
    key: jax.Array,
    env_name: str | HeldOutSuite = "maze",
) -> tuple[Any, dict[str, Any]]:
    """One episode on one level; returns the states up to and including the last one."""
    suite = _suite(env_name)
    env, params = suite.env, suite.params_for(horizon)
    levels = jax.tree.map(lambda x: jnp.asarray(x)[None], level)
    res, states = _episode_fn(net, env, params, horizon, True)(net_params, levels, key)
    length = int(res["length"][0])
    # states[t] is the state after step t; prepend the start so the GIF shows it.
    _, start = env.reset_to_level(key, jax.tree.map(lambda x: x[0], levels), params)
    states = jax.tree.map(lambda s: s[:length, 0], states)
    states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), start, states)
    return states, {k: np.asarray(v[0]).item() for k, v in res.items()}


def heldout_solved_rates(
    suite: HeldOutSuite,
    net: Any,
    net_params: Any,
    key: jax.Array,
    names: list[str] | tuple[str, ...] | None,
    episodes: int,
) -> dict[str, float]:
    """Solved rate per suite level, cheaply: the levels sharing a horizon and level shapes
    play as one batch in one jitted call (the learning curves' evaluation, run every few
    updates)."""
    names = suite.check(names)
    entries = {n: suite.entry(n) for n in names}
    groups: dict[tuple, list[str]] = {}
    for n in names:
        shapes = tuple(s.shape for s in jax.tree.leaves(jax.eval_shape(entries[n].sample, key)))
        groups.setdefault((entries[n].max_steps, shapes), []).append(n)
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
        play = _episode_fn(net, suite.env, suite.params_for(horizon), horizon, False)
        res, _ = play(net_params, batch, k_play)
        solved = np.asarray(jax.device_get(res["solved"])).reshape(len(group), episodes)
        out.update({n: float(s.mean()) for n, s in zip(group, solved)})
    return {n: out[n] for n in names}


def suite_solved_rates(
    net: Any,
    net_params: Any,
    key: jax.Array,
    names: list[str] | tuple[str, ...] | None,
    episodes: int,
    env_name: str | HeldOutSuite = "maze",
) -> dict[str, float]:
    """:func:`heldout_solved_rates` on the maze (or ``env_name``'s) suite."""
    return heldout_solved_rates(_suite(env_name), net, net_params, key, names, episodes)
