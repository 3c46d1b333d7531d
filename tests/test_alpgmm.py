"""ALP-GMM: learning progress, sampling that moves toward where the student is learning."""

import numpy as np
import pytest

pytest.importorskip("sklearn", reason="ALP-GMM fits its mixtures with scikit-learn")

from openended.ued.alpgmm import ALPGMM, ALPGMMConfig  # noqa: E402


class SyntheticStudent:
    """Return on level x in [0, 1]^2: tasks with x0 < 0.3 are learnable (competence grows by
    0.005 with every such task played, so the returns there keep changing); the others are
    never solved (return 0): no progress to be made."""

    def __init__(self):
        self.competence = 0.0

    def play(self, x: np.ndarray) -> np.ndarray:
        out = np.zeros(len(x))
        for i, p in enumerate(x):
            if p[0] < 0.3:
                self.competence = min(1.0, self.competence + 0.005)
                out[i] = self.competence
        return out


def test_sampling_moves_toward_high_progress():
    teacher = ALPGMM(np.zeros(2), np.ones(2), ALPGMMConfig(fit_rate=100, seed=0, max_k=6))
    student = SyntheticStudent()
    fractions = []
    for _ in range(8):  # 8 x 50 = 400 tasks: bootstrap, then three refits
        x = teacher.sample(50)
        assert x.shape == (50, 2) and np.all((x >= 0) & (x <= 1))
        teacher.update(x, student.play(x))
        fractions.append(np.mean(x[:, 0] < 0.3))
    assert teacher.gmm is not None
    assert np.mean(fractions[:2]) < 0.45  # uniform bootstrap: about 0.3
    late = teacher.sample(2000)
    frac = np.mean(late[:, 0] < 0.3)
    # 20% of draws stay uniform (contributing 0.06), so 0.8 x most of the rest must land there.
    assert frac > 0.6, (fractions, frac)
    # The component the teacher favours has a high ALP and sits in the learnable strip.
    best = int(np.argmax(teacher.gmm.means_[:, -1]))
    assert teacher.gmm.means_[best, 0] < 0.3


def test_alp_is_the_change_from_the_nearest_past_level():
    t = ALPGMM(np.zeros(1), np.ones(1) * 10, ALPGMMConfig(fit_rate=50))
    t.update(np.array([[1.0], [9.0]]), np.array([0.2, 0.9]))
    t.update(np.array([[1.5]]), np.array([0.7]))  # nearest is 1.0: |0.7 - 0.2|
    t.update(np.array([[8.0]]), np.array([0.9]))  # nearest is 9.0: no change
    np.testing.assert_allclose(t.alps, [0.0, 0.7, 0.5, 0.0])


def test_bad_inputs_get_clear_errors():
    with pytest.raises(ValueError, match="need high > low in every dimension; not so in "):
        ALPGMM(np.zeros(2), np.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="random_ratio=1.5 is invalid"):
        ALPGMM(np.zeros(2), np.ones(2), ALPGMMConfig(random_ratio=1.5))
    t = ALPGMM(np.zeros(2), np.ones(2))
    with pytest.raises(ValueError, match=r"need \[n, 2\] and \[n\]"):
        t.update(np.zeros((3, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="returns must be finite"):
        t.update(np.zeros((1, 2)), np.array([np.nan]))
