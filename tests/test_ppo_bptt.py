"""Truncated BPTT in the PPO update: at the rollout's own parameters the chunked sequences give
the exact loss (the stored recurrent states are the true ones), and one chunk per sequence is
the exact update, bit for bit."""

import dataclasses
from functools import partial

import jax
import numpy as np
import pytest

from openended.rl import ppo
from openended.rl.ppo import PPOConfig, chunk_sequences, rollout_on_levels
from openended.ued.config import TrainConfig, UEDConfig
from openended.ued.train import UEDTrainer

# jitted: run eagerly, the LSTM's scans would be traced op by op on every call
ppo_loss = jax.jit(ppo.ppo_loss, static_argnums=(1, 6))
ppo_update = jax.jit(ppo.ppo_update, static_argnums=(6,))

CFG = TrainConfig(
    algo="dr",
    num_envs=4,
    num_steps=8,
    maze_size=5,
    max_episode_steps=5,  # episodes end inside the rollout: chunks cross resets
    network="lstm",
    hidden_size=8,
    curve_every=0,
    ued=UEDConfig(max_walls=3),
    ppo=PPOConfig(bptt_chunk=8, epochs=2, minibatches=2),
)


@pytest.fixture(scope="module")
def batch():
    tr = UEDTrainer(CFG)
    state = tr.init(jax.random.PRNGKey(0))
    levels = tr.generate(jax.random.PRNGKey(1))
    out = rollout_on_levels(
        jax.random.PRNGKey(2),
        state.train_state.params,
        tr.net,
        tr.env,
        tr.env_params,
        levels,
        CFG.num_steps,
        CFG.ppo,
    )
    return tr, state, out


@pytest.mark.parametrize("length", [1, 2, 4])
def test_chunked_loss_at_the_rollout_parameters_is_the_exact_loss(batch, length):
    tr, state, (hidden0, traj, adv, targets) = batch
    assert bool(traj.done.any())  # resets happen inside chunks
    params, apply = state.train_state.params, state.train_state.apply_fn
    exact, m_exact = ppo_loss(
        params, apply, hidden0, traj.replace(hidden=None), adv, targets, CFG.ppo
    )
    h, t, a, g = jax.jit(partial(chunk_sequences, length))(traj, adv, targets)
    assert t.start.shape == (length, CFG.num_envs * CFG.num_steps // length)
    chunked, m_chunked = ppo_loss(params, apply, h, t, a, g, CFG.ppo)
    np.testing.assert_allclose(chunked, exact, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(m_chunked["loss/value"], m_exact["loss/value"], rtol=1e-5)


def test_one_chunk_per_sequence_is_the_exact_update(batch):
    tr, state, (hidden0, traj, adv, targets) = batch
    key = jax.random.PRNGKey(3)
    exact_cfg = dataclasses.replace(CFG.ppo, bptt_chunk=0)
    s_exact, _ = ppo_update(
        key, state.train_state, hidden0, traj.replace(hidden=None), adv, targets, exact_cfg
    )
    s_chunk, _ = ppo_update(key, state.train_state, hidden0, traj, adv, targets, CFG.ppo)
    for x, y in zip(jax.tree.leaves(s_exact.params), jax.tree.leaves(s_chunk.params)):
        np.testing.assert_array_equal(x, y)
    # ... while shorter chunks change the gradient (the truncation is real)
    s_short, _ = ppo_update(
        key,
        state.train_state,
        hidden0,
        traj,
        adv,
        targets,
        dataclasses.replace(CFG.ppo, bptt_chunk=2),
    )
    diffs = [
        float(abs(x - y).max())
        for x, y in zip(jax.tree.leaves(s_exact.params), jax.tree.leaves(s_short.params))
    ]
    assert max(diffs) > 1e-7


def test_bptt_chunk_must_divide_the_rollout():
    bad = dataclasses.replace(CFG, ppo=dataclasses.replace(CFG.ppo, bptt_chunk=3))
    with pytest.raises(
        ValueError, match="ppo.bptt_chunk=3 is invalid: allowed 0 or a divisor of num_steps=8"
    ):
        bad.validate()
