"""MiniGrid FourRooms / MultiRoom-N4-S5: agreement with the official package step by step, the
level generators' invariants and distribution, state coverage, held-out levels, pictures."""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage

from openended.envs import minigrid as mg
from openended.envs import minigrid_render as mr

ENV = mg.MiniGrid()
NUM_LEVELS = 64
# Action mix for the random episodes: enough forward and toggle to get through doors.
ACTION_P = np.array([0.2, 0.2, 0.35, 0.02, 0.02, 0.19, 0.02])
# Cells per level in the every-pose observation test: all of FourRooms' 260 free cells; for
# MultiRoom its rooms (at most 39 cells) and then cells outside them.
POSE_CELLS = {"fourrooms": 260, "multiroom": 96}


def _official(name: str):
    minigrid_envs = pytest.importorskip("minigrid.envs")
    if name == "fourrooms":
        return minigrid_envs.FourRoomsEnv(), 0
    return minigrid_envs.MultiRoomEnv(minNumRooms=4, maxNumRooms=4, maxRoomSize=5), 3


@pytest.fixture(scope="module")
def batches():
    """64 levels of each domain from one jitted vmap each (the 'a batch vmaps' check)."""
    out = {}
    for name, key in (("fourrooms", 1), ("multiroom", 2)):
        _, _, sample = mg.make_minigrid(name)
        gen = jax.jit(jax.vmap(sample))
        out[name] = (gen, gen(jax.random.split(jax.random.key(key), NUM_LEVELS)))
    return out


def _np_level(levels, i):
    return jax.tree.map(lambda x: np.asarray(x)[i], levels)


def _door_map(level) -> np.ndarray:
    doors = np.zeros(level.wall_map.shape, bool)
    for (r, c), used in zip(level.door_pos, level.door_mask, strict=True):
        if used:
            doors[r, c] = True
    return doors


def _bfs(level, start=None) -> np.ndarray:
    """Plain Python BFS from ``start`` (default the agent) through non-wall cells (doors open
    with one toggle)."""
    h, w = level.wall_map.shape
    dist = np.full((h, w), -1)
    start = tuple(int(v) for v in (level.agent_pos if start is None else start))
    dist[start] = 0
    queue = collections.deque([start])
    while queue:
        r, c = queue.popleft()
        for dr, dc in mg.DIR_TO_VEC:
            nr, nc = r + dr, c + dc
            if 0 <= nr < h and 0 <= nc < w and not level.wall_map[nr, nc] and dist[nr, nc] < 0:
                dist[nr, nc] = dist[r, c] + 1
                queue.append((nr, nc))
    return dist


# ---------------------------------------------------------------------------------------------
# Against the official minigrid package.
# ---------------------------------------------------------------------------------------------


def _guided_action(level, pos, direction, door_open, rng) -> int:
    """Walk the shortest path to the goal, opening closed doors on the way (for goal episodes)."""
    dist = _bfs(level, start=level.goal_pos)
    r, c = pos
    best = min(
        range(4),
        key=lambda d: dist[r + mg.DIR_TO_VEC[d][0], c + mg.DIR_TO_VEC[d][1]] % 10_000,
    )
    if best != direction:
        return mg.ACTION_RIGHT if best == (direction + 1) % 4 else mg.ACTION_LEFT
    front = (r + mg.DIR_TO_VEC[direction][0], c + mg.DIR_TO_VEC[direction][1])
    for k, used in enumerate(level.door_mask):
        if used and tuple(level.door_pos[k]) == front and not door_open[k]:
            return mg.ACTION_TOGGLE
    return mg.ACTION_FORWARD


