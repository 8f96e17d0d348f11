"""Benchmark: BPS encoding of a 30,000-point partial view (goal: <= 5 ms on one core).

Run on one core: ``OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/bench_bps.py`` (``make
bench`` does). Clouds are the camera-facing half of points sampled on YCB meshes, centred on
their centroid, which is what the service encodes. Prints a Markdown table for
``docs/benchmarks.md``, with the machine it ran on.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import scipy
import trimesh

from service.geometry.bps import BpsEncoder, make_basis

YCB = Path(__file__).resolve().parents[1] / "tests" / "testdata" / "ycb"
OBJECTS = ("YcbMustardBottle", "YcbCrackerBox", "YcbTennisBall", "YcbBanana")
VIEW_DIRECTION = np.array([0.0, -1.0, 0.3])


def partial_cloud(name: str, num_points: int, seed: int = 0) -> np.ndarray:
    """(num_points, 3) centred points on the half of the mesh facing VIEW_DIRECTION."""
    mesh = trimesh.load(YCB / name / "visual.obj", force="mesh")
    points, faces = trimesh.sample.sample_surface(mesh, 4 * num_points, seed=seed)
    visible = mesh.face_normals[faces] @ VIEW_DIRECTION > 0
    cloud = points[visible][:num_points]
    return cloud - cloud.mean(axis=0)


def median_ms(function: Callable[[], object], repeats: int) -> float:
    function()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=30_000)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--voxel-sizes", type=float, nargs="*", default=[0.003, 0.005])
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    exact = BpsEncoder(make_basis())
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"numpy {np.__version__}, scipy {scipy.__version__}, "
        f"affinity {sorted(os.sched_getaffinity(0))}"
    )
    header = "| object | points | exact ms |"
    header += "".join(
        f" voxel {v * 1e3:g} mm: ms / max err mm / points |" for v in args.voxel_sizes
    )
    print(header)
    print("|" + "---|" * (3 + len(args.voxel_sizes)))
    for name in OBJECTS:
        cloud = partial_cloud(name, args.points)
        reference = exact.encode(cloud)
        exact_ms = median_ms(lambda c=cloud: exact.encode(c), args.repeats)
        row = f"| {name} | {len(cloud)} | {exact_ms:.1f} |"
        for voxel in args.voxel_sizes:
            budgeted = BpsEncoder(exact.basis, voxel_size=voxel)
            error = np.abs(budgeted.encode(cloud) - reference).max() * 1e3
            kept = len(budgeted.reduce(cloud))
            ms = median_ms(lambda b=budgeted, c=cloud: b.encode(c), args.repeats)
            row += f" {ms:.1f} / {error:.2f} / {kept} |"
        print(row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
