"""Probabilistic ensemble dynamics (PETS / MBPO / MOPO style) as pure functions.

Each of N members is a Gaussian MLP that maps a normalised ``(state, action)`` to the mean and
log-variance of the normalised target ``[reward, next_state - state]``. Members train on their
own bootstrap resample of the training split; a held-out split decides early stopping (each
member keeps its best snapshot) and the elites (the members with the lowest held-out error).

The log-variance is bounded softly between learnable ``min_logvar`` and ``max_logvar`` (as in
PETS/MBPO): ``max - softplus(max - x)`` then ``min + softplus(x - min)``, with a small loss term
that keeps the bounds tight.

Uncertainty (both in the original units of the targets):

- :func:`mopo_penalty`: MOPO's ``max_i || sigma_i(s, a) ||_2`` over members ``i``, the norm taken
  over all predicted outputs (reward and state deltas), as in the MOPO reference code.
- :func:`disagreement`: the spread of the members' means, ``sqrt(sum_d Var_i[mu_i,d])``,
  the epistemic part only, over every output.
- :func:`reward_variance`: ``Var_i[mu_i,reward]``, the members' disagreement about the reward
  alone; Ready Policy One's information term (its behavioural embedding is the predicted
  reward per step, thesis section 6.2.2).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from openended.rl.optim import build_optimizer

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "swish": nn.swish,
    "relu": nn.relu,
    "tanh": nn.tanh,
    "elu": nn.elu,
}


@dataclass(frozen=True)
class EnsembleConfig:
    """Ensemble hyperparameters; defaults are MOPO's (7 members, 5 elites, 4 x 200 swish)."""

    num_members: int = 7
    num_elites: int = 5
    hidden: tuple[int, ...] = (200, 200, 200, 200)
    activation: str = "swish"
    lr: float = 1e-3
    weight_decay: float = 2.5e-5
    """Decoupled (AdamW) weight decay on every kernel."""
    batch_size: int = 256
    holdout_ratio: float = 0.2
    max_holdout: int = 5000
    max_epochs: int = 200
    patience: int = 5
    """Stop after this many epochs in which no member improved its held-out loss by 1%."""
    improvement: float = 0.01
    logvar_bound_coef: float = 0.01
    init_max_logvar: float = 0.5
    init_min_logvar: float = -10.0
    bootstrap: bool = True
    max_grad_steps: int | None = None
    """Cap on minibatch steps per member in one fit, checked after every compiled chunk of up
    to 16 steps (so rounded up to whole chunks); the fit then ends with the usual holdout check
    and best-snapshot rule. ``None``: no cap, the fit
    runs until early stopping or ``max_epochs``. With a warm start (RP1's rounds) this bounds a
    round's fit cost independently of the data size, as MBPO's ``max_grad_updates`` does."""

    def validate(self) -> None:
        checks = [
            ("num_members", self.num_members >= 1, ">= 1"),
            ("num_elites", 1 <= self.num_elites <= self.num_members, "in [1, num_members]"),
            ("hidden", len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden), "non-empty"),
            ("activation", self.activation in ACTIVATIONS, f"one of {sorted(ACTIVATIONS)}"),
            ("lr", self.lr > 0, "> 0"),
            ("weight_decay", self.weight_decay >= 0, ">= 0"),
            ("batch_size", self.batch_size >= 1, ">= 1"),
            ("holdout_ratio", 0 < self.holdout_ratio < 1, "in (0, 1)"),
            ("max_holdout", self.max_holdout >= 1, ">= 1"),
            ("max_epochs", self.max_epochs >= 1, ">= 1"),
            ("patience", self.patience >= 1, ">= 1"),
            ("improvement", self.improvement >= 0, ">= 0"),
            ("init_min_logvar", self.init_min_logvar < self.init_max_logvar, "< init_max_logvar"),
            (
                "max_grad_steps",
                self.max_grad_steps is None or self.max_grad_steps >= 1,
                "None or >= 1",
            ),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(
                    f"ensemble.{name}={getattr(self, name)!r} is invalid: must be {allowed}"
                )