def _play_official(official, level, seed_rng, guided: bool):
    """One official episode; actions random (biased) or guided with 25% random actions."""
    actions, images, rewards, terms, truncs, poses, dirs = [], [], [], [], [], [], []
    door_open = np.array(level.door_open)
    toggled = 0
    while True:
        pos = (int(official.agent_pos[1]), int(official.agent_pos[0]))
        if guided and seed_rng.random() > 0.25:
            a = _guided_action(level, pos, int(official.agent_dir), door_open, seed_rng)
        else:
            a = int(seed_rng.choice(mg.NUM_ACTIONS, p=ACTION_P))
        obs, reward, terminated, truncated, _ = official.step(a)
        for k, used in enumerate(level.door_mask):
            if used:
                r, c = level.door_pos[k]
                now = bool(official.grid.get(int(c), int(r)).is_open)
                toggled += now != door_open[k]
                door_open[k] = now
        actions.append(a)
        images.append(obs["image"])
        rewards.append(reward)
        terms.append(terminated)
        truncs.append(truncated)
        poses.append((int(official.agent_pos[1]), int(official.agent_pos[0])))
        dirs.append(int(official.agent_dir))
        if terminated or truncated:
            break
    return (
        actions,
        {
            "image": np.stack(images),
            "reward": np.array(rewards, np.float32),
            "terminated": np.array(terms),
            "truncated": np.array(truncs),
            "pos": np.array(poses),
            "dir": np.array(dirs),
        },
        toggled,
    )


@pytest.mark.parametrize(
    "name,num_seeds",
    [
        ("fourrooms", 8),
        ("multiroom", 8),
        pytest.param("fourrooms", 200, marks=pytest.mark.slow),
        pytest.param("multiroom", 200, marks=pytest.mark.slow),
    ],
)
def test_episodes_match_official_minigrid(name, num_seeds):
    official, max_doors = _official(name)
    params = mg.make_minigrid(name)[1]
    assert params.max_steps == official.max_steps  # MiniGrid's defaults: 100 and 20 * 4

    @jax.jit
    def play(level, actions):
        obs0, state = ENV.reset_to_level(jax.random.key(0), level, params)

        def body(state, a):
            obs, state, reward, _, info = ENV.step(jax.random.key(0), state, a, params)
            return state, {
                "image": obs.image,
                "reward": reward,
                "terminated": info["terminated"],
                "truncated": info["truncated"],
                "pos": state.agent_pos,
                "dir": state.agent_dir,
            }

        return obs0.image, jax.lax.scan(body, state, actions)[1]

    rng = np.random.default_rng(0)
    seen = collections.Counter()
    for seed in range(num_seeds):
        obs0, _ = official.reset(seed=seed)
        level = mg.from_minigrid(official, max_doors)
        actions, ref, toggled = _play_official(official, level, rng, guided=seed % 2 == 1)
        padded = np.zeros(params.max_steps, np.int32)
        padded[: len(actions)] = actions
        image0, ours = jax.tree.map(np.asarray, play(jax.tree.map(jnp.asarray, level), padded))
        np.testing.assert_array_equal(image0, obs0["image"], err_msg=f"{name} seed {seed} reset")
        n = len(actions)
        for key in ("image", "terminated", "truncated", "pos", "dir"):
            np.testing.assert_array_equal(
                ours[key][:n], ref[key], err_msg=f"{name} seed {seed}: {key} differs"
            )
        np.testing.assert_allclose(ours["reward"][:n], ref["reward"], atol=1e-6)
        seen["terminated"] += bool(ref["terminated"][-1])
        seen["truncated"] += bool(ref["truncated"][-1])
        seen["toggles"] += toggled
    # The comparison covered what it must: goals reached (with their reward), timeouts, and for
    # MultiRoom doors opened and closed.
    assert seen["terminated"] >= 2 and seen["truncated"] >= 2, seen
    if name == "multiroom":
        assert seen["toggles"] >= 4, seen


