"""An LSTM scan with a hand-written backward pass that moves the weight gradient out of the loop.

Autodiff of a scanned LSTM accumulates ``dW_h += h_{t-1}^T dz_t`` inside the reverse loop: one
small [H, N] x [N, 4H] matmul per step on top of the ``dz_t W_h^T`` it needs anyway. Here the
reverse loop only carries ``dh, dc`` and emits ``dz_t``; ``dW_h`` is then one large
[H, T*N] x [T*N, 4H] GEMM, which a CPU runs far more efficiently. The forward pass is the usual
one, with the input projection ``x_t W_x + b`` precomputed for all steps by the caller.

Gate order: input, forget, cell, output. ``resets[t]`` zeroes the state before step ``t``.
The gradient is checked against autodiff of the plain scan in ``tests/test_networks.py``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# Scan unrolling, measured on a 2-core CPU at T=256, N=32, H=256 (docs/benchmarks.md).
FORWARD_UNROLL = 4
BACKWARD_UNROLL = 1


def lstm_gates(z: jax.Array, c_prev: jax.Array):
    """The LSTM update from gate pre-activations ``z [..., 4H]``: returns ``(c, h, gates)``."""
    zi, zf, zg, zo = jnp.split(z, 4, axis=-1)
    i, f, g, o = jax.nn.sigmoid(zi), jax.nn.sigmoid(zf), jnp.tanh(zg), jax.nn.sigmoid(zo)
    c = f * c_prev + i * g
    h = o * jnp.tanh(c)
    return c, h, (i, f, g, o)


def _cell(xw_t: jax.Array, w_h: jax.Array, c_prev: jax.Array, h_prev: jax.Array):
    return lstm_gates(xw_t + h_prev @ w_h, c_prev)


def _mask(reset: jax.Array, x: jax.Array) -> jax.Array:
    return jnp.where(reset[:, None], 0.0, x)


def lstm_scan_reference(xw, w_h, resets, c0, h0):
    """Plain scan; autodiff through it is the ground truth for :func:`lstm_scan`."""

    def step(carry, inp):
        c, h = carry
        xw_t, reset = inp
        c, h, _ = _cell(xw_t, w_h, _mask(reset, c), _mask(reset, h))
        return (c, h), h

    (c, h), hs = jax.lax.scan(step, (c0, h0), (xw, resets))
    return hs, (c, h)


def _forward(xw, w_h, resets, c0, h0):
    def step(carry, inp):
        c, h = carry
        xw_t, reset = inp
        c_prev, h_prev = _mask(reset, c), _mask(reset, h)
        c, h, gates = _cell(xw_t, w_h, c_prev, h_prev)
        return (c, h), (h, c_prev, h_prev, c, jnp.concatenate(gates, -1))

    (c, h), (hs, c_prevs, h_prevs, cs, gates) = jax.lax.scan(
        step, (c0, h0), (xw, resets), unroll=FORWARD_UNROLL
    )
    return (hs, (c, h)), (w_h, resets, c_prevs, h_prevs, cs, gates)


@jax.custom_vjp
def lstm_scan(xw, w_h, resets, c0, h0):
    """Run the LSTM over ``xw [T, N, 4H]``; returns ``(hs [T, N, H], (c_T, h_T))``."""
    return _forward(xw, w_h, resets, c0, h0)[0]


def _bwd(res, cotangents):
    w_h, resets, c_prevs, h_prevs, cs, gates = res
    d_hs, (d_c_final, d_h_final) = cotangents
    w_h_t = w_h.T

    def step(carry, inp):
        dc, dh = carry
        d_h_out, reset, c_prev, c, gate = inp
        i, f, g, o = jnp.split(gate, 4, axis=-1)
        dh = dh + d_h_out
        tanh_c = jnp.tanh(c)
        dc = dc + dh * o * (1.0 - tanh_c * tanh_c)
        dz = jnp.concatenate(
            [
                dc * g * i * (1.0 - i),
                dc * c_prev * f * (1.0 - f),
                dc * i * (1.0 - g * g),
                dh * tanh_c * o * (1.0 - o),
            ],
            axis=-1,
        )
        # Through the reset mask: a reset step's previous state was zeros, not the carry.
        dh_prev = _mask(reset, dz @ w_h_t)
        dc_prev = _mask(reset, dc * f)
        return (dc_prev, dh_prev), dz

    (dc0, dh0), dz = jax.lax.scan(
        step,
        (d_c_final, d_h_final),
        (d_hs, resets, c_prevs, cs, gates),
        reverse=True,
        unroll=BACKWARD_UNROLL,
    )
    hdim = h_prevs.shape[-1]
    d_w_h = h_prevs.reshape(-1, hdim).T @ dz.reshape(-1, dz.shape[-1])
    d_resets = None if resets.dtype == bool else jnp.zeros_like(resets)
    return dz, d_w_h, d_resets, dc0, dh0


lstm_scan.defvjp(lambda *a: _forward(*a), _bwd)
