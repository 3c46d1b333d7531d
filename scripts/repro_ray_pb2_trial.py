"""Run tests/test_autorl_ray.py's PB2 Tuner run in a loop and keep each run's event history.

Issue 36: one of four trials once ended at ``training_iteration`` 3 of 6. This script runs the
same Tuner (same trainable, scheduler arguments, resources and stop) ``--runs`` times, and logs
every scheduler call (results, sync barriers, quantiles, exploits with the donor's result and
checkpoint step) and every Tune callback (results, saves, restores, completions) per trial. A
run whose trials do not all end at the stop has its history written to ``--out``.

    .venv/bin/python scripts/repro_ray_pb2_trial.py --runs 20 --out /tmp/ray-repro
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
TESTS = os.path.join(os.path.dirname(HERE), "tests")
sys.path.insert(0, TESTS)

import ray  # noqa: E402
from ray import tune  # noqa: E402

from _ray_trainable import STEPS, trainable  # noqa: E402
from openended.autorl.ray_tune import PB2  # noqa: E402

EVENTS: list[dict] = []


def log(kind: str, **kw) -> None:
    EVENTS.append({"t": round(time.monotonic(), 4), "event": kind, **kw})


def _ckpt_step(ckpt) -> int | None:
    if ckpt is None:
        return None
    try:
        with open(os.path.join(ckpt.path, "state.json")) as f:
            return json.load(f)["step"]
    except Exception as e:  # noqa: BLE001 - diagnostic only
        return f"unreadable: {e!r}"


class LoggingPB2(PB2):
    def on_trial_result(self, tune_controller, trial, result):
        st = self._trial_state[trial]
        before = dict(
            last_perturbation_time=st.last_perturbation_time,
            last_train_time=st.last_train_time,
            next_sync=self._next_perturbation_sync,
        )
        decision = super().on_trial_result(tune_controller, trial, result)
        log(
            "on_trial_result",
            trial=trial.trial_id,
            it=result.get("training_iteration"),
            step_owner=result.get("owner"),
            status=trial.status,
            decision=decision,
            before=before,
            after=dict(
                last_perturbation_time=st.last_perturbation_time,
                last_train_time=st.last_train_time,
                next_sync=self._next_perturbation_sync,
            ),
            live={t.trial_id: t.status for t in tune_controller.get_trials()},
        )
        return decision

    def _quantiles(self):
        lo, hi = super()._quantiles()
        log("quantiles", lower=[t.trial_id for t in lo], upper=[t.trial_id for t in hi])
        return lo, hi

    def _exploit(self, tune_controller, trial, trial_to_clone):
        donor = self._trial_state[trial_to_clone]
        ck = donor.last_checkpoint
        log(
            "exploit",
            trial=trial.trial_id,
            trial_status=trial.status,
            trial_it=(trial.last_result or {}).get("training_iteration"),
            donor=trial_to_clone.trial_id,
            donor_status=trial_to_clone.status,
            donor_result_it=(donor.last_result or {}).get("training_iteration"),
            donor_ckpt_step=_ckpt_step(ck),
            donor_ckpt=getattr(ck, "path", repr(ck)),
            trial_saving=trial.is_saving,
        )
        out = super()._exploit(tune_controller, trial, trial_to_clone)
        # What the controller will do with the trial once its next save resolves.
        cached = tune_controller._tune_controller._cached_trial_decisions.get(trial.trial_id)
        log("after_exploit", trial=trial.trial_id, status=trial.status, cached_decision=cached)
        return out

    def on_trial_complete(self, tune_controller, trial, result):
        log("scheduler_complete", trial=trial.trial_id, it=(result or {}).get("training_iteration"))
        return super().on_trial_complete(tune_controller, trial, result)


class Events(tune.Callback):
    def on_trial_start(self, iteration, trials, trial, **info):
        log("start", trial=trial.trial_id, ckpt_step=_ckpt_step(trial.checkpoint))

    def on_trial_result(self, iteration, trials, trial, result, **info):
        log("result", trial=trial.trial_id, it=result["training_iteration"], owner=result["owner"])

    def on_checkpoint(self, iteration, trials, trial, checkpoint, **info):
        log("checkpoint", trial=trial.trial_id, step=_ckpt_step(checkpoint))

    def on_trial_restore(self, iteration, trials, trial, **info):
        log("restore", trial=trial.trial_id, ckpt_step=_ckpt_step(trial.checkpoint))

    def on_trial_complete(self, iteration, trials, trial, **info):
        it = (trial.last_result or {}).get("training_iteration")
        log("complete", trial=trial.trial_id, it=it)

    def on_trial_error(self, iteration, trials, trial, **info):
        log("error", trial=trial.trial_id)


def slow_save_trainable(seconds: float):
    """The test's trainable whose every save waits ``seconds`` first: trials that reported at a
    sync point are then still saving when the last one arrives and the exploits run."""
    import time as _time

    from ray.tune.trainable import wrap_function

    base = wrap_function(trainable)

    class SlowSave(base):
        def save(self, checkpoint_dir=None):
            _time.sleep(seconds)
            return super().save(checkpoint_dir)

    return SlowSave


def one_run(storage: str, name: str, slow_save: float = 0.0) -> list[int]:
    sched = LoggingPB2(
        time_attr="training_iteration",
        perturbation_interval=2,
        hyperparam_bounds={
            "lr": tune.loguniform(1e-4, 1e-1),
            "mom": [0.0, 0.9],
            "opt": tune.choice(["a", "b"]),
        },
        max_data=32,
        gp_min_capacity=32,
        synch=True,
    )
    tuner = tune.Tuner(
        tune.with_resources(
            slow_save_trainable(slow_save) if slow_save else trainable, {"cpu": 0.5}
        ),
        param_space={"lr": tune.loguniform(1e-4, 1e-1), "opt": tune.choice(["a", "b"])},
        tune_config=tune.TuneConfig(
            scheduler=sched, num_samples=4, reuse_actors=True, metric="score", mode="max"
        ),
        run_config=tune.RunConfig(
            storage_path=storage,
            name=name,
            verbose=0,
            stop={"training_iteration": STEPS},
            callbacks=[Events()],
        ),
    )
    results = tuner.fit()
    return [r.metrics["training_iteration"] for r in results]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--out", default="/tmp/ray-repro")
    ap.add_argument(
        "--fresh-ray",
        action="store_true",
        help="a new Ray session per run (the test's first Tuner run meets cold workers)",
    )
    ap.add_argument("--keep-all", action="store_true", help="write every run's history")
    ap.add_argument(
        "--slow-save", type=float, default=0.0, help="seconds each trial save waits (0: none)"
    )
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    path = os.pathsep.join([TESTS, os.path.join(os.path.dirname(HERE), "src")])

    def start() -> None:
        ray.init(
            num_cpus=2,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={"env_vars": {"PYTHONPATH": path, "JAX_PLATFORMS": "cpu"}},
        )

    start()
    fails = 0
    for i in range(a.runs):
        EVENTS.clear()
        if a.fresh_ray and i:
            ray.shutdown()
            start()
        final = one_run(os.path.join(a.out, "storage"), f"run{i}", a.slow_save)
        ok = final == [STEPS] * len(final)
        fails += not ok
        print(f"run {i}: {final} {'ok' if ok else 'FAIL'}", flush=True)
        if a.keep_all or not ok:
            with open(os.path.join(a.out, f"{'run' if ok else 'fail'}{i}.json"), "w") as f:
                json.dump({"final": final, "events": EVENTS}, f, indent=1, default=str)
    print(f"{fails} of {a.runs} runs failed", flush=True)


if __name__ == "__main__":
    main()
