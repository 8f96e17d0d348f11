"""Wilson intervals, AUROC and Spearman against known values."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from service.errors import InvalidInput
from service.evaluation.stats import auroc, spearman, wilson_interval


@pytest.mark.parametrize(
    ("successes", "trials", "expected"),
    [
        # Reference values: statsmodels proportion_confint(method="wilson") / Newcombe 1998.
        (8, 10, (0.4901625, 0.9433178)),
        (0, 10, (0.0, 0.2775328)),
        (10, 10, (0.7224672, 1.0)),
        (15, 20, (0.5312991, 0.8881383)),
        (1, 2, (0.0945312, 0.9054688)),
    ],
)
def test_wilson_interval_matches_reference(successes, trials, expected):
    low, high = wilson_interval(successes, trials)
    assert low == pytest.approx(expected[0], abs=1e-6)
    assert high == pytest.approx(expected[1], abs=1e-6)


def test_wilson_interval_edge_cases():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(InvalidInput):
        wilson_interval(3, 2)
    low, high = wilson_interval(50, 100)
    assert low < 0.5 < high and high - 0.5 == pytest.approx(0.5 - low)


def _brute_auroc(pos, neg):
    pairs = list(itertools.product(pos, neg))
    return sum(1.0 if p > n else 0.5 if p == n else 0.0 for p, n in pairs) / len(pairs)


def test_auroc_known_values_and_brute_force():
    assert auroc([3.0, 4.0], [1.0, 2.0]) == 1.0
    assert auroc([1.0, 2.0], [3.0, 4.0]) == 0.0
    assert auroc([1.0, 3.0], [2.0, 2.0]) == 0.5
    # of the 4 pairs (2>1), (3>1), (3>2) win and (2 vs 2) ties: 3.5 / 4
    assert auroc([2.0, 3.0], [1.0, 2.0]) == pytest.approx(0.875)
    rng = np.random.default_rng(0)
    pos = np.round(rng.normal(1.0, 1.0, 37), 1)  # rounded: ties happen
    neg = np.round(rng.normal(0.0, 1.0, 41), 1)
    assert auroc(pos, neg) == pytest.approx(_brute_auroc(pos, neg), abs=1e-12)
    assert math.isnan(auroc([], [1.0]))
    assert auroc([1.0, float("nan")], [0.0]) == 1.0


def test_spearman():
    assert spearman([1, 2, 3, 4], [10, 20, 25, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert math.isnan(spearman([1, 2], [1, 2]))
    assert spearman([1, 2, 3, 4, 5], [2, 1, 4, 3, 5]) == pytest.approx(0.8)
