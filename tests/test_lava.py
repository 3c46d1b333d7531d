"""Lava grids: dynamics on hand-made levels, search, generators, editor, suite, format, trainer."""

import collections
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage

from _shared_trainers import shared_trainers
from openended.envs import lava as lv
from openended.ued import experiment
from openended.ued.config import TrainConfig, UEDConfig

N, NE, E, SE, S, SW, W, NW = range(8)
PARAMS = lv.LavaParams(max_steps=10)
ENV = lv.Lava()

LEVEL = """
@.L
.#.
..G
"""


def _play(text, actions, params=PARAMS):
    level = jax.tree.map(jnp.asarray, lv.parse_level(text))
    _, state = ENV.reset_to_level(jax.random.PRNGKey(0), level, params)
    out = []
    for a in actions:
        obs, state, reward, done, info = ENV.step(jax.random.PRNGKey(0), state, a, params)
        out.append((state.agent_pos.tolist(), float(reward), bool(done), bool(info["solved"])))
    return out, obs


def test_lava_ends_the_episode_with_nothing():
    out, _ = _play(LEVEL, [E, E])
    assert out[0] == ([0, 1], 0.0, False, False)
    assert out[1] == ([0, 2], 0.0, True, False)


def test_diagonal_moves_walls_and_edges():
    # SE from (0,0) is blocked by the wall at (1,1); S then SE then E reaches the goal.
    out, _ = _play(LEVEL, [SE, N, W, NW, S, SE, E])
    assert [p for p, *_ in out[:5]] == [[0, 0], [0, 0], [0, 0], [0, 0], [1, 0]]
    assert out[5][0] == [2, 1] and not out[5][2]
    pos, reward, done, solved = out[6]
    assert pos == [2, 2] and done and solved
    assert reward == pytest.approx(1 - 0.9 * 7 / 10)


def test_timeout_and_view():
    out, obs = _play(LEVEL, [N] * 10)
    assert [d for *_, d, _ in out] == [False] * 9 + [True]
    img = np.asarray(obs.image)  # 5x5 centred on (0,0): rows/cols 0-1 of the view are outside
    assert img.shape == (5, 5, 3)
    assert img[:2, :, lv.CH_WALL].all() and img[:, :2, lv.CH_WALL].all()
    assert img[2, 4, lv.CH_LAVA] == 1 and img[3, 3, lv.CH_WALL] == 1 and img[4, 4, lv.CH_GOAL] == 1
    assert img[2, 2].sum() == 0  # the agent's own cell is floor


def _bfs(walls, lava, start, goal):
    free = ~walls & ~lava
    h, w = free.shape
    dist = {start: 0}
    q = collections.deque([start])
    while q:
        r, c = q.popleft()
        for dr, dc in lv.MOVES:
            nr, nc = r + int(dr), c + int(dc)
            if 0 <= nr < h and 0 <= nc < w and free[nr, nc] and (nr, nc) not in dist:
                dist[(nr, nc)] = dist[(r, c)] + 1
                q.append((nr, nc))
    return dist.get(goal, -1)


def test_shortest_path_matches_a_python_bfs():
    keys = jax.random.split(jax.random.PRNGKey(0), 60)
    levels = jax.jit(jax.vmap(lambda k: lv.sample_dr(k, 7, 7, max_lava=30)))(keys)
    got = np.asarray(jax.jit(jax.vmap(lv.shortest_path_length))(levels))
    host = jax.device_get(levels)
    want = [
        _bfs(host.wall_map[i], host.lava_map[i], tuple(host.agent_pos[i]), tuple(host.goal_pos[i]))
        for i in range(60)
    ]
    np.testing.assert_array_equal(got, want)
    assert (got == -1).any() and (got > 0).any()  # both kinds occur at this density


def test_diagonal_escape_needs_diagonals():
    level = lv.parse_level(lv.DIAGONAL_ESCAPE)
    floor = ~level.wall_map & ~level.lava_map
    four, _ = ndimage.label(floor)  # 4-connected components
    eight, _ = ndimage.label(floor, structure=np.ones((3, 3)))
    a, g = tuple(level.agent_pos), tuple(level.goal_pos)
    assert four[a] != four[g] and eight[a] == eight[g]
    assert int(lv.shortest_path_length(jax.tree.map(jnp.asarray, level))) > 0


