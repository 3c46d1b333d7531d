"""A JaxUED user's environment under our curricula (ued/jaxued_adapter.py): JaxUED's own maze, its
level generator and a mutator written to JaxUED's signature train with our ACCEL, and its levels
go through our level buffer and ACCEL's editor.

jaxued 0.0.1's environments and generator run on JAX 0.6+; its level sampler and maze mutator
call the removed ``jax.tree_map``, so the mutator here is the test's own (one wall flip per edit,
the edit JaxUED's minimax mutator makes most)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.ued.config import TrainConfig
from openended.ued.curriculum import EDIT
from openended.ued.jaxued_adapter import jaxued_domain
from openended.ued.train import UEDTrainer

SIZE = 7
TRACES = {"mutate": 0}


def _mutate(rng, level, num_edits):
    """JaxUED's mutator signature: flip ``num_edits`` random cells off the agent and goal."""
    TRACES["mutate"] += 1  # traced into the compiled ACCEL step

    def flip(walls, k):
        cell = jax.random.randint(k, (2,), 0, SIZE)  # (x, y) as JaxUED stores positions
        free = ~jnp.all(cell == level.agent_pos) & ~jnp.all(cell == level.goal_pos)
        return walls.at[cell[1], cell[0]].set(walls[cell[1], cell[0]] ^ free), None

    walls, _ = jax.lax.scan(flip, level.wall_map, jax.random.split(rng, num_edits))
    return level.replace(wall_map=walls)


def test_jaxueds_maze_trains_with_our_accel_through_the_adapter():
    envs = pytest.importorskip("jaxued.environments")
    from jaxued.environments.maze import make_level_generator

    env = envs.Maze(max_height=SIZE, max_width=SIZE, agent_view_size=5)
    # The three lines a JaxUED user writes (docs/architecture.md shows them):
    domain = jaxued_domain(env, make_level_generator(SIZE, SIZE, 10), _mutate, encoder="maze")
    cfg = TrainConfig.from_preset(
        "thesis",
        algo="accel",
        env=domain.name,
        total_updates=8,
        num_envs=8,
        num_steps=16,
        network="mlp",
        hidden_size=16,
        ppo__epochs=1,
        ppo__minibatches=1,
        ued__generator="dr",
        ued__buffer_size=32,
        ued__min_fill=0.1,
        ued__replay_prob=0.9,
        ued__num_edit_parents=4,
    )
    trainer = UEDTrainer(cfg, domain=domain)
    state = trainer.init(jax.random.PRNGKey(0))
    state, m = trainer.train_chunk(state, 12)
    branch, size = np.asarray(m["branch"]), np.asarray(m["buffer/size"])
    assert TRACES["mutate"] >= 1 and (branch == EDIT).any(), branch
    # Our buffer holds JaxUED's level type, and ACCEL's edited children entered it.
    buf = state.buffer
    assert type(buf.levels) is type(make_level_generator(SIZE, SIZE, 10)(jax.random.PRNGKey(0)))
    assert buf.levels.wall_map.shape == (32, SIZE, SIZE)
    grew = [size[t] > size[t - 1] for t in range(1, len(branch)) if branch[t] == EDIT]
    assert any(grew), (branch, size)
    assert np.isfinite(np.asarray(m["loss/total"])).all()


class _Walk:
    """A minimal environment written to JaxUED's interface: walk right to the level's goal cell."""

    default_params = 5

    def action_space(self, params):
        return type("Discrete", (), {"n": 2})()

    def reset_to_level(self, rng, level, params):
        return jnp.zeros(3), (jnp.int32(0), level, jnp.int32(0))

    def step(self, rng, state, action, params):
        pos, goal, t = state
        pos = pos + action
        done = (pos == goal) | (t + 1 >= params)
        reward = jnp.where(pos == goal, 1.0, 0.0)
        return jnp.zeros(3) + pos, (pos, goal, t + 1), reward, done, {}


def test_adapter_contract_and_refusals():
    dom = jaxued_domain(_Walk(), lambda k: jax.random.randint(k, (), 1, 4))
    assert dom.num_actions == 2 and dom.env_params == 5 and not dom.provides("mutate")
    levels = dom.sample(jax.random.PRNGKey(0), 6)
    assert levels.shape == (6,)
    _, s = dom.env.reset_to_level(None, jnp.int32(1), dom.env_params)
    _, _, r, d, info = dom.env.step(None, s, 1, dom.env_params)
    assert bool(info["solved"]) and bool(d) and float(r) == 1.0  # default: ends with reward > 0
    with pytest.raises(NotImplementedError, match="ACCEL needs one"):
        dom.mutate(jax.random.PRNGKey(0), levels, 1)
    cfg = TrainConfig(algo="accel", env="jaxued", num_envs=4, num_steps=4)
    with pytest.raises(ValueError, match="needs domain 'jaxued' to define mutate"):
        UEDTrainer(cfg, domain=dom)
    with pytest.raises(ValueError, match="env=3 has no reset_to_level"):
        jaxued_domain(3, lambda k: 0)
    with pytest.raises(ValueError, match="encoder='cnn' is invalid: allowed maze | grid | flat"):
        jaxued_domain(_Walk(), lambda k: 0, encoder="cnn")
    with pytest.raises(ValueError, match="mutate_level=1 is invalid"):
        jaxued_domain(_Walk(), lambda k: 0, 1)