@pytest.mark.parametrize("name", ["fourrooms", "multiroom"])
def test_observation_matches_official_from_every_pose(name):
    """gen_obs at every cell and direction, doors in random states: the occlusion test."""
    official, max_doors = _official(name)
    params = mg.make_minigrid(name)[1]
    rng = np.random.default_rng(1)
    obs_fn = jax.jit(jax.vmap(lambda s: ENV.get_obs(s, params).image))
    for seed in (3, 4):
        official.reset(seed=seed)
        level = mg.from_minigrid(official, max_doors)
        door_open = rng.random(max_doors) < 0.5
        for k in range(max_doors):
            r, c = level.door_pos[k]
            official.grid.get(int(c), int(r)).is_open = bool(door_open[k])
        # Every pose inside the rooms, then poses outside them (MultiRoom) up to a fixed count,
        # so that one compile serves both seeds.
        free = ~level.wall_map & ~_door_map(level)
        inside = np.argwhere(free & (_bfs(level) >= 0))
        outside = rng.permutation(np.argwhere(free & (_bfs(level) < 0)))
        cells = np.concatenate([inside, outside])[: POSE_CELLS[name]]
        assert len(cells) == POSE_CELLS[name]
        poses = [(tuple(p), d) for p in cells for d in range(4)]
        refs = []
        for (r, c), d in poses:
            official.agent_pos, official.agent_dir = (int(c), int(r)), d
            refs.append(official.gen_obs()["image"])
        states = mg.MiniGridState(
            level=jax.tree.map(lambda x: jnp.broadcast_to(x, (len(poses),) + x.shape), level),
            agent_pos=jnp.array([p for p, _ in poses], jnp.int32),
            agent_dir=jnp.array([d for _, d in poses], jnp.int32),
            door_open=jnp.broadcast_to(door_open, (len(poses), max_doors)),
            step_count=jnp.zeros(len(poses), jnp.int32),
            terminated=jnp.zeros(len(poses), bool),
            truncated=jnp.zeros(len(poses), bool),
        )
        np.testing.assert_array_equal(np.asarray(obs_fn(states)), np.stack(refs))


@pytest.mark.parametrize("name", ["fourrooms", "multiroom"])
def test_generated_levels_have_minigrids_distribution(name, batches):
    """Ours vs 128 official resets: reachable cells, walls, start-goal distance, start position
    (two-sample z of the means, generous bound: a wrong wall rule or room walk moves these)."""
    official, max_doors = _official(name)
    gen, first = batches[name]
    ours = [first, gen(jax.random.split(jax.random.key(7), NUM_LEVELS))]

    def stats(level):
        dist = _bfs(level)
        return [
            (dist >= 0).sum(),
            level.wall_map.sum(),
            dist[tuple(level.goal_pos)],
            level.agent_pos[0],
            level.agent_pos[1],
        ]

    a = np.array([stats(_np_level(b, i)) for b in ours for i in range(NUM_LEVELS)], float)
    b = []
    for seed in range(2 * NUM_LEVELS):
        official.reset(seed=1000 + seed)
        b.append(stats(mg.from_minigrid(official, max_doors)))
    b = np.array(b, float)
    se = np.sqrt(a.var(0) / len(a) + b.var(0) / len(b)) + 1e-9
    z = (a.mean(0) - b.mean(0)) / se
    assert np.all(np.abs(z) < 4.5), (a.mean(0), b.mean(0), z)


def test_unsupported_minigrid_objects_are_rejected():
    minigrid_envs = pytest.importorskip("minigrid.envs")
    env = minigrid_envs.DoorKeyEnv(size=5)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="key|locked"):
        mg.from_minigrid(env, max_doors=1)


