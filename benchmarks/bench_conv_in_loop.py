"""Why the maze encoders use ``PatchConv``: XLA's CPU convolution gradient inside control flow.

Times one gradient of a maze-sized actor-critic loss (3x3 VALID conv 16 over the 5x5x3 view,
direction embedding, LSTM 256 over 256 steps x 32 envs, 32-unit heads) with the encoder's conv
written either as ``nn.Conv`` or as ``openended.rl.networks.PatchConv`` (patches + one matmul,
same parameters), each at the top level of a jitted function and inside a ``lax.cond`` and a
length-1 ``lax.scan`` body, which is where a training loop puts it (every PPO update runs
inside the epoch scan, and every UED step inside ``train_chunk``'s scan and a branch cond).

    .venv/bin/python benchmarks/bench_conv_in_loop.py [--reps 7]

Prints the best-of-reps seconds per gradient and the in-loop / top-level ratio per variant.

``--net carracing`` times the CarRacing student instead (dcd's six-conv CNN with strided
layers on 96x96x12 pixels, ``ued.carracing_train.BetaCNN``, against the same network with
``nn.Conv``): one PPO minibatch step (the gradient of its loss on 125 samples and an Adam
step) at the top level, and one PPO epoch (4 such steps) as the update runs it, inside a
``lax.scan`` and with the scan unrolled.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import append_result, machine_info  # noqa: E402
from openended.rl.networks import PatchConv, ResetLSTM  # noqa: E402
from openended.ued.carracing_train import CNN_LAYERS  # noqa: E402

T, N, H = 256, 32, 256


class Net(nn.Module):
    patch: bool

    @nn.compact
    def __call__(self, carry, image, direction, resets):
        if self.patch:
            x = PatchConv(16, name="Conv_0")(image)
        else:
            x = nn.Conv(16, kernel_size=(3, 3), padding="VALID", name="Conv_0")(image)
        x = nn.relu(x.reshape(*x.shape[:-3], -1))
        x = jnp.concatenate([x, nn.Dense(5)(jax.nn.one_hot(direction, 4))], -1)
        _, y = ResetLSTM(H, "flax")(carry, x, resets)
        logits = nn.Dense(3)(nn.relu(nn.Dense(32)(y)))
        value = nn.Dense(1)(nn.relu(nn.Dense(32)(y)))[..., 0]
        return logits, value


def best_of(fn, args, reps: int) -> float:
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return min(times)


class NativeBetaCNN(nn.Module):
    """``BetaCNN`` with flax's ``nn.Conv``: the same parameter tree and outputs (it is run with
    ``BetaCNN``'s parameters, so its own initialisers are never used)."""

    @nn.compact
    def __call__(self, obs):
        x = obs.astype(jnp.float32) / 128.0 - 1.0
        for ch, k, s in CNN_LAYERS:
            x = nn.relu(nn.Conv(ch, (k, k), (s, s), padding="VALID")(x))
        x = x.reshape(x.shape[0], -1)
        h = nn.relu(nn.Dense(100)(x))
        alpha = 1.0 + nn.softplus(nn.Dense(3)(h))
        beta = 1.0 + nn.softplus(nn.Dense(3)(h))
        return alpha, beta, nn.Dense(1)(nn.relu(nn.Dense(100)(x)))[:, 0]


def carracing_rows(reps: int) -> list[dict]:
    from flax.training.train_state import TrainState

    from openended.rl.ppo import make_optimizer
    from openended.ued.carracing_train import BetaCNN, CarRacingConfig, beta_ppo_loss

    cfg = CarRacingConfig().ppo
    n, mb = 500, 125  # one update's batch at 4 envs x 125 steps, dcd's 4 minibatches
    k = jax.random.split(jax.random.PRNGKey(0), 2)
    obs = jax.random.randint(k[0], (n, 96, 96, 12), 0, 256).astype(jnp.uint8)
    batch = {
        "obs": obs,
        "action": jax.random.uniform(k[1], (n, 3), minval=0.05, maxval=0.95),
        "log_prob": jnp.zeros(n),
        "value": jnp.zeros(n),
        "advantage": jnp.linspace(-1.0, 1.0, n),
        "target": jnp.ones(n),
    }
    perm = jax.random.permutation(jax.random.PRNGKey(2), n).reshape(-1, mb)
    params = BetaCNN().init(jax.random.PRNGKey(1), obs[:1])
    grad_fn = jax.value_and_grad(beta_ppo_loss, has_aux=True)

    def step(st, idx):
        (_, m), g = grad_fn(st.params, st.apply_fn, jax.tree.map(lambda a: a[idx], batch), cfg)
        return st.apply_gradients(grads=g), m["loss/total"]

    rows = []
    for name, net in (("nn.Conv", NativeBetaCNN()), ("PatchConv", BetaCNN())):
        state = TrainState.create(apply_fn=net.apply, params=params, tx=make_optimizer(cfg))
        variants = {
            "one minibatch step, top level": jax.jit(lambda st: step(st, perm[0])[0].params),
            "one epoch (4 minibatches), lax.scan": jax.jit(
                lambda st: jax.lax.scan(step, st, perm)[0].params
            ),
            "one epoch (4 minibatches), scan unrolled": jax.jit(
                lambda st: jax.lax.scan(step, st, perm, unroll=True)[0].params
            ),
        }
        for where, fn in variants.items():
            t = best_of(fn, (state,), reps)
            rows.append({"net": "carracing", "conv": name, "where": where, "seconds": t})
            print(f"{name:10s} {where:42s} {t:.3f} s", flush=True)
    return rows


def maze_rows(reps: int) -> list[dict]:
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    image = jax.random.bernoulli(k[0], 0.3, (T, N, 5, 5, 3)).astype(jnp.float32)
    direction = jax.random.randint(k[1], (T, N), 0, 4)
    resets = jax.random.bernoulli(k[2], 0.01, (T, N))
    actions = jax.random.randint(k[3], (T, N), 0, 3)
    carry = (jnp.zeros((N, H)), jnp.zeros((N, H)))

    rows = []
    for patch in (False, True):
        net = Net(patch)
        params = net.init(jax.random.PRNGKey(1), carry, image, direction, resets)

        def loss(p, net=net):
            logits, value = net.apply(p, carry, image, direction, resets)
            logp = jnp.take_along_axis(jax.nn.log_softmax(logits), actions[..., None], -1)
            return -logp.mean() + 0.5 * (value**2).mean()

        grad = jax.grad(loss)
        variants = {
            "top level": jax.jit(grad),
            "inside lax.cond": jax.jit(lambda p, g=grad: jax.lax.cond(True, g, lambda q: q, p)),
            "inside lax.scan (length 1)": jax.jit(
                lambda p, g=grad: jax.lax.scan(lambda c, _: (g(c), None), p, None, 1)[0]
            ),
        }
        times = {name: best_of(fn, (params,), reps) for name, fn in variants.items()}
        conv = "PatchConv" if patch else "nn.Conv"
        for name, t in times.items():
            rows.append(
                {"conv": conv, "where": name, "seconds": t, "ratio": t / times["top level"]}
            )
            print(f"{conv:10s} {name:28s} {t:.3f} s  ({t / times['top level']:.2f}x top level)")

    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--net", choices=("maze", "carracing"), default="maze")
    ap.add_argument("--no-save", action="store_true")
    args = ap.parse_args(argv)
    rows = carracing_rows(args.reps) if args.net == "carracing" else maze_rows(args.reps)
    result = {"machine": machine_info({"ours": ("flax",)}), "rows": rows}
    if not args.no_save:
        append_result("conv_in_loop", result)
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
