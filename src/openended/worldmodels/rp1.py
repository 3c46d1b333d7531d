"""Ready Policy One (thesis section 6.2.2, Algorithms 8-10) and its greedy / V+R baselines.

Each round: fit the ensemble to all real data; choose ``lambda``; train a Gaussian PPO policy
inside the model on ``(1 - lambda) r_hat + lambda Var_i[r_hat_i]`` per imagined step (eq. 6.3:
the behavioural embedding is the predicted reward per step, so the information term is the
ensemble's disagreement about the reward, summed over the imagined trajectory), with imagined
states kept inside the real data's range; collect real episodes with it until the
active-subspace residual of the newest episode falls below ``alpha`` (Algorithm 9, eq. 6.5) or
``max_samples`` is reached; score the choice of ``lambda`` by the model's RMSE on the new data,
normalised as in eq. D.1 by the model's held-out RMSE, and feed it to exponential weights
(eq. 6.4, Algorithm 8).

- ``rp1``: lambda from exponential weights with an epsilon-uniform mixture, early stopping on.
- ``greedy``: lambda = 0, extra Gaussian action noise during collection, fixed batch.
- ``vr``: lambda = 0.5 fixed, fixed batch (Variance + Reward).

Exponential weights use the probability the arm was *sampled* with (the epsilon mixture) in
the importance weight of eq. 6.4, since that is the distribution the draw came from. The
feedback is the model's error on the new data, which the learner maximises (``p ~ exp(l)``
with ``l`` growing by the feedback): data the model predicted badly is the informative data.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from flax.training.train_state import TrainState

from openended import driver
from openended.rl.gaussian import (
    GaussianActorCritic,
    gaussian_log_prob,
    gaussian_ppo_loss,
    gaussian_sample,
)
from openended.rl.ppo import PPOConfig, Transition, compute_advantages, make_optimizer, ppo_update
from openended.worldmodels.collect import make_collector, make_host_collector
from openended.worldmodels.ensemble import (
    EnsembleConfig,
    EnsembleModel,
    ensemble_template,
    model_rmse,
    model_step,
    predict,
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
    """Eq. D.1: ``(G_t - mean of the previous five G) / l_val`` (0 with no history yet).

    We use eq. D.1 rather than the footnote's ``/ G_{t-1}``: D.1 is the appendix's explicit
    formula, and its divisor, the fitted model's error on its own held-out split, says how much
    worse the model does on the new data than on data like its training data, which is what
    the bandit rewards. ``G`` and ``l_val`` must be the same statistic in the same units (the
    RMSE of the elites' mean prediction in original units, :func:`model_rmse` and
    ``train_ensemble``'s ``holdout_rmse``), which makes the feedback scale-free: multiplying
    every model error by ``c`` leaves it unchanged.
    """
    if not np.isfinite(l_val) or l_val <= 0:
        raise ValueError(f"l_val={l_val!r} is invalid: must be a finite validation RMSE > 0")
    if not past:
        return 0.0
    return float((g - np.mean(past[-window:])) / l_val)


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
    """Defaults are the thesis' (appendix D.1, tables D.1 and D.2) where it gives them."""

    method: Literal["rp1", "greedy", "vr"] = "rp1"
    seed: int = 0
    total_steps: int = 10_000
    """The budget: real environment steps (including the initial random ones)."""
    init_samples: int = 1_000
    """N_0: random-policy steps before the first model."""
    max_samples: int = 3_000
    """Samples per round at most (RP1's upper bound), and always for the baselines without
    early stopping (appendix D.1: 3,000)."""
    lambdas: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75, 1.0)
    eta: float = 0.1
    epsilon: float = 0.1
    alpha: float = 0.0005
    """Early-stopping threshold on the residual (thesis appendix D.1: 0.0005)."""
    delta: float = 0.0005
    """Active subspace: top eigenvectors holding 1 - delta of the trace. The thesis gives no
    value. For new data from the distribution the subspace was fit on, the residual (eq. 6.5)
    sits near delta (it is the share of the new data's energy in the directions dropped), so
    delta = alpha asks "does the new episode have no more energy outside the subspace than the
    data so far?": homogeneous trajectories stop after an episode or two, new ones run on
    (docs/benchmarks.md: residual quantiles on HalfCheetah for delta 1e-4 .. 1e-2)."""
    greedy_noise: float = 0.2
    vr_lambda: float = 0.5
    model_horizon: int | None = None
    """Imagined episode length; default appendix D.1's for the task: 200 for Hopper (and
    Swimmer), 100 otherwise (HalfCheetah, Ant)."""
    model_envs: int = 500
    """Imagined episodes per PPO batch: 500 x 100 steps = the thesis' 50,000-sample batch."""
    min_policy_updates: int = 10
    """PPO updates inside the model before termination is considered (appendix D.1: 10)."""
    max_policy_updates: int = 100
    """Upper bound on the updates of one round (ours; the thesis gives none)."""
    improve_ratio: float = 0.7
    """ME-TRPO's termination: stop once fewer than this share of the members see the policy
    improve (ME-TRPO: 70%)."""
    val_envs: int = 50
    """Fixed start states per member for that check."""
    state_margin: float = 0.1
    """Imagined states are bounded to the real data's range widened by this share of it."""
    velocity_state: bool = True
    """MuJoCo tasks: append the reward's forward velocity to the observation (appendix D.1)."""
    ppo: PPOConfig = field(
        default_factory=lambda: PPOConfig(
            lr=3e-4,
            anneal_lr=False,
            gamma=0.99,
            gae_lambda=1.0,  # D.1: no GAE, Monte-Carlo returns minus the value baseline
            ent_coef=0.0,
            epochs=10,
            minibatches=4,  # not in table D.1; a 50k batch in four minibatches of 12,500
            clip_value=False,
            max_grad_norm=0.5,
        )
    )
    policy_hidden: tuple[int, ...] = (32, 32)
    ensemble: EnsembleConfig = field(
        default_factory=lambda: EnsembleConfig(
            num_members=5,
            num_elites=5,
            hidden=(1024, 1024),
            activation="relu",
            batch_size=1024,
            holdout_ratio=1 / 3,  # table D.2: train/validation split 2:1
            max_epochs=50,
        )
    )
    eval_episodes: int = 5
    task: Literal["pendulum", "halfcheetah", "walker2d", "hopper"] = "pendulum"
    """pendulum: our JAX env; halfcheetah / walker2d / hopper: gymnasium MuJoCo
    (openended[mujoco]; Hopper without termination, as appendix D.1 runs it)."""
    episode_steps: int | None = None
    """Real episode length on MuJoCo tasks; default appendix D.1's, as ``model_horizon`` (100
    for HalfCheetah, 200 for Hopper); the pendulum's episodes last its own max_steps."""

    def __post_init__(self) -> None:
        # appendix D.1: "We train the policy for 100 time steps in HalfCheetah and Ant, and for
        # 200 time steps in Swimmer and Hopper"
        default = 200 if self.task == "hopper" else 100
        for name in ("model_horizon", "episode_steps"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, default)

    def validate(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} unknown; allowed: {', '.join(METHODS)}")
        checks = [
            ("total_steps", self.total_steps > self.init_samples, "> init_samples"),
            ("episode_steps", self.episode_steps >= 1, ">= 1"),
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
            ("min_policy_updates", self.min_policy_updates >= 1, ">= 1"),
            (
                "max_policy_updates",
                self.max_policy_updates >= self.min_policy_updates,
                ">= min_policy_updates",
            ),
            ("improve_ratio", 0 <= self.improve_ratio <= 1, "in [0, 1]"),
            ("val_envs", self.val_envs >= 1, ">= 1"),
            ("state_margin", self.state_margin >= 0, ">= 0"),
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
    """Table D.1's policy: ReLU MLP (2 x 32), initial action sigma 0.5."""
    return GaussianActorCritic(act_dim, tuple(cfg.policy_hidden))


@struct.dataclass
class Bounds:
    """Per-dimension box an imagined state must stay in, and the range of imagined rewards.

    Built from the real data (:func:`data_bounds`): a state that leaves the box ends its
    imagined episode there (clipped onto the box), as MBPO and MOPO end imagined rollouts with
    termination rules on the state's range, so a policy cannot profit from the model diverging
    outside the data.
    """

    obs_lo: jax.Array
    obs_hi: jax.Array
    reward_lo: jax.Array
    reward_hi: jax.Array


def data_bounds(data: dict[str, np.ndarray], margin: float) -> Bounds:
    """The real data's range per state dimension (obs and next_obs) and of the reward, widened
    on each side by ``margin`` times its width (a zero width is widened by ``margin``)."""
    states = np.concatenate([data["obs"], data["next_obs"]])

    def widen(lo, hi):
        pad = np.where(hi - lo > 0, margin * (hi - lo), margin)
        return jnp.asarray(lo - pad, jnp.float32), jnp.asarray(hi + pad, jnp.float32)

    obs_lo, obs_hi = widen(states.min(0), states.max(0))
    r_lo, r_hi = widen(np.min(data["reward"]), np.max(data["reward"]))
    return Bounds(obs_lo, obs_hi, r_lo, r_hi)


class Imagined(struct.PyTreeNode):
    """A batch of imagined steps, time-major ``[horizon, envs]``."""

    traj: Transition
    """What PPO trains on; ``traj.reward`` is eq. 6.3's per-step objective."""
    task_reward: jax.Array
    """The model's (bounded) reward prediction."""
    bonus: jax.Array
    """The information term per step: variance of the elites' predicted reward."""
    left_bounds: jax.Array
    """The step's predicted state left the data's box (and was clipped onto it)."""
    next_obs: jax.Array


def make_imagine(net: GaussianActorCritic, cfg: RP1Config, termination_fn: Callable | None):
    """``imagine(key, params, model, starts, bounds, lam, n) -> Imagined``: ``n`` imagined
    environments for ``cfg.model_horizon`` steps each, a finished episode restarting at once
    from a random real start state (so every step is a training sample). Pure; jit it.

    Per step the policy is rewarded ``(1 - lam) r_hat + lam Var_i[r_hat_i]`` (eq. 6.3 with
    the reward as the behavioural embedding), so an episode's return is the weighted sum of
    its predicted task return and the ensemble's reward disagreement along the trajectory.
    """
    horizon = cfg.model_horizon

    def imagine(key, params, model: EnsembleModel, starts, bounds: Bounds, lam, n: int):
        k0, k_scan = jax.random.split(key)
        hidden0 = net.initial_hidden(n)

        def draw_starts(k):
            return starts[jax.random.randint(k, (n,), 0, starts.shape[0])]

        def step(carry, k):
            obs, t, first = carry
            k_a, k_m, k_s = jax.random.split(k, 3)
            _, (mean, log_std), value = net.apply(params, hidden0, obs[None], None)
            mean, log_std, value = mean[0], log_std[0], value[0]
            action = gaussian_sample(k_a, mean, log_std)
            ms = model_step(k_m, model, obs, jnp.clip(action, -1, 1), termination_fn)
            nxt = jnp.clip(ms.next_obs, bounds.obs_lo, bounds.obs_hi)
            left = jnp.any(nxt != ms.next_obs, axis=-1)
            r_task = jnp.clip(ms.reward, bounds.reward_lo, bounds.reward_hi)
            reward = (1 - lam) * r_task + lam * ms.reward_variance
            done = ms.done | left | (t == horizon - 1)
            trans = Transition(
                obs=obs,
                start=first,
                action=action,
                log_prob=gaussian_log_prob(mean, log_std, action),
                value=value,
                reward=reward,
                done=done,
                solved=jnp.zeros(n, bool),
            )
            fresh = draw_starts(k_s)
            carry = (
                jnp.where(done[:, None], fresh, nxt),
                jnp.where(done, 0, t + 1),
                done,
            )
            return carry, Imagined(trans, r_task, ms.reward_variance, left, nxt)

        carry0 = (draw_starts(k0), jnp.zeros(n, jnp.int32), jnp.ones(n, bool))
        _, out = jax.lax.scan(step, carry0, jax.random.split(k_scan, horizon))
        return out

    return imagine


def make_model_ppo(net: GaussianActorCritic, cfg: RP1Config, termination_fn: Callable | None):
    """``train(key, state, model, starts, bounds, lam) -> (state, metrics)``: PPO inside the
    model as appendix D.1 describes it (after ME-TRPO).

    Each update draws a fresh batch of ``model_envs x model_horizon`` imagined steps (the
    thesis: 50,000) and runs ``ppo.epochs`` epochs on it, with Monte-Carlo advantages (GAE off:
    ``ppo.gae_lambda = 1``). After at least ``min_policy_updates`` updates, training stops as
    ME-TRPO's does: the policy is scored under every elite member separately (its mean action,
    the member's mean prediction, fixed start states), and once fewer than
    ``improve_ratio`` of the members see it improve since the previous update, it stops;
    ``max_policy_updates`` bounds the round.
    """
    imagine = make_imagine(net, cfg, termination_fn)
    n, horizon = cfg.model_envs, cfg.model_horizon

    @jax.jit
    def update(key, state: TrainState, model, starts, bounds, lam):
        k_roll, k_upd = jax.random.split(key)
        im = imagine(k_roll, state.params, model, starts, bounds, lam, n)
        adv, targets = compute_advantages(im.traj, jnp.zeros(n), cfg.ppo)
        state, metrics = ppo_update(
            k_upd,
            state,
            net.initial_hidden(n),
            im.traj,
            adv,
            targets,
            cfg.ppo,
            loss_fn=gaussian_ppo_loss,
        )
        episodes = jnp.maximum(im.traj.done.sum(), 1)
        metrics = {
            **metrics,
            "model/return": im.task_reward.sum() / episodes,
            "model/bonus": im.bonus.sum() / episodes,
            "model/left_bounds": im.left_bounds.mean(),
        }
        return state, metrics

    @jax.jit
    def validate(params, model: EnsembleModel, val_starts, bounds, lam):
        """Eq. 6.3's objective of the mean policy under each elite, ``[elites]``."""
        hidden0 = net.initial_hidden(val_starts.shape[0])

        def member_return(m):
            def step(carry, t):
                obs, alive = carry
                _, (mean, _), _ = net.apply(params, hidden0, obs[None], None)
                action = jnp.clip(mean[0], -1, 1)
                pred = predict(model, obs, action)
                out = pred.mean[m]
                nxt = jnp.clip(obs + out[:, 1:], bounds.obs_lo, bounds.obs_hi)
                left = jnp.any(nxt != obs + out[:, 1:], axis=-1)
                r = jnp.clip(out[:, 0], bounds.reward_lo, bounds.reward_hi)
                var = jnp.var(pred.mean[model.elites, :, 0], axis=0)
                gain = alive * ((1 - lam) * r + lam * var)
                done = left
                if termination_fn is not None:
                    done = done | termination_fn(obs, action, nxt)
                return (nxt, alive * (1 - done)), gain

            alive0 = jnp.ones(val_starts.shape[0])
            _, gains = jax.lax.scan(step, (val_starts, alive0), jnp.arange(horizon))
            return gains.sum(0).mean()

        return jax.vmap(member_return)(model.elites)

    def train(key, state: TrainState, model, starts, bounds, lam):
        k_val, k_upd = jax.random.split(key)
        val_starts = starts[jax.random.randint(k_val, (cfg.val_envs,), 0, starts.shape[0])]
        prev = validate(state.params, model, val_starts, bounds, lam)
        updates, metrics = 0, {}
        while updates < cfg.max_policy_updates:
            state, metrics = update(
                jax.random.fold_in(k_upd, updates), state, model, starts, bounds, lam
            )
            updates += 1
            score = validate(state.params, model, val_starts, bounds, lam)
            improved = float(jnp.mean(score > prev))
            prev = score
            if updates >= cfg.min_policy_updates and improved < cfg.improve_ratio:
                break
        metrics = {k: float(v) for k, v in metrics.items()}
        return state, {**metrics, "policy_updates": updates}

    return train


# -- the run: one chunk is one round of Algorithm 10 ----------------------------------------


@dataclass
class RP1State:
    """Everything a round carries to the next (host-side: the real data grows every round)."""

    policy: TrainState
    model: EnsembleModel | None
    data: dict[str, np.ndarray]
    logits: np.ndarray
    g_history: list[float]
    rounds: list[dict[str, Any]]


START_STATES = 1024
"""Real start states handed to each round's imagined rollouts."""

FIELDS = ("obs", "action", "reward", "next_obs", "terminal")


class RP1Job(driver.Job):
    """Algorithm 10 (or a baseline) until ``total_steps`` real steps, through the run driver.

    ``env, params`` is a functional JAX env (its episodes last ``params.max_steps``), or, with
    ``params=None``, a host-side env such as the gymnasium MuJoCo adapter, whose episodes last
    at most ``cfg.episode_steps``. Round ``r``'s keys are ``fold_in(seed key, r)`` and the
    checkpoint holds the policy, the ensemble (the next fit warm-starts from it), the real data,
    the exponential weights and the feedback history, so a resumed run is bit-identical to an
    uninterrupted one.
    """

    spec = driver.RunSpec("rp1", "total_steps", "real steps", primary="best_return")
    watch = ("model_rmse_new", "eval_return", "loss/")

    def __init__(self, cfg: RP1Config, env: Any, params: Any, termination_fn=None, log=print):
        cfg.validate()
        self.cfg, self.env, self.log = cfg, env, log
        self.chunk = cfg.total_steps  # one round per chunk; the round bounds its own samples
        key = jax.random.key(cfg.seed)
        self.k_net, self.k_init, self.key = jax.random.split(key, 3)
        self.net = make_policy(env.act_dim, cfg)
        self.train_policy = make_model_ppo(self.net, cfg, termination_fn)
        if params is None:
            self.collect, self.uniform = make_host_collector(
                env, self.net, env.act_dim, cfg.episode_steps
            )
        else:
            self.collect, self.uniform = make_collector(env, params, self.net, env.act_dim)

    def init(self) -> RP1State:
        cfg, od = self.cfg, self.env.obs_dim
        params = self.net.init(self.k_net, self.net.initial_hidden(1), jnp.zeros((1, 1, od)), None)
        policy = TrainState.create(
            apply_fn=self.net.apply, params=params, tx=make_optimizer(cfg.ppo)
        )
        # flax starts the step at the Python int 0, which the jitted update sees as a weakly
        # typed int32 and a restored checkpoint as a strong one: a resumed run compiled the
        # update again. The same int32 either way, so the same numbers.
        policy = policy.replace(step=jnp.zeros((), jnp.int32))
        data = self.uniform(self.k_init, cfg.init_samples)
        return RP1State(policy, None, data, np.zeros(len(cfg.lambdas)), [], [])

    def progress(self, state: RP1State) -> int:
        return int(len(state.data["obs"]))

    def checkpoint(self, state: RP1State):
        tree = {"policy": state.policy, "ensemble": state.model}
        host = {
            "data": state.data,
            "logits": state.logits,
            "g_history": state.g_history,
            "rounds": state.rounds,
        }
        return tree, host

    def restore(self, template: RP1State, tree, host) -> RP1State:
        return RP1State(
            tree["policy"],
            tree["ensemble"],
            host["data"],
            host["logits"],
            host["g_history"],
            host["rounds"],
        )

    def template(self, state: RP1State):
        # a checkpoint always holds an ensemble (it is written after a round's fit)
        env, cfg = self.env, self.cfg
        model = ensemble_template(env.obs_dim, env.act_dim, cfg.ensemble)
        return {"policy": state.policy, "ensemble": model}

    def advance(self, state: RP1State, limit: int):
        cfg, data = self.cfg, state.data
        rnd = len(state.rounds)
        rkey = jax.random.fold_in(self.key, rnd)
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
            init=state.model,
        )
        clock.lap("model_fit", model.params)
        l_val = float(minfo["holdout_rmse"])  # same statistic and units as g below
        # 2. choose lambda
        probs = ew_probs(state.logits, cfg.epsilon)
        if cfg.method == "rp1":
            arm = int(jax.random.choice(k_lam, len(cfg.lambdas), p=jnp.asarray(probs)))
            lam = cfg.lambdas[arm]
        else:
            arm, lam = -1, (0.0 if cfg.method == "greedy" else cfg.vr_lambda)
        # 3. train the exploration policy inside the model, from real initial states
        # a fixed number of real start states (drawn with replacement), so the jitted policy
        # training keeps one compiled shape while the data grows
        first = _episode_starts(data)
        k_starts = jax.random.fold_in(k_ppo, 1)
        pick = np.asarray(jax.random.randint(k_starts, (START_STATES,), 0, len(first)))
        starts = jnp.asarray(first[pick], jnp.float32)
        bounds = data_bounds(data, cfg.state_margin)
        policy, pm = self.train_policy(k_ppo, state.policy, model, starts, bounds, jnp.float32(lam))
        clock.lap("policy", policy.params)
        # 4. collect real data with it (early stopping for RP1)
        budget = min(cfg.max_samples, limit)
        noise = cfg.greedy_noise if cfg.method == "greedy" else 0.0
        new, residuals, stopped = _collect_round(
            k_col, self.collect, policy.params, noise, data, budget, cfg
        )
        clock.lap("collect")
        # 5. feedback: the old model's error on the new data, normalised (eq. D.1)
        g = model_rmse(model, new["obs"], new["action"], new["reward"], new["next_obs"])
        g_hat = normalised_feedback(state.g_history, g, l_val)
        logits = state.logits
        if cfg.method == "rp1":
            logits = ew_update(logits, arm, g_hat, float(probs[arm]), cfg.eta)
        data = {k: np.concatenate([data[k], new[k]]) for k in data}
        clock.lap("feedback")
        ret = _evaluate(k_eval, self.collect, policy.params, cfg.eval_episodes)
        clock.lap("eval")
        row = {
            "iteration": rnd + 1,
            "real_steps": int(len(data["obs"])),
            "lambda": float(lam),
            "arm": arm,
            "probs": probs.tolist(),
            "new_samples": int(len(new["obs"])),
            "episodes": len(residuals),
            "early_stopped": bool(stopped),
            "residuals": residuals,
            "model_rmse_new": g,
            "feedback": g_hat,
            "l_val": l_val,
            "ensemble_epochs": minfo["epochs"],
            "ensemble_grad_steps": minfo["grad_steps"],
            "eval_return": ret,
            "model_return": pm["model/return"],
            "model_bonus": pm["model/bonus"],
            "model_left_bounds": pm["model/left_bounds"],
            "policy_updates": pm["policy_updates"],
            "loss/total": pm["loss/total"],
            "phase_seconds": clock.laps,
        }
        new_state = RP1State(
            policy, model, data, logits, [*state.g_history, g], [*state.rounds, row]
        )
        return new_state, row

    def postfix(self, row):
        return {"lambda": f"{row['lambda']:g}", "return": f"{row['eval_return']:.1f}"}

    def finish(self, run_dir: Path, state: RP1State) -> dict[str, Any]:
        rounds = state.rounds
        if rounds:
            from openended.worldmodels.plots import plot_lambda_improvement, plot_lambdas

            plot_lambdas(
                run_dir / "plots" / "lambdas.png",
                [r["lambda"] for r in rounds],
                np.asarray([r["probs"] for r in rounds]),
                self.cfg.lambdas,
            )
            # figure 6.1 for this run (the benchmark pools its seeds)
            plot_lambda_improvement(
                run_dir / "plots" / "lambda_improvement.png",
                lambda_improvement([rounds], self.cfg.lambdas),
                f"{self.cfg.method}, seed {self.cfg.seed}",
            )
        return {"best_return": _best(rounds), "rounds": rounds}

    def summary(self, result) -> str:
        return f"best evaluation return {result['best_return']:.1f}"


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
    """Run (or resume, when ``run_dir`` holds one) RP1 and return its history: ``config``,
    ``rounds`` (one row each), ``best_return`` and ``finished`` (false when ``max_seconds``
    paused it after a round; it then resumes from there). Without ``run_dir`` the run lives in a
    temporary directory. ``episode_steps`` overrides ``cfg.episode_steps`` for a host env.
    """
    import dataclasses
    import tempfile

    if params is None and episode_steps is None:
        raise ValueError("a host-side env (params=None) needs episode_steps")
    if episode_steps is not None:
        cfg = dataclasses.replace(cfg, episode_steps=episode_steps)
    job = RP1Job(cfg, env, params, termination_fn, log)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(run_dir) if run_dir is not None else Path(tmp) / "run"
        resume = (out / "config.json").exists()
        res = driver.run(job, out, resume, progress=False, max_seconds=max_seconds, log=log)
        rounds = [
            {k: v for k, v in r.items() if k not in ("progress", "chunk_s")}
            for r in driver.runs.MetricsLog(out).read()
        ]
    for r in rounds:
        r["seconds"] = r.pop("time_s")
    return {
        "config": asdict(cfg),
        "rounds": rounds,
        "best_return": _best(rounds),
        "finished": res.status in ("finished", "complete"),
    }


