"""The public Domain protocol: the registry's refusals, a user's domain in one file
(``examples/custom_domain.py``) trained with ACCEL end to end, and its level maths."""

from __future__ import annotations

import dataclasses
import json
from collections import deque

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _scripts import load_script
from openended.ued.config import TrainConfig
from openended.ued.domain import Domain, HostDomain, domain_names, register_domain
from openended.ued.train import UEDTrainer


def _example():
    return load_script("examples/custom_domain.py")


def _bfs(text: str) -> int:
    """Fewest moves (+1, +2, -1) from cell 0 to the last cell, never on lava; -1 if none."""
    n, dist, todo = len(text), {0: 0}, deque([0])
    while todo:
        i = todo.popleft()
        for j in (i + 1, i + 2, i - 1):
            j = min(max(j, 0), n - 1)
            if text[j] != "L" and j not in dist:
                dist[j] = dist[i] + 1
                todo.append(j)
    return dist.get(n - 1, -1)


def test_registry_refuses_unknown_taken_and_incomplete_domains():
    assert {"maze", "lava"} <= set(domain_names())
    with pytest.raises(ValueError, match=r"env='nowhere' is invalid: allowed maze \| lava"):
        TrainConfig(env="nowhere").validate()
    with pytest.raises(ValueError, match="host-side 'carracing': openended train --env carracing"):
        TrainConfig(env="carracing").validate()
    with pytest.raises(ValueError, match="domain 'maze' is already registered"):
        register_domain("maze", Domain)
    with pytest.raises(ValueError, match="taken by a host-side domain"):
        register_domain("bipedalwalker", Domain)

    class NoEditor(Domain):  # a generator only: DR and PLR run, ACCEL's random editor cannot
        name, num_actions = "noeditor", 3

        def sample(self, key, n):
            return jnp.zeros((n, 4), bool)

    cfg = TrainConfig(algo="accel", env="noeditor", num_envs=4, num_steps=4)
    with pytest.raises(ValueError, match="needs domain 'noeditor' to define mutate"):
        UEDTrainer(cfg, domain=NoEditor(cfg))
    regret = dataclasses.replace(cfg, algo="plr", ued=dataclasses.replace(cfg.ued, score="regret"))
    with pytest.raises(ValueError, match="ued.score='regret' is invalid on env 'noeditor'"):
        UEDTrainer(regret, domain=NoEditor(regret))


def test_provides_names_the_optional_members_a_domain_defines():
    class NoEditor(Domain):
        def sample(self, key, n):
            return jnp.zeros((n, 4), bool)

    class Drawn(HostDomain):  # a host domain with a picture but no editor or episodes
        def render(self, level, tile=8):
            return np.zeros((tile, tile, 3), np.uint8)

    assert not NoEditor.provides("mutate") and not NoEditor(None).provides("render")
    corridor = _example().LavaCorridor
    assert corridor.provides("mutate") and corridor.provides("render")
    assert Drawn.provides("render")
    assert not Drawn.provides("mutate") and not Drawn().provides("episode_frames")
    with pytest.raises(ValueError, match=r"member='sample' is invalid: allowed mutate \| render"):
        NoEditor.provides("sample")
    with pytest.raises(ValueError, match=r"allowed mutate \| render \| episode_frames"):
        Drawn.provides("evaluate")


def test_the_example_corridors_shortest_paths_match_a_bfs():
    ex = _example()
    texts = [*ex.HELD_OUT.values(), "." * ex.LENGTH, ".LL" + "." * (ex.LENGTH - 3)]
    levels = jnp.array([[c == "L" for c in t] for t in texts])
    got = np.asarray(jax.vmap(ex.shortest_path)(levels)).tolist()
    assert got == [_bfs(t) for t in texts]
    assert got[-2:] == [6, -1]  # an empty corridor: five jumps and a step; two lava: unsolvable
    # The editor toggles cells: editing twice at the same cells restores the level.
    dom = ex.LavaCorridor(ex.config())
    key = jax.random.PRNGKey(3)
    once = dom.mutate(key, levels, 2)
    assert np.array_equal(np.asarray(dom.mutate(key, once, 2)), np.asarray(levels))
    assert not np.asarray(once[:, [0, -1]]).any()  # start and goal are never lava


def test_the_example_trains_accel_through_the_python_api(tmp_path):
    from openended.ued.experiment import train

    ex = _example()
    cfg = dataclasses.replace(ex.config(total_updates=4), log_every=2, curve_every=2)
    run = train(cfg, tmp_path / "run", progress=False)
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["grad_updates"] == 4
    assert "complexity/buffer_lava" in rows[-1] and rows[-1]["buffer/size"] > 0
    ev = json.loads((run / "eval.json").read_text())
    assert set(ev["levels"]) == set(ex.HELD_OUT)
    for name, text in ex.HELD_OUT.items():  # the suite's optimal return from the BFS
        want = 1.0 - 0.9 * _bfs(text) / ex.HORIZON
        assert ev["levels"][name]["optimal_return"] == pytest.approx(want, abs=1e-6)
    assert (run / "buffer_gallery.png").stat().st_size > 500


@pytest.mark.parametrize("old, env", [("walker", "bipedalwalker"), ("carracing", "carracing")])
def test_the_old_host_commands_print_the_new_form(old, env, capsys):
    from openended.cli import main

    with pytest.raises(SystemExit) as done:
        main([old, "--algo", "dr", "--help"])
    assert done.value.code == 0
    assert f"openended {old} is an alias of: openended train --env {env} --algo dr" in (
        capsys.readouterr().err
    )


def test_a_run_budgeted_in_updates_whose_buffer_cannot_fill_stops_with_a_message(
    tmp_path, monkeypatch
):
    """Robust PLR trains on replays only; empty corridors are one level, which the buffer holds
    once, so it never reaches min_fill and no update ever happens: the run must stop, not loop."""
    from openended.ued import experiment

    real, calls = experiment.TrainJob.advance, []

    def advance(self, state, limit):  # a regression fails here instead of hanging the suite
        calls.append(1)
        assert len(calls) <= 3 * experiment.STALL_CHUNKS, "the stalled run did not stop"
        return real(self, state, limit)

    monkeypatch.setattr(experiment.TrainJob, "advance", advance)
    ex = _example()
    cfg = dataclasses.replace(
        ex.config(total_updates=2), algo="robust-plr", log_every=1, curve_every=0
    )
    cfg = dataclasses.replace(cfg, ued=dataclasses.replace(cfg.ued, generator="empty"))
    n = experiment.STALL_CHUNKS
    with pytest.raises(
        experiment.StalledCurriculumError,
        match=f"no PPO update and no new buffer level in {n} chunks of 1 training steps "
        r"\(buffer 1 of 256 levels, replays start at ued.min_fill=0.1\)",
    ):
        experiment.train(cfg, tmp_path / "run", progress=False)
    rows = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    # the first chunk put the one level in the buffer; the next n made no progress
    assert len(calls) == n + 1 and len(rows) == n
    assert all(r["grad_updates"] == 0 and r["buffer/size"] == 1 for r in rows)
