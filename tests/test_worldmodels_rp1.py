"""Ready Policy One: exponential weights (eq. 6.4), feedback (eq. D.1), residual (eq. 6.5), loop."""

import json

import numpy as np
import pytest

from openended import runs
from openended.worldmodels.rp1 import (
    RP1Config,
    active_subspace,
    best_at,
    ew_probs,
    ew_update,
    normalised_feedback,
    residual,
    run_rp1,
)


def test_exponential_weights_update_matches_eq_6_4():
    logits = np.array([0.2, -0.1, 0.0, 0.4])
    eps, eta = 0.1, 0.5
    p = ew_probs(logits, eps)
    w = np.exp(logits) / np.exp(logits).sum()
    np.testing.assert_allclose(p, 0.9 * w + 0.1 / 4)  # the epsilon-uniform mixture
    assert abs(p.sum() - 1) < 1e-12
    new = ew_update(logits, 2, feedback=0.8, prob=p[2], eta=eta)
    hand = logits.copy()
    hand[2] = logits[2] + eta * 0.8 / p[2]  # l_{t+1}(i_t) = l_t(i_t) + eta * loss / p_t(i_t)
    np.testing.assert_allclose(new, hand)
    np.testing.assert_array_equal(np.delete(new, 2), np.delete(logits, 2))  # others unchanged
    # a positive feedback raises the arm's probability, a negative one lowers it
    assert ew_probs(new, eps)[2] > p[2]
    assert ew_probs(ew_update(logits, 2, -0.8, p[2], eta), eps)[2] < p[2]
    with pytest.raises(ValueError, match="probability of the chosen arm"):
        ew_update(logits, 0, 1.0, 0.0, eta)


def test_feedback_normalisation_is_eq_d1():
    past = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    # mean of the previous five (2..6) is 4; divided by the last validation loss
    assert normalised_feedback(past, 7.0, l_val=0.5) == pytest.approx((7.0 - 4.0) / 0.5)
    assert normalised_feedback([2.0], 3.0, l_val=2.0) == pytest.approx(0.5)
    assert normalised_feedback([], 3.0, l_val=2.0) == 0.0


def test_residual_is_zero_in_the_span_and_one_orthogonal_to_it():
    rng = np.random.default_rng(0)
    basis = np.linalg.qr(rng.normal(size=(6, 2)))[0]  # a 2-D subspace of R^6
    x = rng.normal(size=(300, 2)) @ basis.T
    u = active_subspace(x, delta=0.01)
    assert u.shape == (6, 2)
    in_span = rng.normal(size=(50, 2)) @ basis.T
    assert residual(u, in_span) == pytest.approx(0.0, abs=1e-10)
    ortho = np.linalg.qr(np.concatenate([basis, rng.normal(size=(6, 4))], 1))[0][:, 2:]
    out_span = rng.normal(size=(50, 4)) @ ortho.T
    assert residual(u, out_span) == pytest.approx(1.0, abs=1e-10)
    # half the energy in, half out (equal norms) -> 1/2; independent check via projections
    mixed = in_span[:1] / np.linalg.norm(in_span[0]) + out_span[:1] / np.linalg.norm(out_span[0])
    assert residual(u, mixed) == pytest.approx(0.5, abs=1e-10)


def test_active_subspace_keeps_the_smallest_k_holding_1_minus_delta():
    x = np.diag([10.0, 3.0, 1.0, 0.1])  # Cov = diag(100, 9, 1, 0.01) / 4
    evals = np.array([100, 9, 1, 0.01])
    for delta in (0.5, 0.1, 0.01, 1e-6):
        k = int(np.argmax(np.cumsum(evals) >= (1 - delta) * evals.sum())) + 1
        u = active_subspace(x, delta)
        assert u.shape[1] == k, delta
        np.testing.assert_allclose(np.abs(u), np.eye(4)[:, :k], atol=1e-12)


