"""The shared integer check and the call sites that use it: a count given as a float, a bool or
below its minimum is refused with a message naming the value, instead of running (``range``
of a float fails deep inside; ``True`` passes as 1)."""

import jax
import numpy as np
import pytest

from openended.checks import check_integers, is_integer
from openended.envs import carracing_tracks as T
from openended.envs import lava as lv
from openended.envs import walker as W
from openended.ued.alpgmm import ALPGMM, ALPGMMConfig
from openended.ued.editor import ToggleEditor


@pytest.mark.parametrize("value", [3, np.int64(3), np.int32(7)])
def test_integers_accepted(value):
    assert is_integer(value)
    check_integers((("n", value),), 3)


@pytest.mark.parametrize(
    "value, shown", [(True, "True"), (2.5, "2.5"), (2, "2"), ("4", "'4'"), (None, "None")]
)
def test_integers_refused(value, shown):
    with pytest.raises(ValueError, match=f"^n={shown} is invalid: allowed an integer >= 3$"):
        check_integers((("m", 5), ("n", value)), 3)


@pytest.mark.parametrize(
    "call, match",
    [
        (
            lambda: W.edit_level(
                np.random.default_rng(0), W.sample_easy(np.random.default_rng(0)), 1.5
            ),
            "num_edits=1.5 is invalid: allowed an integer >= 1",
        ),
        (
            lambda: T.edit_track(
                np.random.default_rng(0), T.sample_dr(np.random.default_rng(0)), 0
            ),
            "num_edits=0 is invalid: allowed an integer >= 1",
        ),
        (
            lambda: ToggleEditor("maze", 3, 3, num_edits=True),
            "num_edits=True is invalid: allowed an integer >= 1",
        ),
        (
            lambda: ALPGMM(np.zeros(1), np.ones(1), ALPGMMConfig(fit_rate=2.5)),
            "fit_rate=2.5 is invalid: allowed an integer >= 2",
        ),
        (
            lambda: ALPGMM(np.zeros(1), np.ones(1), ALPGMMConfig(max_k=1)),
            "max_k=1 is invalid: allowed an integer >= 2",
        ),
        (lambda: lv.check_params(10.0, 5), "max_steps=10.0 is invalid: allowed an integer >= 1"),
        (lambda: lv.check_params(10, True), "view_size=True is invalid: allowed an odd integer"),
        (
            lambda: lv.sample_lava_gap(jax.random.PRNGKey(0), size=2),
            "size=2 is invalid: allowed an integer >= 3",
        ),
    ],
)
def test_call_sites_refuse_bad_counts(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_lava_render_refuses_small_tile():
    level = lv.sample_lava_gap(jax.random.PRNGKey(0), size=5)
    assert lv.render_level(level, tile=4).shape[-1] == 3
    with pytest.raises(ValueError, match="tile=3 is invalid: allowed an integer >= 4"):
        lv.render_level(level, tile=3)
