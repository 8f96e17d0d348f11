"""Could a learned ranker use the closing check better than lvm/8's rule? An offline answer.

Reads the per-trial checks that ``benchmarks/closing_rule.py --save`` writes (labels,
evaluator probabilities, which fingers touch, reach of every collision-free candidate of a
``--label-free`` run) and fits a *conditional logit* on the ``--train-on`` set's trials: a
linear score over the candidate's features, trained so that within each trial the softmax
over its executable candidates puts its mass on those that lift (the order within a view is
what the protocol uses, not the calibration across views). Features: the evaluator's logit,
which fingers touch (5), at least four touching, the grasp centre's height above the observed
top (clipped to ±10 cm; 0 without a plane) and lvm/8's rule. Each L2 weight of the grid is
fitted on ``--train-on`` and scored on every set, beside the method's order and lvm/8's rule.

Run (2026-12-18, ``docs/evaluation.md`` "The closing check"):

    python -m benchmarks.closing_rule results/eval_v7_train_label_free_t5.json.gz \\
        results/eval_v7_oracle_t20.json.gz --method ffhflow-lvm@7 --save data/closing.json
    python -m benchmarks.closing_ranker data/closing.json
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.closing_rule import passes, served
from benchmarks.ranking_headroom import print_rates
from service.pipeline.closing import ClosingRule
from service.typed import Float64Array

L2_GRID = (0.1, 1.0, 10.0)
FEATURES = ("evaluator logit", *(f"{f} touches" for f in "TIMRL"), "≥ 4 touch", "above top", "rule")


def features(trial: Mapping[str, Any]) -> Float64Array:
    """(F, 10) features of a trial's candidates (method order)."""
    probability = np.clip(np.asarray(trial["evaluator"], dtype=float), 1e-6, 1 - 1e-6)
    touching = np.asarray(trial["touching"], dtype=float).reshape(-1, 5)
    above = np.array([0.0 if a is None else a for a in trial["above_top_m"]], dtype=float)
    fingers = np.asarray(trial["fingers"], dtype=int)
    rule = passes(trial, ClosingRule())  # lvm/8's
    return np.column_stack(
        [
            np.log(probability / (1 - probability)),
            touching,
            fingers >= 4,
            np.clip(above, -0.1, 0.1) * 10,
            rule,
        ]
    )


def fit(trials: Sequence[Mapping[str, Any]], l2: float, steps: int = 300, rate: float = 0.5) -> Any:
    """(mean, scale, weights) of the conditional logit on ``trials`` (gradient descent)."""
    rows = [features(t) for t in trials if t["labels"]]
    stacked = np.concatenate(rows)
    mean, scale = stacked.mean(axis=0), stacked.std(axis=0) + 1e-9
    groups = []
    for trial, x in zip((t for t in trials if t["labels"]), rows, strict=True):
        lifted = np.array([label == "success" for label in trial["labels"]], dtype=float)
        if 0 < lifted.sum() < len(lifted):  # a trial all alike says nothing about the order
            groups.append(((x - mean) / scale, lifted))
    weights = np.zeros(stacked.shape[1])
    for _ in range(steps):
        gradient = l2 * weights / len(groups)
        for z, lifted in groups:
            s = z @ weights
            p = np.exp(s - s.max())
            p /= p.sum()
            q = p * lifted
            q /= q.sum()
            gradient += (p - q) @ z / len(groups)
        weights -= rate * gradient
    return mean, scale, weights


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checks", type=Path, help="closing_rule.py --save output")
    parser.add_argument("--train-on", default="train")
    args = parser.parse_args(argv)
    saved = json.loads(args.checks.read_text())
    sets, by_set = saved["sets"], saved["trials"]
    scores: list[tuple[str, Any]] = [
        ("the method's order", lambda t: np.zeros(len(t["labels"]))),
        ("lvm/8's rule", lambda t: passes(t, ClosingRule())),
    ]
    for l2 in L2_GRID:
        mean, scale, weights = fit(by_set[args.train_on], l2)
        print(
            f"L2 {l2}: "
            + ", ".join(f"{n} {w:+.2f}" for n, w in zip(FEATURES, weights, strict=True))
        )
        scores.append(
            (
                f"conditional logit, L2 {l2}",
                lambda t, m=mean, s=scale, w=weights: ((features(t) - m) / s) @ w,
            )
        )
    print(f"\nfitted on {args.train_on!r}\n")
    rows = [(name, lambda trials, score=score: served(trials, score)) for name, score in scores]
    print_rates("ranking", rows, sets, by_set)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