# ---------------------------------------------------------------------------------------------
# Generators (no minigrid needed).
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["fourrooms", "multiroom"])
def test_levels_are_valid_and_solvable(name, batches):
    _, levels = batches[name]
    size = mg.FOURROOMS_SIZE if name == "fourrooms" else mg.MULTIROOM_SIZE
    assert levels.wall_map.shape == (NUM_LEVELS, size, size)
    assert bool(jnp.all(jax.vmap(mg.is_valid)(levels)))
    spl = np.asarray(jax.vmap(mg.shortest_path_length)(levels))
    for i in range(NUM_LEVELS):
        level = _np_level(levels, i)
        blocked = level.wall_map | _door_map(level)
        assert not blocked[tuple(level.agent_pos)] and not blocked[tuple(level.goal_pos)]
        assert tuple(level.agent_pos) != tuple(level.goal_pos)
        assert 0 <= level.agent_dir < 4
        dist = _bfs(level)
        assert dist[tuple(level.goal_pos)] > 0
        assert spl[i] == dist[tuple(level.goal_pos)]
    # Different keys give different levels.
    flat = np.asarray(levels.wall_map).reshape(NUM_LEVELS, -1)
    assert len({row.tobytes() for row in flat}) > NUM_LEVELS // 2


def test_fourrooms_layout(batches):
    _, levels = batches["fourrooms"]
    assert levels.door_mask.shape == (NUM_LEVELS, 0)  # its gaps are floor, not door objects
    gaps_seen = set()
    for i in range(NUM_LEVELS):
        walls = _np_level(levels, i).wall_map
        assert walls[[0, -1], :].all() and walls[:, [0, -1]].all()
        segments = {
            "up": ~walls[0:9, 9],
            "left": ~walls[9, 0:9],
            "right": ~walls[9, 10:19],
            "down": ~walls[10:19, 9],
        }
        assert walls[9, 9]
        assert {k: int(v.sum()) for k, v in segments.items()} == dict.fromkeys(segments, 1)
        # The only walls are the outer ones and the inner cross.
        inner = walls[1:-1, 1:-1].copy()
        inner[8, :] = inner[:, 8] = False
        assert not inner.any()
        gaps_seen.add(int(np.argmax(segments["up"])))
    assert gaps_seen <= set(range(1, 9)) and len(gaps_seen) >= 5


def test_multiroom_layout(batches):
    _, levels = batches["multiroom"]
    assert levels.door_mask.shape == (NUM_LEVELS, 3)
    assert bool(jnp.all(levels.door_mask)) and not bool(jnp.any(levels.door_open))
    for i in range(NUM_LEVELS):
        level = _np_level(levels, i)
        doors = _door_map(level)
        assert doors.sum() == 3
        # Rooms: the components of the reachable cells once the doors are taken out.
        labels, num = ndimage.label((_bfs(level) >= 0) & ~doors)
        assert num == 4
        for k in range(1, num + 1):
            rows, cols = np.nonzero(labels == k)
            h, w = np.ptp(rows) + 1, np.ptp(cols) + 1
            assert len(rows) == h * w and 2 <= h <= 3 and 2 <= w <= 3  # rectangles, 4-5 walled
        # Each door joins two different rooms, and the doors chain the rooms start to goal.
        joined = []
        for r, c in level.door_pos:
            around = {labels[r + dr, c + dc] for dr, dc in mg.DIR_TO_VEC} - {0}
            assert len(around) == 2
            joined.append(around)
        first, last = labels[tuple(level.agent_pos)], labels[tuple(level.goal_pos)]
        assert first in joined[0] and last in joined[-1] and first != last
        assert all(len(joined[k] & joined[k + 1]) == 1 for k in range(2))
        colors = level.door_color
        assert ((0 <= colors) & (colors < 6)).all() and (colors[1:] != colors[:-1]).all()


def test_generation_is_deterministic_and_validated(batches):
    gen, levels = batches["multiroom"]
    again = gen(jax.random.split(jax.random.key(2), NUM_LEVELS))
    for a, b in zip(jax.tree.leaves(levels), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="max_room_size"):
        mg.sample_multiroom(jax.random.key(0), max_room_size=3)
    with pytest.raises(ValueError, match="num_rooms"):
        mg.sample_multiroom(jax.random.key(0), num_rooms=0)


# ---------------------------------------------------------------------------------------------
# Dynamics on a hand-made level, coverage, held-out levels, the by-name constructor, pictures.
# ---------------------------------------------------------------------------------------------


