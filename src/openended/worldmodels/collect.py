"""Real-environment data collection for model-based exploration: whole episodes of a Gaussian
policy (sampled or deterministic, with optional extra action noise) and of uniform actions, on
a functional JAX environment or a host-side one (gymnasium MuJoCo)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.rl.gaussian import GaussianActorCritic, gaussian_sample

# -- real-environment collection (JAX environments) -------------------------------------------


def make_collector(env: Any, params: Any, net: GaussianActorCritic, act_dim: int):
    """``collect(key, policy_params, noise, deterministic) -> one episode`` as numpy arrays."""
    horizon = params.max_steps
    hidden0 = net.initial_hidden(1)

    @jax.jit
    def run(key, policy_params, noise, deterministic):
        k0, ks = jax.random.split(key)
        obs, state = env.reset(k0, params)

        def step(c, k):
            obs, state = c
            k_a, k_n, k_e = jax.random.split(k, 3)
            _, (mean, log_std), _ = net.apply(policy_params, hidden0, obs[None, None], None)
            mean, log_std = mean[0, 0], log_std[0, 0]
            a = jnp.where(deterministic, mean, gaussian_sample(k_a, mean, log_std))
            a = jnp.clip(a + noise * jax.random.normal(k_n, a.shape), -1, 1)
            nxt, state, r, _, info = env.step(k_e, state, a, params)
            return (nxt, state), (obs, a, r, nxt, info["terminal"])

        _, (o, a, r, o2, term) = jax.lax.scan(step, (obs, state), jax.random.split(ks, horizon))
        return o, a, r, o2, term

    def collect(key, policy_params, noise=0.0, deterministic=False):
        out = jax.device_get(run(key, policy_params, jnp.float32(noise), deterministic))
        return dict(zip(("obs", "action", "reward", "next_obs", "terminal"), out, strict=True))

    def uniform(key, n_steps):
        eps = []
        keys = jax.random.split(key, -(-n_steps // horizon))
        for k in keys:
            k1, k2 = jax.random.split(k)
            eps.append(_uniform_episode(k1, k2))
        return {f: np.concatenate([e[f] for e in eps])[:n_steps] for f in eps[0]}

    @jax.jit
    def _uniform_run(k1, k2):
        obs, state = env.reset(k1, params)

        def step(c, k):
            obs, state = c
            ka, ke = jax.random.split(k)
            a = jax.random.uniform(ka, (act_dim,), minval=-1, maxval=1)
            nxt, state, r, _, info = env.step(ke, state, a, params)
            return (nxt, state), (obs, a, r, nxt, info["terminal"])

        _, out = jax.lax.scan(step, (obs, state), jax.random.split(k2, horizon))
        return out

    def _uniform_episode(k1, k2):
        out = jax.device_get(_uniform_run(k1, k2))
        return dict(zip(("obs", "action", "reward", "next_obs", "terminal"), out, strict=True))

    return collect, uniform


# -- real-environment collection (host-side environments: gymnasium MuJoCo) ---------------------


def make_host_collector(env: Any, net: GaussianActorCritic, act_dim: int, horizon: int):
    """The interface of :func:`make_collector` for a host-side env (``reset(seed) -> obs``,
    ``step(action) -> (obs, reward, terminated, truncated)``, actions in ``[-1, 1]``), e.g.
    :class:`openended.envs.mujoco.MujocoDynamicsEnv`.

    An episode ends at termination, truncation or ``horizon`` steps, so episodes can be shorter
    than ``horizon``. The reset seed and all action noise of an episode are drawn from its key up
    front (one device call per episode, not per step); the policy is one jitted call per step.
    """
    if horizon < 1:
        raise ValueError(f"horizon={horizon!r} is invalid: must be >= 1")
    hidden0 = net.initial_hidden(1)

    @jax.jit
    def policy_dist(policy_params, obs):
        _, (mean, log_std), _ = net.apply(policy_params, hidden0, obs[None, None], None)
        return mean[0, 0], log_std[0, 0]

    @jax.jit
    def episode_noise(key):
        k_seed, k_n = jax.random.split(key)
        seed = jax.random.randint(k_seed, (), 0, 2**31 - 1)
        return seed, jax.random.normal(k_n, (2, horizon, act_dim))

    def run(key, choose):
        seed, eps = jax.device_get(episode_noise(key))
        obs = env.reset(seed=int(seed))
        out: dict[str, list] = {f: [] for f in ("obs", "action", "reward", "next_obs", "terminal")}
        for t in range(horizon):
            a = np.clip(choose(obs, eps[:, t]), -1.0, 1.0).astype(np.float32)
            nxt, r, term, trunc = env.step(a)
            for f, v in zip(out, (obs, a, r, nxt, term), strict=True):
                out[f].append(v)
            obs = nxt
            if term or trunc:
                break
        dtypes = (np.float32, np.float32, np.float32, np.float32, bool)
        return {f: np.asarray(v, d) for (f, v), d in zip(out.items(), dtypes, strict=True)}

    def collect(key, policy_params, noise=0.0, deterministic=False):
        def choose(obs, eps):
            mean, log_std = jax.device_get(policy_dist(policy_params, obs))
            a = mean if deterministic else mean + np.exp(log_std) * eps[0]
            return a + noise * eps[1]

        return run(key, choose)

    def uniform(key, n_steps):
        eps, n, i = [], 0, 0
        while n < n_steps:
            # a uniform action from the episode's normal draws (Phi maps N(0, 1) to U(0, 1))
            ep = run(jax.random.fold_in(key, i), lambda obs, e: 2 * _normal_cdf(e[0]) - 1)
            eps.append(ep)
            n += len(ep["obs"])
            i += 1
        return {f: np.concatenate([e[f] for e in eps])[:n_steps] for f in eps[0]}

    return collect, uniform


def _normal_cdf(x: np.ndarray) -> np.ndarray:
    from scipy.special import ndtr

    return ndtr(x)