def test_generators_and_editor_keep_levels_valid():
    keys = jax.random.split(jax.random.PRNGKey(1), 200)

    @jax.jit
    def run(keys):
        levels = jax.vmap(lambda k: lv.sample_dr(k, 9, 9, max_lava=40))(keys)
        edited = jax.vmap(lv.edit_level, (0, 0, None))(keys, levels, 5)
        # Many edits in a row from an empty room.
        empty = jax.vmap(lambda k: lv.sample_empty(k, 9, 9))(keys)
        grown = jax.vmap(lv.edit_level, (0, 0, None))(keys, empty, 60)
        valid = [jnp.all(jax.vmap(lv.is_valid)(x)) for x in (levels, edited, grown)]
        return levels, edited, grown, valid

    levels, edited, grown, valid = jax.device_get(run(keys))
    assert all(valid)
    counts = np.asarray(lv.num_lava(levels))
    assert counts.max() <= 40 and counts.min() < 5 and counts.max() > 30
    changed = np.sum(edited.lava_map != levels.lava_map, axis=(1, 2))
    assert changed.max() <= 5 and changed.sum() > 0
    assert float(np.mean(lv.num_lava(grown))) > 10  # edits add lava on average
    with pytest.raises(ValueError, match=r"max_lava=90 is out of range: allowed 0..79"):
        lv.sample_dr(keys[0], 9, 9, max_lava=90)


def test_suite_levels_are_solvable_and_checked():
    @jax.jit
    def check(key):
        out = {}
        for name, entry in lv.LAVA_SUITE.items():
            levels = jax.vmap(entry.sample)(jax.random.split(key, 20))
            ok = jax.vmap(lv.is_valid)(levels) & (jax.vmap(lv.shortest_path_length)(levels) > 0)
            out[name] = jnp.all(ok)
        return out

    assert all(bool(v) for v in check(jax.random.PRNGKey(2)).values())
    n3 = jax.vmap(lv.LAVA_SUITE["LavaCrossingS9N3"].sample)(
        jax.random.split(jax.random.PRNGKey(4), 8)
    )
    assert np.all(np.asarray(lv.num_lava(n3)) >= 3 * 6 - 3)  # three rivers, gaps, crossings
    with pytest.raises(ValueError, match="size=6 is invalid: allowed an odd integer >= 5"):
        lv.sample_lava_crossing(jax.random.PRNGKey(0), size=6)
    with pytest.raises(ValueError, match=r"num_rivers=7 is invalid: allowed 1..6"):
        lv.sample_lava_crossing(jax.random.PRNGKey(0), size=7, num_rivers=7)
    with pytest.raises(ValueError, match="unknown lava suite level 'LavaX'"):
        lv.get_lava_suite_entry("LavaX")
    with pytest.raises(ValueError, match="view_size=4 is invalid"):
        lv.check_params(10, 4)
    with pytest.raises(ValueError, match="max_steps=0 is invalid"):
        lv.check_params(0, 5)


def test_text_format_round_trip_and_errors():
    level = lv.parse_level(LEVEL)
    assert lv.format_level(level) == LEVEL.strip()
    assert level.lava_map[0, 2] and level.wall_map[1, 1]
    for text, msg in [
        ("@.L\n.x.\n..G", r"invalid character 'x' at row 1, column 1"),
        ("@.L\n..\n..G", "row 1 has 2 characters, expected 3"),
        ("@.G\n..G", r"second 'G' at row 1, column 2"),
        ("..L\n..G", r"no agent '@'"),
        ("", "empty level string"),
    ]:
        with pytest.raises(lv.LavaFormatError, match=msg):
            lv.parse_level(text)
    img = lv.render_level(level, tile=8)
    assert img.shape == (24, 24, 3)
    assert tuple(img[4, 20]) == lv.COLORS["lava"] and tuple(img[20, 20]) == lv.COLORS["goal"]


