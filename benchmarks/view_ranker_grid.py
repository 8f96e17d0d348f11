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
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

from service.pipeline.closing import ClosingRule
from service.training import view_ranker as vr

GRID = "0:1e-3:1000,16:1e-3:1000,32:1e-3:300,32:1e-3:1000,32:1e-3:3000,32:1e-2:1000,64:1e-3:1000"
"""hidden:l2:steps triples."""


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("features", type=Path)
    parser.add_argument("--fit-on", nargs="+", default=["train"], help="the sets fitted on")
    parser.add_argument("--grid", default=GRID, help="hidden:l2:steps,...")
    parser.add_argument("--min-fingers", type=int, default=4, help="the closing rule read")
    parser.add_argument("--reach-margin", type=float, default=0.01)
    args = parser.parse_args(argv)
    rule = ClosingRule(args.min_fingers, reach_margin_m=args.reach_margin)
    sets = json.loads(args.features.read_text())["sets"]
    train = vr.load_trials(args.features, args.fit_on, rule)
    others = {s: vr.load_trials(args.features, [s], rule) for s in sets if s not in args.fit_on}
    fitted = " + ".join(args.fit_on)
    print(f"| hidden | l2 | steps | cross-validated on {fitted} | fitted on {fitted} | "
          + " | ".join(others) + " | fit [s] |")  # fmt: skip
    print("|---|---|---|---|---|" + "---|" * len(others) + "---|")
    in_order = " | ".join(f"{vr.served_rate(None, t):.1f} %" for t in others.values())
    print(f"| in order | | | {vr.served_rate(None, train):.1f} % | | {in_order} | |")
    for spec in args.grid.split(","):
        hidden, l2, steps = spec.split(":")
        config = vr.RankerConfig(hidden=int(hidden), l2=float(l2), steps=int(steps))
        start = time.perf_counter()
        cv = vr.cross_validated(train, config)
        model = vr.fit(train, config)
        seconds = time.perf_counter() - start
        rates = " | ".join(f"{vr.served_rate(model, t):.1f} %" for t in others.values())
        print(
            f"| {hidden} | {l2} | {steps} | {cv:.1f} % | {vr.served_rate(model, train):.1f} % | "
            f"{rates} | {seconds:.0f} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
