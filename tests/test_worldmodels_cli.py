"""``openended data info | mopo | augwm``: the commands run end to end on a tiny dataset."""

import json

import numpy as np
import pytest

from openended.cli import main
from openended.envs.pendulum import Pendulum, make_params
from openended.worldmodels.data import load_dataset, rollout_dataset, save_dataset

TINY = [
    "--ensemble.num-members",
    "2",
    "--ensemble.num-elites",
    "2",
    "--ensemble.hidden",
    "16",
    "--ensemble.max-epochs",
    "2",
    "--offline.epochs",
    "2",
    "--offline.rollout-batch",
    "16",
    "--offline.updates-per-epoch",
    "2",
    "--offline.sac.hidden",
    "16",
    "--offline.sac.batch-size",
    "32",
    "--log-every",
    "1",
    "--checkpoint-every",
    "1",
    "--eval.mass-scales",
    "0.5",
    "1.0",
    "--eval.damping-scales",
    "1.0",
    "--eval.episodes",
    "1",
    "--eval.horizon",
    "20",
    "--eval.change-episodes",
    "2",
    "--eval.change-horizon",
    "20",
    "--eval.context.min-steps",
    "5",
]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    import jax

    env, params = Pendulum(), make_params(max_steps=20)
    pol = lambda p, k, o: jax.random.uniform(k, (o.shape[0], 1), minval=-1, maxval=1)
    data = rollout_dataset(jax.random.key(0), env, params, pol, None, 200, 4)
    meta = {"env": "pendulum", "kind": "random", "seed": 0, "dynamics": {"max_steps": 20}}
    return save_dataset(tmp_path_factory.mktemp("ds") / "random.npz", data, meta)


def test_data_info_prints_metadata(dataset, capsys):
    assert main(["data", "info", str(dataset)]) == 0
    out = capsys.readouterr().out
    assert "kind: random" in out and "size: 200" in out
    assert main(["data", "frobnicate"]) == 2


def test_mopo_and_augwm_runs_share_a_model(dataset, tmp_path, capsys):
    mopo = tmp_path / "mopo"
    assert main(["mopo", "--out", str(mopo), "--dataset", str(dataset), *TINY]) == 0
    ev = json.loads((mopo / "eval.json").read_text())
    assert np.asarray(ev["grid"]["returns"]).shape == (2, 1)
    assert np.allclose(ev["change"]["mean_context"], 1.0)  # MOPO has no context
    assert (mopo / "plots" / "grid.png").exists()
    aug = tmp_path / "aug"
    assert (
        main(
            [
                "augwm",
                "--out",
                str(aug),
                "--dataset",
                str(dataset),
                "--model-from",
                str(mopo),
                *TINY,
            ]
        )
        == 0
    )
    assert not (aug / "model.msgpack").exists()  # the ensemble came from the MOPO run
    z = np.asarray(json.loads((aug / "eval.json").read_text())["change"]["mean_context"])
    assert z.shape == (20, 3) and np.allclose(z[:5], 1.0)  # z = 1 until k = 5 steps
    assert ((z >= 0.93 - 1e-6) & (z <= 1.07 + 1e-6)).all()  # clipped to the test range
    assert (aug / "plots" / "context.png").exists()
    assert load_dataset(dataset)[1]["kind"] == "random"
