"""Do colliding samples, backed off along their approach axis until free, lift?

For train-object scenes (never the benchmark's sets): a model's 100 samples, the pipeline's
collision flags, and for each colliding sample the smallest back-off (palm moved against its
approach direction, ``palm_link`` +z, in steps of ``--step`` up to ``--max``;
:func:`service.pipeline.backoff.back_off`, the served code) that makes it collision-free in
the same check. Every free sample and every backed-off one is simulated; one JSON line per
scene (resumable: scenes already in ``--out`` are skipped). Summary by largest back-off:
``--summary``. docs/evaluation.md, "Back-off" (120 scenes, 15 min on 2 workers):

    python -m benchmarks.backoff_pilot --objects train --limit 60 --trials 2 --seed 11 \
        --out data/backoff_pilot.jsonl
    python -m benchmarks.backoff_pilot --summary data/backoff_pilot.jsonl
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from pathlib import Path
from typing import Any

import numpy as np

from service.evaluation.methods import load_method
from service.evaluation.objects import resolve_objects
from service.evaluation.runner import EvalSettings
from service.evaluation.scene import build_scene, trial_seeds
from service.geometry.grasps import GraspBatch
from service.hand.joints import JOINT_NAMES_15
from service.pipeline.backoff import BackoffRule, back_off
from service.pipeline.pipeline import collision_scene

_METHOD: Any = None


def _init(method: str, store: str) -> None:
    global _METHOD
    _METHOD = load_method(method, store)


def one(job: tuple[str, str, Path, int, int, float, float]) -> dict[str, Any]:
    object_id, split, urdf, seed, trial, step, most = job
    settings = EvalSettings()
    seeds = trial_seeds(seed, object_id, trial)
    start = time.perf_counter()
    scene = build_scene(urdf, seeds, trial_settings=settings.trial, view_settings=settings.views)
    try:
        spec = scene.scene_spec()
        candidates = _METHOD.generate(scene.points_camera, spec, seed=seeds.method, num_samples=100)
        grasps = candidates.grasps
        colliding = np.asarray(candidates.in_collision, dtype=bool)
        check = collision_scene(spec, np.asarray(scene.points_camera, dtype=np.float64))
        result = back_off(
            grasps.as_matrices(),
            grasps.joints_in_order(JOINT_NAMES_15),
            colliding,
            check,
            BackoffRule(step, most),
        )
        moved = GraspBatch.from_matrices(
            result.palm_poses,
            grasps.joints,
            frame_id=grasps.frame_id,
            joint_names=grasps.joint_names,
        )
        distance = np.where(result.backoff_m > 0, result.backoff_m, np.nan)
        obj = scene.to_object(moved)
        labels: dict[str, str] = {}
        for i in np.flatnonzero(~colliding | np.isfinite(distance)):
            labels[str(int(i))] = scene.world.run(obj[[int(i)]])[0].label
    finally:
        scene.close()
    return {
        "object": object_id,
        "trial": trial,
        "colliding": colliding.tolist(),
        "backoff_m": [None if not np.isfinite(d) else round(float(d), 4) for d in distance],
        "labels": labels,
        "s": round(time.perf_counter() - start, 2),
    }


CAPS_M = (0.0, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04)


def summary(path: Path) -> str:
    """A Markdown table: per largest back-off, candidates per view, how often the backed-off
    ones lift, and the oracle (a lifting candidate in the view)."""
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    lines = [
        f"{len(rows)} views\n",
        "| largest back-off | candidates / view | backed off / view | backed off: lift "
        "| all candidates: lift | oracle |",
        "|---|---|---|---|---|---|",
    ]
    for cap in CAPS_M:
        kept = moved = lifted = moved_lifted = oracle = 0
        for row in rows:
            labels = []
            for i, hit in enumerate(row["colliding"]):
                d = row["backoff_m"][i]
                if hit and (d is None or d > cap + 1e-9):
                    continue
                label = row["labels"][str(i)]
                labels.append(label)
                moved += hit
                moved_lifted += hit and label == "success"
            kept += len(labels)
            lifted += labels.count("success")
            oracle += "success" in labels
        share = f"{100 * moved_lifted / moved:.1f} %" if moved else "–"
        lines.append(
            f"| {100 * cap:g} cm | {kept / len(rows):.1f} | {moved / len(rows):.1f} | {share} "
            f"| {100 * lifted / kept:.1f} % | {100 * oracle / len(rows):.1f} % |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--method", default="ffhflow-lvm@12")
    parser.add_argument("--model-store", default="model_store")
    parser.add_argument("--objects", default="train")
    parser.add_argument("--objects-root", default="data/objects")
    parser.add_argument("--offset", type=int, default=0, help="skip the first N objects")
    parser.add_argument("--limit", type=int, default=60)
    parser.add_argument("--trials", type=int, default=2)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--step", type=float, default=0.005)
    parser.add_argument("--max", type=float, default=0.04)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--summary", type=Path, default=None, help="print the table of a run")
    args = parser.parse_args()
    if args.summary is not None:
        print(summary(args.summary))
        return
    if args.out is None:
        parser.error("--out is required (or --summary)")
    objects = resolve_objects(args.objects, objects_root=args.objects_root)
    objects = objects[args.offset : args.offset + args.limit]
    jobs = [
        (o.id, o.split, o.urdf, args.seed, t, args.step, args.max)
        for o in objects
        for t in range(args.trials)
    ]
    done = set()
    if args.out.exists():
        for line in args.out.read_text().splitlines():
            r = json.loads(line)
            done.add((r["object"], r["trial"]))
    jobs = [j for j in jobs if (j[0], j[4]) not in done]
    start = time.perf_counter()
    with (
        multiprocessing.get_context("spawn").Pool(
            args.workers, _init, (args.method, args.model_store)
        ) as pool,
        args.out.open("a") as out,
    ):
        for n, record in enumerate(pool.imap_unordered(one, jobs), 1):
            out.write(json.dumps(record) + "\n")
            out.flush()
            print(f"{n}/{len(jobs)} {time.perf_counter() - start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
