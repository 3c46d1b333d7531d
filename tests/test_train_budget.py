"""The maze runs' schedule and budget: the learning rate as a function of PPO updates only,
budgets in updates that stop exactly, the presets against the tables they name, and the
JaxUED/minimax generator."""

import dataclasses
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from openended.envs.maze_gen import sample_fixed
from openended.rl.ppo import PPOConfig
from openended.ued.config import (
    PRESETS,
    TrainConfig,
    UEDConfig,
    config_from_dict,
    config_to_dict,
    preset_values,
)
from openended.ued.train import REPLAY, UEDTrainer, chunk_to_updates

TINY = TrainConfig(
    algo="dr",
    num_envs=4,
    num_steps=4,
    maze_size=5,
    max_episode_steps=10,
    network="mlp",
    hidden_size=8,
    curve_every=0,
    ued=UEDConfig(max_walls=3),
    ppo=PPOConfig(lr=1e-3, anneal_lr=True, anneal_updates=4, epochs=2, minibatches=2),
)


def _lrs(cfg: TrainConfig, steps: int) -> np.ndarray:
    tr = UEDTrainer(cfg)
    state, m = tr.train_chunk(tr.init(jax.random.PRNGKey(0)), steps)
    return np.asarray(jax.device_get(m["lr"]))


def test_annealed_learning_rate_depends_on_updates_only():
    """DR trains on every step, so step t is update t: lr = 1e-3 (1 - t / 4), 0 after 4. The
    old schedule fell over each run's own env-step budget, so the two budgets below differed."""
    short = _lrs(dataclasses.replace(TINY, total_steps=16), 6)
    long = _lrs(dataclasses.replace(TINY, total_steps=16 * 1000), 6)
    expected = 1e-3 * np.clip(1 - np.arange(6) / 4, 0, 1)
    np.testing.assert_allclose(short, expected, rtol=1e-6)
    np.testing.assert_array_equal(short, long)


def test_learning_rate_is_constant_by_default():
    cfg = dataclasses.replace(TINY, ppo=dataclasses.replace(TINY.ppo, anneal_lr=False))
    np.testing.assert_allclose(_lrs(cfg, 3), 1e-3, rtol=1e-6)


@struct.dataclass
class _Toy:
    key: jax.Array
    iteration: jax.Array
    grad_updates: jax.Array


def _toy_step(s: _Toy):
    key, k = jax.random.split(s.key)
    trained = jax.random.uniform(k) < 0.3  # most steps take no gradient, as when filling
    new = _Toy(key, s.iteration + 1, s.grad_updates + trained.astype(jnp.int32))
    return new, {"trained": trained.astype(jnp.float32)}


@pytest.mark.parametrize("target", [0, 1, 5, 17])
def test_chunk_to_updates_stops_at_exactly_the_target(target):
    s = _Toy(jax.random.PRNGKey(target), jnp.int32(0), jnp.int32(0))
    fn = jax.jit(lambda s, t: chunk_to_updates(_toy_step, s, 100, t))
    s, m = fn(s, jnp.int32(target))
    assert int(s.grad_updates) == target
    active = np.asarray(m["active"]) > 0
    # the active steps are a prefix, exactly the steps the state counts, and they trained
    # ``target`` times; the rest are no-ops
    assert active[: int(s.iteration)].all() and not active[int(s.iteration) :].any()
    assert int(np.asarray(m["trained"])[active].sum()) == target
    s2, m2 = fn(s, jnp.int32(target))
    assert int(s2.iteration) == int(s.iteration) and not np.asarray(m2["active"]).any()


def test_robust_plr_update_budget_counts_only_replays():
    """Robust PLR takes no gradient on new levels: 3 updates need more than 3 steps, and the
    chunk stops after the third replay whatever the chunk length."""
    cfg = dataclasses.replace(
        TINY, algo="robust-plr", ued=dataclasses.replace(TINY.ued, buffer_size=8, min_fill=1.0)
    )
    tr = UEDTrainer(cfg)
    state, m = tr.train_chunk_to(tr.init(jax.random.PRNGKey(3)), 12, jnp.int32(3))
    m = jax.device_get(m)
    active = m["active"] > 0
    assert int(state.grad_updates) == 3 and int(state.iteration) == active.sum() > 3
    assert np.array_equal(m["trained"][active] > 0, m["branch"][active] == REPLAY)


# Table B.7 of the thesis, MiniGrid column, transcribed by hand.
B7 = {
    "ppo.gamma": 0.995,
    "ppo.gae_lambda": 0.95,
    "num_steps": 256,
    "ppo.epochs": 5,
    "ppo.minibatches": 1,
    "ppo.clip_eps": 0.2,
    "num_envs": 32,
    "ppo.lr": 1e-4,
    "ppo.adam_eps": 1e-5,
    "ppo.max_grad_norm": 0.5,
    "ppo.clip_value": True,
    "ppo.vf_coef": 0.5,
    "ppo.ent_coef": 0.0,
    "ppo.anneal_lr": False,
    "ued.buffer_size": 4000,
    "ued.score": "pvl",
    "ued.editor": "random",
    "ued.edit_criterion": "easy",
    "ued.prioritization": "rank",
    "ued.temperature": 0.3,
    "ued.staleness_coef": 0.5,
}


def _get(cfg, dotted):
    for part in dotted.split("."):
        cfg = getattr(cfg, part)
    return cfg


