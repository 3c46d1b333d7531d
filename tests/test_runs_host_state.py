"""Host-side checkpoints (``runs.save_host_state``): data round-trips exactly, code never runs."""

from __future__ import annotations

import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended import runs
from openended.autorl.bandits import Exp3State
from openended.ued.alpgmm import ALPGMM, ALPGMMConfig


def test_round_trip_of_every_supported_kind(tmp_path):
    rng = np.random.default_rng(5)
    rng.uniform(size=3)
    obj = {
        "nested": [1, -2.5, None, "s", True, (np.int64(4), np.float32(0.5))],
        7: {"typed_key": jax.random.key(1), "raw_key": jax.random.PRNGKey(2)},
        "big": 2**100 + 1,
        "bandit": Exp3State(weights=jnp.ones(3) / 3, t=jnp.array(2)),
        "rng": rng.bit_generator.state,
        "array": np.arange(6, dtype=np.int16).reshape(2, 3),
        "nan": float("nan"),
    }
    path = runs.save_host_state(tmp_path / "s.npz", obj)
    back = runs.load_host_state(path, (Exp3State,))
    assert back["nested"][:5] == [1, -2.5, None, "s", True]
    assert back["nested"][5] == (4, 0.5) and isinstance(back["nested"][5], tuple)
    assert back["nested"][5][0].dtype == np.int64 and back["nested"][5][1].dtype == np.float32
    assert back["big"] == 2**100 + 1 and np.isnan(back["nan"])
    assert jnp.issubdtype(back[7]["typed_key"].dtype, jax.dtypes.prng_key)
    np.testing.assert_array_equal(
        jax.random.uniform(back[7]["typed_key"]), jax.random.uniform(jax.random.key(1))
    )
    np.testing.assert_array_equal(back[7]["raw_key"], jax.random.PRNGKey(2))
    assert isinstance(back["bandit"], Exp3State) and isinstance(back["bandit"].weights, jax.Array)
    np.testing.assert_array_equal(back["array"], obj["array"])
    assert back["array"].dtype == np.int16
    # The restored generator continues the same stream.
    again = np.random.default_rng(0)
    again.bit_generator.state = back["rng"]
    np.testing.assert_array_equal(again.uniform(size=4), rng.uniform(size=4))


def test_refuses_unknown_classes_objects_and_broken_files(tmp_path):
    path = runs.save_host_state(tmp_path / "s.npz", {"b": Exp3State(jnp.ones(2), jnp.array(0))})
    with pytest.raises(runs.RunDirError, match="Exp3State, which this loader does not accept"):
        runs.load_host_state(path)
    with pytest.raises(TypeError, match="cannot checkpoint a object"):
        runs.save_host_state(tmp_path / "o.npz", {"x": object()})
    assert not (tmp_path / "o.npz").exists()
    (tmp_path / "cut.npz").write_bytes(path.read_bytes()[:50])
    with pytest.raises(runs.RunDirError, match="cut.npz cannot be read"):
        runs.load_host_state(tmp_path / "cut.npz")
    # A file that names a class in its JSON still cannot make the loader import anything.
    with zipfile.ZipFile(path) as z:
        tree = json.loads(np.load(path)["__tree__"].item())
        assert tree["__dict__"][0][1]["__obj__"].endswith("bandits:Exp3State")
        assert all(not n.endswith(".pkl") for n in z.namelist())


def test_alpgmm_state_dict_continues_identically():
    low, high = np.zeros(2), np.ones(2)
    cfg = ALPGMMConfig(fit_rate=10, seed=3)
    a = ALPGMM(low, high, cfg)
    rng = np.random.default_rng(0)
    for _ in range(25):  # past two fits, so the mixture is in the state
        x = a.sample(1)
        a.update(x, np.array([float(np.sin(5 * x[0, 0]) + rng.normal(0, 0.01))]))
    assert a.gmm is not None
    b = ALPGMM(low, high, cfg)
    b.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(a.sample(8), b.sample(8))
    xs = a.sample(5)
    a.update(xs, np.arange(5.0))
    b.sample(5)
    b.update(xs, np.arange(5.0))
    np.testing.assert_array_equal(a.sample(8), b.sample(8))
    assert a.alps == b.alps
