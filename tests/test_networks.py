"""LSTM implementations: the hand-written backward pass equals autodiff; cells agree in shape."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from openended.rl.lstm import lstm_scan, lstm_scan_reference
from openended.rl.networks import ActorCritic, PatchConv


def test_custom_vjp_lstm_matches_autodiff():
    T, N, H = 7, 5, 8
    k = jax.random.split(jax.random.PRNGKey(0), 6)
    xw = jax.random.normal(k[0], (T, N, 4 * H))
    w_h = jax.random.normal(k[1], (H, 4 * H)) * 0.3
    resets = jax.random.bernoulli(k[2], 0.25, (T, N)).at[0].set(True)
    c0, h0 = jax.random.normal(k[3], (N, H)), jax.random.normal(k[4], (N, H))
    weights = jax.random.normal(k[5], (T, N, H))

    def loss(fn, xw, w_h, c0, h0):
        hs, (c, h) = fn(xw, w_h, resets, c0, h0)
        return jnp.sum(jnp.sin(hs) * weights) + jnp.sum(c**2) + jnp.sum(h)

    ours = jax.grad(lambda *a: loss(lstm_scan, *a), argnums=(0, 1, 2, 3))(xw, w_h, c0, h0)
    ref = jax.grad(lambda *a: loss(lstm_scan_reference, *a), argnums=(0, 1, 2, 3))(xw, w_h, c0, h0)
    for a, b in zip(ours, ref):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    out_a = lstm_scan(xw, w_h, resets, c0, h0)
    out_b = lstm_scan_reference(xw, w_h, resets, c0, h0)
    for a, b in zip(jax.tree.leaves(out_a), jax.tree.leaves(out_b)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    # Resetting at t=0 makes the initial state irrelevant.
    assert np.abs(ours[2]).max() == 0 and np.abs(ours[3]).max() == 0


@pytest.mark.parametrize("cell", ["hoisted-vjp", "hoisted", "fused", "flax"])
def test_recurrent_state_resets_at_episode_start(cell):
    from openended.envs.maze import MazeObs

    net = ActorCritic(num_actions=3, hidden_size=16, cell=cell)
    T, N = 4, 2
    obs = MazeObs(
        image=jax.random.uniform(jax.random.PRNGKey(1), (T, N, 5, 5, 3)),
        agent_dir=jnp.zeros((T, N), jnp.int32),
    )
    start = jnp.zeros((T, N), bool).at[0].set(True).at[2, 0].set(True)
    params = net.init(jax.random.PRNGKey(0), net.initial_hidden(N), obs, start)
    _, logits, value = net.apply(params, net.initial_hidden(N), obs, start)
    assert logits.shape == (T, N, 3) and value.shape == (T, N)
    # Env 0 restarts at t=2, so its outputs from t=2 equal a fresh run on obs[2:].
    _, logits2, _ = net.apply(
        params, net.initial_hidden(N), jax.tree.map(lambda x: x[2:], obs), start[2:].at[0].set(True)
    )
    np.testing.assert_allclose(logits[2:, 0], logits2[:, 0], rtol=1e-5, atol=1e-6)
    assert not np.allclose(logits[2:, 1], logits2[:, 1])  # env 1 did not restart


@pytest.mark.parametrize(
    "shape, kernel, strides",
    [
        ((4, 5, 5, 3), (3, 3), (1, 1)),
        ((2, 3, 9, 7, 3), (3, 3), (1, 1)),
        ((2, 12, 11, 4), (4, 4), (2, 2)),  # the CarRacing CNN's first layer, odd sizes
        ((2, 9, 10, 2), (3, 2), (2, 3)),
    ],
)
def test_patch_conv_equals_native_valid_conv(shape, kernel, strides):
    """Same parameter tree and init as ``nn.Conv(padding="VALID")``, same outputs and gradients."""
    import flax.linen as nn

    x = jax.random.normal(jax.random.PRNGKey(0), shape)
    native = nn.Conv(16, kernel_size=kernel, strides=strides, padding="VALID")
    ours = PatchConv(16, kernel, strides)
    params = native.init(jax.random.PRNGKey(1), x)
    ours_init = ours.init(jax.random.PRNGKey(1), x)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(ours_init)):
        np.testing.assert_array_equal(a, b)
    out = ours.apply(params, x)
    assert out.shape == native.apply(params, x).shape
    np.testing.assert_allclose(out, native.apply(params, x), atol=1e-5)

    def loss(mod):
        return lambda p: jnp.sum(jnp.sin(mod.apply(p, x)))

    g_native = jax.grad(loss(native))(params)
    g_ours = jax.grad(loss(ours))(params)
    for a, b in zip(jax.tree.leaves(g_native), jax.tree.leaves(g_ours)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize(
    "kernel, strides, shape, match",
    [
        ((3, 3), (0, 1), (1, 5, 5, 2), r"strides=\(0, 1\) is invalid: allowed two integers >= 1"),
        ((3, 3), (2,), (1, 5, 5, 2), r"strides=\(2,\) is invalid: allowed two integers >= 1"),
        ((0, 3), (1, 1), (1, 5, 5, 2), r"kernel_size=\(0, 3\) is invalid: allowed two integers"),
        ((3, 3), (True, 1), (1, 5, 5, 2), r"strides=\(True, 1\) is invalid"),
        ((3, 3), (1, 1), (1, 2, 5, 2), r"shape=\(1, 2, 5, 2\) is invalid: .* H >= 3 and W >= 3"),
    ],
)
def test_patch_conv_rejects_bad_geometry(kernel, strides, shape, match):
    """A stride of 0 used to die in a ZeroDivisionError that named nothing; an input smaller
    than the kernel has no VALID output. Each error names the bad value."""
    with pytest.raises(ValueError, match=match):
        PatchConv(4, kernel, strides).init(jax.random.PRNGKey(0), jnp.zeros(shape))
