"""Seeds in one program: a seed trained inside a group trains as that seed alone.

ACCEL (all three kinds of step: new levels, replays, edits) at a tiny size, 20 PPO updates: the
group's seeds 3 and 7 against seed 7 alone, stepped by ``switched_step`` (one ``lax.switch`` over
whole steps). The group's default step on a CPU (every seed's own ``train_step``, its levels
picked, one rollout and one update, written out in the one program) gives the single run's
numbers bit for bit. The vmapped merged step (the default on an accelerator,
:meth:`UEDTrainer.merged_step` under ``vmap``) takes the same kinds of step and keeps the same
levels; its losses of every step and its parameters after 20 updates agree to :data:`RTOL` /
:data:`ATOL`, the tolerance measured on this machine (XLA computes the seeds' batched matmuls
and reductions in another order than one seed's).
"""

from __future__ import annotations

import copy
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.ued.config import TrainConfig
from openended.ued.seed_group import SeedGroupTrainer, unstack
from openended.ued.train import EDIT, NEW, REPLAY, UEDTrainer, chunk_to_updates

CFG = TrainConfig.from_preset(
    "thesis",
    algo="accel",
    maze_actions=3,  # the student these tolerances were measured with
    num_envs=8,
    num_steps=8,
    maze_size=5,
    max_episode_steps=16,
    hidden_size=16,
    network="mlp",  # the default step has no vmap, so nothing of the LSTM's to batch
    ued__max_walls=4,
    ued__buffer_size=16,
    ued__num_edit_parents=4,
    ppo__epochs=2,
)
UPDATES, STEPS = 20, 64  # ACCEL trains on about 4 steps in 9: 20 updates well within 64 steps
# Measured on these 20 updates of the vmapped step (2-core AMD EPYC, JAX 0.10.2, 2026-12-23):
# the largest difference of a loss 7.7e-8, of a parameter or optimiser moment 3.0e-8 (with the
# LSTM 16 instead of the MLP: 2.1e-7 and 3.0e-8); the kinds of step and the buffers' levels
# identical.
RTOL, ATOL = 1e-5, 1e-6


@pytest.fixture(scope="module")
def runs_7():
    """Seed 7 alone, stepped by ``switched_step`` (one ``lax.switch`` over whole steps), not by
    the ``train_step`` that the group writes out per seed: the bit-for-bit test below then also
    checks that ``train_step``'s pick / one rollout / finish is the switch over whole steps."""
    trainer = UEDTrainer(CFG)
    target = jnp.asarray(UPDATES, jnp.int32)
    chunk = jax.jit(partial(chunk_to_updates, trainer.switched_step), static_argnums=1)
    alone, m_alone = chunk(trainer.init(jax.random.PRNGKey(7)), STEPS, target)
    return trainer, jax.device_get((alone, m_alone))


def _group(trainer: UEDTrainer, **kw) -> tuple:
    group = SeedGroupTrainer(trainer, (3, 7), **kw)
    targets = jnp.full((2,), UPDATES, jnp.int32)
    states, m = group.train_chunk_to(group.init(), STEPS, targets)
    return group, jax.device_get((unstack(states, 1), {k: v[1] for k, v in m.items()}, states))


@pytest.fixture(scope="module")
def default_group(runs_7):
    group, out = _group(runs_7[0])
    assert group.unrolled and not group.merged  # the default on a CPU
    return out


def test_group_seed_is_the_seed_alone_bit_for_bit(runs_7, default_group):
    """The default step on a CPU: each seed's own operations, so the same floats."""
    alone, m_alone = runs_7[1]
    in_group, m_group, _ = default_group
    branch = np.asarray(m_alone["branch"]).astype(int)
    assert {NEW, REPLAY, EDIT} <= set(branch[m_alone["active"] > 0].tolist())  # every kind
    assert set(m_group) == set(m_alone)
    for k in m_alone:
        np.testing.assert_array_equal(m_group[k], m_alone[k], err_msg=k)
    for a, b in zip(jax.tree.leaves(alone), jax.tree.leaves(in_group), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow  # another compile; the vmapped step is the default on accelerators only
def test_vmapped_group_seed_trains_as_the_seed_alone(runs_7):
    alone, m_alone = runs_7[1]
    group, (in_group, m_group, _) = _group(runs_7[0], merged=True)
    assert group.merged and not group.unrolled
    branch = np.asarray(m_alone["branch"]).astype(int)
    assert {NEW, REPLAY, EDIT} <= set(branch[m_alone["active"] > 0].tolist())
    np.testing.assert_array_equal(m_group["branch"], m_alone["branch"])
    np.testing.assert_array_equal(m_group["active"], m_alone["active"])
    assert int(alone.grad_updates) == int(in_group.grad_updates) == UPDATES
    for k in m_alone:
        if k.startswith("loss/"):
            np.testing.assert_allclose(m_group[k], m_alone[k], rtol=RTOL, atol=ATOL, err_msg=k)
    for a, b in zip(jax.tree.leaves(alone.train_state), jax.tree.leaves(in_group.train_state)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=RTOL, atol=ATOL)
    # the level buffers hold the same levels
    for a, b in zip(jax.tree.leaves(alone.buffer.levels), jax.tree.leaves(in_group.buffer.levels)):
        np.testing.assert_array_equal(a, b)


def test_group_seeds_differ(default_group):
    """The seeds of a group are not copies of each other."""
    states = default_group[-1]
    p3, p7 = (jax.tree.leaves(unstack(states, i).train_state.params)[0] for i in (0, 1))
    assert not np.allclose(p3, p7)


def test_a_copied_trainer_inits_with_the_same_compiled_program(runs_7):
    """A copy of a trainer (a group's per-seed job views copy their job, trainer included)
    starts the same state from a key and compiles nothing again."""
    trainer = runs_7[0]
    key = jax.random.PRNGKey(11)
    a = jax.device_get(trainer.init(key))
    compiled = trainer._compiled_init._cache_size()
    b = jax.device_get(copy.copy(trainer).init(key))
    assert trainer._compiled_init._cache_size() == compiled == 1
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
