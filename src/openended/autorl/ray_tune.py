"""PBT, PB2, PB2-Mult and PB2-Mix as Ray Tune schedulers, sharing our numerics.

For users with a cluster: ``tune.TuneConfig(scheduler=make_ray_scheduler("pb2-mix", space,
metric="score", mode="max", perturbation_interval=5))``. Ray does the bookkeeping it is good
at (ranking, checkpointing, pausing and restoring trials on exploit); the explore step is ours:
the same time-varying GP, batch UCB and TV.EXP3.M as the in-JAX runner (:mod:`schedulers`),
with continuous (optionally log-scale) and categorical hyperparameters and a seed.

Data: at every ready step of a trial we record ``(round, hyperparameters, score before, score
improvement)``, where ``round = time / perturbation_interval`` (a ready-step count, not time
scaled to [0, 1]). A clone's "score before" is its parent's score at the copy. Ray runs trials
asynchronously, so a PB2 batch is the set of explore calls in the same round: later ones see
the earlier ones as pending points, exactly as in the in-JAX runner. The seed fixes our
randomness; the order in which Ray delivers results can still vary between runs.

Query context: the GP's inputs include each interval's starting score, and a clone's new
interval starts from the clone's current score, which is where ``query_context="clone-score"``
(the default) asks the GP. The clone is a top trial, so that score lies beyond every recorded
starting score and the GP extrapolates; Ray's PB2 instead asks at the starting score of the
clone's last interval (its ``R_before``), inside the data: ``query_context="last-start"``.
Measured (``benchmarks/bench_pb2_tune.py``, ``benchmarks/pb2_tune_sim.py``, docs/benchmarks.md):
through ``tune.Tuner`` the default ends below Ray's ``PB2`` (0.82x over 5 seeds); in a
simulation of Tune's asynchronous PBT it sets lr exactly to a bound in 28% of explores (Ray
5%); "last-start" did not change that (27%, 129.3 vs 126.2 over 12 simulated seeds) and
scored 150.0 and 176.2 on two real Tune seeds (Ray 205.0, 176.1), so it is not the default.

Requires ``pip install 'openended[ray]'``.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from openended.autorl import bandits as bd
from openended.autorl.schedulers import Scheduler, SchedulerConfig, SchedulerState
from openended.autorl.space import Categorical, Continuous, SearchSpace

RAY_METHODS = ("pbt", "pb2", "pb2-mult", "pb2-mix")
QUERY_CONTEXTS = ("last-start", "clone-score")


def _ray_domain(p: Continuous | Categorical) -> Any:
    from ray import tune

    if isinstance(p, Categorical):
        return tune.choice(list(p.choices))
    return tune.loguniform(p.low, p.high) if p.log else tune.uniform(p.low, p.high)


def make_ray_scheduler(
    method: str,
    space: SearchSpace | dict[str, Any],
    metric: str,
    mode: str = "max",
    perturbation_interval: float = 5,
    time_attr: str = "training_iteration",
    population: int = 4,
    quantile: float = 0.25,
    num_rounds: int = 50,
    seed: int = 0,
    synch: bool = False,
    query_context: str = "clone-score",
    **config: Any,
) -> Any:
    """A ``ray.tune.schedulers.PopulationBasedTraining`` whose explore step is ours.

    ``query_context`` is the score the GP is asked about when choosing a clone's new
    hyperparameters: ``"last-start"`` the score at the start of the clone's last
    recorded interval (inside the data, as Ray's PB2 does); ``"clone-score"`` (default) the
    clone's current score, the score the new interval really starts from, which is the best so
    far and so beyond every recorded context (the GP extrapolates; see the module docstring).
    Other keyword arguments are ``SchedulerConfig`` fields (for example ``gp_noise``)."""
    try:
        from ray.tune.schedulers import PopulationBasedTraining
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("Ray Tune is not installed: pip install 'openended[ray]'") from e
    if method not in RAY_METHODS:
        raise ValueError(f"unknown Ray method {method!r}; expected one of {RAY_METHODS}")
    if mode not in ("max", "min"):
        raise ValueError(f"mode={mode!r} must be 'max' or 'min'")
    if perturbation_interval <= 0:
        raise ValueError(f"perturbation_interval={perturbation_interval} must be > 0")
    if query_context not in QUERY_CONTEXTS:
        raise ValueError(f"query_context={query_context!r}; expected one of {QUERY_CONTEXTS}")
    sp = space if isinstance(space, SearchSpace) else SearchSpace.from_dict(space)
    core = Scheduler(
        sp,
        SchedulerConfig(
            method=method,
            population=population,
            quantile=quantile,
            num_rounds=num_rounds,
            **config,
        ),
    )

    class OpenEndedPBT(PopulationBasedTraining):
        def __init__(self) -> None:
            super().__init__(
                time_attr=time_attr,
                metric=metric,
                mode=mode,
                perturbation_interval=perturbation_interval,
                hyperparam_mutations={p.name: _ray_domain(p) for p in sp.params},
                quantile_fraction=quantile,
                resample_probability=core.cfg.resample_prob,
                perturbation_factors=core.cfg.perturb,
                synch=synch,
            )
            self.core = core
            self.space = sp
            self._key = jax.random.key(seed)
            self._calls = 0
            self._last: dict[str, float] = {}  # trial id -> score at the start of its interval
            self._row_start: dict[str, float] = {}  # trial id -> start score of its last row
            self._rows: list[tuple[np.ndarray, np.ndarray, float, float, float]] = []
            self._exp3 = bd.exp3_init(core.exp3_cfg) if core.exp3_cfg else None
            self._pending_arm: dict[str, dict[str, Any]] = {}
            self._recent_y: list[float] = []
            self._warm: dict[str, Any] = {}
            self._round_batch: tuple[int, list[np.ndarray]] = (-1, [])

        # -- recording --------------------------------------------------------------------

        def _hp(self, config: dict[str, Any]) -> dict[str, np.ndarray]:
            out: dict[str, np.ndarray] = {}
            for p in sp.params:
                if p.name not in config:
                    raise ValueError(f"trial config lacks hyperparameter {p.name!r}")
                v = config[p.name]
                if isinstance(p, Categorical):
                    out[p.name] = np.array([list(map(str, p.choices)).index(str(v))], np.int32)
                else:
                    out[p.name] = np.array([float(v)], np.float32)
            return out

        def _save_trial_state(self, state, time, result, trial):  # noqa: ANN001
            score = super()._save_trial_state(state, time, result, trial)
            tid = trial.trial_id
            start = self._last.get(tid, math.nan)
            y = score - start
            hp = self._hp(trial.config)
            if math.isfinite(y):
                t = float(time) / perturbation_interval
                self._rows.append((sp.to_unit(hp)[0], sp.categories(hp)[0], start, t, y))
                self._rows = self._rows[-core.cfg.max_data :]
                self._recent_y = (self._recent_y + [y])[-4 * population :]
                self._row_start[tid] = start
            pend = self._pending_arm.pop(tid, None)
            if pend is not None and self._exp3 is not None and math.isfinite(y):
                lo, hi = min(self._recent_y), max(self._recent_y)
                gain = (y - lo) / (hi - lo) if hi > lo else 0.5
                gains = np.zeros(core.exp3_cfg.num_arms, np.float32)
                gains[pend["arm"]] = gain
                played = np.zeros(core.exp3_cfg.num_arms, bool)
                played[pend["arm"]] = True
                self._exp3 = bd.exp3_update(
                    self._exp3,
                    core.exp3_cfg,
                    jnp.asarray(played),
                    jnp.asarray(gains),
                    jnp.asarray(pend["p"]),
                    jnp.asarray(pend["s0"]),
                )
            self._last[tid] = score
            return score

        # -- explore ----------------------------------------------------------------------

        def _state(self, query: float, round_: int) -> SchedulerState:
            """The GP's data and round, with ``query`` as the explorer's context."""
            rows = self._rows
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
            )

        def _get_new_config(self, trial, trial_to_clone):  # noqa: ANN001
            key = jax.random.fold_in(self._key, self._calls)
            self._calls += 1
            k_cat, k_cont = jax.random.split(key)
            clone_score = self._trial_state[trial_to_clone].last_score
            query = clone_score
            if query_context == "last-start":
                query = self._row_start.get(trial_to_clone.trial_id, clone_score)
            parent_hp = self._hp(trial_to_clone.config)
            round_ = int(self._trial_state[trial_to_clone].last_train_time // perturbation_interval)
            if method == "pbt":
                new = core._perturb(
                    parent_hp,
                    np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist()),
                )
            else:
                if self._exp3 is not None:
                    mask, p, s0 = bd.exp3_select(k_cat, self._exp3, core.exp3_cfg)
                    arms = bd.mask_to_arms(mask)
                    arm = int(arms[int(jax.random.randint(k_cat, (), 0, len(arms)))])
                    self._pending_arm[trial.trial_id] = {
                        "arm": arm,
                        "p": np.asarray(p),
                        "s0": np.asarray(s0),
                    }
                    cats = sp.from_joint(np.array([arm]))
                elif sp.categorical:
                    cats = sp.categories(sp.sample(np.random.default_rng(self._calls), 1))
                else:
                    cats = np.zeros((1, 0), np.int32)
                unit = np.zeros((1, 0))
                if sp.dim:
                    st = self._state(query, round_)
                    st, unit = self._explore_batch(st, k_cont, cats, round_)
                    self._warm = st.gp_warm
                new = sp.combine(unit, cats)
            self._last[trial.trial_id] = clone_score
            config = copy.deepcopy(trial_to_clone.config)
            for p in sp.params:
                v = new[p.name][0]
                config[p.name] = p.choices[int(v)] if isinstance(p, Categorical) else float(v)
            return config, {}

        def _explore_batch(self, st, key, cats, round_):  # noqa: ANN001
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
            st2, unit = core._gp_continuous(st, key, np.array([0]), cats, pending)
            self._round_batch = (round_, chosen + [(unit[0], st.scores[0], cats[0])])
            return st2, unit

    return OpenEndedPBT()
