"""``ffhflow view-ranker``: fit the view ranker on labelled train views and add it to a
model version (``service.training.view_ranker``; docs/evaluation.md, "The view ranker").

    ffhflow view-ranker --features data/features.json --from model_store/ffhflow-lvm/8 \\
        --to model_store/ffhflow-lvm/9 [--sets train] [--feature-set 1] [--hidden 32] \\
        [--l2 1e-3] [--steps 1000] [--seed 0] [--members 1] [--cross-validate]

``--features`` comes from ``python -m benchmarks.ranker_features`` on label-free runs (one
file per method; several files are fitted on together, each set taken from every file that
has it). Only ``--sets`` are fitted on (default: ``train``); the files' other sets are scored
after the fit, for the record. torch is imported only when the command runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options on ``parser``."""
    parser.add_argument(
        "--features", required=True, type=Path, nargs="+", help="benchmarks.ranker_features"
    )
    parser.add_argument("--from", dest="source", required=True, type=Path, help="model version")
    parser.add_argument("--to", dest="target", required=True, type=Path, help="new version")
    parser.add_argument("--sets", nargs="+", default=["train"], help="sets to fit on")
    parser.add_argument(
        "--feature-set", type=int, default=1, help="service.pipeline.view_ranking.FEATURE_SETS"
    )
    parser.add_argument("--hidden", type=int, default=32, help="hidden width (0: linear)")
    parser.add_argument("--l2", type=float, default=1e-3)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--lr", type=float, default=1e-2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--members", type=int, default=1, help="networks averaged (seeds seed, seed + 1, ...)"
    )
    parser.add_argument(
        "--cross-validate", action="store_true", help="also 5-fold CV over the fitted sets"
    )


def run(args: argparse.Namespace) -> int:
    from service.geometry.bps import sha256_file
    from service.pipeline.closing import ClosingRule
    from service.runtime.manifest import load_manifest
    from service.training import view_ranker as vr

    closing = load_manifest(args.source).ranking.closing
    if closing is None:
        raise SystemExit(f"{args.source}: no ranking.closing; the view ranker reads its verdict")
    rule = ClosingRule(closing.min_fingers, reach_margin_m=closing.reach_margin_m)
    config = vr.RankerConfig(
        hidden=args.hidden,
        l2=args.l2,
        steps=args.steps,
        lr=args.lr,
        seed=args.seed,
        members=args.members,
    )
    files = [(path, json.loads(path.read_text())) for path in args.features]
    missing = [s for s in args.sets if not any(s in saved["sets"] for _, saved in files)]
    if missing:
        raise SystemExit(f"--sets: {missing} in none of the features files")
    trials = [
        trial
        for _, saved in files
        for trial in vr.trials_of(
            saved, [s for s in args.sets if s in saved["sets"]], rule, args.feature_set
        )
    ]
    one = len(files) == 1  # one file: the keys older manifests have
    training: dict[str, object] = {
        "features_file": args.features[0].name if one else [p.name for p in args.features],
        "features_sha256": sha256_file(args.features[0])
        if one
        else [sha256_file(p) for p in args.features],
        "sources": [s for _, saved in files for s in saved.get("sources", [])],
        "method": files[0][1].get("method") if one else [f.get("method") for _, f in files],
        "sets": list(args.sets),
        "feature_set": args.feature_set,
        "trials": len(trials),
        "candidates": int(sum(len(t.labels) for t in trials)),
        "served_success_in_order_pct": round(vr.served_rate(None, trials), 2),
    }
    if args.cross_validate:
        training["cross_validated_pct"] = round(vr.cross_validated(trials, config), 2)
    model = vr.fit(trials, config)
    training["served_success_fitted_pct"] = round(vr.served_rate(model, trials), 2)
    for path, saved in files:
        for name in saved["sets"]:
            if name not in args.sets:
                held = vr.trials_of(saved, [name], rule, args.feature_set)
                sys.stdout.write(
                    f"{path.name} {name}: {len(held)} views, in order "
                    f"{vr.served_rate(None, held):.1f} %, ranked "
                    f"{vr.served_rate(model, held):.1f} % (offline, from the run's labels)\n"
                )
    vr.add_view_ranker(
        model,
        args.source,
        args.target,
        config=config,
        training=training,
        version=args.feature_set,
    )
    sys.stdout.write(json.dumps(training, indent=2) + f"\nwrote {args.target}\n")
    return 0
