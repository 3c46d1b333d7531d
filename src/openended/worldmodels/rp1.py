"""Ready Policy One (thesis section 6.2.2, Algorithms 8-10) and its greedy / V+R baselines.

Each round: fit the ensemble to all real data; choose ``lambda``; train a Gaussian PPO policy
inside the model on ``(1 - lambda) r_hat + lambda * disagreement`` (eq. 6.3 with the per-step
ensemble disagreement as the information term); collect real episodes with it until the
active-subspace residual of the newest episode falls below ``alpha`` (Algorithm 9, eq. 6.5) or
``max_samples`` is reached; score the choice of ``lambda`` by the old model's RMSE on the new
data, normalised as in eq. D.1, and feed it to exponential weights (eq. 6.4, Algorithm 8).

- ``rp1``: lambda from exponential weights with an epsilon-uniform mixture, early stopping on.
- ``greedy``: lambda = 0, extra Gaussian action noise during collection, fixed batch.
- ``vr``: lambda = 0.5 fixed, fixed batch (Variance + Reward).

Exponential weights use the probability the arm was *sampled* with (the epsilon mixture) in
the importance weight of eq. 6.4, since that is the distribution the draw came from. The
feedback is the model's error on the new data, which the learner maximises (``p ~ exp(l)``
with ``l`` growing by the feedback): data the model predicted badly is the informative data.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
from flax.training.train_state import TrainState

from openended.atomic import atomic_write_bytes
from openended.rl.gaussian import (
    GaussianActorCritic,
    gaussian_log_prob,
    gaussian_ppo_loss,
    gaussian_sample,
)
from openended.rl.ppo import PPOConfig, Transition, compute_advantages, make_optimizer, ppo_update
from openended.worldmodels.ensemble import (
    EnsembleConfig,
    EnsembleModel,
    ensemble_template,
    model_rmse,
    model_step,
    train_ensemble,
)

METHODS = ("rp1", "greedy", "vr")

# -- the pieces with equations ----------------------------------------------------------------


def ew_probs(logits: np.ndarray, eps: float) -> np.ndarray:
    """Sampling distribution: ``(1 - eps) softmax(l) + eps / k`` (Algorithm 8's mixture)."""
    logits = np.asarray(logits, float)
    w = np.exp(logits - logits.max())
    return (1 - eps) * w / w.sum() + eps / len(logits)


def ew_update(logits: np.ndarray, arm: int, feedback: float, prob: float, eta: float) -> np.ndarray:
    """Eq. 6.4: ``l(i) += eta * feedback / p(i)`` for the chosen arm only."""
    if not 0 < prob <= 1:
        raise ValueError(f"probability of the chosen arm must be in (0, 1], got {prob}")
    out = np.array(logits, float)
    out[arm] += eta * feedback / prob
    return out


def normalised_feedback(past: list[float], g: float, l_val: float, window: int = 5) -> float:
    """Eq. D.1: ``(G_t - mean of the previous five G) / l_val`` (0 with no history yet)."""
    if not past:
        return 0.0
    return float((g - np.mean(past[-window:])) / max(l_val, 1e-12))


def active_subspace(x: np.ndarray, delta: float) -> np.ndarray:
    """Orthonormal basis ``U [d, k]`` of the top eigenvectors of ``Cov = X^T X / n``.

    ``k`` is the smallest number whose eigenvalues hold at least ``1 - delta`` of the trace.
    Rows of ``x`` are samples (the thesis writes them as columns). Not centred, as in the text.
    """
    x = np.asarray(x, float)
    cov = x.T @ x / len(x)
    evals, evecs = np.linalg.eigh(cov)
    order = np.argsort(evals)[::-1]
    evals, evecs = np.clip(evals[order], 0, None), evecs[:, order]
    total = evals.sum()
    if total <= 0:
        return evecs[:, :0]
    k = int(np.searchsorted(np.cumsum(evals), (1 - delta) * total - 1e-12 * total) + 1)
    return evecs[:, : min(k, len(evals))]


def residual(u: np.ndarray, v: np.ndarray) -> float:
    """Eq. 6.5: ``tr(VV^T - UU^T VV^T UU^T) / tr(VV^T)`` for new samples ``v`` [n', d]."""
    v = np.asarray(v, float).T  # [d, n'] as in the thesis
    vv = v @ v.T
    p = u @ u.T
    tr = np.trace(vv)
    if tr <= 0:
        return 0.0
    return float(np.trace(vv - p @ vv @ p) / tr)


# -- configuration ----------------------------------------------------------------------------


@dataclass(frozen=True)
class RP1Config:
    method: Literal["rp1", "greedy", "vr"] = "rp1"
    seed: int = 0
    real_steps: int = 10_000
    """Budget of real environment steps (including the initial random ones)."""
    init_samples: int = 1_000
    """N_0: random-policy steps before the first model."""
    max_samples: int = 1_000
    """Samples per round at most (and always, for the baselines without early stopping)."""
    lambdas: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    eta: float = 0.1
    epsilon: float = 0.1
    alpha: float = 0.0005
    """Early-stopping threshold on the residual (thesis appendix D.1: 0.0005)."""
    delta: float = 0.05
    """Active subspace: top eigenvectors holding 1 - delta of the trace."""
    greedy_noise: float = 0.2
    vr_lambda: float = 0.5
    model_horizon: int = 100
    """Imagined episode length (thesis: 100 for HalfCheetah)."""
    model_envs: int = 64
    ppo_iters: int = 20
    """PPO updates inside the model per round (each on model_envs x model_horizon steps)."""
    ppo: PPOConfig = field(
        default_factory=lambda: PPOConfig(
            lr=3e-4,
            anneal_lr=False,
            gamma=0.99,
            gae_lambda=0.95,
            ent_coef=0.0,
            epochs=10,
            minibatches=4,
            clip_value=False,
            max_grad_norm=0.5,
        )
    )
    policy_hidden: tuple[int, ...] = (32, 32)
    ensemble: EnsembleConfig = field(
        default_factory=lambda: EnsembleConfig(
            num_members=5, num_elites=5, hidden=(200, 200), activation="relu", max_epochs=50
        )
    )
    eval_episodes: int = 5

    def validate(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} unknown; allowed: {', '.join(METHODS)}")
        checks = [
            ("real_steps", self.real_steps > self.init_samples, "> init_samples"),
            ("init_samples", self.init_samples >= 2, ">= 2"),
            ("max_samples", self.max_samples >= 1, ">= 1"),
            (
                "lambdas",
                len(self.lambdas) >= 1 and all(0 <= x <= 1 for x in self.lambdas),
                "values in [0, 1]",
            ),
            ("eta", self.eta > 0, "> 0"),
            ("epsilon", 0 <= self.epsilon <= 1, "in [0, 1]"),
            ("alpha", self.alpha >= 0, ">= 0"),
            ("delta", 0 <= self.delta < 1, "in [0, 1)"),
            ("model_horizon", self.model_horizon >= 1, ">= 1"),
            (
                "model_envs",
                self.model_envs % self.ppo.minibatches == 0,
                "a multiple of ppo.minibatches",
            ),
            ("ppo_iters", self.ppo_iters >= 1, ">= 1"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(
                    f"rp1.{name}={getattr(self, name)!r} is invalid: must be {allowed}"
                )
        self.ppo.validate()
        self.ensemble.validate()


# -- policy training inside the model ---------------------------------------------------------


def make_policy(act_dim: int, cfg: RP1Config) -> GaussianActorCritic:
    return GaussianActorCritic(act_dim, tuple(cfg.policy_hidden))


def make_model_ppo(net: GaussianActorCritic, cfg: RP1Config, termination_fn: Callable | None):
    """A jitted ``(key, state, model, starts, lam) -> (state, metrics)``: ``ppo_iters`` updates."""
    n, horizon = cfg.model_envs, cfg.model_horizon
    hidden0 = net.initial_hidden(n)

    def one_iter(state: TrainState, key, model: EnsembleModel, starts, lam):
        k_start, k_scan, k_upd = jax.random.split(key, 3)
        obs0 = starts[jax.random.randint(k_start, (n,), 0, starts.shape[0])]

        def step(obs, inp):
            t, k = inp
            k_a, k_m = jax.random.split(k)
            _, (mean, log_std), value = net.apply(state.params, hidden0, obs[None], None)
            mean, log_std, value = mean[0], log_std[0], value[0]
            action = gaussian_sample(k_a, mean, log_std)
            ms = model_step(k_m, model, obs, jnp.clip(action, -1, 1), termination_fn)
            reward = (1 - lam) * ms.reward + lam * ms.disagreement
            done = ms.done | (t == horizon - 1)
            trans = Transition(
                obs=obs,
                start=(t == 0) | jnp.zeros(n, bool),
                action=action,
                log_prob=gaussian_log_prob(mean, log_std, action),
                value=value,
                reward=reward,
                done=done,
                solved=jnp.zeros(n, bool),
            )
            return ms.next_obs, (trans, ms.reward, ms.disagreement)

        steps = (jnp.arange(horizon), jax.random.split(k_scan, horizon))
        _, (traj, r, dis) = jax.lax.scan(step, obs0, steps)
        # episodes run to the horizon and stop; a termination freezes nothing else here because
        # done marks the end for GAE, and the model keeps predicting (as ME-TRPO's rollouts do)
        last_value = jnp.zeros(n)
        adv, targets = compute_advantages(traj, last_value, cfg.ppo)
        state, metrics = ppo_update(
            k_upd, state, hidden0, traj, adv, targets, cfg.ppo, loss_fn=gaussian_ppo_loss
        )
        metrics = {
            **metrics,
            "model/return": r.sum(0).mean(),
            "model/disagreement": dis.mean(),
        }
        return state, metrics

    @jax.jit
    def train(key, state, model, starts, lam):
        def body(s, k):
            return one_iter(s, k, model, starts, lam)

        state, metrics = jax.lax.scan(body, state, jax.random.split(key, cfg.ppo_iters))
        return state, jax.tree.map(lambda x: x[-1], metrics)

    return train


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


# -- the loop ---------------------------------------------------------------------------------


def run_rp1(
    cfg: RP1Config,
    env: Any,
    params: Any,
    termination_fn: Callable | None = None,
    run_dir: Path | None = None,
    log: Callable[[str], None] = print,
    episode_steps: int | None = None,
    max_seconds: float | None = None,
) -> dict[str, Any]:
    """Algorithm 10 (or a baseline) until ``real_steps`` real steps; returns the history.

    ``env, params`` is a functional JAX env (its episodes last ``params.max_steps``), or, with
    ``params=None``, a host-side env such as the gymnasium MuJoCo adapter, whose episodes last
    at most ``episode_steps``. ``max_seconds`` stops after the first round that ends past it
    (``finished`` is then false; with ``run_dir`` the run resumes from there).

    With ``run_dir``, every round is appended to ``metrics.jsonl`` and the whole state (data,
    policy, ensemble, exponential weights, history) is saved, so an interrupted run resumes at
    its last round and ends exactly as an uninterrupted one would (every row but the timings).
    """
    from openended.runs import MetricsLog, read_json

    cfg.validate()
    obs_dim, act_dim = env.obs_dim, env.act_dim
    key = jax.random.key(cfg.seed)
    k_net, k_init, key = jax.random.split(key, 3)
    net = make_policy(act_dim, cfg)
    policy_state = TrainState.create(
        apply_fn=net.apply,
        params=net.init(k_net, net.initial_hidden(1), jnp.zeros((1, 1, obs_dim)), None),
        tx=make_optimizer(cfg.ppo),
    )
    train_policy = make_model_ppo(net, cfg, termination_fn)
    if params is None:
        if episode_steps is None:
            raise ValueError("a host-side env (params=None) needs episode_steps")
        collect, uniform = make_host_collector(env, net, act_dim, episode_steps)
    else:
        collect, uniform = make_collector(env, params, net, act_dim)

    data = uniform(k_init, cfg.init_samples)
    logits = np.zeros(len(cfg.lambdas))
    g_history: list[float] = []
    rounds: list[dict[str, Any]] = []
    model: EnsembleModel | None = None
    start_round = 0
    metrics = MetricsLog(run_dir) if run_dir is not None else None
    if run_dir is not None and (run_dir / STATE_JSON).exists():
        meta = read_json(run_dir / STATE_JSON)
        logits, g_history, rounds = np.asarray(meta["logits"]), meta["g_history"], meta["rounds"]
        start_round = len(rounds)
        policy_state, model, data = _restore(run_dir, start_round, rounds, policy_state, env, cfg)
        if model is None:
            log(
                f"{run_dir} is from a version that did not save the ensemble: it is refit "
                "from scratch, so this run will differ from an uninterrupted one"
            )
        metrics.truncate_after(start_round)
        log(f"resuming after round {start_round} ({len(data['obs'])} real steps)")

    # "seconds" in the history is the run's compute time, summed over resumed invocations
    t0 = time.perf_counter() - (rounds[-1]["seconds"] if rounds else 0.0)
    t_start = time.perf_counter()
    rnd = start_round
    while len(data["obs"]) < cfg.real_steps:
        rkey = jax.random.fold_in(key, rnd)
        k_model, k_lam, k_ppo, k_col, k_eval = jax.random.split(rkey, 5)
        clock = _Clock()
        # 1. train the ensemble on all data so far (warm start from the last round)
        model, minfo = train_ensemble(
            k_model,
            data["obs"],
            data["action"],
            data["reward"],
            data["next_obs"],
            cfg.ensemble,
            init=model,
        )
        clock.lap("model_fit", model.params)
        l_val = float(np.mean(np.asarray(minfo["holdout_mse"])[minfo["elites"]]))
        # 2. choose lambda
        probs = ew_probs(logits, cfg.epsilon)
        if cfg.method == "rp1":
            arm = int(jax.random.choice(k_lam, len(cfg.lambdas), p=jnp.asarray(probs)))
            lam = cfg.lambdas[arm]
        else:
            arm, lam = -1, (0.0 if cfg.method == "greedy" else cfg.vr_lambda)
        # 3. train the exploration policy inside the model, from real initial states
        starts = jnp.asarray(_episode_starts(data), jnp.float32)
        policy_state, pm = train_policy(k_ppo, policy_state, model, starts, jnp.float32(lam))
        clock.lap("policy", pm)
        # 4. collect real data with it (early stopping for RP1)
        budget = min(cfg.max_samples, cfg.real_steps - len(data["obs"]))
        noise = cfg.greedy_noise if cfg.method == "greedy" else 0.0
        new, residuals, stopped = _collect_round(
            k_col, collect, policy_state.params, noise, data, budget, cfg
        )
        clock.lap("collect")
        # 5. feedback: the old model's error on the new data, normalised (eq. D.1)
        g = model_rmse(model, new["obs"], new["action"], new["reward"], new["next_obs"])
        g_hat = normalised_feedback(g_history, g, l_val)
        g_history.append(g)
        if cfg.method == "rp1":
            logits = ew_update(logits, arm, g_hat, float(probs[arm]), cfg.eta)
        data = {k: np.concatenate([data[k], new[k]]) for k in data}
        clock.lap("feedback")
        ret = _evaluate(k_eval, collect, policy_state.params, cfg.eval_episodes)
        clock.lap("eval")
        row = {
            "iteration": rnd + 1,
            "real_steps": int(len(data["obs"])),
            "lambda": float(lam),
            "arm": arm,
            "probs": probs.tolist(),
            "new_samples": int(len(new["obs"])),
            "early_stopped": bool(stopped),
            "residuals": residuals,
            "model_rmse_new": g,
            "feedback": g_hat,
            "l_val": l_val,
            "ensemble_epochs": minfo["epochs"],
            "ensemble_grad_steps": minfo["grad_steps"],
            "eval_return": ret,
            "model_return": float(pm["model/return"]),
            "seconds": time.perf_counter() - t0,
            "phase_seconds": clock.laps,
        }
        if not all(math.isfinite(float(v)) for v in (g, ret, pm["loss/total"])):
            raise FloatingPointError(f"round {rnd + 1}: non-finite values {row}")
        rounds.append(row)
        log(
            f"round {rnd + 1}: {row['real_steps']} real steps, lambda {lam:g}, "
            f"+{row['new_samples']} samples, return {ret:.1f}"
        )
        if run_dir is not None:
            metrics.append(row)
            _save(run_dir, rnd + 1, data, policy_state, model, logits, g_history, rounds)
        rnd += 1
        if max_seconds is not None and time.perf_counter() - t_start > max_seconds:
            break
    return {
        "config": _cfg_json(cfg),
        "rounds": rounds,
        "best_return": _best(rounds),
        "finished": len(data["obs"]) >= cfg.real_steps,
    }


def _best(rounds: list[dict]) -> float:
    return max((r["eval_return"] for r in rounds), default=float("-inf"))


def best_at(rounds: list[dict], steps: int) -> float:
    """Best evaluation return among rounds that had used at most ``steps`` real steps."""
    vals = [r["eval_return"] for r in rounds if r["real_steps"] <= steps]
    return max(vals) if vals else float("nan")


def _cfg_json(cfg: RP1Config) -> dict[str, Any]:
    return asdict(cfg)


# -- checkpoints ------------------------------------------------------------------------------
# A round's state is three files, written in this order so that a crash anywhere leaves a
# consistent state behind: the real data (append-only, so a longer file is cut back to the
# committed round's length), the round's checkpoint (policy train state and the ensemble, which
# the next round warm-starts from; the last 3 are kept), and last STATE_JSON (exponential
# weights, feedback history, the per-round rows), whose round count commits the round.
# The ensemble's optimizer state is not saved because train_ensemble starts a fresh one every
# fit; the next round's keys are fold_in(seed key, round), so nothing else carries over.

STATE_JSON = "rp1_state.json"
DATA_NPZ = "rp1_state.npz"
FIELDS = ("obs", "action", "reward", "next_obs", "terminal")


def _save(run_dir, rnd, data, policy_state, model, logits, g_history, rounds) -> None:
    from openended.runs import save_checkpoint, write_json

    atomic_write_bytes(run_dir / DATA_NPZ, _npz_bytes(data))
    save_checkpoint(run_dir, rnd, {"policy": policy_state, "ensemble": model})
    write_json(
        run_dir / STATE_JSON,
        {"logits": logits.tolist(), "g_history": g_history, "rounds": rounds},
    )


def _restore(run_dir: Path, rnd: int, rounds: list[dict], policy_template, env, cfg: RP1Config):
    """``(policy_state, ensemble or None, data)`` as they were after round ``rnd``."""
    from openended.runs import RunDirError, checkpoint_path, load_checkpoint

    if not (run_dir / DATA_NPZ).exists():
        raise RunDirError(
            f"{run_dir / STATE_JSON} records round {rnd}, but its data file {run_dir / DATA_NPZ} "
            "is missing; the run directory is incomplete (move it aside to start the run again)"
        )
    saved = np.load(run_dir / DATA_NPZ, allow_pickle=False)
    n = rounds[-1]["real_steps"]
    if len(saved["obs"]) < n:
        raise RunDirError(
            f"{run_dir / DATA_NPZ} holds {len(saved['obs'])} transitions but round {rnd} "
            f"ended at {n}; the run directory is damaged"
        )
    data = {k: saved[k][:n] for k in FIELDS}
    ckpt = checkpoint_path(run_dir, rnd)
    if ckpt.exists():
        template = {
            "policy": policy_template,
            "ensemble": ensemble_template(env.obs_dim, env.act_dim, cfg.ensemble),
        }
        state = load_checkpoint(ckpt, template)
        return state["policy"], state["ensemble"], data
    legacy = run_dir / "policy.msgpack"  # run directories written before ensembles were saved
    if legacy.exists():
        return flax.serialization.from_bytes(policy_template, legacy.read_bytes()), None, data
    raise RunDirError(f"{run_dir} has no checkpoint for round {rnd} ({ckpt} is missing)")


class _Clock:
    """Seconds per phase of a round; ``lap`` waits for the given arrays (async dispatch)."""

    def __init__(self) -> None:
        self.t = time.perf_counter()
        self.laps: dict[str, float] = {}

    def lap(self, name: str, wait: Any = None) -> None:
        if wait is not None:
            jax.block_until_ready(wait)
        now = time.perf_counter()
        self.laps[name] = now - self.t
        self.t = now


def _npz_bytes(data: dict[str, np.ndarray]) -> bytes:
    import io

    b = io.BytesIO()
    np.savez(b, **data)
    return b.getvalue()


def _episode_starts(data: dict[str, np.ndarray]) -> np.ndarray:
    """Start states of the real episodes (episodes are stored whole, one after another)."""
    obs = data["obs"]
    cont = np.all(np.isclose(obs[1:], data["next_obs"][:-1]), axis=-1)
    first = np.concatenate([[True], ~cont])
    return obs[first]


def _collect_round(key, collect, policy_params, noise, data, budget, cfg: RP1Config):
    """Whole episodes until the residual of the newest falls below alpha (RP1) or the budget."""
    x_old = np.concatenate([data["obs"], data["action"]], -1)
    parts, residuals, n, i, stopped = [], [], 0, 0, False
    while n < budget:
        ep = collect(jax.random.fold_in(key, i), policy_params, noise)
        ep = {k: v[: budget - n] for k, v in ep.items()}
        x_new = np.concatenate([ep["obs"], ep["action"]], -1)
        x_all = np.concatenate(
            [x_old, *[np.concatenate([p["obs"], p["action"]], -1) for p in parts]]
        )
        res = residual(active_subspace(x_all, cfg.delta), x_new)
        residuals.append(res)
        parts.append(ep)
        n += len(ep["obs"])
        i += 1
        if cfg.method == "rp1" and res < cfg.alpha:
            stopped = True
            break
    new = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return new, residuals, stopped


def _evaluate(key, collect, policy_params, episodes: int) -> float:
    rets = [
        float(collect(jax.random.fold_in(key, i), policy_params, 0.0, True)["reward"].sum())
        for i in range(episodes)
    ]
    return float(np.mean(rets))


# -- CLI ---------------------------------------------------------------------------------------


def rp1_cli(argv: list[str]) -> int:
    import tyro

    from openended.envs.pendulum import Pendulum, make_params, pendulum_termination
    from openended.runs import config_diff, prepare_run_dir, read_json, write_config, write_json

    @dataclass
    class RP1Command:
        """Ready Policy One (or --method greedy | vr) on the JAX Pendulum or a MuJoCo task."""

        out: Path
        config: RP1Config = field(default_factory=RP1Config)
        task: Literal["pendulum", "halfcheetah", "walker2d"] = "pendulum"
        """pendulum: our JAX env; halfcheetah / walker2d: gymnasium MuJoCo (openended[mujoco])."""
        episode_steps: int = 100
        """Real episode length on MuJoCo tasks (the thesis: 100 for HalfCheetah)."""
        resume: bool = False

    cmd = tyro.cli(RP1Command, args=argv, prog="openended rp1")
    if cmd.task != "pendulum" and cmd.episode_steps < 1:
        raise ValueError(f"--episode-steps={cmd.episode_steps} is invalid: must be >= 1")
    steps = None if cmd.task == "pendulum" else cmd.episode_steps
    given = {**_cfg_json(cmd.config), "task": cmd.task, "episode_steps": steps}
    run_dir = prepare_run_dir(cmd.out, cmd.resume)
    if cmd.resume:
        saved = read_json(run_dir / "config.json")["config"]
        saved.setdefault("task", "pendulum")  # runs from before MuJoCo support
        saved.setdefault("episode_steps", None)
        saved["real_steps"] = given["real_steps"]
        # options added later (None by default) compare equal to their absence
        diff = config_diff(json_norm(saved), json_norm(given))
        if diff:
            raise ValueError(
                f"--resume with a config that differs from the saved one: {'; '.join(diff)}; "
                "only --config.real-steps may change"
            )
    else:
        write_config(run_dir, given, cmd.config.seed)
    if cmd.task == "pendulum":
        env, params, term = Pendulum(), make_params(), pendulum_termination
    else:
        from openended.envs.mujoco import MujocoDynamicsEnv, termination_fn

        env, params, term = MujocoDynamicsEnv(cmd.task, seed=cmd.config.seed), None, None
        term = termination_fn(cmd.task)
    result = run_rp1(cmd.config, env, params, term, run_dir=run_dir, episode_steps=steps)
    write_json(run_dir / "result.json", result)
    rounds = result["rounds"]
    if rounds:
        from openended.worldmodels.plots import plot_lambdas

        plot_lambdas(
            run_dir / "plots" / "lambdas.png",
            [r["lambda"] for r in rounds],
            np.asarray([r["probs"] for r in rounds]),
            cmd.config.lambdas,
        )
    print(f"best return {result['best_return']:.1f}; run directory: {run_dir}")
    return 0


def json_norm(x: Any) -> Any:
    import json

    return json.loads(json.dumps(x, default=str))
