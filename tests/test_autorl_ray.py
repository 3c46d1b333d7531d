"""Our schedulers inside Ray Tune: a checkpointing trainable, exploit restores, log bounds and
categories. Skipped when Ray is not installed (it is the optional extra ``openended[ray]``)."""

from __future__ import annotations

import json
import os
import tempfile

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="Ray Tune is optional: pip install 'openended[ray]'")
from ray import tune  # noqa: E402

from openended.autorl.ray_tune import make_ray_scheduler  # noqa: E402
from openended.autorl.space import SearchSpace  # noqa: E402

SPACE = SearchSpace.from_dict({"lr": (1e-4, 1e-1, "log"), "opt": ["a", "b"]})
STEPS = 12


def trainable(config):
    """Ray's pbt_function idea: accuracy grows fastest when lr tracks a moving optimum."""
    state = {"step": 0, "acc": 0.0, "owner": tune.get_context().get_trial_id(), "restores": 0}
    ckpt = tune.get_checkpoint()
    if ckpt is not None:
        with ckpt.as_directory() as d, open(os.path.join(d, "state.json")) as f:
            loaded = json.load(f)
        state.update(loaded, restores=loaded["restores"] + 1)
    while state["step"] < STEPS:
        state["step"] += 1
        target = 0.01 * (1 + state["step"] / STEPS)
        bonus = 0.3 if config["opt"] == "b" else 0.0
        state["acc"] += max(0.0, 1.0 - abs(np.log10(config["lr"] / target))) + bonus
        with tempfile.TemporaryDirectory() as d:
            with open(os.path.join(d, "state.json"), "w") as f:
                json.dump(state, f)
            tune.report(
                {
                    "score": state["acc"],
                    "owner": state["owner"],
                    "restores": state["restores"],
                    "lr": config["lr"],
                    "opt": config["opt"],
                },
                checkpoint=tune.Checkpoint.from_directory(d),
            )


@pytest.fixture(scope="module")
def local_ray():
    # Workers unpickle the trainable from this module and need our sources: put both on their
    # path (the project may be installed elsewhere, e.g. an editable install of another tree).
    here = os.path.dirname(os.path.abspath(__file__))
    src = os.path.join(os.path.dirname(here), "src")
    path = os.pathsep.join([here, src, os.environ.get("PYTHONPATH", "")])
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": path, "JAX_PLATFORMS": "cpu"}},
    )
    yield
    ray.shutdown()


@pytest.mark.slow
@pytest.mark.parametrize("method", ["pb2-mix"])
def test_ray_tune_runs_our_scheduler_with_exploit_restores(method, local_ray, tmp_path):
    sched = make_ray_scheduler(
        method,
        SPACE,
        metric="score",
        mode="max",
        perturbation_interval=3,
        population=4,
        num_rounds=4,
        seed=0,
    )
    tuner = tune.Tuner(
        trainable,
        param_space={"lr": tune.loguniform(1e-4, 1e-1), "opt": tune.choice(["a", "b"])},
        tune_config=tune.TuneConfig(scheduler=sched, num_samples=4),
        run_config=tune.RunConfig(storage_path=str(tmp_path), name="t", verbose=0),
    )
    results = tuner.fit()
    dfs = [r.metrics_dataframe for r in results]
    assert all(df["training_iteration"].max() == STEPS for df in dfs)
    # Exploits happened and restored another trial's checkpoint (owner changes, restores > 0).
    assert any((df["restores"] > 0).any() for df in dfs)
    assert any(df["owner"].nunique() > 1 for df in dfs)
    lrs = np.concatenate([df["lr"].to_numpy() for df in dfs])
    assert np.all((lrs >= 1e-4) & (lrs <= 1e-1))
    assert set(np.concatenate([df["opt"].to_numpy() for df in dfs])) <= {"a", "b"}
    assert len(sched._rows) > 4 and sched._calls > 0


