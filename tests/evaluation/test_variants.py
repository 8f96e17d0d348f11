"""Ranking variants of the ablation and the collision-free shortlist."""

from __future__ import annotations

import numpy as np
import pytest

from service.evaluation.variants import (
    DEFAULT,
    EVALUATOR,
    EVALUATOR_GRASP,
    EVALUATOR_PRIOR,
    NO_RANKING,
    oracle_execution,
    ranking_variants,
    shortlist,
)


def _variants(**overrides):
    values = {
        "kind": "lvm",
        "evaluator_prob": np.array([0.1, 0.9, 0.5, 0.3]),
        "grasp_log_prob": np.array([4.0, 1.0, 2.0, 3.0]),
        "prior_log_prob": np.array([-1.0, -4.0, -2.0, -3.0]),
        "epsilon": 0.5,
        "seed": 0,
    }
    values.update(overrides)
    return {v.name: v.order.tolist() for v in ranking_variants(**values)}


def test_orders_follow_their_scores():
    orders = _variants()
    assert orders[DEFAULT] == [0, 1, 2, 3]
    assert orders[EVALUATOR] == [1, 2, 3, 0]
    assert orders["eps=1.0"] == orders[EVALUATOR]
    assert orders["eps=0.0"] == [0, 3, 2, 1]  # Grasp Flow alone
    # minmax(prior) = [1, 0, 2/3, 1/3] -> [0.55, 0.45, 0.5833, 0.3167]
    assert orders[EVALUATOR_PRIOR] == [2, 0, 1, 3]
    # minmax(grasp) = [1, 0, 1/3, 2/3] -> [0.55, 0.45, 0.4167, 0.4833]
    assert orders[EVALUATOR_GRASP] == [0, 3, 1, 2]
    assert sorted(orders[NO_RANKING]) == [0, 1, 2, 3]
    assert len([name for name in orders if name.startswith("eps=")]) == 11


def test_variants_depend_on_what_the_method_has():
    assert list(_variants(kind="heuristic")) == [DEFAULT]
    nan = np.full(4, np.nan)
    cvae = _variants(kind="cvae", grasp_log_prob=nan, prior_log_prob=nan)
    assert set(cvae) == {DEFAULT, NO_RANKING, EVALUATOR}
    cnf = _variants(kind="cnf", prior_log_prob=nan)
    assert EVALUATOR_PRIOR not in cnf and EVALUATOR_GRASP in cnf
    no_evaluator = _variants(evaluator_prob=nan)
    assert set(no_evaluator) == {DEFAULT, NO_RANKING, "eps=0.0"}
    assert _variants(seed=1)[NO_RANKING] == _variants(seed=1)[NO_RANKING]


def test_shortlist_skips_collisions_and_keeps_the_top():
    order = np.array([3, 0, 2, 1])
    flags = np.array([True, False, False, False])  # candidate 0 collides
    assert shortlist(order, flags, 2) == [3, 2]
    assert shortlist(order, np.ones(4, dtype=bool), 20) == []


def test_oracle_executes_a_lifting_candidate_if_any_lifts():
    labels = {3: "collision", 5: "failure", 7: "success", 9: "success", 1: "success"}
    best = oracle_execution(labels, [3, 5, 7, 9])  # 1 is not collision-free: not a choice
    assert best == {
        "tried": [3, 5, 7, 9],
        "executed": 7,
        "outcome": "success",
        "reason": None,
        "success": True,
    }
    none_lifts = oracle_execution(labels, [3, 5])
    assert (none_lifts["executed"], none_lifts["outcome"], none_lifts["success"]) == (
        5,
        "failure",
        False,
    )
    assert oracle_execution(labels, [3])["outcome"] == "no_executable"
    assert oracle_execution(labels, [])["outcome"] == "no_candidate"
    with pytest.raises(KeyError):
        oracle_execution(labels, [4])
