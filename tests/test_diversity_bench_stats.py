"""The escape-fraction statistics of benchmarks/bench_dvd_es.py against published values."""

import pytest

from _scripts import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("benchmarks/bench_dvd_es.py")


def test_newcombe_interval_matches_the_published_example(bench):
    # Newcombe (1998), Stat. Med. 17:873, table II, example (a): 56/70 vs 48/80, method 10.
    c = bench.compare_proportions(56, 70, 48, 80)
    assert c["difference"] == pytest.approx(0.2)
    assert c["newcombe95"] == pytest.approx([0.0524, 0.3339], abs=1e-4)


def test_fisher_orientation_tea_tasting(bench):
    # Fisher's lady tasting tea: 3 of 4 right each way; p = 17/70 one-sided, 34/70 two-sided.
    c = bench.compare_proportions(3, 4, 1, 4)
    assert c["fisher_p_greater"] == pytest.approx(17 / 70)
    assert c["fisher_p_two_sided"] == pytest.approx(34 / 70)
    # The one-sided test is for "first > second": reversed, the evidence is against it.
    assert bench.compare_proportions(1, 4, 3, 4)["fisher_p_greater"] == pytest.approx(69 / 70)
