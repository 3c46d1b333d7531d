"""MOPO and Augmented World Models on your own offline dataset, evaluated under changed dynamics.

An offline dataset is one ``.npz`` file: ``obs, action, reward, next_obs`` (float, ``[n, d]`` and
``[n]``), ``terminal, timeout`` (bool, ``[n]``) and a JSON ``metadata`` string naming at least
``env``, ``kind``, ``seed``. ``openended.worldmodels.data.save_dataset`` writes one from your
arrays and checks it; ``load_dataset`` names the field and the file in every error.

Here "your data" come from your own policy: a noisy energy-pumping swing-up controller on the
JAX pendulum (the environment the offline runs evaluate in). The script then trains one
probabilistic ensemble on them, a MOPO policy inside it, and an AugWM policy (DAS augmentation,
thesis eq. 6.12) inside the same ensemble, and evaluates both zero-shot on a grid of masses and
dampings the data never saw, and on an episode whose dynamics change half way. Run it::

    python examples/augwm_own_dataset.py                    # 6 min on a busy 2-core CPU
    python examples/augwm_own_dataset.py --dataset my.npz   # your own file instead
    python examples/augwm_own_dataset.py --epochs 2 --small # a quick look (tests use this)

The same runs on the command line: ``openended mopo --dataset FILE --out DIR`` and ``openended
augwm --dataset FILE --model-from DIR --out DIR2``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from openended.envs.pendulum import Pendulum, make_params
from openended.worldmodels.data import load_dataset, rollout_dataset, save_dataset
from openended.worldmodels.experiment import OfflineRunConfig, train_offline


def my_policy(policy_params, key, obs):
    """Pump energy into the swing (torque along the angular velocity), plus exploration noise.
    ``obs`` is ``[N, 3]``: cos(theta), sin(theta), theta_dot; actions are in [-1, 1]."""
    push = jnp.sign(obs[:, 2:3]) * (obs[:, 0:1] < 0.9)  # swing up, coast near the top
    noise = policy_params["noise"] * jax.random.normal(key, (obs.shape[0], 1))
    return jnp.clip(push + noise, -1.0, 1.0)


def make_my_dataset(path: Path, transitions: int, seed: int = 0) -> Path:
    """Roll the policy out on the default pendulum and save the transitions with metadata."""
    env, params = Pendulum(), make_params(max_steps=200)
    data = rollout_dataset(
        jax.random.key(seed), env, params, my_policy, {"noise": 0.5}, transitions, 8
    )
    meta = {"env": "pendulum", "kind": "energy-pumping", "seed": seed, "dynamics": {}}
    return save_dataset(path, data, meta)


def small(cfg: OfflineRunConfig) -> OfflineRunConfig:
    """A tiny configuration that runs in seconds (for a quick look and the test)."""
    r = dataclasses.replace
    return r(
        cfg,
        ensemble=r(cfg.ensemble, num_members=2, num_elites=2, hidden=(16,), max_epochs=2),
        offline=r(
            cfg.offline,
            rollout_batch=16,
            updates_per_epoch=2,
            sac=r(cfg.offline.sac, hidden=(16,), batch_size=32),
        ),
        eval=r(
            cfg.eval,
            mass_scales=(0.5, 1.0),
            damping_scales=(1.0,),
            episodes=1,
            horizon=20,
            change_episodes=2,
            change_horizon=20,
            context=r(cfg.eval.context, min_steps=5),
        ),
        log_every=1,
        checkpoint_every=1,
    )


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, default=None, help="your .npz (default: make one)")
    p.add_argument("--out", type=Path, default=Path("runs/example-augwm"))
    p.add_argument("--epochs", type=int, default=30, help="offline epochs of each policy")
    p.add_argument("--transitions", type=int, default=20_000)
    p.add_argument("--small", action="store_true", help="tiny networks and evaluation")
    args = p.parse_args(argv)

    dataset = args.dataset
    if dataset is None:
        dataset = make_my_dataset(args.out / "my_data.npz", args.transitions)
    data, meta = load_dataset(dataset)  # the same checks the runs make
    print(f"dataset {dataset}: {meta['size']} transitions, mean reward {data['reward'].mean():.2f}")

    base = OfflineRunConfig(dataset=dataset)
    base = small(base) if args.small else base
    base = dataclasses.replace(base, offline=dataclasses.replace(base.offline, epochs=args.epochs))
    mopo_dir, mopo = train_offline(base, args.out / "mopo", log=print)
    aug_cfg = dataclasses.replace(
        base,
        model_from=mopo_dir,  # the same ensemble: the two differ only in the augmentation
        offline=dataclasses.replace(base.offline, augmentation="das"),
    )
    _, aug = train_offline(aug_cfg, args.out / "augwm", log=print)

    grid = mopo["grid"]
    print("\nzero-shot return on dynamics the data never saw (rows: mass x, cols: damping x)")
    print("            " + "".join(f"{d:>8.2f}" for d in grid["damping_scales"]))
    for name, res in (("MOPO", mopo), ("AugWM", aug)):
        for m, row in zip(grid["mass_scales"], res["grid"]["returns"]):
            print(f"{name:<6} {m:>4.2f}" + "".join(f"{v:>8.1f}" for v in row))
    for name, res in (("MOPO", mopo), ("AugWM", aug)):
        ch = res["change"]
        r = np.asarray(ch["mean_reward"])
        k = ch["change_at"]
        print(
            f"{name}: mean reward per step {r[:k].mean():.3f} before and {r[k:].mean():.3f} after "
            f"mass x{ch['mass']}, damping x{ch['damping']} at step {k}"
        )
    print(f"\nruns: {args.out / 'mopo'}, {args.out / 'augwm'} (eval.json, plots/)")
    return {"mopo": mopo, "augwm": aug}


if __name__ == "__main__":
    main()