def test_ray_scheduler_validates_input():
    with pytest.raises(ValueError, match="unknown Ray method"):
        make_ray_scheduler("asha", SPACE, metric="score")
    with pytest.raises(ValueError, match="mode"):
        make_ray_scheduler("pb2", SPACE, metric="score", mode="up")
    with pytest.raises(ValueError, match="log-scale bounds must be > 0"):
        make_ray_scheduler("pb2", {"lr": (0.0, 1.0, "log")}, metric="score")


def test_ray_scheduler_state_without_categoricals():
    # A purely continuous space has no category columns; the data arrays must still be 2-D.
    sched = make_ray_scheduler("pb2", {"lr": (1e-4, 1e-2)}, metric="score")
    for t in (1.0, 2.0):
        sched._rows.append((np.array([0.5]), np.zeros(0, np.int32), 1.0, t, 0.1))
    st = sched._state(1.0, 2)
    assert st.data_u.shape == (2, 1) and st.data_c.shape == (2, 0)
    assert st.data_t.tolist() == [1.0, 2.0]


class _Trial:
    """The few attributes of a Tune trial that PBT's bookkeeping reads (no Tune run needed)."""

    def __init__(self, tid: str, lr: float):
        self.trial_id = self.experiment_tag = tid
        self.config = {"lr": lr}
        self.evaluated_params: dict = {}
        ckpt = type("C", (), {"checkpoint_config": type("K", (), {"num_to_keep": None})()})()
        self.run_metadata = type("M", (), {"checkpoint_manager": ckpt})()


@pytest.mark.parametrize("query_context", ["last-start", "clone-score"])
def test_ray_scheduler_rows_and_query_from_a_known_result_sequence(query_context, monkeypatch):
    # Two trials, ready every 5 iterations; A is exploited from B at iteration 10. Rows are
    # (unit x, categories, start score, round, improvement); a trial's first interval has no
    # start score and gives no row; after the exploit A's interval starts from B's score.
    sched = make_ray_scheduler(
        "pb2", {"lr": (0.0, 1.0)}, metric="score", query_context=query_context
    )
    seen = []

    def record(st, key, parents, cats, pending=None):
        seen.append(st)
        return st, np.array([[0.5]])

    monkeypatch.setattr(sched.core, "_gp_continuous", record)
    ctrl = type("Ctrl", (), {"search_alg": None})()
    a, b = _Trial("A", 0.2), _Trial("B", 0.8)
    for t in (a, b):
        sched.on_trial_add(ctrl, t)

    def report(trial, it, score):
        sched._save_trial_state(sched._trial_state[trial], it, {"score": score}, trial)

    report(a, 5, 1.0)
    report(b, 5, 3.0)
    report(a, 10, 2.0)
    report(b, 10, 6.0)
    config, _ = sched._get_new_config(a, b)
    assert config["lr"] == 0.5
    (st,) = seen
    assert st.round == 2  # B's last ready step, iteration 10, is round 2: the query is round 3
    np.testing.assert_allclose(st.data_u[:, 0], [0.2, 0.8])
    np.testing.assert_allclose(st.data_ctx, [1.0, 3.0])
    np.testing.assert_allclose(st.data_t, [2.0, 2.0])
    np.testing.assert_allclose(st.data_y, [1.0, 3.0])
    # last-start: B's last row started at 3.0, inside the data; clone-score: B's 6.0, beyond it.
    assert st.scores.tolist() == ([3.0] if query_context == "last-start" else [6.0])
    a.config = config  # Tune's exploit: A continues from B's checkpoint with the new config
    report(a, 15, 8.0)
    u, c, start, t, y = sched._rows[-1]
    assert (u.tolist(), c.shape, start, t, y) == ([0.5], (0,), 6.0, 3.0, 2.0)


def test_ray_scheduler_rejects_unknown_query_context():
    with pytest.raises(ValueError, match="query_context='now'"):
        make_ray_scheduler("pb2", SPACE, metric="score", query_context="now")
