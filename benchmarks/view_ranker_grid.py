"""Which view ranker? Hyper-parameters by 5-fold cross-validation over train objects.

Every configuration of the grid is fitted with :func:`service.training.view_ranker.fit` on
four fifths of the train objects' views and scored on the held-out fifth (the benchmark's
protocol on the runs' labels, offline); then fitted on all train views and, for the record,
scored on the file's other sets (which do not inform the choice). Run (about 10 min on 2
cores; ``docs/evaluation.md``, "The view ranker"):

    python -m benchmarks.ranker_features results/eval_v7_train150_label_free_t5.json.gz \\
        results/eval_v7_oracle_t20.json.gz --method ffhflow-lvm@7 --save data/features.json
    python -m benchmarks.view_ranker_grid data/features.json
    python -m benchmarks.view_ranker_grid data/features300.json --fit-on train train_b \
        --grid 32:1e-3:300,32:1e-3:1000,64:1e-3:1000,64:1e-4:1000  # 1,500 views, 7 min

``--feature-set 2`` fits on :data:`~service.pipeline.view_ranking.FEATURE_SETS` 2 (the
clearance and the grasp region's grid; the file must have ``local``), and ``--without
PREFIX ...`` drops the columns whose names start with a prefix (an ablation: ``--without
cell_`` keeps the clearance only, ``--without clearance log_clearance`` the grid only).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from service.pipeline.closing import ClosingRule
from service.pipeline.view_ranking import FEATURE_SETS
from service.training import view_ranker as vr

GRID = "0:1e-3:1000,16:1e-3:1000,32:1e-3:300,32:1e-3:1000,32:1e-3:3000,32:1e-2:1000,64:1e-3:1000"
"""hidden:l2:steps triples (a fourth field, members, averages that many seeds' networks)."""


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("features", type=Path)
    parser.add_argument("--fit-on", nargs="+", default=["train"], help="the sets fitted on")
    parser.add_argument("--grid", default=GRID, help="hidden:l2:steps,...")
    parser.add_argument("--min-fingers", type=int, default=4, help="the closing rule read")
    parser.add_argument("--reach-margin", type=float, default=0.01)
    parser.add_argument("--feature-set", type=int, default=1, choices=sorted(FEATURE_SETS))
    parser.add_argument("--without", nargs="*", default=[], help="column-name prefixes dropped")
    args = parser.parse_args(argv)
    rule = ClosingRule(args.min_fingers, reach_margin_m=args.reach_margin)
    saved = json.loads(args.features.read_text())
    sets = saved["sets"]
    names = FEATURE_SETS[args.feature_set]
    dropped = tuple(args.without)
    keep = np.array([not n.startswith(dropped) for n in names]) if dropped else None

    def load(chosen: Sequence[str]) -> list[vr.Trial]:
        trials = vr.trials_of(saved, chosen, rule, args.feature_set)
        if keep is None:
            return trials
        return [vr.Trial(features=t.features[:, keep], labels=t.labels) for t in trials]

    train = load(args.fit_on)
    others = {s: load([s]) for s in sets if s not in args.fit_on}
    columns = len(names) if keep is None else int(keep.sum())
    print(f"feature set {args.feature_set}: {columns} columns")
    fitted = " + ".join(args.fit_on)
    print(f"| hidden | l2 | steps | members | cross-validated on {fitted} | fitted on {fitted} | "
          + " | ".join(others) + " | fit [s] |")  # fmt: skip
    print("|---|---|---|---|---|---|" + "---|" * len(others) + "---|")
    in_order = " | ".join(f"{vr.served_rate(None, t):.1f} %" for t in others.values())
    print(f"| in order | | | | {vr.served_rate(None, train):.1f} % | | {in_order} | |")
    for spec in args.grid.split(","):
        hidden, l2, steps, *rest = spec.split(":")
        members = int(rest[0]) if rest else 1
        config = vr.RankerConfig(
            hidden=int(hidden), l2=float(l2), steps=int(steps), members=members
        )
        start = time.perf_counter()
        cv = vr.cross_validated(train, config)
        model = vr.fit(train, config)
        seconds = time.perf_counter() - start
        rates = " | ".join(f"{vr.served_rate(model, t):.1f} %" for t in others.values())
        print(
            f"| {hidden} | {l2} | {steps} | {members} | {cv:.1f} % | "
            f"{vr.served_rate(model, train):.1f} % | "
            f"{rates} | {seconds:.0f} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