@pytest.fixture(scope="module")
def tiny_cfg():
    from openended.rl.ppo import PPOConfig
    from openended.worldmodels.ensemble import EnsembleConfig

    return RP1Config(
        total_steps=100,
        init_samples=40,
        max_samples=40,
        model_horizon=5,
        model_envs=4,
        min_policy_updates=1,
        max_policy_updates=2,
        val_envs=2,
        policy_hidden=(8,),
        eval_episodes=1,
        ppo=PPOConfig(lr=3e-4, epochs=1, minibatches=1),
        ensemble=EnsembleConfig(num_members=2, num_elites=2, hidden=(8,), max_epochs=2),
    )


def test_rp1_loop_bookkeeping_and_resume(tiny_cfg, tmp_path):
    from openended.envs.pendulum import Pendulum, make_params

    env, params = Pendulum(), make_params(max_steps=20)
    quiet = lambda s: None
    # alpha = 1: RP1 stops after the first episode of every round (the residual is <= 1)
    cfg = RP1Config(**{**tiny_cfg.__dict__, "alpha": 1.0 + 1e-9})
    out = run_rp1(cfg, env, params, run_dir=tmp_path, log=quiet)
    rounds = out["rounds"]
    assert [r["new_samples"] for r in rounds] == [20, 20, 20]
    assert [r["real_steps"] for r in rounds] == [60, 80, 100]
    assert all(r["early_stopped"] for r in rounds)
    assert all(r["lambda"] in cfg.lambdas for r in rounds)
    for r in rounds:
        np.testing.assert_allclose(sum(r["probs"]), 1.0)
    assert best_at(rounds, 80) == max(r["eval_return"] for r in rounds[:2])
    # the baselines never stop early and use their fixed lambda
    vr = run_rp1(RP1Config(**{**tiny_cfg.__dict__, "method": "vr"}), env, params, log=quiet)
    assert [r["new_samples"] for r in vr["rounds"]] == [40, 20]
    assert {r["lambda"] for r in vr["rounds"]} == {0.5}
    # resume: a longer budget continues from the saved state, not from scratch
    more = RP1Config(**{**cfg.__dict__, "total_steps": 120})
    out2 = run_rp1(more, env, params, run_dir=tmp_path, log=quiet)
    assert [r["real_steps"] for r in out2["rounds"]] == [60, 80, 100, 120]
    lines = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [x["iteration"] for x in lines] == [1, 2, 3, 4]
    _, _, host = runs.load_checkpoint(runs.latest_checkpoint(tmp_path))
    assert host["data"]["obs"].shape == (120, 3)
    assert (tmp_path / "plots" / "lambda_improvement.png").exists()  # figure 6.1 of the run
    assert all(1 <= r["policy_updates"] <= 2 for r in out2["rounds"])


def _without_timings(rows):
    return [{k: v for k, v in r.items() if k not in ("seconds", "phase_seconds")} for r in rows]


def test_rp1_config_errors(tiny_cfg):
    with pytest.raises(ValueError, match="method 'bayes' unknown"):
        RP1Config(method="bayes").validate()
    with pytest.raises(ValueError, match="lambdas"):
        RP1Config(lambdas=(0.0, 1.5)).validate()


def test_resume_with_a_missing_checkpoint_part_names_it(tiny_cfg, tmp_path):
    from openended.envs.pendulum import Pendulum, make_params

    env, params = Pendulum(), make_params(max_steps=20)
    cfg = RP1Config(**{**tiny_cfg.__dict__, "alpha": 1.0 + 1e-9})
    run_rp1(cfg, env, params, run_dir=tmp_path, log=lambda s: None, max_seconds=0)
    part = runs.latest_checkpoint(tmp_path).with_suffix(".npz")
    part.unlink()
    with pytest.raises(runs.RunDirError, match=rf"{part.name} is missing"):
        run_rp1(cfg, env, params, run_dir=tmp_path, log=lambda s: None)
