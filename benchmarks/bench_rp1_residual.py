"""Algorithm 9's residual (eq. 6.5) on HalfCheetah data for a range of delta: what delta lets the
thesis' alpha = 0.0005 fire (issue 14).

Data: ``--init`` random episodes of 100 steps (uniform actions, as RP1's N_0), then ``--new``
further episodes alternating full-range and half-range uniform actions; each new episode is
scored against the active subspace of all data before it and then appended, as
``rp1._collect_round`` does. Reports per delta the subspace size k, residual quantiles and the
share of episodes whose residual is below alpha (the stopping probability per episode).

    nice -n 5 env PYTHONPATH=src python benchmarks/bench_rp1_residual.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402

from common import REPO, machine_info, print_table  # noqa: E402
from openended.envs.mujoco import MujocoDynamicsEnv  # noqa: E402
from openended.runs import write_json  # noqa: E402
from openended.worldmodels.rp1 import RP1Config, active_subspace, residual  # noqa: E402

OUT = REPO / "benchmarks" / "results" / "rp1_residual.json"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--deltas", type=float, nargs="+", default=[1e-2, 3e-3, 1e-3, 5e-4, 3e-4, 1e-4])
    ap.add_argument("--init", type=int, default=10)
    ap.add_argument("--new", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-velocity-state", action="store_true")
    args = ap.parse_args()
    alpha = RP1Config().alpha
    env = MujocoDynamicsEnv(
        "halfcheetah", seed=args.seed, velocity_state=not args.no_velocity_state
    )
    rng = np.random.default_rng(args.seed)

    def episode(scale: float) -> np.ndarray:
        obs, xs = env.reset(seed=int(rng.integers(2**30))), []
        for _ in range(100):
            a = np.clip(rng.uniform(-1, 1, env.act_dim) * scale, -1, 1)
            xs.append(np.concatenate([obs, a]))
            obs, *_ = env.step(a)
        return np.asarray(xs)

    x0 = np.concatenate([episode(1.0) for _ in range(args.init)])
    new = [episode(1.0 if i % 2 else 0.5) for i in range(args.new)]
    rows, res = [], {}
    for delta in args.deltas:
        x, r, ks = x0, [], []
        for v in new:
            u = active_subspace(x, delta)
            ks.append(u.shape[1])
            r.append(residual(u, v))
            x = np.concatenate([x, v])
        q = np.percentile(r, [10, 50, 90])
        below = float(np.mean(np.asarray(r) < alpha))
        res[str(delta)] = {"k": ks, "residuals": r, "below_alpha": below}
        rows.append(
            [f"{delta:g}", f"{min(ks)}-{max(ks)}", *[f"{v:.5f}" for v in q], f"{below:.2f}"]
        )
    print_table(["delta", "k", "p10", "median", "p90", f"share < alpha={alpha:g}"], rows)
    write_json(
        OUT,
        {
            "dim": int(x0.shape[1]),
            "alpha": alpha,
            "deltas": res,
            "args": vars(args),
            **{"machine": machine_info()},
        },
    )


if __name__ == "__main__":
    main()
