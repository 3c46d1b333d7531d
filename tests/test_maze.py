"""Maze dynamics, observations, level text format, shortest paths, generators and editor."""

from collections import deque

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.envs import maze as mz
from openended.envs.maze_gen import edit_level, sample_dr, sample_empty
from openended.envs.wrappers import AutoReplay

ENV = mz.Maze()
P = mz.MazeParams(max_steps=250)
LEFT, RIGHT, FWD = mz.ACTION_LEFT, mz.ACTION_RIGHT, mz.ACTION_FORWARD

CORRIDOR = """
>.#G
..#.
....
"""


def play(level, actions, params=P):
    step = jax.jit(ENV.step, static_argnums=3)
    _, s = ENV.reset_to_level(jax.random.PRNGKey(0), level, params)
    out = []
    for a in actions:
        obs, s, r, d, info = step(jax.random.PRNGKey(0), s, a, params)
        out.append((s, float(r), bool(d), bool(info["solved"])))
    return out


def test_walls_block_and_turning():
    lv = mz.parse_level(CORRIDOR)
    (s1, *_), (s2, *_), (s3, *_), (s4, *_) = play(lv, [FWD, FWD, RIGHT, FWD])
    assert s1.agent_pos.tolist() == [0, 1]
    assert s2.agent_pos.tolist() == [0, 1]  # the wall at (0, 2) blocks
    assert int(s3.agent_dir) == 1 and s3.agent_pos.tolist() == [0, 1]  # right turn: east->south
    assert s4.agent_pos.tolist() == [1, 1]
    # Turning left four times comes back; the grid border blocks like a wall.
    states = play(lv, [LEFT, LEFT, LEFT, LEFT])
    assert [int(s.agent_dir) for s, *_ in states] == [3, 2, 1, 0]
    ((s, *_),) = play(mz.parse_level("^..\n...\n..G"), [FWD])
    assert s.agent_pos.tolist() == [0, 0]


def test_reward_at_goal_and_timeout():
    lv = mz.parse_level(CORRIDOR)
    path = [RIGHT, FWD, FWD, LEFT, FWD, FWD, FWD, LEFT, FWD, FWD]  # 10 actions to the goal
    out = play(lv, path)
    assert all(r == 0.0 and not d for _, r, d, _ in out[:-1])
    s, r, d, solved = out[-1]
    # the goal is at [0, 3]; as in JaxUED's maze, walking into it solves the level and the
    # agent stays in front of it
    assert d and solved and s.agent_pos.tolist() == [1, 3]
    assert r == pytest.approx(1.0 - 0.9 * 10 / 250)
    assert float(mz.optimal_return(lv, 250)) == pytest.approx(r)
    short = mz.MazeParams(max_steps=3)
    out = play(lv, [LEFT, LEFT, LEFT], short)
    assert [d for _, _, d, _ in out] == [False, False, True]
    assert all(r == 0.0 and not solved for _, r, _, solved in out)


def test_minigrids_extra_actions_keep_position_and_direction_and_cost_a_step():
    """``maze_actions=7`` (the thesis, jaxued and minimax presets): pickup, drop, toggle and
    done change neither the agent's cell nor its direction, wherever it faces, but count as a
    step towards the time limit, like any action; the three moves still act."""
    step = jax.jit(jax.vmap(ENV.step, in_axes=(None, None, 0, None)), static_argnums=3)
    actions = jnp.arange(7)
    facing = {"open": ".....\n.>...\n...G.", "wall": "...\n.>#\n..G", "goal": "....\n.>G.\n...."}
    for what, text in facing.items():
        _, s0 = ENV.reset_to_level(jax.random.PRNGKey(0), mz.parse_level(text), P)
        obs0 = ENV.get_obs(s0, P)
        obs, s, r, d, info = step(jax.random.PRNGKey(0), s0, actions, P)
        for a in range(3, 7):
            assert s.agent_pos[a].tolist() == s0.agent_pos.tolist(), (what, a)
            assert int(s.agent_dir[a]) == int(s0.agent_dir) and int(s.time[a]) == 1, (what, a)
            assert float(r[a]) == 0.0 and not bool(d[a]) and not bool(info["solved"][a])
            assert np.array_equal(obs.image[a], obs0.image), (what, a)
        # the moves act (so the checks above can tell a no-op from a move)
        assert [int(x) for x in s.agent_dir[:2]] == [3, 1]
        moved = s.agent_pos[FWD].tolist() != s0.agent_pos.tolist()
        assert (moved, bool(info["solved"][FWD])) == {
            "open": (True, False),
            "wall": (False, False),
            "goal": (False, True),
        }[what]
    # one step left before the limit: a no-op ends the episode, unsolved and unrewarded
    last = mz.MazeParams(max_steps=1)
    _, s0 = ENV.reset_to_level(jax.random.PRNGKey(0), mz.parse_level(facing["open"]), last)
    _, _, r, d, info = step(jax.random.PRNGKey(0), s0, actions, last)
    assert d[3:].tolist() == [True] * 4 and not bool(info["solved"][3:].any())
    assert float(jnp.abs(r[3:]).sum()) == 0.0