def _corridor_level():
    """#####           row 0
    #>D.G#            row 1: agent (1, 1) facing east, a closed red door at (1, 2), goal (1, 4)
    #####  (plus an unreachable floor cell at (3, 3) behind walls)"""
    walls = np.ones((5, 6), bool)
    walls[1, 1:5] = False
    walls[3, 3] = False
    return mg.MiniGridLevel(
        wall_map=jnp.asarray(walls),
        goal_pos=jnp.array([1, 4], jnp.int32),
        agent_pos=jnp.array([1, 1], jnp.int32),
        agent_dir=jnp.int32(0),
        door_pos=jnp.array([[1, 2]], jnp.int32),
        door_color=jnp.array([mg.COLOR_RED], jnp.int32),
        door_open=jnp.array([False]),
        door_mask=jnp.array([True]),
    )


def test_is_valid_rejects_each_kind_of_bad_level():
    # Each clause of is_valid broken once on the corridor level (agent (1, 1), closed door
    # (1, 2), goal (1, 4), a floor cell (3, 3) walled off from the rest).
    base = _corridor_level()
    pos = lambda r, c: jnp.array([r, c], jnp.int32)  # noqa: E731
    cases = {
        "valid": base,
        "agent on a wall": base.replace(agent_pos=pos(0, 1)),
        "agent on the door": base.replace(agent_pos=pos(1, 2)),
        "agent outside the grid": base.replace(agent_pos=pos(1, 6)),
        "goal on a wall": base.replace(goal_pos=pos(2, 4)),
        "goal on the door": base.replace(goal_pos=pos(1, 2)),
        "goal outside the grid": base.replace(goal_pos=pos(-1, 4)),
        "goal unreachable": base.replace(goal_pos=pos(3, 3)),
        "agent on the goal": base.replace(agent_pos=pos(1, 4)),
        "direction 4": base.replace(agent_dir=jnp.int32(4)),
        "direction -1": base.replace(agent_dir=jnp.int32(-1)),
    }
    levels = jax.tree.map(lambda *xs: jnp.stack(xs), *cases.values())
    got = np.asarray(jax.vmap(mg.is_valid)(levels))
    assert dict(zip(cases, got.tolist())) == {name: name == "valid" for name in cases}


def test_doors_goal_reward_and_timeout_by_hand():
    level = _corridor_level()
    params = mg.check_params(max_steps=6)
    step = jax.jit(lambda s, a: ENV.step(jax.random.key(0), s, a, params))
    reset = jax.jit(lambda lv: ENV.reset_to_level(jax.random.key(0), lv, params))
    obs, state = reset(level)
    # The closed door is straight ahead (view column 3, one row up) and hides the goal.
    assert tuple(np.asarray(obs.image)[3, 5]) == (mg.OBJ_DOOR, mg.COLOR_RED, mg.STATE_CLOSED)
    assert tuple(np.asarray(obs.image)[3, 3]) == (mg.OBJ_UNSEEN, 0, 0)
    trace = []
    for a in [mg.ACTION_FORWARD, mg.ACTION_TOGGLE, mg.ACTION_FORWARD, mg.ACTION_FORWARD]:
        obs, state, reward, done, info = step(state, a)
        trace.append((tuple(np.asarray(state.agent_pos)), bool(state.door_open[0]), float(reward)))
    assert trace[:3] == [((1, 1), False, 0.0), ((1, 1), True, 0.0), ((1, 2), True, 0.0)]
    assert tuple(np.asarray(obs.image)[3, 5]) == (mg.OBJ_GOAL, mg.COLOR_GREEN, 0)
    obs, state, reward, done, info = step(state, mg.ACTION_FORWARD)
    assert tuple(np.asarray(state.agent_pos)) == (1, 4)
    assert float(reward) == pytest.approx(1 - 0.9 * 5 / 6)
    assert bool(info["terminated"]) and not bool(info["truncated"]) and bool(done)
    # A timeout is a truncation, not a termination.
    _, state = reset(level)
    for _ in range(6):
        _, state, reward, done, info = step(state, mg.ACTION_LEFT)
    assert bool(done) and bool(info["truncated"]) and not bool(info["terminated"])
    assert float(reward) == 0.0


