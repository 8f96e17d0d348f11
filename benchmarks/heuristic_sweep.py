"""Experiment: outcome of heuristic grasps per sampler setting and object family.

Run: ``python benchmarks/heuristic_sweep.py --objects /tmp/objs`` after
``ffhflow objects generate --out /tmp/objs``. For each object (``--per-family`` of every train
family, plus the YCB test objects) a partial view is simulated as in
``benchmarks/bench_trials.py`` (the mesh surface facing ``VIEW_DIRECTION``, outward face
normals, in the object frame), every setting of :data:`SETTINGS` samples ``--grasps`` grasps
from it with :func:`service.data.heuristic.sample_heuristic_grasps` and each is executed by
:class:`service.sim.trial.TrialWorld` (object resting on the table). Rates count every
sampled grasp, collisions included. For the settings without rejection the cheap collision
checker (cloud + table plane) is compared with the simulator's placement check. Prints
Markdown tables for ``docs/data.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import trimesh

from service.data.heuristic import HeuristicSettings, sample_heuristic_grasps
from service.pipeline.collision import CollisionScene, SupportPlane, check_hand_collisions
from service.sim.trial import TrialSettings, TrialWorld

YCB = Path(__file__).resolve().parents[1] / "tests" / "testdata" / "ycb"
VIEW_DIRECTION = np.array([0.0, -1.0, 0.3])

SETTINGS: dict[str, HeuristicSettings] = {
    "original: +x into surface, palm 4.5-11.5 cm": HeuristicSettings(
        approach="fingers", min_distance_m=0.045, max_distance_m=0.115
    ),
    "palm faces surface, palm 4.5-11.5 cm": HeuristicSettings(
        grasp_offset_m=(0.0, 0.0),
        centre_on_cloud=False,
        min_distance_m=0.045,
        max_distance_m=0.115,
    ),
    "palm faces surface, grasp point 1.5-3.5 cm": HeuristicSettings(
        centre_on_cloud=False, min_distance_m=0.015, max_distance_m=0.035
    ),
    "+ centred on cloud": HeuristicSettings(min_distance_m=0.015, max_distance_m=0.035),
}
REJECTING: dict[str, dict[str, float]] = {
    "+ collision rejection": {"min_distance_m": 0.015, "max_distance_m": 0.035},
    "default: + grasp point 0.5-2.5 cm": {},
}
"""Settings with ``reject_collisions`` and the table plane (built per object): keyword
arguments of :class:`HeuristicSettings` on top of its defaults."""


def partial_view(folder: Path, num_points: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) points [m] and (P, 3) outward normals on the mesh half facing the camera."""
    mesh = trimesh.load(folder / "visual.obj", force="mesh")
    points, faces = trimesh.sample.sample_surface(mesh, 4 * num_points, seed=seed)
    normals = mesh.face_normals[faces]
    visible = normals @ VIEW_DIRECTION > 0
    return points[visible][:num_points], normals[visible][:num_points]


def objects(root: Path | None, per_family: int) -> list[tuple[str, Path]]:
    """(family, folder) for ``per_family`` train objects of every family, then YCB."""
    chosen: list[tuple[str, Path]] = []
    if root is not None:
        counts: Counter[str] = Counter()
        for entry in json.loads((root / "manifest.json").read_text())["objects"]:
            if entry["split"] == "train" and counts[entry["family"]] < per_family:
                counts[entry["family"]] += 1
                chosen.append((entry["family"], root / Path(entry["paths"]["urdf"]).parent))
    chosen += [("YCB", p) for p in sorted(YCB.iterdir()) if (p / "model.urdf").exists()]
    return chosen


Row = tuple[str, str, str, bool | None]
"""(setting, family, simulator label, checker says collision or None when not checked)."""


def run_object(family: str, folder: Path, grasps: int, seed: int) -> list[Row]:
    """Every setting's grasps on one object."""
    points, normals = partial_view(folder, 1024, seed)
    rows: list[Row] = []
    with TrialWorld(folder, TrialSettings(), object_pose=np.eye(4)) as world:
        pose = world.object_pose
        up = pose[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # table normal in the object frame
        offset = float(-(up @ (pose[:3, :3].T @ pose[:3, 3])))
        scene = CollisionScene(cloud=points, plane=SupportPlane(up, offset))
        runs = dict(SETTINGS)
        for name, overrides in REJECTING.items():
            runs[name] = HeuristicSettings(
                **overrides, reject_collisions=True, support_plane=(*up.tolist(), offset)
            )
        for name, settings in runs.items():
            batch = sample_heuristic_grasps(points, normals, grasps, seed=seed, settings=settings)
            labels = [r.label for r in world.run(batch)]
            if settings.reject_collisions:
                rows += [(name, family, label, None) for label in labels]
                continue
            verdict = check_hand_collisions(batch.as_matrices(), batch.joints, scene)
            flags = verdict.in_collision.tolist()
            rows += [(name, family, lab, bool(f)) for lab, f in zip(labels, flags, strict=True)]
    return rows


def rates(labels: Counter[str]) -> str:
    total = sum(labels.values())
    cells = [f"{labels[k] / max(total, 1):.1%}" for k in ("success", "failure", "collision")]
    return " | ".join([str(total), *cells])


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=Path, default=None, help="object-set folder")
    parser.add_argument("--per-family", type=int, default=2)
    parser.add_argument("--grasps", type=int, default=40, help="grasps per object and setting")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    chosen = objects(args.objects, args.per_family)
    started = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        jobs = [pool.submit(run_object, f, p, args.grasps, args.seed) for f, p in chosen]
        rows = [row for job in jobs for row in job.result()]
    names = [*SETTINGS, *REJECTING]
    families = list(dict.fromkeys(family for _, family, _, _ in rows))
    print(
        f"{len(chosen)} objects, {args.grasps} grasps per object and setting, seed {args.seed}, "
        f"{time.perf_counter() - started:.0f} s\n"
    )
    print("| setting | objects | grasps | success | failure | collision |")
    print("|---|---|---|---|---|---|")
    for name in names:
        for group, keep in (
            ("train families", lambda f: f != "YCB"),
            ("YCB", lambda f: f == "YCB"),
        ):
            labels = Counter(lab for n, f, lab, _ in rows if n == name and keep(f))
            if labels:
                print(f"| {name} | {group} | {rates(labels)} |")
    print("\nPer family (success / collision), all settings in the order above:\n")
    print("| family | " + " | ".join(f"({i + 1})" for i in range(len(names))) + " |")
    print("|---|" + "---|" * len(names))
    for family in families:
        cells = []
        for name in names:
            labels = Counter(lab for n, f, lab, _ in rows if n == name and f == family)
            total = max(sum(labels.values()), 1)
            cells.append(f"{labels['success'] / total:.0%} / {labels['collision'] / total:.0%}")
        print(f"| {family} | " + " | ".join(cells) + " |")
    print("\n" + "; ".join(f"({i + 1}) {n}" for i, n in enumerate(names)))
    agree: Counter[tuple[bool, str]] = Counter(
        (flag, lab) for _, _, lab, flag in rows if flag is not None
    )
    print("\nCheap collision checker vs the simulator (settings without rejection):\n")
    print("| checker | sim collision | sim failure | sim success |")
    print("|---|---|---|---|")
    for flag in (True, False):
        counts = [agree[(flag, lab)] for lab in ("collision", "failure", "success")]
        print(f"| {'collision' if flag else 'free'} | " + " | ".join(map(str, counts)) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