class GaussianMLP(nn.Module):
    """One member: an MLP with mean and softly bounded log-variance heads."""

    hidden: tuple[int, ...]
    out_dim: int
    activation: str = "swish"
    init_max_logvar: float = 0.5
    init_min_logvar: float = -10.0

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        act = ACTIVATIONS[self.activation]
        for width in self.hidden:
            x = act(nn.Dense(width)(x))
        out = nn.Dense(2 * self.out_dim)(x)
        mean, logvar = out[..., : self.out_dim], out[..., self.out_dim :]
        max_lv = self.param(
            "max_logvar", nn.initializers.constant(self.init_max_logvar), (self.out_dim,)
        )
        min_lv = self.param(
            "min_logvar", nn.initializers.constant(self.init_min_logvar), (self.out_dim,)
        )
        logvar = max_lv - nn.softplus(max_lv - logvar)
        logvar = min_lv + nn.softplus(logvar - min_lv)
        return mean, logvar


@struct.dataclass
class Normalizer:
    """Per-feature affine statistics; ``std`` floored so constant features do not blow up."""

    mean: jax.Array
    std: jax.Array

    @classmethod
    def fit(cls, x: Any, min_std: float = 1e-6) -> Normalizer:
        # on the host: the data's length changes every time a learner such as RP1 refits, and a
        # device reduction would compile anew for each length
        x = np.asarray(x, np.float64)
        mean, std = x.mean(0), np.maximum(x.std(0), min_std)
        return cls(mean=jnp.asarray(mean, jnp.float32), std=jnp.asarray(std, jnp.float32))

    def normalize(self, x: jax.Array) -> jax.Array:
        return (x - self.mean) / self.std

    def denormalize(self, x: jax.Array) -> jax.Array:
        return x * self.std + self.mean


@struct.dataclass
class EnsembleModel:
    """A trained ensemble: stacked member parameters, normalisers and the elite indices."""

    params: Any
    """Member parameters stacked on a leading axis of size ``num_members``."""
    in_norm: Normalizer
    out_norm: Normalizer
    elites: jax.Array
    """int32[num_elites], the members used for sampling."""
    holdout_mse: jax.Array
    """float[num_members], held-out MSE (normalised targets) of each member's kept snapshot."""
    obs_dim: int = struct.field(pytree_node=False)
    act_dim: int = struct.field(pytree_node=False)
    hidden: tuple[int, ...] = struct.field(pytree_node=False)
    activation: str = struct.field(pytree_node=False)

    @property
    def out_dim(self) -> int:
        return 1 + self.obs_dim

    @property
    def module(self) -> GaussianMLP:
        return GaussianMLP(self.hidden, self.out_dim, self.activation)


@struct.dataclass
class Prediction:
    """Per-member predictions in original units, shaped ``[members, batch, 1 + obs_dim]``.

    Column 0 is the reward, the rest the state delta.
    """

    mean: jax.Array
    std: jax.Array


def predict(model: EnsembleModel, obs: jax.Array, action: jax.Array) -> Prediction:
    """Every member's Gaussian over ``[reward, delta]`` for a batch of ``(obs, action)``."""
    x = model.in_norm.normalize(jnp.concatenate([obs, action], -1))
    mean, logvar = jax.vmap(model.module.apply, (0, None))(model.params, x)
    std = jnp.exp(0.5 * logvar) * model.out_norm.std
    return Prediction(mean=model.out_norm.denormalize(mean), std=std)


def mopo_penalty(pred: Prediction, members: jax.Array | None = None) -> jax.Array:
    """MOPO's uncertainty: ``max_i ||std_i||_2`` over (the given) members; shape ``[batch]``."""
    std = pred.std if members is None else pred.std[members]
    return jnp.max(jnp.linalg.norm(std, axis=-1), axis=0)


def disagreement(pred: Prediction, members: jax.Array | None = None) -> jax.Array:
    """Spread of the member means, ``sqrt(sum_d Var_i[mu_i,d])`` (population variance)."""
    mean = pred.mean if members is None else pred.mean[members]
    return jnp.sqrt(jnp.sum(jnp.var(mean, axis=0), axis=-1))


def reward_variance(pred: Prediction, members: jax.Array | None = None) -> jax.Array:
    """Variance across members of the predicted (mean) reward, ``Var_i[mu_i,0]``; ``[batch]``.

    Population variance in the reward's own units squared. RP1 rewards it per imagined step,
    so an imagined return sums it over the trajectory: the information gain about the
    reward embedding under a Gaussian approximation grows with this spread.
    """
    mean = pred.mean if members is None else pred.mean[members]
    return jnp.var(mean[..., 0], axis=0)


