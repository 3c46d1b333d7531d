import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.rl.replay import replay_add, replay_init, replay_sample


def _batch(start, n):
    return {
        "obs": jnp.arange(start, start + n, dtype=jnp.float32)[:, None] * jnp.ones((1, 2)),
        "a": jnp.arange(start, start + n, dtype=jnp.int32),
    }


def test_ring_overwrites_oldest_and_tracks_size():
    buf = replay_init({"obs": jnp.zeros(2), "a": jnp.int32(0)}, capacity=5)
    buf = replay_add(buf, _batch(0, 3))
    assert int(buf.size) == 3 and int(buf.position) == 3
    buf = replay_add(buf, _batch(3, 4))  # 7 written into 5 slots: 0 and 1 overwritten by 5, 6
    assert int(buf.size) == 5 and int(buf.position) == 2
    np.testing.assert_array_equal(np.asarray(buf.data["a"]), [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(np.asarray(buf.data["obs"][:, 0]), [5, 6, 2, 3, 4])


def test_a_counted_add_writes_only_its_first_rows_and_keeps_the_rest():
    buf = replay_init({"obs": jnp.zeros(2), "a": jnp.int32(0)}, capacity=5)
    buf = replay_add(buf, _batch(0, 3))
    # 4 rows of which the first 2 count (a traced count, as a tuned rollout length is), then
    # a 4-row add with count 4 that wraps around the ring
    add = jax.jit(replay_add)
    buf = add(buf, _batch(10, 4), jnp.int32(2))
    assert int(buf.size) == 5 and int(buf.position) == 0
    np.testing.assert_array_equal(np.asarray(buf.data["a"]), [0, 1, 2, 10, 11])
    buf = add(buf, _batch(20, 4), jnp.int32(0))  # nothing counts: nothing changes
    np.testing.assert_array_equal(np.asarray(buf.data["a"]), [0, 1, 2, 10, 11])
    assert int(buf.position) == 0
    buf = add(buf, _batch(30, 4), jnp.int32(4))
    np.testing.assert_array_equal(np.asarray(buf.data["a"]), [30, 31, 32, 33, 11])
    np.testing.assert_array_equal(np.asarray(buf.data["obs"][:, 1]), [30, 31, 32, 33, 11])
    assert int(buf.size) == 5 and int(buf.position) == 4


def test_sample_only_filled_slots_uniformly():
    buf = replay_init({"obs": jnp.zeros(2), "a": jnp.int32(0)}, capacity=100)
    buf = replay_add(buf, _batch(10, 4))
    s = jax.jit(replay_sample, static_argnums=2)(jax.random.key(0), buf, 4000)
    vals, counts = np.unique(np.asarray(s["a"]), return_counts=True)
    np.testing.assert_array_equal(vals, [10, 11, 12, 13])
    assert np.all(np.abs(counts / 4000 - 0.25) < 0.03)


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="capacity must be >= 1, got 0"):
        replay_init({"a": jnp.int32(0)}, capacity=0)
    buf = replay_init({"a": jnp.int32(0)}, capacity=2)
    with pytest.raises(ValueError, match="batch of 3"):
        replay_add(buf, {"a": jnp.arange(3)})


def test_mlp_shapes_and_depth():
    from openended.rl.mlp import MLP

    net = MLP(hidden=(8, 8), out=3)
    params = net.init(jax.random.key(0), jnp.zeros((5, 4)))
    assert net.apply(params, jnp.ones((5, 4))).shape == (5, 3)
    assert len(params["params"]) == 3  # two hidden layers and the output layer
