"""PBT and the PB2 family as drop-in Ray Tune schedulers, sharing our numerics.

A Ray PB2 script runs by changing one import::

    from openended.autorl.ray_tune import PB2   # was: from ray.tune.schedulers.pb2 import PB2

    pb2 = PB2(time_attr="training_iteration", perturbation_interval=5,
              hyperparam_bounds={"lr": [1e-4, 1e-1]})
    tune.Tuner(train, param_space=..., tune_config=tune.TuneConfig(
        metric="score", mode="max", scheduler=pb2, num_samples=4)).fit()

``PB2``, ``PB2Mix``, ``PB2Mult``, ``PB2Indep`` and ``PBT`` take Ray's arguments (``time_attr,
metric, mode, perturbation_interval, hyperparam_bounds`` or ``hyperparam_mutations``,
``quantile_fraction, log_config, require_attrs, synch, custom_explore_fn``), ``metric`` and
``mode`` from the scheduler or from ``tune.TuneConfig``, and a space of ``[low, high]`` bounds,
Ray domains (``tune.uniform``, ``tune.loguniform``, ``tune.choice``) or our own
:class:`~openended.autorl.space.Continuous` / ``Categorical``. The population is the set of
trials Tune creates (``num_samples``); the bandit's horizon comes from ``RunConfig(stop=...)``
on ``time_attr`` or from ``num_rounds``. See docs/ray_tune.md.

Ray does the bookkeeping it is good at (ranking, checkpointing, pausing and restoring trials
on exploit); the explore step is ours: the time-varying GP with learned noise, batch UCB and
TV.EXP3.M of the in-JAX runner (:mod:`schedulers`).

Data: at every ready step of a trial we record ``(round, hyperparameters, score before, score
change per unit of time_attr)``, with ``round = time / perturbation_interval``; as in Ray's PB2
the change is divided by the time it took, so unevenly reporting trials are comparable. A
clone's "score before" is its parent's score at the copy. Ray runs trials asynchronously, so a
PB2 batch is the set of explore calls in the same round: later ones see the earlier ones as
pending points. The bandit draws once per round and hands the drawn categories to that round's
explorers in turn; it is updated once per round, with each arm's probability of being played.

Speed: every shape the GP meets is compiled once per process. The data are padded to powers of
two from ``gp_min_capacity`` to ``max_data``, pending points to a multiple of
``pending_capacity``, and with ``warmup=True`` a background thread compiles all of them when
the scheduler is made, while Tune starts the trials; the first decision waits for it to
finish. The kernel is fitted to the most recent ``gp_fit_window`` rows. A fit is full (all
starts and steps, the previous optimum one of the starts) at the first decision and whenever
those rows have grown by half since the last full fit; between full fits a decision refits from
the previous optimum alone, with fewer steps. (Cheap refits alone stay in the optimum of the
first fit's few rows, or in an unconverged one a short random start found.)

Query context (``query_context``): the GP's inputs include each interval's starting score. A
clone's new interval starts from the clone's current score (``"clone-score"``, the default);
Ray's PB2 asks at the starting score of the clone's last interval (``"last-start"``).
"""

from __future__ import annotations

import copy
import logging
import math
import threading
from collections.abc import Callable, Mapping
from typing import Any

import jax
import numpy as np

from openended.autorl import bandits as bd
from openended.autorl.gp import capacity_for as gp_capacity_for
from openended.autorl.schedulers import Scheduler, SchedulerConfig, SchedulerState
from openended.autorl.space import Categorical, Continuous, Param, SearchSpace

try:
    from ray.tune.schedulers import PopulationBasedTraining as _RayPBT
    from ray.tune.search import sample as _ray_sample

    _RAY_ERROR: ImportError | None = None
except ImportError as _e:  # pragma: no cover - depends on the environment
    _RayPBT = object  # type: ignore[assignment,misc]
    _ray_sample = None
    _RAY_ERROR = _e

logger = logging.getLogger(__name__)

RAY_METHODS = ("pbt", "pb2", "pb2-mult", "pb2-mix", "pb2-indep")
QUERY_CONTEXTS = ("last-start", "clone-score")
_FORMS = (
    "[low, high] (continuous), tune.uniform / tune.loguniform, tune.choice([...]), "
    "(low, high, 'log'), or openended.autorl.space.Continuous / Categorical"
)


# -- search spaces ---------------------------------------------------------------------------


