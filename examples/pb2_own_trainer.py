"""PB2 on a trainer you write: the in-JAX population runner tunes your hyperparameters on the fly.

A trainer is two pure functions (the ``Trainer`` protocol of ``openended.autorl.population``):

- ``init(key, hparams) -> state``: one agent's state; a flax ``struct.dataclass`` with a ``key``
  field (an exploit copies everything an agent carries except its key);
- ``train(state, hparams, n_steps) -> (state, metrics)``: ``n_steps`` of training; ``metrics``
  holds ``"score"`` (higher is better), the number the scheduler ranks agents by.

``hparams`` is a dict of scalar arrays inside ``train``, so new values never recompile. The
runner vmaps ``train`` over the population and jits it; every ``t_ready`` steps PB2 replaces the
worst quarter of the agents with copies of the best (weights and optimiser state) and picks
their new hyperparameters with a time-varying GP bandit.

Here the trainer is SGD with momentum on a noisy least-squares problem, tuning the learning
rate and the momentum. Run it::

    python examples/pb2_own_trainer.py              # 20 rounds, about a minute on 2 cores
    python examples/pb2_own_trainer.py --method pbt # the same with PBT's random perturbations
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from openended.autorl.population import PopulationRunner
from openended.autorl.schedulers import Scheduler, SchedulerConfig
from openended.autorl.space import SearchSpace

DIM, BATCH = 16, 32


@struct.dataclass
class SGDState:
    w: jax.Array  # the weights
    v: jax.Array  # the momentum buffer
    key: jax.Array  # this agent's own randomness (never copied by an exploit)


class LeastSquaresSGD:
    """SGD with momentum on y = X w* + noise; the score is minus the held-out loss."""

    hparam_names = ("lr", "momentum")

    def __init__(self, seed: int = 0):
        k_w, k_x = jax.random.split(jax.random.key(seed))
        self.w_true = jax.random.normal(k_w, (DIM,))
        self.x_val = jax.random.normal(k_x, (256, DIM)) * jnp.linspace(0.1, 3.0, DIM)
        self.y_val = self.x_val @ self.w_true

    def init(self, key, hparams):
        return SGDState(w=jnp.zeros(DIM), v=jnp.zeros(DIM), key=key)

    def loss(self, w, x, y):
        return jnp.mean((x @ w - y) ** 2)

    def train(self, state, hparams, n_steps):
        def step(s, _):
            key, k_x, k_n = jax.random.split(s.key, 3)
            x = jax.random.normal(k_x, (BATCH, DIM)) * jnp.linspace(0.1, 3.0, DIM)
            y = x @ self.w_true + 0.1 * jax.random.normal(k_n, (BATCH,))
            g = jax.grad(self.loss)(s.w, x, y)
            g = g / jnp.maximum(1.0, jnp.linalg.norm(g))  # clipped, so large rates stay finite
            v = hparams["momentum"] * s.v + g
            return s.replace(w=s.w - hparams["lr"] * v, v=v, key=key), None

        state, _ = jax.lax.scan(step, state, None, length=n_steps)
        val = self.loss(state.w, self.x_val, self.y_val)
        return state, {"score": -val, "val_loss": val}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--method", default="pb2", help="pb2 | pb2-mix | pbt | random | asha ...")
    p.add_argument("--population", type=int, default=4)
    p.add_argument("--rounds", type=int, default=20)
    p.add_argument("--t-ready", type=int, default=10, help="training steps between decisions")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    space = SearchSpace.from_dict({"lr": (1e-3, 1.0, "log"), "momentum": (0.0, 0.95)})
    cfg = SchedulerConfig(method=args.method, population=args.population, num_rounds=args.rounds)
    runner = PopulationRunner(LeastSquaresSGD(args.seed), Scheduler(space, cfg), args.t_ready)

    def show(rec):
        best = int(np.nanargmax(rec.scores))
        hp = {k: v[best] for k, v in rec.hparams.items()}
        print(
            f"round {rec.round:3d}  best val loss {-rec.scores[best]:.4f}  "
            f"(agent {best}: lr {hp['lr']:.4f}, momentum {hp['momentum']:.2f})  "
            f"replaced {[b for b, e in enumerate(rec.explored) if e]}"
        )

    res = runner.run(jax.random.key(args.seed), args.rounds, callback=show)
    best = res.best_agent
    # the schedule the best agent followed: its lineage back through the exploits (after
    # round r, agent b went on from agent history[r].parents[b]'s weights)
    lineage, agent = [], best
    for r in range(len(res.history) - 1, -1, -1):
        rec = res.history[r]
        lineage.append((r, rec.hparams["lr"][agent], rec.hparams["momentum"][agent]))
        if r > 0:
            agent = res.history[r - 1].parents[agent]
    lineage.reverse()
    print(f"\nschedule of the final best agent ({best}), round: (lr, momentum):")
    print("  " + ", ".join(f"{r}: ({lr:.3g}, {m:.2f})" for r, lr, m in lineage))
    final = -res.history[-1].scores[best]
    print(f"final best held-out loss {final:.4f}")
    return {"history": res.history, "lineage": lineage, "final_loss": final}


if __name__ == "__main__":
    main()
