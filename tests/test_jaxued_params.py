"""JaxUED's maze agent in our network and evaluator (ued/jaxued_params.py), against JaxUED's own
outputs recorded in its venv.

The fixture ``tests/data/jaxued_maze_dr_u500_s0.{npz,json}`` is JaxUED's DR agent after 500
PPO updates (its examples/maze_dr.py, seed 0, from benchmarks/bench_jaxued_equivalence.py),
its parameters rounded to float16, and what JaxUED computed from exactly those parameters
(benchmarks/peers/jaxued_reference.py --fixture): its network's logits and values along
trajectories of its own maze, and its evaluate_rnn solved rates on the eight named mazes over
50 episodes each. Made with

    .venv-jaxued/bin/python benchmarks/peers/jaxued_reference.py JAXUED_REPO/examples \
        runs/jaxued_equivalence/jaxued/dr-s0/params/u00500.npz \
        tests/data/jaxued_maze_dr_u500_s0.json --episodes 50 \
        --fixture tests/data/jaxued_maze_dr_u500_s0.npz
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.envs import maze as mz
from openended.rl.networks import ActorCritic
from openended.ued.config import TrainConfig
from openended.ued.domain import make_domain
from openended.ued.jaxued_params import (
    params_from_jaxued,
    replay_trajectories,
    solved_rate_agreement,
)

FIXTURE = Path(__file__).parent / "data" / "jaxued_maze_dr_u500_s0"


@pytest.fixture(scope="module")
def agent():
    ref = json.loads(FIXTURE.with_suffix(".json").read_text())
    cfg = TrainConfig.from_preset("jaxued", algo="dr", eval_suite=tuple(ref["levels"]))
    domain = make_domain(cfg)
    net = ActorCritic(num_actions=domain.num_actions, encoder="maze", cell=cfg.lstm_cell)
    flat = dict(np.load(FIXTURE.with_suffix(".npz")))
    params = jax.tree.map(jnp.asarray, params_from_jaxued(flat, cfg.lstm_cell))
    return ref, domain, net, params, flat


def _obs(domain):
    """One observation of the domain's maze (shapes and dtypes for an init)."""
    level = jax.tree.map(lambda a: a[0], domain.empty_levels(1))
    return domain.env.reset_to_level(jax.random.PRNGKey(0), level, domain.env_params)[0]


def test_mapped_parameters_compute_jaxueds_network_on_its_trajectories(agent):
    ref, domain, net, params, _ = agent
    obs = jax.tree.map(lambda a: a[None, None], _obs(domain))
    template = jax.eval_shape(
        net.init, jax.random.PRNGKey(0), net.initial_hidden(1), obs, jnp.ones((1, 1), bool)
    )
    assert jax.tree.structure(template) == jax.tree.structure(params)
    assert jax.tree.map(lambda t: t.shape, template) == jax.tree.map(jnp.shape, params)
    got = replay_trajectories(net, params, ref)
    # Our maze from the same levels under its actions ends the same episodes, and the same
    # parameters give its log-probabilities and values (float32, other op order).
    assert got["same_dones"] and got["steps"] * got["levels"] == 48 * 8
    assert got["max_abs_logprob_diff"] < 1e-4
    assert got["max_abs_value_diff"] < 1e-4


def test_our_evaluator_agrees_with_its_evaluate_rnn(agent):
    ref, domain, net, params, _ = agent
    n = ref["episodes"]
    rates = domain.curve(net, params, jax.random.PRNGKey(1), ref["levels"], n)
    agree = solved_rate_agreement(rates, ref["solved_rate"], n)
    assert agree["agree"], agree
    # a trained agent (it solves SixteenRooms in 40-45% of episodes), so the agreement is not
    # one of zeros
    assert max(ref["solved_rate"].values()) > 0.3


def test_bad_parameters_are_named_and_the_other_cell_fits(agent):
    _, domain, _, _, flat = agent
    vjp = ActorCritic(num_actions=domain.num_actions, encoder="maze", cell="hoisted-vjp")
    obs = jax.tree.map(lambda a: jnp.zeros((1, 1, *a.shape), a.dtype), _obs(domain))
    template = jax.eval_shape(
        vjp.init, jax.random.PRNGKey(0), vjp.initial_hidden(1), obs, jnp.ones((1, 1), bool)
    )
    mapped = params_from_jaxued(flat, "hoisted-vjp")
    assert jax.tree.map(lambda t: t.shape, template) == jax.tree.map(np.shape, mapped)
    bad = {**flat, "params/actor1/kernel": np.zeros((32, 3), np.float32)}
    with pytest.raises(ValueError, match=r"'actor1/kernel' has shape \(32, 3\): allowed \(32, 7\)"):
        params_from_jaxued(bad)
    missing = {k: v for k, v in flat.items() if "/hf/" not in k}
    with pytest.raises(ValueError, match="no 'OptimizedLSTMCell_0/hf/kernel'"):
        params_from_jaxued(missing)
    with pytest.raises(ValueError, match="cell='fused' is invalid: allowed hoisted"):
        params_from_jaxued(flat, "fused")


def test_minigrids_other_four_actions_take_a_step_and_do_nothing():
    level = mz.parse_level(".....\n.>...\n.....\n...G.\n.....")
    env, params = mz.Maze(), mz.MazeParams(max_steps=250)
    _, state = env.reset_to_level(jax.random.PRNGKey(0), level, params)
    for action in range(3, 7):
        _, after, reward, done, info = env.step(jax.random.PRNGKey(0), state, action, params)
        assert np.array_equal(after.agent_pos, state.agent_pos)
        assert int(after.agent_dir) == int(state.agent_dir) and int(after.time) == 1
        assert float(reward) == 0.0 and not bool(done) and not bool(info["solved"])
    _, moved, *_ = env.step(jax.random.PRNGKey(0), state, mz.ACTION_FORWARD, params)
    assert not np.array_equal(moved.agent_pos, state.agent_pos)
    assert make_domain(TrainConfig.from_preset("jaxued", algo="accel")).num_actions == 7
    # the thesis' and minimax's mazes have MiniGrid's 7 too (dcd's and minimax's code); 3 stays
    # the plain default, the action set of runs made before the field existed
    assert make_domain(TrainConfig.from_preset("thesis", algo="accel")).num_actions == 7
    assert make_domain(TrainConfig.from_preset("minimax", algo="dr")).num_actions == 7
    assert make_domain(TrainConfig(algo="accel")).num_actions == 3
    with pytest.raises(ValueError, match="maze_actions=5 is invalid: allowed 3 | 7"):
        TrainConfig(maze_actions=5).validate()
    with pytest.raises(ValueError, match="maze_actions=7 is invalid: allowed 3 on env 'lava'"):
        TrainConfig(env="lava", maze_actions=7).validate()