class ModelStep(struct.PyTreeNode):
    next_obs: jax.Array
    reward: jax.Array
    done: jax.Array
    penalty: jax.Array
    """MOPO's max-std penalty over the elites."""
    disagreement: jax.Array
    """Spread of the elites' means over every output."""
    reward_variance: jax.Array
    """Variance of the elites' mean reward predictions."""


def model_step(
    key: jax.Array,
    model: EnsembleModel,
    obs: jax.Array,
    action: jax.Array,
    termination_fn: Callable[[jax.Array, jax.Array, jax.Array], jax.Array] | None = None,
    deterministic: bool = False,
) -> ModelStep:
    """One imagined step for a batch: each row uses its own random elite (TS-1 sampling)."""
    k_member, k_noise = jax.random.split(key)
    pred = predict(model, obs, action)
    b = obs.shape[0]
    which = model.elites[jax.random.randint(k_member, (b,), 0, model.elites.shape[0])]
    mean = pred.mean[which, jnp.arange(b)]
    std = pred.std[which, jnp.arange(b)]
    noise = 0.0 if deterministic else jax.random.normal(k_noise, mean.shape)
    sample = mean + std * noise
    reward, next_obs = sample[:, 0], obs + sample[:, 1:]
    done = jnp.zeros(b, bool) if termination_fn is None else termination_fn(obs, action, next_obs)
    return ModelStep(
        next_obs=next_obs,
        reward=reward,
        done=done,
        penalty=mopo_penalty(pred, model.elites),
        disagreement=disagreement(pred, model.elites),
        reward_variance=reward_variance(pred, model.elites),
    )


def mean_delta(model: EnsembleModel, obs: jax.Array, action: jax.Array) -> jax.Array:
    """The elites' average predicted state change, ``[batch, obs_dim]``."""
    return predict(model, obs, action).mean[model.elites, :, 1:].mean(0)


# -- training ---------------------------------------------------------------------------------


def _targets(obs, action, reward, next_obs):
    x = np.concatenate([np.asarray(obs), np.asarray(action)], -1).astype(np.float32)
    y = np.concatenate([np.asarray(reward)[:, None], np.asarray(next_obs) - np.asarray(obs)], -1)
    return x, y.astype(np.float32)


def _nll(params, module, x, y, cfg: EnsembleConfig):
    mean, logvar = module.apply(params, x)
    inv_var = jnp.exp(-logvar)
    loss = (jnp.square(mean - y) * inv_var + logvar).mean()
    p = params["params"]
    bound = cfg.logvar_bound_coef * (p["max_logvar"].sum() - p["min_logvar"].sum())
    return loss + bound


def _decay_mask(params):
    return jax.tree_util.tree_map_with_path(
        lambda path, _: any(getattr(k, "key", None) == "kernel" for k in path), params
    )


def _optimizer(cfg: EnsembleConfig) -> optax.GradientTransformation:
    return build_optimizer(cfg.lr, "adamw", weight_decay=cfg.weight_decay, decay_mask=_decay_mask)


@struct.dataclass
class EnsembleTrainState:
    params: Any
    opt_state: Any


def init_ensemble(
    key: jax.Array, obs_dim: int, act_dim: int, cfg: EnsembleConfig
) -> tuple[GaussianMLP, Any]:
    module = GaussianMLP(
        tuple(cfg.hidden), 1 + obs_dim, cfg.activation, cfg.init_max_logvar, cfg.init_min_logvar
    )
    dummy = jnp.zeros((1, obs_dim + act_dim))
    params = jax.vmap(module.init, (0, None))(jax.random.split(key, cfg.num_members), dummy)
    return module, params


CHUNK = 16
"""Minibatches per compiled call; with padded data this keeps one compile per size bucket."""


def _bucket(n: int) -> int:
    """Next power of two >= n (at least 64): data arrays are padded to it."""
    return max(64, 1 << (int(n) - 1).bit_length())


def _pad(x: np.ndarray, n: int) -> jax.Array:
    """Host array padded with zeros to length ``n``, then put on the device (one transfer)."""
    x = np.asarray(x)
    return jnp.asarray(np.concatenate([x, np.zeros((n - x.shape[0],) + x.shape[1:], x.dtype)]))


