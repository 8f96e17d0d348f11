"""``ffhflow render``: render partial point clouds of one object on a table.

Writes, per view ``k``, ``view_{k:03d}.npz`` (the clouds and transforms), ``view_{k:03d}.png``
(the depth image beside the centred cloud) and one ``views.json`` summarising every view.
The object rests on the table (lowest point at z = 0, object origin at world x = y = 0); the
cameras look at the centre of its bounds from :func:`~service.geometry.camera.
camera_poses_around`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from service.errors import DependencyMissing, GraspServiceError, InvalidInput
from service.geometry.camera import (
    DEFAULT_DISTANCE,
    DEFAULT_HEIGHT,
    DEFAULT_WIDTH,
    CameraIntrinsics,
    camera_poses_around,
)
from service.geometry.clouds import centre_cloud
from service.geometry.render import (
    DepthNoise,
    RenderedView,
    load_object_mesh,
    place_on_table,
    render_partial_view,
)

FRAMES = {
    "world": "z up; the table top is the plane z = 0; object origin at x = y = 0",
    "camera": "camera optical frame: x right, y down, z forward (training-cloud convention)",
    "object": "the mesh's own frame (the URDF link frame for a URDF)",
    "centroid": "origin at the cloud centroid, axes parallel to the camera optical frame",
}
"""Frame names used in the output files, spelled out."""

CONVENTIONS = (
    "T_a_b is a 4x4 homogeneous transform, row-major (matrix[row][column]), mapping points "
    "from frame b to frame a: p_a = T_a_b @ [p_b, 1]. Lengths in metres. points_centred = "
    "points_camera - T_camera_centroid[:3, 3]. Depth images hold camera z in metres, 0 = no "
    "return."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``render`` options on ``parser``."""
    parser.add_argument(
        "--object", required=True, type=Path, help="a mesh (.obj/.stl/.ply) or a URDF"
    )
    parser.add_argument("--views", type=int, default=4, help="number of views (default 4)")
    parser.add_argument("--out", required=True, type=Path, help="output directory (created)")
    parser.add_argument("--seed", type=int, default=0, help="seed of poses and noise")
    parser.add_argument("--width", type=int, default=DEFAULT_WIDTH, help="image width [px]")
    parser.add_argument("--height", type=int, default=DEFAULT_HEIGHT, help="image height [px]")
    parser.add_argument(
        "--fov", type=float, default=64.0, help="horizontal field of view [deg] (default 64)"
    )
    parser.add_argument("--yaw", type=float, default=0.0, help="object yaw on the table [deg]")
    parser.add_argument(
        "--distance",
        type=float,
        nargs=2,
        default=list(DEFAULT_DISTANCE),
        metavar=("MIN", "MAX"),
        help="camera distance range from the object [m]",
    )
    parser.add_argument(
        "--noise",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="Kinect-style depth noise (default on)",
    )
    parser.add_argument(
        "--png", action=argparse.BooleanOptionalAction, default=True, help="write view pictures"
    )


def run(args: argparse.Namespace) -> int:
    """Render the views; returns 0 on success, 2 on invalid input (message on stderr)."""
    try:
        written = render_views(
            object_path=args.object,
            n_views=args.views,
            out_dir=args.out,
            seed=args.seed,
            intrinsics=CameraIntrinsics.from_fov(args.width, args.height, math.radians(args.fov)),
            noise=DepthNoise() if args.noise else DepthNoise.none(),
            yaw=math.radians(args.yaw),
            distance=(args.distance[0], args.distance[1]),
            write_png=args.png,
        )
    except GraspServiceError as error:
        sys.stderr.write(f"ffhflow render: {error.message}\n")
        return 2
    sys.stdout.write(f"wrote {written} view(s) to {args.out}\n")
    return 0