@pytest.mark.parametrize(
    "algo, replay, generator",
    [("accel", 0.8, "empty"), ("robust-plr", 0.5, "dr"), ("dr", None, "dr")],
)
def test_thesis_preset_is_table_b7(algo, replay, generator):
    cfg = TrainConfig.from_preset("thesis", algo=algo)
    for field, value in B7.items():
        assert _get(cfg, field) == value, field
    if replay is not None:
        assert cfg.ued.replay_prob == replay
    assert (cfg.ued.generator, cfg.ued.max_walls, cfg.preset) == (generator, 60, "thesis")


def test_peer_presets_are_their_published_configs():
    # JaxUED examples/maze_plr.py argparse defaults
    j = TrainConfig.from_preset("jaxued", algo="accel")
    assert (j.ppo.gae_lambda, j.ppo.ent_coef, j.ued.staleness_coef, j.ued.score) == (
        0.98,
        1e-3,
        0.3,
        "maxmc",
    )
    assert (j.ppo.anneal_lr, j.ppo.anneal_updates, j.ued.generator, j.ued.max_walls) == (
        True,
        30_000,
        "fixed",
        25,
    )
    assert (j.ued.edit_criterion, j.ued.num_edits) == ("batch", 5)
    # minimax configs/maze/{dr,plr,accel}.json
    m = {a: TrainConfig.from_preset("minimax", algo=a) for a in ("dr", "robust-plr", "accel")}
    assert (m["dr"].ppo.lr, m["dr"].ppo.gamma, m["dr"].ppo.ent_coef) == (1e-4, 0.995, 1e-3)
    assert (m["robust-plr"].ppo.lr, m["robust-plr"].ppo.gamma) == (3e-4, 0.999)
    assert (m["robust-plr"].ued.replay_prob, m["robust-plr"].ued.staleness_coef) == (0.5, 0.3)
    assert (m["accel"].ued.max_walls, m["accel"].ued.num_edits) == (0, 20)
    assert (m["accel"].ued.replay_prob, m["accel"].ued.staleness_coef) == (0.8, 0.5)
    assert all(c.ued.generator == "fixed" and c.ppo.gae_lambda == 0.98 for c in m.values())


def test_maze_actions_per_preset_are_the_docs_table_on_the_maze_only():
    """docs/architecture.md's ``maze_actions`` table is what each preset gives every algorithm
    on the maze (and ``openended train``'s default); any other env keeps 3, and a config.json
    written before the field existed loads as the 3 actions it trained with."""
    from openended.cli import preset_default

    doc = (Path(__file__).parents[1] / "docs" / "architecture.md").read_text()
    table = {k: int(v) for k, v in re.findall(r"^\| `(\w+)` \| ([37]) \|", doc, re.M)}
    assert set(table) == {*PRESETS, "custom"}
    for preset, want in table.items():
        algos = [a for a in PRESETS.get(preset, PRESETS["thesis"]) if a != "*"]
        for algo in algos:
            assert TrainConfig.from_preset(preset, algo=algo).maze_actions == want, (preset, algo)
            for env in ("lava", "minigrid-fourrooms", "corridor"):
                assert TrainConfig.from_preset(preset, algo=algo, env=env).maze_actions == 3
    assert TrainConfig().maze_actions == table["custom"]
    assert preset_default(["--algo", "dr"]).maze_actions == table["thesis"]
    for env in ("lava", "minigrid-fourrooms"):
        assert preset_default(["--algo", "accel"], env=env).validate().maze_actions == 3
    old = config_to_dict(TrainConfig.from_preset("thesis", algo="accel"))
    del old["maze_actions"]
    assert config_from_dict(old).maze_actions == 3


def test_explicit_fields_override_the_preset_and_bad_presets_are_named():
    cfg = TrainConfig.from_preset("thesis", algo="robust-plr", ued__replay_prob=0.9)
    assert cfg.ued.replay_prob == 0.9 and cfg.ued.staleness_coef == 0.5
    with pytest.raises(ValueError, match="preset='b7' is invalid: allowed thesis"):
        preset_values("b7", "dr")
    with pytest.raises(ValueError, match="preset 'jaxued' has no values for algo='paired'"):
        preset_values("jaxued", "paired")
    assert set(PRESETS) == {"thesis", "jaxued", "minimax"}
    with pytest.raises(ValueError, match="both given"):
        dataclasses.replace(TINY, total_steps=10, total_updates=10).validate()


def test_fixed_generator_draws_walls_with_replacement():
    """k cells drawn uniformly with replacement from N cover N (1 - (1 - 1/N)^k) on average;
    goal and agent then take free cells (so a wall under either is impossible)."""
    n_cells, k = 25, 20
    levels = jax.vmap(lambda key: sample_fixed(key, 5, 5, k))(
        jax.random.split(jax.random.PRNGKey(0), 4000)
    )
    walls = np.asarray(levels.wall_map.reshape(4000, -1).sum(1))
    expected = n_cells * (1 - (1 - 1 / n_cells) ** k)
    assert abs(walls.mean() - expected) < 0.1, (walls.mean(), expected)
    rows = np.arange(4000)
    g, a = np.asarray(levels.goal_pos), np.asarray(levels.agent_pos)
    assert not np.asarray(levels.wall_map)[rows, g[:, 0], g[:, 1]].any()
    assert not np.asarray(levels.wall_map)[rows, a[:, 0], a[:, 1]].any()
    assert not (g == a).all(1).any()