def param_from_ray(name: str, spec: Any, lists_are_choices: bool = False) -> Param:
    """One hyperparameter from a Ray-style specification.

    ``[low, high]`` is a continuous range, as in Ray's PB2 ``hyperparam_bounds`` (with
    ``lists_are_choices``, Ray PBT's ``hyperparam_mutations`` convention, a list is the set of
    choices instead)."""
    if isinstance(spec, (Continuous, Categorical)):
        if spec.name != name:
            raise ValueError(f"hyperparameter {name!r} is given as a {spec!r} named {spec.name!r}")
        return spec
    if _ray_sample is not None and isinstance(spec, _ray_sample.Domain):
        sampler = spec.get_sampler()
        if isinstance(spec, _ray_sample.Categorical):
            return Categorical(name, tuple(spec.categories))
        if isinstance(spec, _ray_sample.Float) and isinstance(sampler, _ray_sample.Uniform):
            return Continuous(name, float(spec.lower), float(spec.upper))
        if isinstance(spec, _ray_sample.Float) and isinstance(sampler, _ray_sample.LogUniform):
            if getattr(sampler, "base", 10) not in (10, math.e, 2):
                logger.debug("log base %s is irrelevant: the GP works in log space", sampler.base)
            return Continuous(name, float(spec.lower), float(spec.upper), log=True)
        raise ValueError(
            f"hyperparameter {name!r}: Ray domain {spec!r} (sampler {type(sampler).__name__}) "
            f"is not supported; use {_FORMS}"
        )
    if isinstance(spec, dict):
        raise ValueError(
            f"hyperparameter {name!r}: nested hyperparameter dicts are not supported; "
            "flatten them into top-level keys"
        )
    if callable(spec):
        raise ValueError(
            f"hyperparameter {name!r}: callables are not supported (the GP needs bounds); "
            f"use {_FORMS}"
        )
    if isinstance(spec, (list, tuple)):
        if lists_are_choices and isinstance(spec, list):
            return Categorical(name, tuple(spec))
        if len(spec) == 3 and spec[2] in ("log", "linear"):
            return Continuous(name, float(spec[0]), float(spec[1]), spec[2] == "log")
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in spec)
        if len(spec) == 2 and numbers:
            return Continuous(name, float(spec[0]), float(spec[1]))
        raise ValueError(
            f"hyperparameter {name!r}: {spec!r} is not [low, high]; for a categorical use "
            f"tune.choice({list(spec)!r}). Allowed: {_FORMS}"
        )
    raise ValueError(f"hyperparameter {name!r}: cannot read {spec!r}; use {_FORMS}")


def space_from_ray(
    spec: Mapping[str, Any] | SearchSpace, lists_are_choices: bool = False
) -> SearchSpace:
    """A :class:`SearchSpace` from ``hyperparam_bounds`` / ``hyperparam_mutations``."""
    if isinstance(spec, SearchSpace):
        return spec
    if not isinstance(spec, Mapping) or not spec:
        raise ValueError(
            f"hyperparam_bounds must be a non-empty dict of name -> {_FORMS}; got {spec!r}"
        )
    return SearchSpace([param_from_ray(k, v, lists_are_choices) for k, v in spec.items()])


def _ray_domain(p: Param) -> Any:
    """The Ray domain of one of our hyperparameters (what Ray's PBT base class stores)."""
    from ray import tune

    if isinstance(p, Categorical):
        return tune.choice(list(p.choices))
    return tune.loguniform(p.low, p.high) if p.log else tune.uniform(p.low, p.high)


# -- the schedulers --------------------------------------------------------------------------


