"""Held-out suites and their zero-shot evaluation, generic over any domain.

A :class:`HeldOutSuite` is a domain's zero-shot suite: its levels by name (each a fixed level or
a procedural family, with the horizon it is played at) and how to play them. Each suite level is
played for ``episodes`` episodes (procedural levels get a fresh layout per episode) up to its
horizon, with actions sampled from the policy. Solved rate is the primary metric: returns depend
on the horizon, so they are not comparable across peers that use other horizons (250 vs 450
steps).

This module knows no domain (the protocol in :mod:`openended.ued.domain` evaluates through it,
and :mod:`openended.ued.zeroshot` names the maze and lava suites), so nothing imports back.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cache
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np


class HeldOutLevel(Protocol):
    """One held-out level (or procedural family): ``sample(key)`` draws it, ``max_steps`` is the
    episode horizon it is evaluated at."""

    max_steps: int

    def sample(self, key: jax.Array) -> Any: ...


@dataclass(frozen=True)
class HeldOutEntry:
    """A held-out level as :class:`HeldOutLevel`: ``sample(key)`` and its horizon."""

    sample: Callable[[jax.Array], Any]
    max_steps: int

    @classmethod
    def fixed(cls, level: Any, max_steps: int) -> HeldOutEntry:
        """One fixed level (every draw is ``level``)."""
        # device_put, not jnp.asarray: JAX stages each numpy leaf through a compiled identity
        # program (one per leaf shape); a transfer gives the same arrays
        level = jax.device_put(level)
        return cls(lambda key: level, max_steps)


@dataclass(frozen=True)
class HeldOutSuite:
    """A domain's zero-shot suite: its levels by name and how to play them.

    ``params_for(horizon)`` gives the environment parameters of an episode of that horizon;
    ``optimal_return(levels, max_steps)`` (optional) the exact optimal return of a batch of
    levels, reported beside the agent's return; ``default`` the names evaluated when none are
    given (default: all); ``aliases`` other accepted names.
    """

    env: Any
    params_for: Callable[[int], Any]
    levels: Mapping[str, HeldOutLevel]
    default: tuple[str, ...] = ()
    aliases: Mapping[str, str] = field(default_factory=dict)
    optimal_return: Callable[[Any, int], jax.Array] | None = None

    @property
    def default_names(self) -> list[str]:
        return list(self.default or self.levels)

    def check(self, names: Any) -> list[str]:
        """``names`` (None: the default) as a list, or a ValueError naming the unknown ones."""
        names = list(names) if names else self.default_names
        unknown = [n for n in names if n not in self.levels and n not in self.aliases]
        if unknown:
            raise ValueError(f"unknown suite levels {unknown}; allowed: {sorted(self.levels)}")
        return names

    def entry(self, name: str) -> HeldOutLevel:
        return self.levels[self.aliases.get(name, name)]


def check_episodes(episodes: int) -> None:
    if episodes < 1:
        raise ValueError(f"episodes={episodes} is invalid: need at least 1")


@cache
def episode_fn(net: Any, env: Any, params: Any, horizon: int, record: bool):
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
    check_episodes(episodes)
    out: dict[str, dict[str, float]] = {}
    for name in names:
        entry = suite.entry(name)
        k_lvl, k_play, key = jax.random.split(key, 3)
        levels = jax.vmap(entry.sample)(jax.random.split(k_lvl, episodes))
        params = suite.params_for(entry.max_steps)
        play = episode_fn(net, suite.env, params, entry.max_steps, False)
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
        play = episode_fn(net, suite.env, suite.params_for(horizon), horizon, False)
        res, _ = play(net_params, batch, k_play)
        solved = np.asarray(jax.device_get(res["solved"])).reshape(len(group), episodes)
        out.update({n: float(s.mean()) for n, s in zip(group, solved)})
    return {n: out[n] for n in names}
