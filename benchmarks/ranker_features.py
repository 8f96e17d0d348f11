"""Geometric features of every collision-free candidate of label-free runs, for a learned ranker.

Everything here is computable at serving time from the request alone (the cloud, the support
plane, the grasp): the closing check's per-finger closure angles (:mod:`service.pipeline.closing`),
the grasp centre's height above the observed top, how much of the observed cloud lies inside
the hand's grasp region (in ``palm_link``), and the approach direction relative to the table
and to the camera (feature set 1); and the hand's clearance to the cloud and the grasp
region's occupancy grid (:data:`~service.pipeline.view_ranking.LOCAL_FEATURES`, set 2's
addition, saved as ``local``). ``benchmarks/view_ranker_grid.py`` and ``ffhflow view-ranker``
fit rankers on the train scenes and score them on the benchmark's sets. Run (5 min 8 s for
750 + 640 scenes, feature set 1 only):

    python -m benchmarks.ranker_features results/eval_v7_train150_label_free_t5.json.gz \\
        results/eval_v7_oracle_t20.json.gz --method ffhflow-lvm@7 --save data/features.json
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from benchmarks.closing_rule import add_run_arguments, collect_runs
from service.geometry.bps import sha256_file
from service.geometry.grasps import GraspBatch
from service.hand.joints import JOINT_NAMES_15
from service.pipeline.closing import closing_contacts
from service.pipeline.collision import CollisionScene
from service.pipeline.view_ranking import (
    GEOMETRY_FEATURES,
    LOCAL_FEATURES,
    geometry_features,
    local_features,
)


def geometry(grasps: GraspBatch, scene: CollisionScene) -> Mapping[str, Sequence[Any]]:
    """(K, 21) :data:`~service.pipeline.view_ranking.GEOMETRY_FEATURES` and (K, 29)
    :data:`~service.pipeline.view_ranking.LOCAL_FEATURES` of K grasps, one list per grasp
    (the served code: :func:`~service.pipeline.view_ranking.geometry_features` and
    :func:`~service.pipeline.view_ranking.local_features`)."""
    if scene.cloud is None or len(grasps) == 0:
        return {"features": [], "local": []}
    palms, joints = grasps.as_matrices(), grasps.joints_in_order(JOINT_NAMES_15)
    closure = closing_contacts(palms, joints, scene).closure_rad
    return {
        "features": geometry_features(palms, closure, scene).tolist(),
        "local": local_features(palms, joints, scene).tolist(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    parser.add_argument("--save", type=Path, required=True)
    args = parser.parse_args(argv)
    by_set, sets = collect_runs(
        args.results, args.method, args.workers, args.objects_root, geometry, args.model_store
    )
    sources = [{"path": str(p), "sha256": sha256_file(p)} for p in args.results]
    args.save.write_text(
        json.dumps(
            {
                "method": args.method,
                "sources": sources,
                "sets": sets,
                "feature_names": GEOMETRY_FEATURES,
                "local_feature_names": LOCAL_FEATURES,
                "trials": by_set,
            }
        )
    )
    print(f"{sum(len(t) for t in by_set.values())} trials -> {args.save}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