def _best(rounds: list[dict]) -> float:
    return max((r["eval_return"] for r in rounds), default=float("-inf"))


def lambda_improvement(
    runs: list[list[dict]], grid: tuple[float, ...]
) -> dict[float, dict[str, float]]:
    """Figure 6.1's statistic over RP1 runs: for each lambda, the one-step policy improvement
    ``eval_return[t] - eval_return[t-1]`` of every round ``t > 1`` that chose it, pooled over
    the runs; returns ``{lam: {mean, sem, t, n}}`` with ``t`` the one-sample t-statistic of
    the mean against 0 (nan with fewer than two rounds). The thesis calls it the "normalized
    change in reward" without saying how it was normalised; these are raw returns.
    """
    pooled: dict[float, list[float]] = {float(x): [] for x in grid}
    for rounds in runs:
        for prev, cur in zip(rounds, rounds[1:], strict=False):
            pooled.setdefault(float(cur["lambda"]), []).append(
                cur["eval_return"] - prev["eval_return"]
            )
    out = {}
    for lam, d in pooled.items():
        d = np.asarray(d, float)
        n = len(d)
        mean = float(d.mean()) if n else float("nan")
        sem = float(d.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
        t = mean / sem if n > 1 and sem > 0 else float("nan")
        out[lam] = {"mean": mean, "sem": sem, "t": t, "n": n}
    return out


def lambda_shares(
    choices: Mapping[str, Sequence[float]], grid: Sequence[float]
) -> dict[str, np.ndarray]:
    """The lambda distribution over rounds, per run: ``{run: share of its rounds that chose
    each grid value}`` (rows sum to 1). A lambda outside ``grid`` is an error, not dropped,
    because it means the runs were made with another grid than the one being reported."""
    index = {float(x): i for i, x in enumerate(grid)}
    out = {}
    for run, lams in choices.items():
        counts = np.zeros(len(index))
        for lam in lams:
            if float(lam) not in index:
                raise ValueError(
                    f"run {run!r} chose lambda={lam!r}, which is not in the grid {tuple(grid)}"
                )
            counts[index[float(lam)]] += 1
        if not counts.sum():
            raise ValueError(f"run {run!r} has no rounds")
        out[run] = counts / counts.sum()
    return out


def best_at(rounds: list[dict], steps: int) -> float:
    """Best evaluation return among rounds that had used at most ``steps`` real steps."""
    vals = [r["eval_return"] for r in rounds if r["real_steps"] <= steps]
    return max(vals) if vals else float("nan")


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
