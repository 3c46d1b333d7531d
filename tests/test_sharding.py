"""The training step sharded over two (forced) host devices equals the single-device step."""

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import dataclasses, os, jax, numpy as np
    cache = os.environ.get("OPENENDED_JAX_CACHE", os.path.expanduser("~/.cache/openended-jax"))
    jax.config.update("jax_compilation_cache_dir", cache)  # as tests/conftest.py does
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    from openended.ued.config import TrainConfig, UEDConfig
    from openended.ued.train import UEDTrainer
    assert len(jax.devices()) == 2, jax.devices()
    cfg = TrainConfig(algo="plr", num_envs=4, num_steps=8, maze_size=5, max_episode_steps=6,
                      network="mlp", hidden_size=8, curve_every=0,
                      ued=UEDConfig(max_walls=3, buffer_size=8, min_fill=0.5))
    out = {}
    for shard in (True, False):
        tr = UEDTrainer(dataclasses.replace(cfg, shard_envs=shard))
        state = tr.init(jax.random.PRNGKey(0))
        compiled = tr.train_chunk.lower(state, 3).compile()
        hlo = compiled.as_text()
        state, m = compiled(state)
        out[shard] = (jax.device_get(state.train_state.params), jax.device_get(m), hlo)
    (p1, m1, hlo1), (p0, m0, hlo0) = out[True], out[False]
    assert "all-reduce" in hlo1 and "all-reduce" not in hlo0  # the sharded one communicates
    for a, b in zip(jax.tree.leaves(p1), jax.tree.leaves(p0)):
        np.testing.assert_allclose(a, b, rtol=2e-4, atol=2e-6)
    np.testing.assert_array_equal(m1["branch"], m0["branch"])
    np.testing.assert_allclose(m1["loss/total"], m0["loss/total"], rtol=1e-4, atol=1e-6)
    print("OK")
    """
)


def test_sharded_training_step_equals_the_single_device_step():
    env = {
        **os.environ,
        "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2",
    }
    env["JAX_PLATFORMS"] = "cpu"
    res = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr[-3000:]
