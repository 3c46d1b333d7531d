"""The command line end to end on a tiny config: train, refuse, resume, eval, report."""

import json

import pytest

from openended.cli import main

SMALL = [
    "--algo",
    "accel",
    "--total-steps",
    "4096",
    "--num-envs",
    "32",
    "--num-steps",
    "16",
    "--maze-size",
    "7",
    "--max-episode-steps",
    "30",
    "--hidden-size",
    "32",
    "--log-every",
    "2",
    "--checkpoint-every",
    "1",
    "--eval-episodes",
    "2",
    "--ued.buffer-size",
    "64",
    "--ued.min-fill",
    "0.25",
    "--ued.max-walls",
    "10",
    "--no-progress",
    "--eval-suite",
    "SixteenRooms",
    "SmallCorridor",
]


def test_train_eval_report_and_refusals(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--out", str(out), *SMALL]) == 0
    for name in [
        "config.json",
        "metrics.jsonl",
        "eval.json",
        "report.md",
        "buffer_gallery.png",
        "episode.gif",
        "plots/training_curves.png",
        "plots/complexity.png",
        "plots/zero_shot.png",
    ]:
        assert (out / name).exists(), name
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["algo"] == "accel" and cfg["config"]["ued"]["buffer_size"] == 64
    assert cfg["seed"] == 0 and cfg["versions"]["jax"]
    ev = json.loads((out / "eval.json").read_text())
    assert set(ev["levels"]) == {"SixteenRooms", "SmallCorridor"}
    assert ev["levels"]["SixteenRooms"]["horizon"] == 250
    assert "iqm" in ev["aggregate"]
    metrics = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert metrics[-1]["env_steps"] == 4096 and metrics[-1]["steps_per_s"] > 0
    assert "| SixteenRooms |" in (out / "report.md").read_text()

    # Running again into the same directory is refused, and nothing in it changes.
    before = (out / "metrics.jsonl").read_text()
    assert main(["train", "--out", str(out), *SMALL]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert (out / "metrics.jsonl").read_text() == before

    # Resume with a bigger budget continues from the last checkpoint with the saved config.
    assert (
        main(
            [
                "train",
                "--out",
                str(out),
                "--resume",
                "--total-steps",
                "6144",
                "--no-progress",
                "--no-evaluate",
            ]
        )
        == 0
    )
    metrics = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [m["env_steps"] for m in metrics][-3:] == [4096, 5120, 6144]
    assert main(["train", "--out", str(out), "--resume", "--ppo.lr", "0.1"]) == 2
    assert "ppo.lr: saved 0.0001, given 0.1" in capsys.readouterr().err

    assert main(["eval", str(out), "--episodes", "3", "--levels", "SmallCorridor"]) == 0
    ev = json.loads((out / "eval.json").read_text())
    assert (
        list(ev["levels"]) == ["SmallCorridor"] and ev["levels"]["SmallCorridor"]["episodes"] == 3
    )
    assert main(["report", str(out)]) == 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["train", "--out", "X", "--num-envs", "0"], "num_envs=0 is invalid"),
        (["train", "--out", "X", "--ued.temperature", "-1"], "ued.temperature=-1.0 is invalid"),
        (["eval", "/nonexistent/run"], "is not a run directory"),
        (["frobnicate"], "unknown command 'frobnicate'"),
    ],
)
def test_cli_errors_are_clear(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "X").exists()