def render_views(
    *,
    object_path: Path,
    n_views: int,
    out_dir: Path,
    seed: int = 0,
    intrinsics: CameraIntrinsics | None = None,
    noise: DepthNoise | None = None,
    yaw: float = 0.0,
    distance: tuple[float, float] = DEFAULT_DISTANCE,
    write_png: bool = True,
) -> int:
    """Render ``n_views`` views of an object and write them to ``out_dir``.

    Arguments:
        object_path: Mesh file or URDF.
        n_views: Number of views K >= 1.
        out_dir: Output directory, created if missing.
        seed: Seed of the camera poses; view k's noise uses ``seed + k``.
        intrinsics: The camera; default 640×480, 64° horizontal FOV.
        noise: Depth noise; default ``DepthNoise()``.
        yaw: Object yaw on the table [rad].
        distance: (min, max) camera distance from the object's bounds centre [m].
        write_png: Also write a picture per view (needs matplotlib).

    Returns:
        The number of views written.

    Raises:
        InvalidInput: Bad arguments, or a view that sees no object point.
        DependencyMissing: ``write_png`` without matplotlib.
    """
    camera = intrinsics if intrinsics is not None else CameraIntrinsics()
    noise_model = noise if noise is not None else DepthNoise()
    mesh = load_object_mesh(object_path)
    placed, T_world_object = place_on_table(mesh, yaw=yaw)
    target = placed.bounds.mean(axis=0)
    poses = camera_poses_around(target, n_views, distance=distance, seed=seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    summaries: list[dict[str, Any]] = []
    for index, T_world_camera in enumerate(poses):
        view = render_partial_view(
            mesh,
            T_world_camera,
            camera,
            T_world_object=T_world_object,
            noise=noise_model,
            seed=seed + index,
        )
        if len(view.points_camera) == 0:
            raise InvalidInput(f"views: view {index} sees no object point", field="views")
        summaries.append(_write_view(view, out_dir, index, write_png=write_png))
    summary = {
        "object": str(object_path),
        "frames": FRAMES,
        "conventions": CONVENTIONS,
        "units": "metres",
        "seed": seed,
        "intrinsics": camera.to_dict(),
        "noise": dataclasses.asdict(noise_model),
        "T_world_object": T_world_object.tolist(),
        "views": summaries,
    }
    (out_dir / "views.json").write_text(json.dumps(summary, indent=2) + "\n")
    return len(summaries)


def _write_view(
    view: RenderedView, out_dir: Path, index: int, *, write_png: bool
) -> dict[str, Any]:
    """Write one view's ``.npz`` (and ``.png``); return its ``views.json`` entry."""
    stem = f"view_{index:03d}"
    points_centred, T_camera_centroid = centre_cloud(view.points_camera)
    intrinsics = view.intrinsics.to_dict()
    np.savez_compressed(
        out_dir / f"{stem}.npz",
        points_camera=view.points_camera.astype(np.float32),
        normals_camera=view.normals_camera.astype(np.float32),
        points_centred=points_centred.astype(np.float32),
        T_world_camera=view.T_world_camera,
        T_world_object=view.T_world_object,
        T_camera_centroid=T_camera_centroid,
        intrinsics=np.array(
            [intrinsics[key] for key in ("width", "height", "fx", "fy", "cx", "cy")],
            dtype=np.float64,
        ),
        intrinsics_fields=np.array(["width", "height", "fx", "fy", "cx", "cy"]),
        depth=view.depth.astype(np.float32),
    )
    entry: dict[str, Any] = {
        "index": index,
        "npz": f"{stem}.npz",
        "num_points": len(view.points_camera),
        "num_table_points": len(view.table_points_camera),
        "T_world_camera": view.T_world_camera.tolist(),
        "T_world_object": view.T_world_object.tolist(),
        "T_camera_centroid": T_camera_centroid.tolist(),
        "centroid_camera": T_camera_centroid[:3, 3].tolist(),
    }
    if write_png:
        _write_picture(view, points_centred, out_dir / f"{stem}.png", title=stem)
        entry["png"] = f"{stem}.png"
    return entry


def _write_picture(
    view: RenderedView, points_centred: np.ndarray, path: Path, *, title: str
) -> None:
    """Depth image beside the centred cloud seen along the camera's z axis."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib import pyplot as plt
    except ImportError as error:
        raise DependencyMissing(
            "matplotlib is needed for view pictures: install ffhflow-service[dev] or pass --no-png"
        ) from error
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5))
    try:
        depth = np.where(view.depth > 0, view.depth, np.nan)
        image = left.imshow(depth, cmap="viridis")
        left.set_title(f"{title}: depth [m] (object + table)")
        left.set_xlabel("u [px]")
        left.set_ylabel("v [px]")
        figure.colorbar(image, ax=left, shrink=0.8)
        scatter = right.scatter(
            points_centred[:, 0], points_centred[:, 1], c=points_centred[:, 2], s=1, cmap="plasma"
        )
        # The centroid frame has the camera's axes: x right, y down, as in the depth image.
        right.invert_yaxis()
        right.set_aspect("equal")
        right.set_title(f"centred object cloud, {len(points_centred)} points")
        right.set_xlabel("x [m] (right)")
        right.set_ylabel("y [m] (down)")
        figure.colorbar(scatter, ax=right, shrink=0.8, label="z [m] (forward)")
        figure.tight_layout()
        figure.savefig(path, dpi=80)
    finally:
        plt.close(figure)