def test_coverage_counts_reachable_cells_only():
    level = _corridor_level()
    positions = jnp.array([[[1, 1], [1, 1], [1, 2]], [[1, 3], [3, 3], [0, 0]]], jnp.int32)
    valid = jnp.array([[True, True, True], [True, True, False]])
    cov = jax.jit(mg.coverage)(level, positions, valid)
    counts = np.zeros((5, 6), int)
    counts[1, 1], counts[1, 2], counts[1, 3], counts[3, 3] = 2, 1, 1, 1
    np.testing.assert_array_equal(np.asarray(cov.counts), counts)
    reach = _bfs(jax.tree.map(np.asarray, level)) >= 0
    np.testing.assert_array_equal(np.asarray(cov.reachable), reach)
    assert reach.sum() == 4 and not reach[3, 3]  # the door cell counts, the pocket does not
    assert float(cov.fraction) == pytest.approx(3 / 4)
    with pytest.raises(ValueError, match="valid has"):
        mg.coverage(level, positions, valid[:1])


def test_heldout_levels_are_fixed_and_prefix_stable(batches):
    gen, _ = batches["fourrooms"]
    a = mg.heldout_levels("fourrooms", 3)
    # Level i comes from fold_in(key, i) whatever n is: the first 3 of 64 are the 3.
    base = jax.random.key(mg.HELDOUT_SEED + sorted(mg.DOMAINS).index("fourrooms"))
    b = gen(jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(NUM_LEVELS)))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y)[:3])
    assert not np.array_equal(np.asarray(a.wall_map[0]), np.asarray(a.wall_map[1]))
    with pytest.raises(ValueError, match="positive"):
        mg.heldout_levels("fourrooms", 0)


def test_make_minigrid_by_name():
    env, params, sample = mg.make_minigrid("multiroom")
    assert isinstance(env, mg.MiniGrid) and env.num_actions == 7
    assert params.max_steps == 80 and params.view_size == 7 and sample is mg.sample_multiroom
    assert mg.make_minigrid("fourrooms")[1].max_steps == 100
    with pytest.raises(ValueError, match="unknown MiniGrid environment 'maze'.*fourrooms"):
        mg.make_minigrid("maze")
    with pytest.raises(ValueError, match="view_size"):
        mg.check_params(max_steps=10, view_size=4)


def test_pictures(tmp_path):
    level = jax.tree.map(np.asarray, _corridor_level())
    img = mr.render_level(level, tile=8)
    assert img.shape == (40, 48, 3) and img.dtype == np.uint8
    np.testing.assert_array_equal(img[8 + 4, 32 + 4], mr.GOAL_RGB)  # goal cell (1, 4)
    np.testing.assert_array_equal(img[8, 16], mr.PALETTE[mg.COLOR_RED])  # closed door's edge
    counts = np.zeros((5, 6), int)
    counts[1, 3] = 5
    heat = mr.render_coverage(level, counts, tile=8)
    assert not np.array_equal(heat[8 + 4, 24 + 4], img[8 + 4, 24 + 4])  # the visited cell
    levels = mg.stack_levels([level] * 3)
    out = mr.save_coverage_heatmaps(
        levels, np.stack([counts, 2 * counts, 0 * counts]), tmp_path / "c.png"
    )
    import imageio.v3 as iio

    png = iio.imread(out)
    assert png.ndim == 3 and png.shape[0] > 100 and png.shape[1] > 300
    with pytest.raises(ValueError, match="counts must be"):
        mr.save_coverage_heatmaps(levels, counts, tmp_path / "bad.png")
