"""Ridge Rider on your own loss: from a saddle, follow each negative-curvature eigenvector of the
Hessian (a "ridge") in both directions, branch again where a ride ends, and collect the
distinct solutions it reaches (thesis sec. 5.4, Algorithm 7).

Your loss is any JAX function of one flat parameter vector, ``loss(theta) -> scalar``; data go
through ``args`` (``loss(theta, *args)``), so one compilation serves many datasets of a shape.
Here it is a tilted multi-well, ``sum_i (theta_i^2 - 1)^2 + c . theta``: 2^dim minima, one per
sign pattern, each with its own loss. Gradient descent from the symmetric point finds one of
them; Ridge Rider, started at the saddle that ``find_mis`` locates, visits them all. Run it::

    python examples/ridge_rider_own_loss.py            # dim 4: 16 minima, seconds on a CPU
    python examples/ridge_rider_own_loss.py --dim 6    # 64 minima
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from openended.diversity.ridge_rider import RidgeRiderConfig, find_mis, ridge_rider


def my_loss(theta, tilt):
    """A tilted multi-well: its minima sit near theta_i = +-1, ordered by the tilt."""
    return jnp.sum((theta**2 - 1.0) ** 2) + jnp.dot(tilt, theta)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dim", type=int, default=4)
    p.add_argument("--iterations", type=int, default=20_000, help="the search's step budget")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)

    tilt = jnp.linspace(0.05, 0.3, args.dim)
    loss = lambda theta: my_loss(theta, tilt)  # noqa: E731 (find_mis takes theta only)
    # the maximally invariant saddle: here the point of zero gradient near the origin
    start = 0.05 * jax.random.normal(jax.random.key(args.seed), (args.dim,))
    mis = find_mis(loss, None, start, steps=2000, lr=1e-2)
    print(
        f"saddle found at |theta| = {float(jnp.linalg.norm(mis)):.3g}, loss {float(loss(mis)):.4f}"
    )

    # descent_only=False: both signs of every ridge, also where the gradient is not exactly 0
    # (the saddle above is found to a tolerance; by default only a saddle's ridges go both ways)
    cfg = RidgeRiderConfig(
        n_ridges=args.dim,
        iterations=args.iterations,
        archive="bfs",
        descent_only=False,
        seed=args.seed,
    )
    res = ridge_rider(my_loss, mis, cfg, args=(tilt,))
    minima = [r for r in res.rides if r.is_minimum]
    signs = {tuple(np.sign(r.theta_solution).astype(int)) for r in minima}
    print(
        f"{len(res.rides)} rides in {res.iterations} steps; {len(minima)} end at minima, "
        f"{len(signs)} distinct of the {2**args.dim}"
    )
    # each minimum is reached along several paths (the ridges taken in another order)
    first: dict[tuple, object] = {}
    for r in sorted(minima, key=lambda r: r.end_loss):
        first.setdefault(tuple(np.sign(r.theta_solution).astype(int)), r)
    print("the distinct minima, lowest loss first (up to 8), and the path to each:")
    for r in list(first.values())[:8]:
        # the branch taken at each branching point: eigenvalue rank and direction
        path = " ".join(f"{rank}{'+' if sign > 0 else '-'}" for rank, sign in r.fingerprint)
        print(f"  loss {r.end_loss:8.4f}  theta {np.round(r.theta_solution, 2)}  path {path}")
    # plain gradient descent from the same saddle finds one minimum only
    descend = lambda _, th: th - 0.01 * jax.grad(loss)(th)  # noqa: E731
    theta = jax.jit(lambda th: jax.lax.fori_loop(0, 2000, descend, th))(mis)
    print(f"gradient descent from the saddle: loss {float(loss(theta)):.4f}, one minimum")
    return {"result": res, "distinct_minima": signs, "dim": args.dim}


if __name__ == "__main__":
    main()