@functools.lru_cache(maxsize=16)
def _make_epoch(module: GaussianMLP, cfg: EnsembleConfig):
    tx = _optimizer(cfg)
    loss_grad = jax.value_and_grad(_nll)

    def member_step(params, opt_state, x, y):
        loss, grads = loss_grad(params, module, x, y, cfg)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    step = jax.vmap(member_step)

    @jax.jit
    def epoch(state: EnsembleTrainState, x, y, idx):
        # idx: [batches, members, batch_size], each member's own bootstrap order
        def body(carry, ib):
            params, opt_state = carry
            params, opt_state, loss = step(params, opt_state, x[ib], y[ib])
            return (params, opt_state), loss

        (params, opt_state), losses = jax.lax.scan(body, (state.params, state.opt_state), idx)
        return EnsembleTrainState(params, opt_state), losses.mean()

    @jax.jit
    def holdout(params, x, y, mask):
        mean, _ = jax.vmap(module.apply, (0, None))(params, x)
        err = jnp.square(mean - y).mean(-1)  # [members, n]
        return (err * mask).sum(-1) / mask.sum()

    return tx, epoch, holdout


def train_ensemble(
    key: jax.Array,
    obs: Any,
    action: Any,
    reward: Any,
    next_obs: Any,
    cfg: EnsembleConfig = EnsembleConfig(),
    init: EnsembleModel | None = None,
    log: Callable[[dict], None] | None = None,
) -> tuple[EnsembleModel, dict[str, Any]]:
    """Fit the ensemble to transitions with holdout early stopping; returns the model and a log.

    ``init`` warm-starts from a previous model (its parameters, not its normalisers, which are
    refit to the new data), as an iterative learner such as RP1 does between rounds.
    """
    cfg.validate()
    x, y = _targets(obs, action, reward, next_obs)
    n = x.shape[0]
    if n < 2:
        raise ValueError(f"need at least 2 transitions to train an ensemble, got {n}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("transitions contain NaN or inf; clean the dataset before training")
    obs_dim, act_dim = np.shape(obs)[-1], np.shape(action)[-1]
    k_split, k_init = jax.random.split(key)
    # Everything whose shape follows the data's length (split, normalisation, bootstrap and
    # shuffle indices) is done with numpy on the host, and the device only sees arrays padded
    # to size buckets: a dataset that grows by one episode a round (RP1) then compiles once per
    # bucket instead of some 70 small programs every round (most of a round's model fit).
    rng = np.random.default_rng(np.asarray(jax.random.key_data(k_split)).ravel())
    perm = rng.permutation(n)
    n_hold = max(1, min(int(n * cfg.holdout_ratio), cfg.max_holdout))
    hold, train = perm[:n_hold], perm[n_hold:]
    in_norm, out_norm = Normalizer.fit(x[train]), Normalizer.fit(y[train])
    xn = ((x - np.asarray(in_norm.mean)) / np.asarray(in_norm.std)).astype(np.float32)
    yn = ((y - np.asarray(out_norm.mean)) / np.asarray(out_norm.std)).astype(np.float32)

    module, params = init_ensemble(k_init, obs_dim, act_dim, cfg)
    if init is not None:
        if (init.obs_dim, init.act_dim, tuple(init.hidden)) != (obs_dim, act_dim, cfg.hidden):
            raise ValueError("warm-start model has other dimensions than this ensemble config")
        params = init.params
    tx, epoch_fn, holdout_fn = _make_epoch(module, cfg)
    state = EnsembleTrainState(params, jax.vmap(tx.init)(params))

    n_tr = len(train)
    bs = min(cfg.batch_size, n_tr)
    n_batches = max(1, n_tr // bs)
    chunk = min(CHUNK, n_batches)
    n_batches = -(-n_batches // chunk) * chunk  # whole chunks; indices wrap (a bootstrap anyway)
    x_tr, y_tr = _pad(xn[train], _bucket(n_tr)), _pad(yn[train], _bucket(n_tr))
    mask_ho = _pad(np.ones(n_hold, np.float32), _bucket(n_hold))
    x_ho, y_ho = _pad(xn[hold], _bucket(n_hold)), _pad(yn[hold], _bucket(n_hold))
    best = np.asarray(holdout_fn(state.params, x_ho, y_ho, mask_ho))
    best_params = state.params
    since, history, steps = 0, [], 0
    cap = cfg.max_grad_steps
    for ep in range(cfg.max_epochs):
        if cfg.bootstrap:
            boot = rng.integers(0, n_tr, (cfg.num_members, n_tr))
        else:
            boot = np.tile(np.arange(n_tr), (cfg.num_members, 1))
        order = rng.permuted(boot, axis=1)  # each member's own shuffle of its own bootstrap
        reps = -(-n_batches * bs // n_tr)
        order = np.tile(order, (1, reps))[:, : n_batches * bs]
        idx = order.reshape(cfg.num_members, n_batches, bs).swapaxes(0, 1).astype(np.int32)
        losses = []
        for c in range(0, n_batches, chunk):
            state, loss = epoch_fn(state, x_tr, y_tr, idx[c : c + chunk])
            losses.append(loss)
            steps += chunk
            if cap is not None and steps >= cap:
                break
        train_loss = jnp.mean(jnp.stack(losses))
        mse = np.asarray(holdout_fn(state.params, x_ho, y_ho, mask_ho))
        if not np.isfinite(mse).all():
            raise FloatingPointError(f"ensemble training diverged at epoch {ep}: holdout {mse}")
        improved = (best - mse) / np.maximum(best, 1e-12) > cfg.improvement
        best = np.where(improved, mse, best)
        imp = jnp.asarray(improved)
        best_params = jax.tree.map(
            lambda new, old: jnp.where(imp.reshape((-1,) + (1,) * (new.ndim - 1)), new, old),
            state.params,
            best_params,
        )
        row = {"epoch": ep, "train_loss": float(train_loss), "holdout_mse": mse.tolist()}
        history.append(row)
        if log is not None:
            log(row)
        since = 0 if improved.any() else since + 1
        if since >= cfg.patience or (cap is not None and steps >= cap):
            break
    elites = np.argsort(best)[: cfg.num_elites].astype(np.int32)
    model = EnsembleModel(
        params=best_params,
        in_norm=in_norm,
        out_norm=out_norm,
        elites=jnp.asarray(elites),
        holdout_mse=jnp.asarray(best, jnp.float32),
        obs_dim=int(obs_dim),
        act_dim=int(act_dim),
        hidden=tuple(cfg.hidden),
        activation=cfg.activation,
    )
    info = {
        "holdout_rmse": _elite_rmse(model, x[hold], y[hold]),
        "epochs": len(history),
        "grad_steps": steps,
        "holdout_mse": best.tolist(),
        "elites": elites.tolist(),
        "num_train": n_tr,
        "num_holdout": n_hold,
        "history": history,
    }
    return model, info


def ensemble_template(obs_dim: int, act_dim: int, cfg: EnsembleConfig) -> EnsembleModel:
    """An :class:`EnsembleModel` of the right structure and shapes, to restore a saved one into."""
    _, params = init_ensemble(jax.random.key(0), obs_dim, act_dim, cfg)
    unit = lambda d: Normalizer(jnp.zeros(d), jnp.ones(d))
    return EnsembleModel(
        params=params,
        in_norm=unit(obs_dim + act_dim),
        out_norm=unit(1 + obs_dim),
        elites=jnp.zeros(cfg.num_elites, jnp.int32),
        holdout_mse=jnp.zeros(cfg.num_members),
        obs_dim=obs_dim,
        act_dim=act_dim,
        hidden=tuple(cfg.hidden),
        activation=cfg.activation,
    )


def model_rmse(model: EnsembleModel, obs, action, reward, next_obs) -> float:
    """RMSE (original units) of the elites' mean ``[reward, delta]`` prediction on data."""
    x, y = _targets(obs, action, reward, next_obs)
    return _elite_rmse(model, x, y)


def _elite_rmse(model: EnsembleModel, x: np.ndarray, y: np.ndarray) -> float:
    # one definition for the error on new data and on the held-out split (``holdout_rmse``),
    # so RP1's eq. D.1 divides an RMSE by an RMSE in the same units; padded to a size bucket
    # so that a held-out split that grows every round does not compile every round
    n, b = len(x), _bucket(len(x))
    mask = _pad(np.ones(n, np.float32), b)
    return float(_elite_sq_err(model, _pad(x, b), _pad(y, b), mask, n))


@jax.jit
def _elite_sq_err(model: EnsembleModel, x, y, mask, n) -> jax.Array:
    od = model.obs_dim
    mean = predict(model, x[:, :od], x[:, od:]).mean[model.elites].mean(0)
    return jnp.sqrt((jnp.square(mean - y).mean(-1) * mask).sum() / n)
