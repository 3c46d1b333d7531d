"""Actor-critic networks with one calling convention, recurrent or not.

Every network is called as ``net.apply(params, hidden, obs, done) -> (hidden, logits, value)``
with time-major inputs ``[T, N, ...]``. ``done[t]`` marks that ``obs[t]`` starts a new episode,
so a recurrent network resets its state there. A feed-forward network carries a dummy hidden
state, which lets one rollout function and one PPO loss serve both.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from openended.checks import is_integer
from openended.rl.lstm import lstm_gates, lstm_scan


def forget_bias_init(h_dim: int):
    """Bias for the 4H gate pre-activations with the forget gate at 1 (remember by default)."""

    def init(key, shape, dtype=jnp.float32):
        return jnp.zeros(shape, dtype).at[h_dim : 2 * h_dim].set(1.0)

    return init


class FusedLSTMCell(nn.Module):
    """LSTM cell with a single matmul for all four gates over the concatenated [x, h].

    One [in + H, 4H] matmul keeps the scan body to one GEMM per step, which is what bounds the
    PPO update on a CPU. Gate order: input, forget, cell, output; forget bias starts at 1.
    """

    features: int

    @nn.compact
    def __call__(
        self, carry: tuple[jax.Array, jax.Array], x: jax.Array
    ) -> tuple[tuple[jax.Array, jax.Array], jax.Array]:
        c, h = carry
        dense = nn.Dense(4 * self.features, bias_init=forget_bias_init(self.features), name="gates")
        c, h, _ = lstm_gates(dense(jnp.concatenate([x, h], -1)), c)
        return (c, h), h


class HoistedLSTMCell(nn.Module):
    """Recurrent half of an LSTM whose input projection was computed for all steps at once.

    ``x`` here is already ``W_x x_t + b`` (4H wide), so the scan body is one [N, H] x [H, 4H]
    matmul; the input matmul becomes a single large GEMM over all T*N rows, which a CPU runs far
    more efficiently than T small ones.
    """

    features: int

    @nn.compact
    def __call__(
        self, carry: tuple[jax.Array, jax.Array], x: jax.Array
    ) -> tuple[tuple[jax.Array, jax.Array], jax.Array]:
        c, h = carry
        c, h, _ = lstm_gates(
            x + nn.Dense(4 * self.features, use_bias=False, name="recurrent")(h), c
        )
        return (c, h), h


LSTM_CELLS = {
    "hoisted": HoistedLSTMCell,
    "fused": FusedLSTMCell,
    "flax": nn.LSTMCell,
    "flax-optimized": nn.OptimizedLSTMCell,
}


class ResetLSTM(nn.Module):
    """Scan an LSTM cell over time, zeroing the state wherever a new episode starts."""

    features: int
    cell: str = "hoisted"
    unroll: int = 1

    @nn.compact
    def __call__(
        self, carry: tuple[jax.Array, jax.Array], xs: jax.Array, resets: jax.Array
    ) -> tuple[tuple[jax.Array, jax.Array], jax.Array]:
        if self.cell in ("hoisted", "hoisted-vjp"):
            h_dim = self.features
            xs = nn.Dense(4 * h_dim, bias_init=forget_bias_init(h_dim), name="input")(xs)
        if self.cell == "hoisted-vjp":
            w_h = self.param("recurrent_kernel", nn.initializers.lecun_normal(), (h_dim, 4 * h_dim))
            hs, carry = lstm_scan(xs, w_h, resets, *carry)
            return carry, hs

        def step(cell, carry, inputs):
            x, reset = inputs
            carry = jax.tree.map(lambda s: jnp.where(reset[:, None], 0.0, s), carry)
            return cell(carry, x)

        scan = nn.scan(
            step,
            variable_broadcast="params",
            split_rngs={"params": False},
            in_axes=0,
            out_axes=0,
            unroll=self.unroll,
        )
        return scan(LSTM_CELLS[self.cell](self.features), carry, (xs, resets))


class PatchConv(nn.Module):
    """A VALID 2-D convolution written as patch extraction plus one matmul.

    Same parameters (``kernel [kh, kw, C_in, C_out]``, ``bias``), initialisers and outputs as
    ``nn.Conv(padding="VALID")`` with the same ``strides``. On XLA's CPU backend (jax 0.10.2)
    the gradient of the native convolution is slow inside a ``lax.scan`` or ``lax.cond`` body,
    which is where every training loop puts it: ~0.13 s more per PPO epoch at the maze config,
    ~15x slower for the CarRacing CNN's strided layers; the matmul form runs at the same speed
    everywhere (docs/benchmarks.md, "Where the time goes", and ``bench_conv_in_loop.py``).
    """

    features: int
    kernel_size: tuple[int, int] = (3, 3)
    strides: tuple[int, int] = (1, 1)
    kernel_init: Any = nn.initializers.lecun_normal()
    bias_init: Any = nn.initializers.zeros_init()

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for name, pair in (("kernel_size", self.kernel_size), ("strides", self.strides)):
            if len(pair) != 2 or not all(is_integer(v) and v >= 1 for v in pair):
                raise ValueError(f"PatchConv {name}={pair!r} is invalid: allowed two integers >= 1")
        (kh, kw), (sh, sw) = self.kernel_size, self.strides
        if x.ndim < 3 or x.shape[-3] < kh or x.shape[-2] < kw:
            raise ValueError(
                f"PatchConv input shape={x.shape} is invalid: allowed [..., H, W, C] with "
                f"H >= {kh} and W >= {kw} (kernel_size {self.kernel_size}, VALID padding)"
            )
        c_in = x.shape[-1]
        kernel = self.param("kernel", self.kernel_init, (kh, kw, c_in, self.features))
        bias = self.param("bias", self.bias_init, (self.features,))
        h, w = (x.shape[-3] - kh) // sh + 1, (x.shape[-2] - kw) // sw + 1
        patches = jnp.stack(
            [
                x[..., i : i + sh * (h - 1) + 1 : sh, j : j + sw * (w - 1) + 1 : sw, :]
                for i in range(kh)
                for j in range(kw)
            ],
            axis=-2,
        )  # [..., h, w, kh*kw, C_in], patch order matching the kernel's row-major layout
        k = kernel.reshape(kh * kw, c_in, self.features)
        return jnp.einsum("...pc,pco->...o", patches, k) + bias


class MazeEncoder(nn.Module):
    """Conv over the egocentric view plus a learned embedding of the direction (maze peers)."""

    @nn.compact
    def __call__(self, obs: Any) -> jax.Array:
        img = PatchConv(16, name="Conv_0")(obs.image)
        img = nn.relu(img.reshape(*img.shape[:-3], -1))
        direction = nn.Dense(5)(jax.nn.one_hot(obs.agent_dir, 4))
        return jnp.concatenate([img, direction], axis=-1)


class GridEncoder(nn.Module):
    """Conv over a whole-level image plus an auxiliary vector (``obs.aux``): the inputs of a
    teacher that builds levels cell by cell (time step, noise) or of a fully observed grid."""

    @nn.compact
    def __call__(self, obs: Any) -> jax.Array:
        img = PatchConv(16, name="Conv_0")(obs.image)
        img = nn.relu(img.reshape(*img.shape[:-3], -1))
        return jnp.concatenate([img, obs.aux], axis=-1)


ENCODERS = {"maze": MazeEncoder, "grid": GridEncoder}


class FlatEncoder(nn.Module):
    """For vector observations: flatten whatever trailing dims there are."""

    @nn.compact
    def __call__(self, obs: Any) -> jax.Array:
        return obs


def _head(x: jax.Array, width: int, out: int, scale: float) -> jax.Array:
    x = nn.relu(nn.Dense(width, kernel_init=nn.initializers.orthogonal(np.sqrt(2)))(x))
    return nn.Dense(out, kernel_init=nn.initializers.orthogonal(scale))(x)


class ActorCritic(nn.Module):
    """Encoder -> (optional LSTM | MLP torso) -> policy logits and value."""

    num_actions: int
    encoder: str = "maze"  # "maze" | "grid" | "flat"
    recurrent: bool = True
    hidden_size: int = 256
    head_size: int = 32
    cell: str = "hoisted"
    unroll: int = 1

    @nn.compact
    def __call__(self, hidden: Any, obs: Any, done: jax.Array) -> tuple[Any, jax.Array, jax.Array]:
        emb = ENCODERS.get(self.encoder, FlatEncoder)()(obs)
        if self.recurrent:
            hidden, emb = ResetLSTM(self.hidden_size, self.cell, self.unroll)(hidden, emb, done)
        else:
            emb = nn.tanh(nn.Dense(self.hidden_size)(emb))
            emb = nn.tanh(nn.Dense(self.hidden_size)(emb))
        logits = _head(emb, self.head_size, self.num_actions, 0.01)
        value = _head(emb, self.head_size, 1, 1.0)[..., 0]
        return hidden, logits, value

    def initial_hidden(self, batch: int) -> Any:
        if self.recurrent:
            z = jnp.zeros((batch, self.hidden_size), jnp.float32)
            return (z, z)
        return jnp.zeros((batch, 1), jnp.float32)