def test_observation_orientation_for_each_direction():
    # A lone goal two cells from the agent in each compass direction.
    base = np.full((7, 7), ".")
    for d, (dr, dc) in enumerate(mz.DIR_TO_VEC):
        for facing in range(4):
            grid = base.copy()
            grid[3 + 2 * dr, 3 + 2 * dc] = "G"
            grid[3, 3] = mz.DIR_CHARS[facing]
            lv = mz.parse_level("\n".join("".join(r) for r in grid))
            obs, _ = ENV.reset_to_level(jax.random.PRNGKey(0), lv, P)
            img = np.asarray(obs.image)
            assert int(obs.agent_dir) == facing
            goal_cells = np.argwhere(img[..., mz.CH_GOAL] > 0)
            rel = (d - facing) % 4  # 0 ahead, 1 right, 2 behind, 3 left
            expected = {0: [[2, 2]], 1: [[4, 4]], 2: [], 3: [[4, 0]]}[rel]
            assert goal_cells.tolist() == expected, (d, facing)
            # The agent's own cell is the bottom centre and is free.
            assert img[4, 2, mz.CH_FREE] == 1
            assert np.all(img.sum(-1) == 1)  # exactly one channel per cell


def test_observation_sees_outside_as_wall():
    lv = mz.parse_level(">..\n...\n..G")
    obs, _ = ENV.reset_to_level(jax.random.PRNGKey(0), lv, P)
    walls = np.asarray(obs.image[..., mz.CH_WALL]).astype(int)
    # Facing east from the top-left: the two columns to the left (north) are outside the grid.
    assert walls[:, :2].sum() == 10
    assert walls[2:, 2:].sum() == 0  # three free cells ahead and the row below


def test_parse_format_round_trip():
    text = "#.G.\n.#..\n^..#"
    lv = mz.parse_level(text)
    assert mz.format_level(lv) == text
    assert lv.agent_dir.item() == 3 and lv.goal_pos.tolist() == [0, 2]
    for ch, d in zip(">v<^", range(4)):
        assert mz.parse_level(f"{ch}.\n.G").agent_dir.item() == d


@pytest.mark.parametrize(
    "text, message",
    [
        (">..\n.x.\n..G", r"invalid character 'x' at row 1, column 1"),
        (">..\n..\n..G", r"row 1 has 2 characters, expected 3"),
        (">.G\n..G", r"second goal 'G' at row 1, column 2"),
        (">.G\n.<.", r"second agent '<' at row 1, column 1"),
        (">..\n...", r"no goal"),
        ("..G\n...", r"no agent"),
        ("", r"empty level"),
        (123, r"a level is a string of rows .*; got int 123"),
    ],
)
def test_parse_errors_name_row_column_and_char(text, message):
    with pytest.raises(mz.LevelFormatError, match=message):
        mz.parse_level(text)


def test_is_valid_rejects_each_kind_of_bad_level():
    # The generators, the editor, PAIRED's designs and the buffer tests all lean on is_valid, so
    # each of its clauses is broken once here. CORRIDOR: agent (0, 0), goal (0, 3), walls at
    # (0, 2) and (1, 2), 3 x 4 cells.
    base = jax.tree.map(jnp.asarray, mz.parse_level(CORRIDOR))
    pos = lambda r, c: jnp.array([r, c], jnp.int32)  # noqa: E731
    cases = {
        "valid": base,
        "agent above the grid": base.replace(agent_pos=pos(-1, 0)),
        "agent below the grid": base.replace(agent_pos=pos(3, 0)),
        "agent right of the grid": base.replace(agent_pos=pos(1, 4)),
        "agent left of the grid": base.replace(agent_pos=pos(1, -1)),
        "goal outside the grid": base.replace(goal_pos=pos(0, 4)),
        "goal below the grid": base.replace(goal_pos=pos(3, 3)),
        "agent on a wall": base.replace(agent_pos=pos(0, 2)),
        "goal on a wall": base.replace(goal_pos=pos(1, 2)),
        "agent on the goal": base.replace(agent_pos=pos(0, 3)),
        "direction -1": base.replace(agent_dir=jnp.int32(-1)),
        "direction 4": base.replace(agent_dir=jnp.int32(4)),
        # solvability is not part of validity: a walled-off goal is a valid (unsolvable) level
        "goal walled off": jax.tree.map(jnp.asarray, mz.parse_level(">.#.\n..#G\n..#.")),
    }
    got = np.asarray(jax.vmap(mz.is_valid)(mz.stack_levels(list(cases.values()))))
    want = [name in ("valid", "goal walled off") for name in cases]
    assert dict(zip(cases, got.tolist())) == dict(zip(cases, want))


