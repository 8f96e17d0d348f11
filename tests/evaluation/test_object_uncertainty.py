"""The benchmark report's object-uncertainty table (service.evaluation.report): the Prior
Flow's and the shape bank's AUROC of novel against similar, and the served flag's rates."""

from __future__ import annotations

import math

from service.evaluation.report import object_uncertainty


def _record(split: str, method: str, **entry) -> dict:
    return {
        "split": split,
        "methods": {method: {"candidates": {"evaluator_prob": [0.5, 0.7]}, **entry}},
    }


def _data(records: list[dict], kinds: dict[str, str]) -> dict:
    return {
        "records": records,
        "method_order": list(kinds),
        "methods": {name: {"kind": kind} for name, kind in kinds.items()},
    }


def test_shape_bank_and_prior_flow_are_scored_side_by_side() -> None:
    lvm = "ffhflow-lvm@10"
    records = [
        # similar: small distances, *low* likelihoods; novel: large distances, high ones
        _record("similar", lvm, object_log_likelihood=-150.0, shape_distance_m=0.001,
                out_of_distribution=False),
        _record("similar", lvm, object_log_likelihood=-149.0, shape_distance_m=0.002,
                out_of_distribution=True),
        _record("novel", lvm, object_log_likelihood=-140.0, shape_distance_m=0.010,
                out_of_distribution=True),
        _record("novel", lvm, object_log_likelihood=-141.0, shape_distance_m=0.0015,
                out_of_distribution=False),
    ]  # fmt: skip
    text, series = object_uncertainty(_data(records, {lvm: "lvm"}))
    assert series[lvm]["auroc"] == 0.0  # the Prior Flow ranks every novel trial as familiar
    assert series[lvm]["shape_auroc"] == 0.75  # 3 of the 4 pairs ordered right
    row = next(line for line in text.splitlines() if line.startswith(f"| `{lvm}`"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[5:] == ["0.000", "0.750", "0.500", "50.0", "50.0"]


def test_a_cvae_with_a_bank_gets_a_row_without_prior_columns() -> None:
    cvae = "ffhnet-cvae@5"
    records = [
        _record("similar", cvae, object_log_likelihood=None, shape_distance_m=0.001,
                out_of_distribution=False),
        _record("novel", cvae, object_log_likelihood=None, shape_distance_m=0.02,
                out_of_distribution=True),
    ]  # fmt: skip
    text, series = object_uncertainty(_data(records, {cvae: "cvae", "heuristic": "heuristic"}))
    assert set(series) == {cvae} and series[cvae]["shape_auroc"] == 1.0
    assert math.isnan(series[cvae]["auroc"])
    assert "heuristic" not in text


def test_old_results_without_shape_fields_keep_the_prior_row() -> None:
    lvm = "ffhflow-lvm@9"
    records = [
        _record("similar", lvm, object_log_likelihood=-150.0),
        _record("novel", lvm, object_log_likelihood=-155.0),
    ]
    text, series = object_uncertainty(_data(records, {lvm: "lvm"}))
    assert series[lvm]["auroc"] == 1.0 and "shape_auroc" not in series[lvm]
    assert "AUROC shape bank" in text
