"""Does a mirrored back side make the closing check better? Scored offline on label-free runs.

The closing check (:mod:`service.pipeline.closing`) sees only the observed side: a finger
that wraps around the unseen back touches nothing, so a grasp whose thumb meets the front
while the fingers close on the back counts few fingers. A cheap shape completion (Bohg et
al. 2011, "Mind the gap") mirrors the observed points through a vertical plane across the
viewing direction. Here the plane sits at ``mean + k * (max - mean)`` of the observed depths
along the horizontal viewing direction (k = 1: at the silhouette, right for a round object;
k = 0.5: nearer the front, for boxes seen face-on). Per collision-free candidate this
records, for each k:

- which fingers' closing touches the observed *or* the mirrored points;
- whether the pre-shape hand already collides with the mirrored points (a grasp through the
  object's probable back).

Each rule then orders the candidates as the pipeline would, and the protocol's outcome is
read off the run's labels (as in ``closing_rule.py``). Run (4 min 45 s for 750 + 640 scenes):

    python -m benchmarks.closing_completion results/eval_v7_train150_label_free_t5.json.gz \\
        results/eval_v7_oracle_t20.json.gz --method ffhflow-lvm@7
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.closing_rule import add_run_arguments, collect_runs, passes, served
from benchmarks.ranking_headroom import print_rates
from service.geometry.grasps import GraspBatch
from service.hand.kinematics import collision_shape_poses
from service.hand.urdf import collision_shapes
from service.pipeline.closing import ClosingRule, closing_contacts
from service.pipeline.collision import CollisionScene, check_collisions

DEPTH_FRACTIONS = (1.0, 0.5)


def mirrored(cloud: np.ndarray, up: np.ndarray | None, fraction: float) -> np.ndarray:
    """(P, 3) [m]: the observed points (camera frame, camera at the origin) mirrored through
    the vertical plane across the viewing direction at ``fraction`` of the way from the
    mean observed depth to the deepest one."""
    view = cloud.mean(axis=0)
    if up is not None:
        up = up / np.linalg.norm(up)
        view = view - (view @ up) * up
    view = view / np.linalg.norm(view)
    depth = cloud @ view
    plane = depth.mean() + fraction * (depth.max() - depth.mean())
    out: np.ndarray = cloud + 2.0 * (plane - depth)[:, None] * view
    return out


def completion_features(grasps: GraspBatch, scene: CollisionScene) -> Mapping[str, Sequence[Any]]:
    """Per candidate and per depth fraction: fingers touching the completed cloud, and a
    pre-shape collision with the mirrored points."""
    out: dict[str, Sequence[Any]] = {}
    if scene.cloud is None or len(grasps) == 0:
        return out
    palms, joints = grasps.as_matrices(), grasps.joints
    up = None if scene.plane is None else scene.plane.normal
    shapes = collision_shapes()
    poses = collision_shape_poses(palms, joints)
    for fraction in DEPTH_FRACTIONS:
        back = mirrored(scene.cloud, up, fraction)
        completed = CollisionScene(cloud=np.vstack([scene.cloud, back]), plane=scene.plane)
        touching = closing_contacts(palms, joints, completed).touching
        hidden = check_collisions(shapes, poses, CollisionScene(cloud=back), report_links=False)
        out[f"touching_{fraction:g}"] = touching.tolist()
        out[f"hidden_{fraction:g}"] = hidden.in_collision.tolist()
    return out


def completed_passes(trial: Mapping[str, Any], rule: ClosingRule, fraction: float) -> np.ndarray:
    """The trial's candidates passing ``rule`` with fingers counted on the completed cloud."""
    fingers = np.asarray(trial.get(f"touching_{fraction:g}", []), dtype=bool).reshape(-1, 5)
    return passes({**trial, "fingers": fingers.sum(axis=1).tolist()}, rule)


def hidden_free(trial: Mapping[str, Any], fraction: float) -> np.ndarray:
    return ~np.asarray(trial.get(f"hidden_{fraction:g}", []), dtype=bool)


def rows(top: int) -> list[tuple[str, Any]]:
    """The rules compared: the shipped one, and its variants on the completed cloud."""
    shipped = ClosingRule(4, 0.01)
    out: list[tuple[str, Any]] = [
        ("none", lambda ts: served(ts, lambda t: np.zeros(len(t["labels"])), top)),
        (
            "shipped (≥ 4 observed, reach 1 cm)",
            lambda ts: served(ts, lambda t: passes(t, shipped), top),
        ),
    ]
    for fraction, fingers in itertools.product(DEPTH_FRACTIONS, (4, 5)):
        rule = ClosingRule(fingers, 0.01)
        out.append(
            (
                f"k {fraction:g}: ≥ {fingers} completed, reach 1 cm",
                lambda ts, r=rule, f=fraction: served(ts, lambda t: completed_passes(t, r, f), top),
            )
        )
    for fraction in DEPTH_FRACTIONS:
        out.append(
            (
                f"k {fraction:g}: shipped, then no hidden collision",
                lambda ts, f=fraction: served(
                    ts, lambda t: 2.0 * passes(t, shipped) + hidden_free(t, f), top
                ),
            )
        )
        out.append(
            (
                f"k {fraction:g}: no hidden collision, then shipped",
                lambda ts, f=fraction: served(
                    ts, lambda t: passes(t, shipped) + 2.0 * hidden_free(t, f), top
                ),
            )
        )
        out.append(
            (
                f"k {fraction:g}: shipped, then ≥ 5 completed",
                lambda ts, f=fraction: served(
                    ts,
                    lambda t: passes(t, shipped) + completed_passes(t, ClosingRule(5, 0.01), f),
                    top,
                ),
            )
        )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    parser.add_argument("--top", type=int, default=20)
    parser.add_argument("--save", type=Path, default=None, help="write the features here")
    parser.add_argument("--load", type=Path, default=None, help="read saved features")
    args = parser.parse_args(argv)
    if args.load is not None:
        saved = json.loads(args.load.read_text())
        sets, by_set = saved["sets"], saved["trials"]
    else:
        by_set, sets = collect_runs(
            args.results,
            args.method,
            args.workers,
            args.objects_root,
            completion_features,
            args.model_store,
        )
    if args.save is not None:
        args.save.write_text(json.dumps({"sets": sets, "trials": by_set}))
    for fraction in DEPTH_FRACTIONS:
        for s in sets:
            counts = np.zeros((2, 2))
            for trial in by_set[s]:
                for hidden, label in zip(
                    trial.get(f"hidden_{fraction:g}", []), trial["labels"], strict=True
                ):
                    counts[int(hidden)] += (1, label == "success")
            rates = [f"{100 * c[1] / max(c[0], 1):.1f} % of {int(c[0])}" for c in counts]
            print(f"k {fraction:g} {s}: lift without / with hidden collision: {rates}")
    print_rates("rule", rows(args.top), sets, by_set)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