@pytest.mark.parametrize(
    "text, message",
    [
        ("@.G\n@..", r"second '@' at row 1, column 0"),
        ("@.L\n...", r"no goal 'G'"),
        (123, r"a level is a string of rows .*; got int 123"),
    ],
)
def test_parse_errors_for_a_second_agent_no_goal_and_a_non_string(text, message):
    with pytest.raises(lv.LavaFormatError, match=message):
        lv.parse_level(text)


def test_is_valid_rejects_each_kind_of_bad_level():
    # Generators, the editor and the buffer tests lean on is_valid: each clause is broken once.
    # LEVEL: agent (0, 0), lava (0, 2), wall (1, 1), goal (2, 2), 3 x 3 cells.
    base = jax.tree.map(jnp.asarray, lv.parse_level(LEVEL))
    pos = lambda r, c: jnp.array([r, c], jnp.int32)  # noqa: E731
    cases = {
        "valid": base,
        "agent on lava": base.replace(agent_pos=pos(0, 2)),
        "agent on a wall": base.replace(agent_pos=pos(1, 1)),
        "goal on lava": base.replace(goal_pos=pos(0, 2)),
        "goal on a wall": base.replace(goal_pos=pos(1, 1)),
        "agent above the grid": base.replace(agent_pos=pos(-1, 0)),
        "agent right of the grid": base.replace(agent_pos=pos(0, 3)),
        "goal below the grid": base.replace(goal_pos=pos(3, 2)),
        "goal left of the grid": base.replace(goal_pos=pos(2, -1)),
        "agent on the goal": base.replace(agent_pos=pos(2, 2)),
    }
    levels = jax.tree.map(lambda *xs: jnp.stack(xs), *cases.values())
    got = np.asarray(jax.vmap(lv.is_valid)(levels))
    assert dict(zip(cases, got.tolist())) == {name: name == "valid" for name in cases}


LAVA = TrainConfig(
    algo="accel",
    env="lava",
    total_steps=16 * 16 * 8,
    num_envs=16,
    num_steps=16,
    maze_size=7,
    max_episode_steps=20,
    hidden_size=32,
    log_every=2,
    checkpoint_every=2,
    eval_episodes=2,
    eval_suite=("LavaGapS7", "DiagonalEscape"),
    curve_episodes=1,
    ued=UEDConfig(buffer_size=48, min_fill=0.3, max_walls=10, generator="empty"),
)


def test_accel_on_lava_end_to_end(tmp_path):
    # the restore below gets the run's trainer, not a new one that compiles its init and
    # evaluation programs again
    with shared_trainers({}):
        run = experiment.train(LAVA, tmp_path / "lava", progress=False)
        _, tr, state = experiment.restore_run(run)
    curve, *rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    # the learning curve's point before training, then one line per chunk (and its last point)
    assert curve["curve/update"] == 0 and set(curve) >= {"curve/LavaGapS7", "curve/mean"}
    assert len(rows) == 4 and rows[-1]["curve/update"] == rows[-1]["grad_updates"]
    assert all("complexity/buffer_lava" in r and "complexity/train_lava" in r for r in rows)
    assert sum(r["steps/edit"] for r in rows) > 0
    # Edits from empty rooms are the only source of lava here: the buffer must hold some.
    assert rows[-1]["complexity/buffer_lava"] > 0
    ev = json.loads((run / "eval.json").read_text())
    assert set(ev["levels"]) == {"LavaGapS7", "DiagonalEscape"}
    assert (run / "buffer_gallery.png").exists() and (run / "episode.gif").exists()
    buf = jax.device_get(state.buffer)
    levels = jax.tree.map(lambda x: jnp.asarray(x[buf.filled]), buf.levels)
    assert bool(jnp.all(jax.vmap(lv.is_valid)(levels)))
    np.testing.assert_array_equal(buf.extras["lava"][buf.filled], lv.num_lava(levels))


def test_lava_config_errors():
    with pytest.raises(ValueError, match=r"eval_suite=\['SixteenRooms'\] is invalid"):
        dataclasses.replace(LAVA, eval_suite=("SixteenRooms",)).validate()
    with pytest.raises(ValueError, match="algo='paired' is invalid"):
        dataclasses.replace(LAVA, algo="paired").validate()
    with pytest.raises(ValueError, match="env='minihack' is invalid: allowed maze | lava"):
        dataclasses.replace(LAVA, env="minihack").validate()