class _OpenEndedPBT(_RayPBT):  # type: ignore[misc,valid-type]
    """Ray's PBT bookkeeping with our explore step; use a subclass (PB2, PB2Mix, ... PBT)."""

    _method = "pb2"

    def __init__(
        self,
        time_attr: str = "time_total_s",
        metric: str | None = None,
        mode: str | None = None,
        perturbation_interval: float = 60.0,
        hyperparam_bounds: Mapping[str, Any] | SearchSpace | None = None,
        quantile_fraction: float = 0.25,
        log_config: bool = True,
        require_attrs: bool = True,
        synch: bool = False,
        custom_explore_fn: Callable[[dict], dict] | None = None,
        *,
        burn_in_period: float = 0.0,
        resample_probability: float = 0.25,
        perturbation_factors: tuple[float, float] = (1.2, 0.8),
        population: int | None = None,
        num_rounds: int | None = None,
        seed: int = 0,
        query_context: str = "clone-score",
        gp_noise: tuple[float, float] = (1e-3, 2.0),
        warmup: bool = True,
        _lists_are_choices: bool = False,
        **scheduler_options: Any,
    ) -> None:
        if _RAY_ERROR is not None:  # pragma: no cover - depends on the environment
            raise ImportError("Ray Tune is not installed: pip install 'ray[tune]'") from _RAY_ERROR
        if hyperparam_bounds is None:
            raise ValueError(f"{type(self).__name__} needs hyperparam_bounds (a dict of {_FORMS})")
        if mode is not None and mode not in ("max", "min"):
            raise ValueError(f"mode={mode!r} must be 'max' or 'min'")
        if not (isinstance(perturbation_interval, (int, float)) and perturbation_interval > 0):
            raise ValueError(f"perturbation_interval={perturbation_interval!r} must be > 0")
        if query_context not in QUERY_CONTEXTS:
            raise ValueError(f"query_context={query_context!r}; expected one of {QUERY_CONTEXTS}")
        if population is not None and population < 2:
            raise ValueError(f"population={population} must be >= 2 (or None: Tune's trials)")
        if num_rounds is not None and num_rounds < 1:
            raise ValueError(f"num_rounds={num_rounds} must be >= 1 (or None: from the stop)")
        if custom_explore_fn is not None and not callable(custom_explore_fn):
            raise ValueError(f"custom_explore_fn={custom_explore_fn!r} must be callable")
        sp = space_from_ray(hyperparam_bounds, _lists_are_choices)
        # Ray's factors are (up, down); ours are a pair to pick from: the order is irrelevant.
        factors = tuple(float(f) for f in perturbation_factors)
        opts = dict(
            method=self._method,
            quantile=float(quantile_fraction),
            perturb=factors,
            resample_prob=float(resample_probability),
            gp_noise=tuple(gp_noise),
            # Full refits (4 starts x 60 steps) when the fitted rows grow by half, warm refits
            # from the previous optimum between: see docs/benchmarks.md ("refit replay").
            gp_full_refit_growth=1.5,
            gp_refit_starts=1,
            gp_refit_steps=20,
            gp_fit_window=128,
            gp_min_capacity=128,
            pending_capacity=8,
        )
        unknown = sorted(set(scheduler_options) - set(SchedulerConfig.__dataclass_fields__))
        if unknown or "method" in scheduler_options or "population" in scheduler_options:
            raise TypeError(
                f"{type(self).__name__}: unexpected arguments {unknown or ['method/population']}"
                f"; SchedulerConfig fields are {sorted(SchedulerConfig.__dataclass_fields__)}"
            )
        opts.update(scheduler_options)
        # Validate now (a bad quantile or noise bound fails here, not at the first decision).
        SchedulerConfig(population=population or 4, num_rounds=num_rounds or 1, **opts).validate()
        super().__init__(
            time_attr=time_attr,
            metric=metric,
            mode=mode,
            perturbation_interval=perturbation_interval,
            burn_in_period=burn_in_period,
            hyperparam_mutations={p.name: _ray_domain(p) for p in sp.params},
            quantile_fraction=quantile_fraction,
            resample_probability=resample_probability,
            perturbation_factors=perturbation_factors,
            custom_explore_fn=custom_explore_fn,
            log_config=log_config,
            require_attrs=require_attrs,
            synch=synch,
        )
        self.space = sp
        self._opts = opts
        self._population = population
        self._num_rounds = num_rounds
        self._seed = seed
        self._query_context = query_context
        self._core: Scheduler | None = None
        self._key = jax.random.key(seed)
        self._init_rng = np.random.default_rng(seed)
        self._calls = 0
        self._last: dict[str, float] = {}  # trial id -> score at the start of its interval
        self._last_time: dict[str, float] = {}  # trial id -> time_attr at that start
        self._row_start: dict[str, float] = {}  # trial id -> start score of its last row
        self._rows: list[tuple[np.ndarray, np.ndarray, float, float, float]] = []
        self._exp3: bd.Exp3State | None = None
        self._bandit_rounds: dict[int, dict[str, Any]] = {}  # round -> draw, assignment, gains
        self._recent_y: list[float] = []
        self._warm: dict[str, Any] = {}
        self._full_rows: dict[str, int] = {}  # GP rows at each GP's last full refit
        self._round_batch: tuple[int, list[tuple[np.ndarray, float, np.ndarray]]] = (-1, [])
        self._warm_thread: threading.Thread | None = None
        self._warm_error: BaseException | None = None
        if warmup and self._method != "pbt" and sp.dim:
            self._warm_thread = threading.Thread(target=self._warmup, daemon=True)
            self._warm_thread.start()

    # -- pickling (Tune saves its scheduler with the experiment state) --------------------

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        # A thread and a typed PRNG key do not pickle; a restored scheduler compiles on use
        # and rebuilds its key from the seed (decisions fold in the call count).
        state.update(_warm_thread=None, _key=None, _warm_error=None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.__dict__.setdefault("_full_rows", {})  # pickled before full refits existed
        self._key = jax.random.key(self._seed)

    # -- Tune's side ----------------------------------------------------------------------

    def set_search_properties(self, metric: str | None, mode: str | None, **spec: Any) -> bool:
        # Ray's schedulers refuse a metric or mode given both here and in TuneConfig even when
        # they agree; agreeing ones are accepted, a conflict names both values.
        if mode is not None and mode not in ("max", "min"):
            raise ValueError(f"TuneConfig(mode={mode!r}) must be 'max' or 'min'")
        for name, new, old in (("metric", metric, self._metric), ("mode", mode, self._mode)):
            if new is not None and old is not None and new != old:
                raise ValueError(
                    f"{type(self).__name__}: TuneConfig({name}={new!r}) conflicts with the "
                    f"scheduler's {name}={old!r}; give it in one place"
                )
        return super().set_search_properties(
            None if metric == self._metric else metric,
            None if mode == self._mode else mode,
            **spec,
        )

    def on_trial_add(self, tune_controller: Any, trial: Any) -> None:
        # As Ray's PB2: a hyperparameter missing from the trial's config is sampled from the
        # space (seeded), so param_space may leave it out.
        missing = [p for p in self.space.params if p.name not in trial.config]
        if missing:
            hp = self.space.sample(self._init_rng, 1)
            filled = {}
            for p in missing:
                v = hp[p.name][0]
                filled[p.name] = p.choices[int(v)] if isinstance(p, Categorical) else float(v)
            trial.config.update(filled)
            if hasattr(trial, "evaluated_params"):
                trial.evaluated_params.update(filled)
        if self._core is not None and len(self._trial_state) >= self._core.cfg.population:
            raise ValueError(
                f"{type(self).__name__}: trial {trial.trial_id} joins after the first decision, "
                f"which fixed the population at {self._core.cfg.population} trials; Tune must "
                "create the whole population (num_samples) up front"
            )
        if self._population is not None and len(self._trial_state) >= self._population:
            raise ValueError(
                f"{type(self).__name__}(population={self._population}) but Tune creates more "
                "trials; set TuneConfig(num_samples=population) or leave population=None"
            )
        super().on_trial_add(tune_controller, trial)

    def on_trial_complete(self, tune_controller: Any, trial: Any, result: dict) -> None:
        self._forget_assignment(trial.trial_id)
        super().on_trial_complete(tune_controller, trial, result)

    def on_trial_remove(self, tune_controller: Any, trial: Any) -> None:
        self._forget_assignment(trial.trial_id)
        super().on_trial_remove(tune_controller, trial)

    # -- the core scheduler, made at the first decision -----------------------------------

    @property
    def core(self) -> Scheduler:
        if self._core is None:
            self._core = self._make_core(len(self._trial_state))
        return self._core

    def _make_core(self, n_trials: int) -> Scheduler:
        pop = self._population
        if pop is not None and n_trials and n_trials != pop:
            raise ValueError(
                f"{type(self).__name__}(population={pop}) but Tune created {n_trials} trials; "
                "set TuneConfig(num_samples=population) or leave population=None"
            )
        pop = pop or max(n_trials, 2)
        rounds = self._num_rounds
        stops = {
            float(t.stopping_criterion[self._time_attr])
            for t in self._trial_state
            if self._time_attr in (getattr(t, "stopping_criterion", None) or {})
        }
        if stops:
            implied = max(1, math.ceil(max(stops) / self._perturbation_interval))
            if rounds is not None and rounds != implied:
                raise ValueError(
                    f"{type(self).__name__}(num_rounds={rounds}) but RunConfig(stop="
                    f"{{{self._time_attr!r}: {max(stops):g}}}) with perturbation_interval="
                    f"{self._perturbation_interval:g} gives {implied} rounds; drop num_rounds "
                    "or make them agree"
                )
            rounds = implied
        if rounds is None:
            rounds = 50
            if self._method in ("pb2-mult", "pb2-mix", "pb2-indep"):
                logger.warning(
                    "%s: no RunConfig(stop={%r: ...}) and no num_rounds; the bandit's horizon "
                    "is taken as 50 rounds",
                    type(self).__name__,
                    self._time_attr,
                )
        core = Scheduler(
            self.space, SchedulerConfig(population=pop, num_rounds=rounds, **self._opts)
        )
        if core.exp3_cfg is not None:
            self._exp3 = bd.exp3_init(core.exp3_cfg)
            # Compile the bandit's draw and update now, within the first decision, rather than
            # at a later report (their shapes depend on the population, known only now).
            mask, p, s0 = bd.exp3_select(jax.random.key(0), self._exp3, core.exp3_cfg)
            bd.exp3_update(self._exp3, core.exp3_cfg, mask, p, p, s0)
        return core

    def _capacities(self) -> list[int]:
        """The padded data sizes a decision can meet: powers of two up to ``max_data``."""
        lo = self._opts["gp_min_capacity"]
        top = self._opts.get("max_data", SchedulerConfig.max_data)
        caps = [lo]
        while caps[-1] < top:
            caps.append(caps[-1] * 2)
        return caps

    def _warmup(self) -> None:
        """Compile every shape a decision will meet (see the module docstring)."""
        try:
            sp = self.space
            core = Scheduler(sp, SchedulerConfig(population=4, num_rounds=10, **self._opts))
            rng = np.random.default_rng(0)
            m = len(sp.categorical)
            cats = np.zeros((1, m), np.int32)
            pending = (rng.uniform(size=(1, sp.dim)), np.zeros(1), np.zeros((1, m), np.int32))
            warm: dict[str, Any] = {}
            for cap in self._capacities():
                n = min(cap, core.cfg.max_data)
                st = SchedulerState(
                    round=3,
                    hparams={},
                    scores=np.array([0.5]),
                    start_scores=np.array([0.5]),
                    data_u=rng.uniform(size=(n, sp.dim)),
                    data_ctx=rng.uniform(size=n),
                    data_c=np.zeros((n, m), np.int32),
                    data_t=np.repeat(np.arange(n // 4 + 1.0), 4)[:n],
                    data_y=rng.normal(size=n),
                    gp_warm=warm,
                )
                key = jax.random.key(cap)
                window = core.cfg.gp_fit_window or core.cfg.max_data
                if not warm or cap <= gp_capacity_for(window, core.cfg.gp_min_capacity):
                    # A cold fit at every size a fit can have (pb2-mult's first fit of a
                    # category may come at any of them).
                    st, _ = core._gp_continuous(
                        st.replace(gp_warm={}), key, np.array([0]), cats, pending
                    )
                    warm = st.gp_warm
                # A warm-started refit: every later decision's shapes at this size.
                core._gp_continuous(st, key, np.array([0]), cats, pending)
        except BaseException as e:  # noqa: BLE001 - reported at the first decision
            self._warm_error = e

    def _wait_for_warmup(self) -> None:
        """Block until the warm-up has compiled every shape. The driver makes no JAX call
        before its first decision, and none may overlap the warm-up: two threads running JAX
        at once deadlocked here (both blocked converting results to numpy, jaxlib 0.10)."""
        if self._warm_thread is None:
            return
        self._warm_thread.join()
        self._warm_thread = None
        if self._warm_error is not None:
            logger.warning("GP warm-up failed (%r); shapes compile on use", self._warm_error)
            self._warm_error = None

    # -- recording --------------------------------------------------------------------------

    def _hp(self, config: dict[str, Any]) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        for p in self.space.params:
            if p.name not in config:
                raise ValueError(f"trial config lacks hyperparameter {p.name!r}")
            v = config[p.name]
            if isinstance(p, Categorical):
                names = list(map(str, p.choices))
                if str(v) not in names:
                    raise ValueError(f"hyperparameter {p.name!r}={v!r} not one of {p.choices}")
                out[p.name] = np.array([names.index(str(v))], np.int32)
            else:
                out[p.name] = np.array([float(v)], np.float32)
        return out

    def _save_trial_state(self, state: Any, time: Any, result: dict, trial: Any) -> float:
        score = super()._save_trial_state(state, time, result, trial)
        tid = trial.trial_id
        sp = self.space
        start = self._last.get(tid, math.nan)
        dt = float(time) - self._last_time.get(tid, math.nan)
        # The change per unit of time_attr, as Ray's PB2 (dt <= 0 gives no row, as there).
        y = (score - start) / dt if dt > 0 else math.nan
        if math.isfinite(y):
            hp = self._hp(trial.config)
            t = float(time) / self._perturbation_interval
            self._rows.append((sp.to_unit(hp)[0], sp.categories(hp)[0], start, t, y))
            self._rows = self._rows[-self._opts.get("max_data", SchedulerConfig.max_data) :]
            window = 4 * max(len(self._trial_state), 2)
            self._recent_y = (self._recent_y + [y])[-window:]
            self._row_start[tid] = start
            self._record_gain(tid, y)
        self._last[tid] = score
        self._last_time[tid] = float(time)
        return score

    # -- the bandit: one draw and one update per round -------------------------------------

    def _record_gain(self, tid: str, y: float) -> None:
        for rec in self._bandit_rounds.values():
            if tid in rec["assign"] and tid not in rec["gains"]:
                lo, hi = min(self._recent_y), max(self._recent_y)
                rec["gains"][tid] = (y - lo) / (hi - lo) if hi > lo else 0.5
        self._finish_rounds()

    def _forget_assignment(self, tid: str) -> None:
        for rec in self._bandit_rounds.values():
            if tid in rec["assign"] and tid not in rec["gains"]:
                del rec["assign"][tid]
        self._finish_rounds()

    def _finish_rounds(self, before: int | None = None) -> None:
        """Apply the updates of rounds whose explorers all reported, oldest first; rounds
        older than ``before`` are applied with what they have (a later round is drawing)."""
        for r in sorted(self._bandit_rounds):
            rec = self._bandit_rounds[r]
            complete = set(rec["assign"]) <= set(rec["gains"])
            if not complete and (before is None or r >= before):
                break
            self._apply_round(rec)
            del self._bandit_rounds[r]

    def _apply_round(self, rec: dict[str, Any]) -> None:
        cfg = self.core.exp3_cfg
        c = cfg.num_arms
        tot, cnt = np.zeros(c), np.zeros(c)
        for tid, g in rec["gains"].items():
            tot[rec["assign"][tid]] += g
            cnt[rec["assign"][tid]] += 1
        if not cnt.any():
            return
        # Arms drawn but given to no explorer (or whose explorer never reported) were not
        # played; the played ones are a uniform subset of the k drawn.
        played = cnt > 0
        n_used = len(set(rec["assign"].values()))
        p_played = bd.played_probability(rec["p"], n_used, cfg)
        self._exp3 = bd.exp3_update(
            self._exp3,
            cfg,
            np.asarray(played),
            np.asarray(np.where(played, tot / np.maximum(cnt, 1), 0.0), np.float32),
            np.asarray(p_played, np.float32),
            np.asarray(rec["s0"]),
        )

    def _bandit_arm(self, key: jax.Array, tid: str, round_: int) -> int:
        rec = self._bandit_rounds.get(round_)
        if rec is None:
            self._finish_rounds(before=round_ - 1)
            cfg = self.core.exp3_cfg
            mask, p, s0 = bd.exp3_select(key, self._exp3, cfg)
            arms = bd.mask_to_arms(mask)
            rng = np.random.default_rng([self._seed, round_])
            order = arms[rng.permutation(len(arms))]
            rec = {"order": order, "p": np.asarray(p), "s0": np.asarray(s0)}
            rec.update(assign={}, gains={}, n=0)
            self._bandit_rounds[round_] = rec
        # More explorers than drawn arms (k is capped at C - 1): reuse them in turn.
        arm = int(rec["order"][rec["n"] % len(rec["order"])])
        rec["n"] += 1
        rec["assign"][tid] = arm
        return arm

    # -- explore ----------------------------------------------------------------------------

    def _state(self, query: float, round_: int) -> SchedulerState:
        """The GP's data and round, with ``query`` as the explorer's context."""
        rows, sp = self._rows, self.space
        d, m = sp.dim, len(sp.categorical)
        return SchedulerState(
            round=round_,
            hparams={},
            scores=np.array([query]),
            start_scores=np.array([query]),
            # reshape(n, ...) not (-1, ...): a space without categoricals has m = 0.
            data_u=np.array([r[0] for r in rows]).reshape(len(rows), d),
            data_ctx=np.array([r[2] for r in rows]),
            data_c=np.array([r[1] for r in rows], np.int32).reshape(len(rows), m),
            data_t=np.array([r[3] for r in rows]),
            data_y=np.array([r[4] for r in rows]),
            gp_warm=self._warm,
            gp_full_rows=self._full_rows,
        )

    def _exploit(self, tune_controller: Any, trial: Any, trial_to_clone: Any) -> None:
        # Ray 2.x drops a trial that is exploited while it saves its pause checkpoint, which
        # with synch=True is every trial that reached the sync point before the last one (a
        # trial pausing with a checkpoint stays RUNNING until the save resolves). The exploit
        # pauses it: Ray stops its actor and discards the pending save, but a stop during a
        # save also leaves a STOP decision "for when the save resolves". That save is never
        # processed, so the STOP waits for the trial's next save, after the restore from the
        # donor: the trial ends one step after its exploit (iteration 3 of 6 in
        # tests/test_autorl_ray.py), with no error. Ray's own PBT does the same. The pending
        # save holds the trial's own state, which the donor's checkpoint replaces anyway:
        # forget it before Ray pauses the trial, and the stop leaves no decision behind.
        if trial.status == "RUNNING" and trial.is_saving:
            trial.temporary_state.saving_to = None
        super()._exploit(tune_controller, trial, trial_to_clone)

    def _get_new_config(self, trial: Any, trial_to_clone: Any) -> tuple[dict, dict]:
        self._wait_for_warmup()
        core, sp = self.core, self.space
        key = jax.random.fold_in(self._key, self._calls)
        self._calls += 1
        k_cat, k_cont = jax.random.split(key)
        clone_score = self._trial_state[trial_to_clone].last_score
        query = clone_score
        if self._query_context == "last-start":
            query = self._row_start.get(trial_to_clone.trial_id, clone_score)
        parent_hp = self._hp(trial_to_clone.config)
        clone_time = float(self._trial_state[trial_to_clone].last_train_time)
        round_ = int(clone_time // self._perturbation_interval)
        if self._method == "pbt":
            new = core._perturb(
                parent_hp,
                np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist()),
            )
        else:
            if self._exp3 is not None:
                arm = self._bandit_arm(k_cat, trial.trial_id, round_)
                cats = sp.from_joint(np.array([arm]))
            elif sp.categorical:
                cats = sp.categories(sp.sample(np.random.default_rng(self._calls), 1))
            else:
                cats = np.zeros((1, 0), np.int32)
            unit = np.zeros((1, 0))
            if sp.dim:
                st = self._state(query, round_)
                _, unit = self._explore_batch(st, k_cont, cats, round_)
            new = sp.combine(unit, cats)
        # The explorer's next interval starts from the clone's score and time.
        self._last[trial.trial_id] = clone_score
        self._last_time[trial.trial_id] = clone_time
        config = copy.deepcopy(trial_to_clone.config)
        ops = {}
        for p in sp.params:
            v = new[p.name][0]
            if isinstance(p, Categorical):
                config[p.name] = p.choices[int(v)]
            else:
                # Clipped again as a Python float: the space's float32 value of a bound can lie
                # just outside it (float32(0.1) = 0.10000000149).
                config[p.name] = min(max(float(v), p.low), p.high)
            ops[p.name] = self._method
        if self._custom_explore_fn is not None:
            config = self._custom_explore_fn(config)
            if config is None:
                raise ValueError("custom_explore_fn returned None; it must return the config")
        return config, ops

    def _explore_batch(
        self, st: SchedulerState, key: jax.Array, cats: np.ndarray, round_: int
    ) -> tuple[SchedulerState, np.ndarray]:
        # Ray explores one trial per call; points chosen earlier in the same round are
        # passed as pending, so their standard deviation shrinks (GP-BUCB across calls).
        r, chosen = self._round_batch
        if r != round_:
            chosen = []
        pending = None
        if chosen:
            pending = (
                np.array([c[0] for c in chosen]),
                np.array([c[1] for c in chosen]),
                np.array([c[2] for c in chosen], np.int32).reshape(len(chosen), -1),
            )
        st2, unit = self.core._gp_continuous(st, key, np.array([0]), cats, pending)
        self._round_batch = (round_, chosen + [(unit[0], st.scores[0], cats[0])])
        # The fits' warm starts and the rows at each GP's last full fit, for the next decision.
        self._warm, self._full_rows = st2.gp_warm, st2.gp_full_rows
        return st2, unit


class PB2(_OpenEndedPBT):
    """Population Based Bandits (thesis ch. 3) with Ray's ``PB2`` arguments: continuous
    hyperparameters by batch GP-UCB on the time-varying GP; categories (if any) at random."""

    _method = "pb2"


class PB2Mix(_OpenEndedPBT):
    """PB2-Mix: categories by TV.EXP3.M, then one GP with the mixed kernel (thesis eq. 3.6)."""

    _method = "pb2-mix"


class PB2Mult(_OpenEndedPBT):
    """PB2-Mult: categories by TV.EXP3.M, then one GP per category."""

    _method = "pb2-mult"


class PB2Indep(_OpenEndedPBT):
    """PB2-Indep: categories by TV.EXP3.M, continuous values by a GP ignoring categories."""

    _method = "pb2-indep"


class PBT(_OpenEndedPBT):
    """PBT with Ray's ``PopulationBasedTraining`` arguments (``hyperparam_mutations``, a list
    being a set of choices as there); continuous values are multiplied by one of
    ``perturbation_factors`` (clipped to the bounds) or resampled with ``resample_probability``,
    categories resampled with ``resample_probability``."""

    _method = "pbt"

    def __init__(
        self,
        time_attr: str = "time_total_s",
        metric: str | None = None,
        mode: str | None = None,
        perturbation_interval: float = 60.0,
        burn_in_period: float = 0.0,
        hyperparam_mutations: Mapping[str, Any] | SearchSpace | None = None,
        quantile_fraction: float = 0.25,
        resample_probability: float = 0.25,
        perturbation_factors: tuple[float, float] = (1.2, 0.8),
        custom_explore_fn: Callable[[dict], dict] | None = None,
        log_config: bool = True,
        require_attrs: bool = True,
        synch: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(
            time_attr,
            metric,
            mode,
            perturbation_interval,
            hyperparam_mutations,
            quantile_fraction,
            log_config,
            require_attrs,
            synch,
            custom_explore_fn,
            burn_in_period=burn_in_period,
            resample_probability=resample_probability,
            perturbation_factors=perturbation_factors,
            _lists_are_choices=True,
            **kwargs,
        )


SCHEDULERS: dict[str, type[_OpenEndedPBT]] = {
    "pbt": PBT,
    "pb2": PB2,
    "pb2-mix": PB2Mix,
    "pb2-mult": PB2Mult,
    "pb2-indep": PB2Indep,
}


def make_ray_scheduler(
    method: str,
    space: SearchSpace | Mapping[str, Any],
    metric: str | None = None,
    mode: str | None = "max",
    perturbation_interval: float = 5,
    time_attr: str = "training_iteration",
    **kwargs: Any,
) -> _OpenEndedPBT:
    """One of the schedulers by name (``RAY_METHODS``); ``space`` in any form the classes take
    (``SearchSpace.from_dict``'s tuples included). Other keywords go to the class."""
    if method not in SCHEDULERS:
        raise ValueError(f"unknown Ray method {method!r}; expected one of {RAY_METHODS}")
    if isinstance(space, Mapping) and not isinstance(space, SearchSpace):
        # SearchSpace.from_dict's forms: a tuple is a range, a list the choices.
        space = SearchSpace(
            [
                param_from_ray(k, v, lists_are_choices=True)
                if isinstance(v, list)
                else SearchSpace.from_dict({k: v}).params[0]
                if isinstance(v, tuple)
                else param_from_ray(k, v)
                for k, v in space.items()
            ]
        )
    if "quantile" in kwargs:
        kwargs["quantile_fraction"] = kwargs.pop("quantile")
    if method == "pbt":
        return PBT(
            time_attr, metric, mode, perturbation_interval, hyperparam_mutations=space, **kwargs
        )
    return SCHEDULERS[method](
        time_attr, metric, mode, perturbation_interval, hyperparam_bounds=space, **kwargs
    )
