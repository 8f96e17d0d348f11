"""Which back-off cap and which features for a view ranker refitted on backed-off candidates?

Reads two ``benchmarks.ranker_features`` files: ``--old`` (label-free runs of a model without a
back-off; every candidate unmoved) and ``--new`` (a label-free run of the same generator with
a back-off of at most ``--run-cap``, whose candidates carry ``backoff_m``). For each cap, the
new views keep the candidates backed off at most that far (a cap below the run's gives exactly
the candidates a model with that cap serves: the back-off tries the same steps in the same
order). Scored by 5-fold cross-validation over the new views (one per object), each fold's
ranker fitted on every old view plus the other folds' new views; a ranker fitted on the
old views only (the served model's data, one network instead of its five) is scored on the
same new views, for the record.

    python -m benchmarks.backoff_ranker_cv --old data/features300.json \\
        --new data/features_backoff.json --old-sets train train_b
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service.pipeline.closing import ClosingRule
from service.training import view_ranker as vr

PER_CANDIDATE = (
    "labels",
    "features",
    "local",
    "fingers",
    "above_top_m",
    "touching",
    "evaluator",
    "grasp_ll",
    "backoff_m",
)
"""The per-candidate lists of a saved trial (filtered together)."""


def capped(record: Mapping[str, Any], cap_m: float) -> dict[str, Any]:
    """``record`` with only the candidates backed off at most ``cap_m`` [m]."""
    moved = np.asarray(record.get("backoff_m", [0.0] * len(record["labels"])), dtype=float)
    keep = np.flatnonzero(moved <= cap_m + 1e-9)
    return {
        key: ([value[i] for i in keep] if key in PER_CANDIDATE else value)
        for key, value in record.items()
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", type=Path, required=True)
    parser.add_argument("--new", type=Path, required=True)
    parser.add_argument("--old-sets", nargs="+", default=["train", "train_b"])
    parser.add_argument("--new-set", default="train")
    parser.add_argument("--caps", nargs="+", type=float, default=[0.0, 0.01, 0.02, 0.03])
    parser.add_argument("--hidden", type=int, default=32)
    parser.add_argument("--l2", type=float, default=1e-2)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--members", type=int, default=1)
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--feature-sets", nargs="+", type=int, default=[2, 3])
    args = parser.parse_args(argv)
    rule = ClosingRule(4, reach_margin_m=0.01)
    config = vr.RankerConfig(hidden=args.hidden, l2=args.l2, steps=args.steps, members=args.members)
    old_saved = json.loads(args.old.read_text())
    new_saved = json.loads(args.new.read_text())
    print(
        "| largest back-off | feature set | new views | candidates / view | in order "
        "| old-only ranker | refitted, cross-validated | oracle | fit [s] |\n"
        "|---|---|---|---|---|---|---|---|---|"
    )
    old_only = {
        s: vr.fit(vr.trials_of(old_saved, args.old_sets, rule, s), config)
        for s in args.feature_sets
    }
    for cap in args.caps:
        records = [capped(r, cap) for r in new_saved["trials"][args.new_set]]
        saved = {**new_saved, "trials": {args.new_set: records}}
        for version in args.feature_sets:
            old = vr.trials_of(old_saved, args.old_sets, rule, version)
            new = vr.trials_of(saved, [args.new_set], rule, version)
            start = time.perf_counter()
            wins = 0.0
            for fold in range(args.folds):
                held = [t for i, t in enumerate(new) if i % args.folds == fold]
                rest = [t for i, t in enumerate(new) if i % args.folds != fold]
                wins += vr.served_rate(vr.fit(old + rest, config), held) * len(held)
            seconds = time.perf_counter() - start
            oracle = 100.0 * np.mean(["success" in t.labels for t in new])
            per_view = np.mean([len(t.labels) for t in new])
            print(
                f"| {100 * cap:g} cm | {version} | {len(new)} | {per_view:.1f} "
                f"| {vr.served_rate(None, new):.1f} % "
                f"| {vr.served_rate(old_only[version], new):.1f} % "
                f"| {wins / len(new):.1f} % | {oracle:.1f} % | {seconds:.0f} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
