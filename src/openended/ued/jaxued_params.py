"""JaxUED's maze agent as parameters of our :class:`~openended.rl.networks.ActorCritic`.

JaxUED's examples (``examples/maze_dr.py``, ``maze_plr.py``) train one network: a 3x3 VALID
convolution with 16 channels over the 5x5 egocentric view, a 5-unit embedding of the direction,
an LSTM of 256 (flax's ``OptimizedLSTMCell`` under its ``ResetRNN``), and policy and value heads
of 32 units. That is our ``ActorCritic(encoder="maze", hidden_size=256, head_size=32)`` with
``num_actions=7`` (MiniGrid's actions, four of them no-ops in a maze: ``maze_actions=7``), up to
three differences of representation, each mapped exactly here:

- **Observation codes.** JaxUED's view holds MiniGrid's ``(object, colour, state) / 10`` per
  cell: wall ``(2, 5, 0)``, goal ``(8, 1, 0)``, empty ``(1, 0, 0)``; ours one-hot
  ``(wall, goal, free)``. A maze cell is one of the three, so its code is ``onehot @ CODES``
  and the first layer's kernel over our channels is ``CODES @ kernel``: the same
  pre-activations for every view.
- **View layout.** JaxUED's image is the transpose of ours (its ``[i, j]`` is our ``[j, i]``;
  checked cell by cell against its environment), so the kernel's two spatial axes swap and
  the flattened 3x3x16 conv output, the LSTM's first 144 inputs, is reordered to match.
- **LSTM layout.** Flax keeps eight dense layers (``ii, if, ig, io`` on the input without bias,
  ``hi, hf, hg, ho`` on the state with bias); ours one input layer of 4H with the bias and one
  recurrent layer of 4H, gates in the same order (input, forget, cell, output).

:func:`params_from_jaxued` builds our parameter tree from JaxUED's (a nested dict, as flax or
orbax restore it, or flat ``"params/Conv_0/kernel"`` keys), checking every shape against the
architecture above, for our ``hoisted`` (the default) or ``hoisted-vjp`` LSTM cell.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

# MiniGrid's (object, colour, state) codes / 10 (JaxUED's normalize_obs) for our channels.
JAXUED_CODES = np.array(
    [[0.2, 0.5, 0.0], [0.8, 0.1, 0.0], [0.1, 0.0, 0.0]], np.float32
)  # rows: wall, goal, free (our CH_WALL, CH_GOAL, CH_FREE)
HIDDEN = 256
HEAD = 32
NUM_ACTIONS = 7
CONV = (3, 3, 3, 16)  # kernel [kh, kw, C_in, C_out]
CONV_OUT = (3, 3, 16)  # VALID over 5x5
EMBED = 5
GATES = ("i", "f", "g", "o")
CELLS = ("hoisted", "hoisted-vjp")


def _unflatten(tree: Mapping[str, Any]) -> dict[str, Any]:
    """``{"params/Conv_0/kernel": x}`` -> nested dicts; nested input is returned as is."""
    if not any("/" in k for k in tree):
        return dict(tree)
    out: dict[str, Any] = {}
    for key, value in tree.items():
        node = out
        *parents, leaf = key.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _get(tree: Mapping[str, Any], path: str, shape: tuple[int, ...]) -> np.ndarray:
    node: Any = tree
    for part in path.split("/"):
        if not isinstance(node, Mapping) or part not in node:
            raise ValueError(f"JaxUED parameters have no {path!r}: not JaxUED's maze ActorCritic")
        node = node[part]
    arr = np.asarray(node, np.float32)
    if arr.shape != shape:
        raise ValueError(
            f"JaxUED parameter {path!r} has shape {arr.shape}: allowed {shape} (JaxUED's maze "
            f"ActorCritic: LSTM {HIDDEN}, heads {HEAD}, {NUM_ACTIONS} actions)"
        )
    return arr


def params_from_jaxued(jaxued: Mapping[str, Any], cell: str = "hoisted") -> dict[str, Any]:
    """Our ``ActorCritic(num_actions=7, encoder="maze", hidden_size=256, cell=cell)``
    parameters computing the same logits and values as JaxUED's maze network on the same
    observations (ours one-hot, its MiniGrid codes)."""
    if cell not in CELLS:
        raise ValueError(f"cell={cell!r} is invalid: allowed {' | '.join(CELLS)}")
    tree = _unflatten(jaxued)
    if "params" not in tree:
        raise ValueError("JaxUED parameters have no top-level 'params' collection")
    p = tree["params"]
    n_in = int(np.prod(CONV_OUT)) + EMBED

    kernel = _get(p, "Conv_0/kernel", CONV)
    # codes: [our channel, its channel]; then swap the spatial axes (its view is our transpose)
    conv_k = np.einsum("cj,abjo->baco", JAXUED_CODES, kernel)
    conv_b = _get(p, "Conv_0/bias", (CONV[-1],))

    # Its conv output [y, x, o] is ours at [x, y, o]: row r of our LSTM input kernel is its row
    # perm[r]; the direction embedding's 5 inputs follow in both.
    h, w, c = CONV_OUT
    perm = np.arange(h * w * c).reshape(h, w, c).transpose(1, 0, 2).reshape(-1)
    perm = np.concatenate([perm, np.arange(h * w * c, n_in)])
    cellp = "OptimizedLSTMCell_0"
    w_in = np.concatenate([_get(p, f"{cellp}/i{g}/kernel", (n_in, HIDDEN)) for g in GATES], 1)
    w_h = np.concatenate([_get(p, f"{cellp}/h{g}/kernel", (HIDDEN, HIDDEN)) for g in GATES], 1)
    b = np.concatenate([_get(p, f"{cellp}/h{g}/bias", (HIDDEN,)) for g in GATES])

    def dense(name: str, rows: int, n_out: int) -> dict[str, np.ndarray]:
        return {
            "kernel": _get(p, f"{name}/kernel", (rows, n_out)),
            "bias": _get(p, f"{name}/bias", (n_out,)),
        }

    lstm: dict[str, Any] = {"input": {"kernel": w_in[perm], "bias": b}}
    if cell == "hoisted":
        lstm["HoistedLSTMCell_0"] = {"recurrent": {"kernel": w_h}}
    else:
        lstm["recurrent_kernel"] = w_h
    return {
        "params": {
            "MazeEncoder_0": {
                "Conv_0": {"kernel": conv_k, "bias": conv_b},
                "Dense_0": dense("scalar_embed", 4, EMBED),
            },
            "ResetLSTM_0": lstm,
            "Dense_0": dense("actor0", HIDDEN, HEAD),
            "Dense_1": dense("actor1", HEAD, NUM_ACTIONS),
            "Dense_2": dense("critic0", HIDDEN, HEAD),
            "Dense_3": dense("critic1", HEAD, 1),
        }
    }


# -- agreement with JaxUED's own outputs ---------------------------------------------------------
#
# ``benchmarks/peers/jaxued_reference.py`` (run in JaxUED's venv) records, for one set of its
# parameters, its network's logits and values along trajectories of its own environment, and its
# ``evaluate_rnn`` solved rates. These functions check ours against such a record.

Z_AGREE = 3.0
"""Solved rates agree when their difference is within this many standard errors of the
difference of two independent binomial estimates."""


def replay_trajectories(net: Any, params: Any, ref: Mapping[str, Any]) -> dict[str, float]:
    """Play ``ref``'s recorded actions in our maze from the same levels and compare our
    network's log-probabilities and values with JaxUED's, step by step (``ref``: the output
    of ``jaxued_reference.reference``)."""
    import jax
    import jax.numpy as jnp

    from openended.ued.domains import MAZE_SUITE

    names, traj = ref["levels"], ref["trajectories"]
    actions = jnp.asarray(traj["actions"], jnp.int32)  # [T, L]
    if actions.shape[1] != len(names):
        raise ValueError(f"reference has {actions.shape[1]} levels' actions for {len(names)} names")
    key = jax.random.PRNGKey(0)
    levels = jax.tree.map(
        lambda *x: jnp.stack(x), *[MAZE_SUITE.entry(n).sample(key) for n in names]
    )
    env, env_params = MAZE_SUITE.env, MAZE_SUITE.params_for(int(ref["horizon"]))
    obs, state = jax.vmap(env.reset_to_level, (0, 0, None))(
        jax.random.split(key, len(names)), levels, env_params
    )

    def step(carry, action):
        obs, state, hidden, start = carry
        hidden, logits, value = net.apply(
            params, hidden, jax.tree.map(lambda a: a[None], obs), start[None]
        )
        obs, state, _, done, _ = jax.vmap(env.step, (0, 0, 0, None))(
            jax.random.split(key, len(names)), state, action, env_params
        )
        return (obs, state, hidden, done), (logits[0], value[0], done)

    init = (obs, state, net.initial_hidden(len(names)), jnp.ones(len(names), bool))
    _, (logits, values, dones) = jax.lax.scan(step, init, actions)
    theirs = jnp.asarray(traj["logits"], jnp.float32)
    logp = jax.nn.log_softmax(logits, -1)
    dlogp = jnp.abs(logp - jax.nn.log_softmax(theirs, -1))
    dvalue = jnp.abs(values - jnp.asarray(traj["values"], jnp.float32))
    same_dones = bool(jnp.all(dones == jnp.asarray(traj["dones"], bool)))
    return {
        "steps": int(actions.shape[0]),
        "levels": len(names),
        "max_abs_logprob_diff": float(jnp.max(dlogp)),
        "max_abs_value_diff": float(jnp.max(dvalue)),
        "same_dones": same_dones,
    }


def solved_rate_agreement(
    ours: Mapping[str, float], theirs: Mapping[str, float], episodes: int, z: float = Z_AGREE
) -> dict[str, Any]:
    """Per level and on the mean over levels: the difference of two evaluators' solved rates,
    each from ``episodes`` independent episodes, against ``z`` standard errors of it (from the
    pooled rate; at a pooled rate of 0 or 1 one episode's worth, 1/episodes, is allowed)."""
    if sorted(ours) != sorted(theirs):
        raise ValueError(f"levels differ: {sorted(ours)} vs {sorted(theirs)}")
    rows, var_sum = {}, 0.0
    for name in theirs:
        a, b = float(ours[name]), float(theirs[name])
        p = (a + b) / 2
        se = float(np.sqrt(2 * p * (1 - p) / episodes))
        var_sum += se**2
        rows[name] = {
            "ours": a,
            "jaxued": b,
            "diff": a - b,
            "tolerance": max(z * se, 1.0 / episodes),
            "agree": abs(a - b) <= max(z * se, 1.0 / episodes),
        }
    n = len(rows)
    mean_diff = float(np.mean([r["diff"] for r in rows.values()]))
    mean_tol = max(z * float(np.sqrt(var_sum)) / n, 1.0 / (episodes * n))
    return {
        "episodes": episodes,
        "z": z,
        "levels": rows,
        "mean_ours": float(np.mean([r["ours"] for r in rows.values()])),
        "mean_jaxued": float(np.mean([r["jaxued"] for r in rows.values()])),
        "mean_diff": mean_diff,
        "mean_tolerance": mean_tol,
        "agree": abs(mean_diff) <= mean_tol and all(r["agree"] for r in rows.values()),
    }
