"""Population schedulers with one ask/tell interface: PBT, PB2 and its mixed-input family,
random search and ASHA.

Every ready step the runner calls ``tell(state, scores)`` with each agent's current score and
then ``ask(state, key)``, which returns a :class:`Decision`: for each agent, whose weights (and
optimizer state) it continues from, its hyperparameters for the next interval, and whether it
restarts from scratch (ASHA). The state is explicit (a dataclass the caller threads through)
and so is the PRNG key; nothing is hidden in the object, so the same numerics serve the in-JAX
population runner and the Ray Tune adapter.

Exploitation (all PBT-style methods): the agents are ranked, ties broken at random and NaN
scores ranked last; each agent in the bottom ``quantile`` picks a parent uniformly from the top
``quantile`` and is replaced by it only if the parent's score is strictly higher (so equal
scores never trigger a copy). Exploration then sets the replaced agents' hyperparameters:

- ``pbt``: the parent's values, each continuous one resampled with ``resample_prob`` or else
  multiplied by 0.8 or 1.2 (clipped to the bounds); categories resampled with
  ``resample_prob``, else kept.
- ``pb2``: continuous values by batch GP-UCB (:mod:`ucb`) on the time-varying GP, fitted to
  ``(t, x, score before, improvement)`` for every agent and interval so far; categories drawn
  uniformly at random (the thesis' PB2-Rand).
- ``pb2-mult``: categories by TV.EXP3.M, then one GP per category (fitted to that category's
  data only).
- ``pb2-mix``: categories by TV.EXP3.M, then one GP with the mixed kernel of eq. 3.6 over all
  data, conditioned on the chosen categories.
- ``pb2-indep``: categories by TV.EXP3.M, continuous values by a GP that ignores categories.
- ``random``: random search, B fixed configurations drawn once, never copied.
- ``asha``: asynchronous successive halving over the population's slots: at rungs
  ``min_rounds * eta^k`` an agent continues if its score is in the top ``1/eta`` of every score
  recorded at that rung so far, otherwise its slot restarts from scratch with a new random
  configuration.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.autorl import bandits as bd
from openended.autorl import gp
from openended.autorl.space import SearchSpace
from openended.autorl.ucb import beta_t, select_batch

METHODS = ("pbt", "pb2", "pb2-mult", "pb2-mix", "pb2-indep", "random", "asha")
_BANDIT = ("pb2-mult", "pb2-mix", "pb2-indep")


@dataclass(frozen=True)
class SchedulerConfig:
    method: str = "pb2"
    population: int = 4
    quantile: float = 0.25
    """Fraction of agents in the bottom (replaced) and top (parents) groups, in [0, 0.5]."""
    num_rounds: int = 50
    """Expected number of ready steps: TV.EXP3.M's horizon T (sets gamma and alpha)."""
    perturb: tuple[float, float] = (0.8, 1.2)
    resample_prob: float = 0.25
    max_data: int = 512
    """GP data window: the most recent points (the time kernel forgets older ones anyway)."""
    context: bool = True
    """Give the GP each interval's starting score as an input (the clone's context)."""
    gp_starts: int = 4
    gp_steps: int = 60
    gp_refit_starts: int | None = None
    """Starts and Adam steps of a fit that has the previous fit as its warm start (``None``:
    ``gp_starts`` and ``gp_steps``). The Ray adapter refits cheaply: the data grow by a few rows
    per decision, so the previous optimum is close."""
    gp_refit_steps: int | None = None
    gp_full_refit_growth: float | None = None
    """Refit in full (``gp_starts`` starts of ``gp_steps`` steps, the previous fit one of them)
    whenever the fitted rows have grown by this factor since the last full fit, and cheaply
    (``gp_refit_*``) in between; ``None``: only the first fit is full. The cheap refits alone
    stay in the optimum of the first fit's few rows, or in one that a short random start found,
    while the data grow (``benchmarks/pb2_refit_replay.py``); a geometric schedule costs
    O(log n) full fits."""
    gp_fit_window: int | None = None
    """Fit the kernel hyperparameters to the most recent this-many rows only (``None``: all);
    the posterior still conditions on every row. The fit's cost (Adam steps through a
    Cholesky) then stops growing with the data, as Ray's PB2 bounds its own with a window."""
    gp_min_capacity: int = 64
    """Smallest padded GP data size (sizes are powers of two, each compiled once)."""
    pending_capacity: int = 0
    """Pad points pending from other calls (the Ray adapter) to a multiple of this, so their
    number does not change shapes; 0 pads nothing."""
    gp_noise: tuple[float, float] = (1e-3, 2.0)
    """Bounds of the GP's learned noise variance (``y`` standardised). A high floor models a
    noisy objective; a floor near 0 lets the GP interpolate the data, as Ray's PB2 does."""
    ucb_candidates: int = 256
    asha_eta: int = 3
    asha_min_rounds: int = 1

    def validate(self) -> SchedulerConfig:
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; expected one of {METHODS}")
        if self.population < 1:
            raise ValueError(f"population={self.population} must be >= 1")
        if not 0.0 <= self.quantile <= 0.5:
            raise ValueError(f"quantile={self.quantile} must lie in [0, 0.5]")
        if self.num_rounds < 1:
            raise ValueError(f"num_rounds={self.num_rounds} must be >= 1")
        if not 0.0 <= self.resample_prob <= 1.0:
            raise ValueError(f"resample_prob={self.resample_prob} must lie in [0, 1]")
        if len(self.perturb) != 2 or min(self.perturb) <= 0:
            raise ValueError(f"perturb={self.perturb} must be two positive factors")
        if len(self.gp_noise) != 2 or not 0 < self.gp_noise[0] < self.gp_noise[1]:
            raise ValueError(f"gp_noise={self.gp_noise} must be (low, high) with 0 < low < high")
        if self.max_data < 4:
            raise ValueError(f"max_data={self.max_data} must be >= 4")
        for name in ("gp_starts", "gp_steps", "gp_refit_starts", "gp_refit_steps"):
            v = getattr(self, name)
            if v is not None and v < (1 if name.endswith("starts") else 0):
                raise ValueError(f"{name}={v} must be >= {1 if name.endswith('starts') else 0}")
        g = self.gp_full_refit_growth
        if g is not None and not g > 1.0:
            raise ValueError(f"gp_full_refit_growth={g} must be > 1 (or None)")
        if self.gp_fit_window is not None and self.gp_fit_window < 4:
            raise ValueError(f"gp_fit_window={self.gp_fit_window} must be >= 4 (or None)")
        if self.gp_min_capacity < 1 or self.pending_capacity < 0:
            raise ValueError(
                f"gp_min_capacity={self.gp_min_capacity} must be >= 1 and "
                f"pending_capacity={self.pending_capacity} >= 0"
            )
        if self.asha_eta < 2 or self.asha_min_rounds < 1:
            raise ValueError("asha_eta must be >= 2 and asha_min_rounds >= 1")
        return self

    @property
    def num_quantile(self) -> int:
        """Agents per quantile: ceil(B * q), at most half the population."""
        b = self.population
        return min(math.ceil(b * self.quantile - 1e-9), b // 2)


@dataclass
class Decision:
    parents: np.ndarray  # [B] int: agent b continues from agent parents[b]'s weights
    hparams: dict[str, np.ndarray]  # the next interval's hyperparameters
    explored: np.ndarray  # [B] bool: new hyperparameters chosen by the explore step
    reset: np.ndarray  # [B] bool: restart from freshly initialised weights (ASHA)


@dataclass(frozen=True)
class SchedulerState:
    round: int
    hparams: dict[str, np.ndarray]
    scores: np.ndarray  # [B] last told scores
    start_scores: np.ndarray  # [B] score at the start of the current interval (NaN: unknown)
    # GP data, one row per agent and interval
    data_u: np.ndarray  # [n, d]
    data_ctx: np.ndarray  # [n]
    data_c: np.ndarray  # [n, m]
    data_t: np.ndarray  # [n]
    data_y: np.ndarray  # [n]
    exp3: bd.Exp3State | None = None
    exp3_pending: dict[str, Any] | None = None  # last draw awaiting its gains
    gp_warm: dict[str, gp.KernelParams] = field(default_factory=dict)
    gp_full_rows: dict[str, int] = field(default_factory=dict)  # rows at each GP's last full fit
    ages: np.ndarray | None = None  # ASHA: rounds since each slot (re)started
    rungs: dict[int, list[float]] = field(default_factory=dict)

    def replace(self, **kw: Any) -> SchedulerState:
        return dataclasses.replace(self, **kw)


def _rng(key: jax.Array) -> np.random.Generator:
    return np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist())


