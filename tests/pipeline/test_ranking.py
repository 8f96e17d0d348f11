"""Ranking stage: min-max view certainty, the fused score, a stable top-k."""

from __future__ import annotations

import numpy as np
import pytest

from service.errors import InvalidInput
from service.pipeline.ranking import (
    DEGENERATE_CERTAINTY,
    check_epsilon,
    fused_score,
    min_max,
    rank,
    top_k,
)


def test_min_max():
    np.testing.assert_allclose(min_max([-5.0, 5.0, 0.0]), [0.0, 1.0, 0.5])
    assert min_max([3.0]).tolist() == [DEGENERATE_CERTAINTY]
    assert min_max([2.0, 2.0, 2.0]).tolist() == [DEGENERATE_CERTAINTY] * 3


@pytest.mark.parametrize("values", [[], [1.0, np.nan], [[1.0, 2.0]], [1.0, np.inf]])
def test_min_max_rejects_bad_input(values):
    with pytest.raises(InvalidInput):
        min_max(values)


def test_fused_score_extremes():
    evaluator = np.array([0.9, 0.1, 0.5])
    certainty = np.array([0.0, 1.0, 0.5])
    np.testing.assert_allclose(fused_score(evaluator, certainty, 1.0), evaluator)
    np.testing.assert_allclose(fused_score(evaluator, certainty, 0.0), certainty)
    np.testing.assert_allclose(fused_score(evaluator, certainty, 0.5), [0.45, 0.55, 0.5])


@pytest.mark.parametrize("epsilon", [-0.1, 1.01, float("nan"), "0.5", True, None])
def test_bad_epsilon_names_the_field(epsilon):
    with pytest.raises(InvalidInput) as info:
        check_epsilon(epsilon)
    assert info.value.field == "epsilon"


def test_epsilon_accepts_numbers():
    assert check_epsilon(0) == 0.0 and check_epsilon(np.float32(0.25)) == 0.25


def test_top_k_is_stable_on_ties():
    score = np.array([0.5, 0.7, 0.5, 0.7, 0.1])
    assert top_k(score, 5).tolist() == [1, 3, 0, 2, 4]
    assert top_k(score, 2).tolist() == [1, 3]
    with pytest.raises(InvalidInput) as info:
        top_k(score, 0)
    assert info.value.field == "top_k"


def test_rank_orders_by_fused_score():
    rng = np.random.default_rng(0)
    evaluator = rng.uniform(size=50)
    log_p = rng.normal(-100.0, 5.0, size=50)
    ranked = rank(evaluator, log_p, epsilon=0.3, k=10)
    assert ranked.order.shape == (10,)
    expected = 0.3 * evaluator + 0.7 * (log_p - log_p.min()) / (log_p.max() - log_p.min())
    np.testing.assert_allclose(ranked.score, expected)
    assert ranked.order.tolist() == np.argsort(-expected, kind="stable")[:10].tolist()
    assert np.all(np.diff(ranked.score[ranked.order]) <= 0)
    assert ranked.view_certainty.min() == 0.0 and ranked.view_certainty.max() == 1.0
    assert rank(evaluator, log_p, epsilon=0.3, k=500).order.shape == (50,)  # k clipped to K
