"""Benchmark: collision check of 100 hand grasps against a 10,000-point cloud and a table.

Goal: <= 10 ms per batch on one core. Run single-threaded on one core::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 \\
        taskset -c 0 .venv/bin/python benchmarks/bench_collision.py

(the script also sets the thread variables itself when they are unset, and ``--cpu 0`` pins
it without taskset). The object is a YCB mesh standing on the table (z = 0), its cloud points
sampled on the whole surface. Grasps follow the heuristic of the original data: the palm's
approach axis along the inward surface normal at 4.5-11.5 cm from a surface point, about 1 cm
of positional noise, +-0.7 / 0.3 / 0.3 rad of roll / pitch / yaw noise, pre-shapes mixed
between open and half-closed. Prints a Markdown table with the machine it ran on.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from functools import partial  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import fcl  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
import trimesh  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from service import hand  # noqa: E402
from service.pipeline.collision import (  # noqa: E402
    CollisionScene,
    SupportPlane,
    check_collisions,
)

OBJECTS = Path(__file__).resolve().parents[1] / "tests" / "testdata" / "ycb"


def object_cloud(name: str, num_points: int, seed: int) -> tuple[trimesh.Trimesh, np.ndarray]:
    """The mesh standing on z = 0 and (num_points, 3) points sampled on its surface [m]."""
    mesh = trimesh.load(OBJECTS / name / "visual.obj", force="mesh")
    mesh.apply_translation(-np.array([*mesh.centroid[:2], mesh.bounds[0, 2]]))
    points, _ = trimesh.sample.sample_surface(mesh, num_points, seed=seed)
    return mesh, np.asarray(points)


def heuristic_grasps(
    mesh: trimesh.Trimesh,
    num_grasps: int,
    rng: np.random.Generator,
    standoff: tuple[float, float] = (0.045, 0.115),
) -> tuple[np.ndarray, np.ndarray]:
    """Palm poses (N, 4, 4) and pre-shapes (N, 15) around the object, as in the datasets."""
    points, faces = trimesh.sample.sample_surface(mesh, num_grasps, seed=int(rng.integers(1 << 31)))
    normals = mesh.face_normals[faces]
    approach = -normals  # palm +x along the inward normal
    base = np.stack([_frame_with_x(a, rng.uniform(0, 2 * np.pi)) for a in approach])
    noise = Rotation.from_euler(
        "xyz", rng.uniform(-1, 1, size=(num_grasps, 3)) * [0.7, 0.3, 0.3]
    ).as_matrix()
    palms = np.tile(np.eye(4), (num_grasps, 1, 1))
    palms[:, :3, :3] = base @ noise
    distance = rng.uniform(*standoff, size=(num_grasps, 1))
    palms[:, :3, 3] = points + normals * distance + rng.normal(scale=0.01, size=(num_grasps, 3))
    mix = rng.uniform(0.0, 1.0, size=(num_grasps, 1))
    joints = hand.OPEN_PRESHAPE + mix * (hand.HALF_CLOSED_PRESHAPE - hand.OPEN_PRESHAPE)
    return palms, joints


def _frame_with_x(x_axis: np.ndarray, roll: float) -> np.ndarray:
    """A rotation whose first column is ``x_axis``, rolled by ``roll`` about it."""
    helper = np.array([0.0, 0.0, 1.0]) if abs(x_axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y_axis = np.cross(helper, x_axis)
    y_axis /= np.linalg.norm(y_axis)
    frame = np.stack([x_axis, y_axis, np.cross(x_axis, y_axis)], axis=1)
    return frame @ Rotation.from_euler("x", roll).as_matrix()


def timings_ms(function: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median and 90th percentile [ms] of ``repeats`` calls after one warm-up call."""
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3), float(np.percentile(times, 90) * 1e3)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--object", default="YcbMustardBottle")
    parser.add_argument("--points", type=int, default=10_000)
    parser.add_argument("--grasps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--batches", type=int, default=3, help="different random grasp batches")
    parser.add_argument("--cloud-radius", type=float, default=0.003)
    parser.add_argument(
        "--standoff",
        type=float,
        nargs=2,
        default=(0.045, 0.115),
        help="palm distance range from the surface [m]; larger values give fewer collisions",
    )
    parser.add_argument("--cpu", type=int, default=None, help="pin to this core (Linux)")
    parser.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    rng = np.random.default_rng(args.seed)
    mesh, cloud = object_cloud(args.object, args.points, args.seed)
    table = SupportPlane(np.array([0.0, 0.0, 1.0]), 0.0)
    shapes = hand.collision_shapes()

    def fresh_scene() -> CollisionScene:
        return CollisionScene(cloud=cloud, cloud_radius=args.cloud_radius, plane=table)

    scene = fresh_scene()
    kdtree_ms = timings_ms(lambda: fresh_scene().kdtree(), 10)
    octree_ms = timings_ms(lambda: fresh_scene().octree(), 5)
    cases: dict[str, dict[str, Any]] = {
        "numpy, boolean only": {"cloud_backend": "numpy", "report_links": False},
        "numpy, with links": {"cloud_backend": "numpy", "report_links": True},
        "fcl octree, boolean only": {"cloud_backend": "fcl", "report_links": False},
        "fcl octree, with links": {"cloud_backend": "fcl", "report_links": True},
        "numpy, with links, FCL plane": {"cloud_backend": "numpy", "plane_backend": "fcl"},
        "numpy, with links + distance": {"cloud_backend": "numpy", "compute_distance": True},
    }
    rows: dict[str, list[tuple[float, float]]] = {name: [] for name in cases}
    fk_times, collision_rates = [], []
    for _ in range(args.batches):
        palms, joints = heuristic_grasps(mesh, args.grasps, rng, tuple(args.standoff))
        poses = hand.collision_shape_poses(palms, joints)
        fk_times.append(timings_ms(partial(hand.collision_shape_poses, palms, joints), 20)[0])
        collision_rates.append(float(check_collisions(shapes, poses, scene).in_collision.mean()))
        for name, options in cases.items():
            check = partial(check_collisions, shapes, poses, scene, **options)
            rows[name].append(timings_ms(check, args.repeats))

    print(
        f"machine: {platform.processor() or platform.machine()}, os.cpu_count() = "
        f"{os.cpu_count()}, affinity {sorted(os.sched_getaffinity(0))}, "
        f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"python-fcl {fcl.__version__}"
    )
    print(
        f"\nscene: {args.object}, {len(cloud)} points (radius {args.cloud_radius * 1e3:.1f} mm), "
        f"table plane; {args.grasps} grasps x {len(shapes)} hand shapes, {args.batches} batches, "
        f"standoff {args.standoff[0] * 100:.1f}-{args.standoff[1] * 100:.1f} cm; "
        f"in collision: {np.mean(collision_rates) * 100:.0f} % of grasps\n"
    )
    print("| check (100 grasps) | median ms | p90 ms |")
    print("|---|---|---|")
    for name, values in rows.items():
        median = float(np.median([m for m, _ in values]))
        p90 = float(np.max([p for _, p in values]))
        print(f"| {name} | {median:.2f} | {p90:.2f} |")
    print(f"| (hand FK: collision_shape_poses) | {np.median(fk_times):.2f} | |")
    print(f"| (scene: KD-tree build) | {kdtree_ms[0]:.2f} | {kdtree_ms[1]:.2f} |")
    print(f"| (scene: octree build) | {octree_ms[0]:.2f} | {octree_ms[1]:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
