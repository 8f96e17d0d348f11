"""Does the hand's clearance to the cloud add to the view ranker? Measured offline.

The clearance is the pre-shape hand's smallest distance to the observed cloud, capped at
10 cm. It comes from :func:`service.pipeline.collision.check_collisions` with
``compute_distance``, against the cloud alone. Two columns are appended to the served
features: the clearance and its logarithm. Then lvm/9's fit (hidden 32, L2 1e-3, 300 steps)
is cross-validated on the train views and scored on the test sets, against the served
features alone.

Run (36 min for the features at low priority beside another 2-worker run, seconds for the fits;
``docs/evaluation.md``, "The view ranker"):

    python -m benchmarks.ranker_clearance results/eval_v7_train150_label_free_t5.json.gz \\
        results/eval_v7_oracle_t20.json.gz --save data/features_clearance.json
    python -m benchmarks.ranker_clearance --load data/features_clearance.json
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.closing_rule import add_run_arguments, collect_runs
from service.geometry.grasps import GraspBatch
from service.hand.kinematics import collision_shape_poses
from service.hand.urdf import collision_shapes
from service.pipeline.closing import ClosingRule, closing_contacts
from service.pipeline.collision import CollisionScene, check_collisions
from service.pipeline.view_ranking import geometry_features
from service.training import view_ranker as vr

CLEARANCE_CAP_M = 0.1


def features_and_clearance(
    grasps: GraspBatch, scene: CollisionScene
) -> Mapping[str, Sequence[Any]]:
    """The served geometry features and the hand's clearance [m] to the cloud, per grasp."""
    if scene.cloud is None or len(grasps) == 0:
        return {"features": [], "clearance": []}
    palms = grasps.as_matrices()
    closure = closing_contacts(palms, grasps.joints, scene).closure_rad
    poses = collision_shape_poses(palms, grasps.joints)
    result = check_collisions(
        collision_shapes(), poses, scene.cloud_only(), report_links=False,
        compute_distance=True, distance_cap=CLEARANCE_CAP_M,
    )  # fmt: skip
    assert result.min_distance is not None
    return {
        "features": geometry_features(palms, closure, scene).tolist(),
        "clearance": result.min_distance.tolist(),
    }


def _trials(saved: Mapping[str, Any], name: str, clearance: bool) -> list[vr.Trial]:
    rule = ClosingRule(4, 0.01)
    out = []
    for record in saved["trials"][name]:
        trial = vr.trial_from_record(record, rule)
        if clearance:
            column = np.asarray(record["clearance"], dtype=np.float32).reshape(-1, 1)
            extra = np.hstack([column, np.log(column + 1e-4)])
            trial = vr.Trial(features=np.hstack([trial.features, extra]), labels=trial.labels)
        out.append(trial)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    parser.add_argument("--save", type=Path, default=None)
    parser.add_argument("--load", type=Path, default=None)
    args = parser.parse_args(argv)
    if args.load is not None:
        saved = json.loads(args.load.read_text())
    else:
        by_set, _ = collect_runs(
            args.results, args.method, args.workers, args.objects_root, features_and_clearance
        )
        saved = {"trials": by_set}
        if args.save is not None:
            args.save.write_text(json.dumps(saved))
    config = vr.RankerConfig(hidden=32, l2=1e-3, steps=300)
    tests = [s for s in saved["trials"] if s != "train"]
    print("| features | cross-validated on train | " + " | ".join(tests) + " |")
    print("|---|---|" + "---|" * len(tests))
    for name, clearance in (("served (lvm/9)", False), ("served + clearance", True)):
        train = _trials(saved, "train", clearance)
        model = vr.fit(train, config)
        rates = " | ".join(
            f"{vr.served_rate(model, _trials(saved, s, clearance)):.1f} %" for s in tests
        )
        print(f"| {name} | {vr.cross_validated(train, config):.1f} % | {rates} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