class Scheduler:
    """Holds only static things (the space and the config); all state is passed in and out."""

    def __init__(self, space: SearchSpace, config: SchedulerConfig):
        self.space = space
        self.cfg = config.validate()
        if self.cfg.method in _BANDIT and space.num_joint > 1:
            k = max(1, min(self.cfg.num_quantile, space.num_joint - 1))
            self.exp3_cfg: bd.Exp3Config | None = bd.Exp3Config(
                space.num_joint, k, self.cfg.num_rounds
            ).validate()
        else:
            self.exp3_cfg = None

    # -- init ---------------------------------------------------------------------------------

    def init(
        self, key: jax.Array, hparams: dict[str, Any] | None = None
    ) -> tuple[SchedulerState, dict[str, np.ndarray]]:
        """Initial state and hyperparameters (uniform over the space unless given)."""
        b = self.cfg.population
        if hparams is None:
            hparams = self.space.sample(_rng(key), b)
        else:
            hparams = {k: np.asarray(v) for k, v in hparams.items()}
            self.space.validate(hparams)
            if self.space.batch_size(hparams) != b:
                raise ValueError(
                    f"initial hparams have {self.space.batch_size(hparams)} rows, population is {b}"
                )
        sp = self.space
        state = SchedulerState(
            round=0,
            hparams=hparams,
            scores=np.full(b, np.nan),
            start_scores=np.full(b, np.nan),
            data_u=np.zeros((0, sp.dim)),
            data_ctx=np.zeros(0),
            data_c=np.zeros((0, len(sp.categorical)), np.int32),
            data_t=np.zeros(0),
            data_y=np.zeros(0),
            exp3=bd.exp3_init(self.exp3_cfg) if self.exp3_cfg else None,
            ages=np.zeros(b, np.int64),
        )
        return state, hparams

    # -- tell ---------------------------------------------------------------------------------

    def tell(self, state: SchedulerState, scores: Any) -> SchedulerState:
        """Record the scores at the end of an interval (one per agent; NaN allowed)."""
        scores = np.asarray(scores, np.float64).reshape(-1)
        if scores.shape[0] != self.cfg.population:
            raise ValueError(
                f"got {scores.shape[0]} scores for a population of {self.cfg.population}"
            )
        t = state.round + 1
        y = scores - state.start_scores
        ok = np.isfinite(y)
        sp = self.space
        hp = state.hparams
        new = {
            "data_u": np.concatenate([state.data_u, sp.to_unit(hp)[ok]]),
            "data_ctx": np.concatenate([state.data_ctx, state.start_scores[ok]]),
            "data_c": np.concatenate([state.data_c, sp.categories(hp)[ok]]),
            "data_t": np.concatenate([state.data_t, np.full(ok.sum(), float(t))]),
            "data_y": np.concatenate([state.data_y, y[ok]]),
        }
        keep = self.cfg.max_data
        new = {k: v[-keep:] for k, v in new.items()}
        exp3 = state.exp3
        if state.exp3_pending is not None and exp3 is not None:
            exp3 = self._exp3_feedback(exp3, state.exp3_pending, y)
        return state.replace(
            round=t, scores=scores, exp3=exp3, exp3_pending=None, ages=state.ages + 1, **new
        )

    def _exp3_feedback(self, exp3: bd.Exp3State, pend: dict[str, Any], y: np.ndarray):
        """Gains in [0, 1]: each improvement min-max scaled over this round's population."""
        fin = np.isfinite(y)
        if not fin.any():
            return exp3
        lo, hi = y[fin].min(), y[fin].max()
        g = np.where(fin, (y - lo) / (hi - lo) if hi > lo else 0.5, 0.0)
        c = self.exp3_cfg.num_arms
        tot, cnt = np.zeros(c), np.zeros(c)
        for agent, arm in pend["assign"]:
            tot[arm] += g[agent]
            cnt[arm] += 1
        gains = np.where(cnt > 0, tot / np.maximum(cnt, 1), 0.0)
        # Only the arms given to an agent were played; with fewer explorers than drawn arms
        # the played ones are a uniform subset, so each arm's probability of being played is
        # p_c * (distinct arms used) / k, and the importance weight uses that.
        played = np.asarray(pend["played"]) & (cnt > 0)
        return bd.exp3_update(
            exp3,
            self.exp3_cfg,
            jnp.asarray(played),
            jnp.asarray(gains, jnp.float32),
            jnp.asarray(bd.played_probability(pend["p"], int(played.sum()), self.exp3_cfg)),
            jnp.asarray(pend["s0"]),
        )

    # -- ask ----------------------------------------------------------------------------------

    def ask(self, state: SchedulerState, key: jax.Array) -> tuple[SchedulerState, Decision]:
        b = self.cfg.population
        k_rank, k_exp = jax.random.split(key)
        if self.cfg.method == "asha":
            return self._asha(state, k_exp)
        parents = np.arange(b)
        if self.cfg.method != "random":
            parents = self.exploit(state.scores, k_rank)
        explored = parents != np.arange(b)
        hp = {k: np.array(v) for k, v in state.hparams.items()}
        state = state.replace(start_scores=state.scores[parents].copy())
        if explored.any():
            idx = np.flatnonzero(explored)
            state, new = self._explore(state, k_exp, idx, parents[idx])
            for name in self.space.names:
                hp[name][idx] = new[name]
        decision = Decision(parents, hp, explored, np.zeros(b, bool))
        return state.replace(hparams=hp), decision

    def step(self, state: SchedulerState, key: jax.Array, scores: Any):
        """``tell`` then ``ask``."""
        return self.ask(self.tell(state, scores), key)

    def exploit(self, scores: np.ndarray, key: jax.Array) -> np.ndarray:
        """Truncation selection; returns each agent's parent (itself if kept)."""
        b, nq = self.cfg.population, self.cfg.num_quantile
        parents = np.arange(b)
        if nq == 0:
            return parents
        rng = _rng(key)
        s = np.where(np.isfinite(scores), scores, -np.inf)
        order = np.lexsort((rng.permutation(b), s))  # ascending score, random among ties
        bottom, top = order[:nq], order[-nq:]
        for agent in bottom:
            parent = top[rng.integers(nq)]
            if s[parent] > s[agent]:
                parents[agent] = parent
        return parents

    # -- explore ------------------------------------------------------------------------------

    def _explore(self, state: SchedulerState, key: jax.Array, idx: np.ndarray, par: np.ndarray):
        m = self.cfg.method
        sp = self.space
        k_cat, k_cont = jax.random.split(key)
        parent_hp = {k: np.asarray(v)[par] for k, v in state.hparams.items()}
        if m == "pbt":
            return state, self._perturb(parent_hp, _rng(key))
        rng = _rng(k_cat)
        n = len(idx)
        if m in _BANDIT and state.exp3 is not None:
            state, joint = self._bandit_categories(state, k_cat, idx)
            cats = sp.from_joint(joint)
        elif sp.categorical:
            cats = sp.categories(sp.sample(rng, n))
        else:
            cats = np.zeros((n, 0), np.int32)
        if sp.dim == 0:
            return state, sp.combine(np.zeros((n, 0)), cats)
        state, unit = self._gp_continuous(state, k_cont, par, cats)
        return state, sp.combine(unit, cats)

    def _perturb(self, hp: dict[str, np.ndarray], rng: np.random.Generator):
        out = {}
        n = len(next(iter(hp.values())))
        fresh = self.space.sample(rng, n)
        for p in self.space.params:
            resample = rng.uniform(size=n) < self.cfg.resample_prob
            if hasattr(p, "choices"):
                out[p.name] = np.where(resample, fresh[p.name], hp[p.name]).astype(np.int32)
            else:
                factor = np.asarray(self.cfg.perturb)[rng.integers(0, 2, n)]
                v = np.clip(hp[p.name] * factor, p.low, p.high)
                out[p.name] = np.where(resample, fresh[p.name], v).astype(np.float32)
        return out

    def _bandit_categories(self, state: SchedulerState, key: jax.Array, idx: np.ndarray):
        cfg = self.exp3_cfg
        mask, p, s0 = bd.exp3_select(key, state.exp3, cfg)
        arms = bd.mask_to_arms(mask)
        arms = arms[_rng(key).permutation(len(arms))]
        # More explorers than distinct arms (k is capped at C - 1): reuse the drawn arms.
        joint = arms[np.arange(len(idx)) % len(arms)]
        pending = {
            "played": np.asarray(mask),
            "p": np.asarray(p),
            "s0": np.asarray(s0),
            "assign": list(zip(idx.tolist(), joint.tolist())),
        }
        return state.replace(exp3_pending=pending), joint

    def _gp_continuous(
        self,
        state: SchedulerState,
        key: jax.Array,
        parents: np.ndarray,
        cats: np.ndarray,
        pending: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> tuple[SchedulerState, np.ndarray]:
        """UCB choices in the unit cube for explorers cloning ``parents`` with categories
        ``cats``. ``pending = (unit [P, d], parent scores [P], cats [P, m])`` are points chosen
        earlier in this round outside this call (the Ray adapter's asynchronous explores)."""
        sp, cfg = self.space, self.cfg
        n = len(parents)
        k_fit, k_sel, k_rand = jax.random.split(key, 3)
        fallback = np.asarray(jax.random.uniform(k_rand, (n, sp.dim)))
        u, y = state.data_u, state.data_y
        if len(y) < 2 or np.std(y) == 0:
            return state, fallback
        # Scores enter the GP scaled to [0, 1] over everything seen; y is standardised.
        allctx = np.concatenate([state.data_ctx, state.scores[np.isfinite(state.scores)]])
        lo, hi = allctx.min(), allctx.max()

        def scale(v: np.ndarray) -> np.ndarray:
            return (v - lo) / (hi - lo) if hi > lo else np.zeros_like(v)

        yn = (y - y.mean()) / y.std()
        ctx_cols = scale(state.data_ctx)[:, None] if cfg.context else np.zeros((len(y), 0))
        x = np.concatenate([u, ctx_cols], 1)
        q_ctx = scale(state.scores[parents])[:, None] if cfg.context else np.zeros((n, 0))
        q_ctx = np.nan_to_num(q_ctx)
        t_next = jnp.asarray(float(state.round + 1))
        beta = beta_t(state.round + 1)
        warm = dict(state.gp_warm)
        # getattr: a state unpickled from a checkpoint written before the field existed.
        full_rows = dict(getattr(state, "gp_full_rows", {}))
        out = fallback.copy()
        method = cfg.method
        if method == "pb2-mult":
            joint_data = sp.joint_index(state.data_c)
            joint_q = sp.joint_index(cats)
            groups = [(a, joint_data == a, joint_q == a) for a in np.unique(joint_q)]
            kind, c_data, c_q = "tv_se", np.zeros((len(y), 0)), np.zeros((n, 0))
        else:
            groups = [(None, np.ones(len(y), bool), np.ones(n, bool))]
            mixed = method == "pb2-mix" and sp.categorical
            kind = "tv_mixed" if mixed else "tv_se"
            c_data = state.data_c if mixed else np.zeros((len(y), 0))
            c_q = cats if mixed else np.zeros((n, 0))
        for g, (arm, rows, qs) in enumerate(groups):
            if rows.sum() < 2 or np.std(yn[rows]) == 0:
                continue
            yg = yn[rows] - yn[rows].mean()
            data = gp.make_data(
                x[rows],
                state.data_t[rows],
                yg,
                c_data[rows],
                capacity=gp.capacity_for(int(rows.sum()), cfg.gp_min_capacity),
            )
            fit_data = data
            w = cfg.gp_fit_window
            if w is not None and rows.sum() > w:
                # Rows are in time order: the window is the most recent w.
                fit_data = gp.make_data(
                    x[rows][-w:],
                    state.data_t[rows][-w:],
                    yg[-w:],
                    c_data[rows][-w:],
                    capacity=gp.capacity_for(w, cfg.gp_min_capacity),
                )
            wkey = f"{kind}:{arm}:{x.shape[1]}"
            prev = warm.get(wkey)
            n_fit = int(rows.sum()) if w is None else min(int(rows.sum()), w)
            growth = cfg.gp_full_refit_growth
            full = prev is None or (
                growth is not None and n_fit >= growth * full_rows.get(wkey, n_fit)
            )
            params, _ = gp.fit(
                jax.random.fold_in(k_fit, g),
                fit_data,
                kind,
                warm=prev,
                n_starts=cfg.gp_starts if full else (cfg.gp_refit_starts or cfg.gp_starts),
                steps=cfg.gp_steps if full or cfg.gp_refit_steps is None else cfg.gp_refit_steps,
                bounds=gp.GPBounds(noise_var=tuple(cfg.gp_noise)),
            )
            warm[wkey] = params
            if full:
                full_rows[wkey] = n_fit
            pend = None
            pcap = cfg.pending_capacity
            if (pending is not None and len(pending[0])) or pcap:
                if pending is None:
                    pending = (np.zeros((0, sp.dim)), np.zeros(0), np.zeros((0, cats.shape[1])))
                pu, ps, pc = pending
                pc = np.asarray(pc, np.int32).reshape(len(pu), cats.shape[1])
                pick = np.ones(len(pu), bool) if arm is None else sp.joint_index(pc) == arm
                npick = int(pick.sum())
                if npick or pcap:
                    pctx = scale(ps[pick])[:, None] if cfg.context else np.zeros((npick, 0))
                    # Padded to a fixed multiple, masked off: the count of pending points
                    # changes from call to call and would otherwise recompile select_batch.
                    pend = gp.make_data(
                        np.concatenate([pu[pick], np.nan_to_num(pctx)], 1),
                        np.full(npick, float(state.round + 1)),
                        np.zeros(npick),
                        pc[pick] if kind == "tv_mixed" else None,
                        capacity=max(1, -(-npick // pcap)) * pcap if pcap else npick,
                    )
                    if kind != "tv_mixed":
                        pend = pend._replace(c=jnp.zeros((pend.y.shape[0], 0), jnp.int32))
            sel, _ = select_batch(
                jax.random.fold_in(k_sel, g),
                params,
                data,
                kind,
                sp.dim,
                jnp.asarray(q_ctx[qs], jnp.float32),
                t_next,
                jnp.asarray(c_q[qs], jnp.int32),
                beta,
                n_candidates=cfg.ucb_candidates,
                pending=pend,
            )
            out[qs] = np.asarray(sel)
        return state.replace(gp_warm=warm, gp_full_rows=full_rows), out

    # -- ASHA ---------------------------------------------------------------------------------

    def _asha(self, state: SchedulerState, key: jax.Array) -> tuple[SchedulerState, Decision]:
        cfg, b = self.cfg, self.cfg.population
        rungs = {k: list(v) for k, v in state.rungs.items()}
        reset = np.zeros(b, bool)
        s = np.where(np.isfinite(state.scores), state.scores, -np.inf)
        for agent in range(b):
            age = int(state.ages[agent])
            level = math.log(age / cfg.asha_min_rounds, cfg.asha_eta) if age else -1.0
            if age and abs(level - round(level)) < 1e-9:
                rec = rungs.setdefault(int(round(level)), [])
                rec.append(float(s[agent]))
                keep = max(1, len(rec) // cfg.asha_eta)
                cutoff = sorted(rec, reverse=True)[keep - 1]
                if not np.isfinite(s[agent]) or s[agent] < cutoff:
                    reset[agent] = True
        hp = {k: np.array(v) for k, v in state.hparams.items()}
        if reset.any():
            fresh = self.space.sample(_rng(key), int(reset.sum()))
            for name in self.space.names:
                hp[name][reset] = fresh[name]
        ages = np.where(reset, 0, state.ages)
        start = np.where(reset, np.nan, state.scores)
        state = state.replace(hparams=hp, rungs=rungs, ages=ages, start_scores=start)
        return state, Decision(np.arange(b), hp, reset.copy(), reset)