def _bfs(level) -> int:
    walls = np.asarray(level.wall_map)
    h, w = walls.shape
    start, goal = tuple(np.asarray(level.agent_pos)), tuple(np.asarray(level.goal_pos))
    dist = {start: 0}
    q = deque([start])
    while q:
        r, c = q.popleft()
        for dr, dc in mz.DIR_TO_VEC:
            n = (r + dr, c + dc)
            if 0 <= n[0] < h and 0 <= n[1] < w and not walls[n] and n not in dist:
                dist[n] = dist[(r, c)] + 1
                q.append(n)
    return dist.get(goal, -1)


def test_shortest_path_on_known_levels():
    assert int(mz.shortest_path_length(mz.parse_level(CORRIDOR))) == 7
    assert int(mz.optimal_num_actions(mz.parse_level(CORRIDOR))) == 10
    walled = mz.parse_level(">.#.\n..#G\n..#.")
    assert int(mz.shortest_path_length(walled)) == -1
    assert not bool(mz.is_solvable(walled))
    assert float(mz.optimal_return(walled)) == 0.0
    # Random DR levels against an independent breadth-first search.
    levels = jax.vmap(sample_dr)(jax.random.split(jax.random.PRNGKey(3), 24))
    ours = np.asarray(jax.vmap(mz.shortest_path_length)(levels))
    ref = [_bfs(mz.index_level(levels, i)) for i in range(24)]
    assert ours.tolist() == ref
    assert (ours == -1).any() and (ours > 5).any()  # both kinds occur in the sample


def test_auto_replay_restarts_on_the_same_level():
    env = AutoReplay(ENV)
    lv = mz.parse_level(">G.\n...")
    _, s = env.reset_to_level(jax.random.PRNGKey(0), lv, P)
    _, s, r, d, _ = env.step(jax.random.PRNGKey(0), s, FWD, P)
    assert bool(d) and float(r) > 0
    assert s.env_state.agent_pos.tolist() == [0, 0] and int(s.env_state.time) == 0
    assert np.array_equal(s.env_state.level.wall_map, lv.wall_map)


def test_generators_and_editor_keep_levels_valid():
    keys = jax.random.split(jax.random.PRNGKey(7), 256)
    dr = jax.vmap(lambda k: sample_dr(k, 13, 13, 60))(keys)
    walls = np.asarray(mz.num_walls(dr))
    assert walls.min() >= 0 and walls.max() <= 60 and walls.std() > 5
    assert bool(jnp.all(jax.vmap(mz.is_valid)(dr)))
    empty = jax.vmap(sample_empty)(keys)
    assert int(mz.num_walls(empty).max()) == 0 and bool(jnp.all(jax.vmap(mz.is_valid)(empty)))
    edited = dr
    for i in range(4):  # repeated edits, as an ACCEL lineage accumulates them
        ks = jax.random.split(jax.random.PRNGKey(100 + i), 256)
        edited = jax.vmap(lambda k, lv: edit_level(k, lv, 5))(ks, edited)
        assert bool(jnp.all(jax.vmap(mz.is_valid)(edited)))
    changed = np.any(np.asarray(edited.wall_map != dr.wall_map), axis=(1, 2))
    moved = np.any(np.asarray(edited.goal_pos != dr.goal_pos), axis=1)
    assert changed.mean() > 0.9 and moved.mean() > 0.5
    assert np.array_equal(edited.agent_pos, dr.agent_pos)  # edits never move the agent
    with pytest.raises(ValueError, match="max_walls=200 is out of range: allowed 0..167"):
        sample_dr(jax.random.PRNGKey(0), 13, 13, 200)
