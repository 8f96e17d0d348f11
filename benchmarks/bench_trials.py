"""Benchmark: simulated grasp trials per second on one core, heuristic grasps on YCB objects.

Run on one core: ``OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/bench_trials.py``. For
each object a partial view is simulated (the half of the mesh surface facing
``VIEW_DIRECTION``, points with their outward face normals, in the object frame), the
heuristic sampler draws grasps from it (:mod:`service.data.heuristic`) and every grasp is
executed by :func:`service.sim.trial.run_trials`. Prints a Markdown table for
``docs/benchmarks.md`` with the machine it ran on: trials per second over all grasps (a
``collision`` costs only the placement check) and over executed grasps, and the labels.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh

from service.data.heuristic import sample_heuristic_grasps
from service.geometry.grasps import GraspBatch
from service.hand.joints import OPEN_PRESHAPE
from service.sim.pybullet_world import pybullet
from service.sim.trial import TrialResult, TrialSettings, run_trials

YCB = Path(__file__).resolve().parents[1] / "tests" / "testdata" / "ycb"
OBJECTS = ("YcbChipsCan", "YcbFoamBrick", "YcbTennisBall", "YcbMustardBottle", "YcbCrackerBox")
VIEW_DIRECTION = np.array([0.0, -1.0, 0.3])


def partial_view(name: str, num_points: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) points [m] and (P, 3) outward normals on the mesh half facing the camera."""
    mesh = trimesh.load(YCB / name / "visual.obj", force="mesh")
    points, faces = trimesh.sample.sample_surface(mesh, 4 * num_points, seed=seed)
    normals = mesh.face_normals[faces]
    visible = normals @ VIEW_DIRECTION > 0
    return points[visible][:num_points], normals[visible][:num_points]


def run_object(name: str, num_grasps: int, seed: int) -> tuple[list[TrialResult], float]:
    """Results and wall time [s] for ``num_grasps`` heuristic grasps on one object."""
    points, normals = partial_view(name, 2048, seed)
    grasps = sample_heuristic_grasps(points, normals, num_grasps, seed=seed, frame_id=name)
    started = time.perf_counter()
    results = run_trials(YCB / name, grasps, TrialSettings())
    return results, time.perf_counter() - started


def palm_down_throughput(num_grasps: int, seed: int) -> tuple[Counter[str], float]:
    """Labels and executed trials/s for palm-down grasps jittered (+-1 cm) around a known
    good top grasp of YcbFoamBrick: nearly every one is executed, so this measures the cost
    of a full close-lift-hold trial, which the heuristic's mostly colliding grasps do not."""
    rng = np.random.default_rng(seed)
    palms = np.array([-0.090, 0.018, 0.058]) + rng.uniform(-0.01, 0.01, (num_grasps, 3))
    palms[:, 2] += 0.01  # bias upward: fewer placements in collision
    grasps = GraspBatch(
        np.tile(np.eye(3), (num_grasps, 1, 1)),
        palms,
        np.tile(OPEN_PRESHAPE, (num_grasps, 1)),
        "object",
    )
    results = run_trials(YCB / "YcbFoamBrick", grasps, TrialSettings())
    executed = [r for r in results if r.label != "collision"]
    spent = sum(r.wall_time_s for r in executed)
    return Counter(r.label for r in results), len(executed) / max(spent, 1e-9)


def machine() -> str:
    """One line naming the CPU, core count, Python and PyBullet."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    api = pybullet().getAPIVersion()
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"PyBullet API {api}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}"
    )


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grasps", type=int, default=200, help="grasps per object")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", nargs="*", default=list(OBJECTS))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    print(f"Machine: {machine()}\n")
    print(
        "| object | grasps | success | failure | collision | success rate (executed) "
        "| trials/s (all) | trials/s (executed) | wall ms / executed trial |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    totals: Counter[str] = Counter()
    reasons: Counter[str] = Counter()
    total_wall = 0.0
    executed_wall = 0.0
    for name in args.objects:
        results, wall = run_object(name, args.grasps, args.seed)
        labels = Counter(r.label for r in results)
        executed = [r for r in results if r.label != "collision"]
        spent = sum(r.wall_time_s for r in executed)
        rate = labels["success"] / len(executed) if executed else float("nan")
        print(
            f"| {name} | {len(results)} | {labels['success']} | {labels['failure']} "
            f"| {labels['collision']} | {rate:.1%} | {len(results) / wall:.1f} "
            f"| {len(executed) / spent if spent else float('nan'):.1f} "
            f"| {1000 * spent / max(len(executed), 1):.0f} |"
        )
        totals.update(labels)
        reasons.update(r.failure_reason for r in results if r.failure_reason is not None)
        total_wall += wall
        executed_wall += spent
    done = sum(totals.values())
    executed_count = totals["success"] + totals["failure"]
    print(
        f"| **all** | {done} | {totals['success']} | {totals['failure']} "
        f"| {totals['collision']} | {totals['success'] / max(executed_count, 1):.1%} "
        f"| {done / total_wall:.1f} | {executed_count / max(executed_wall, 1e-9):.1f} "
        f"| {1000 * executed_wall / max(executed_count, 1):.0f} |"
    )
    print(f"\nFailure reasons (all objects): {dict(reasons)}")
    labels, rate = palm_down_throughput(args.grasps, args.seed)
    print(
        f"\nPalm-down grasps on YcbFoamBrick ({args.grasps}, jittered): {dict(labels)}; "
        f"**{rate:.1f} executed trials/s** on one core"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
