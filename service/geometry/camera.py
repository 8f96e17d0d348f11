"""Pinhole depth-camera model and camera poses for rendering partial views.

Frames (see ``docs/frames.md``):

- **world**: z up; the table top is the plane z = 0.
- **camera optical frame**: x right, y down, z forward (out of the lens). This is the
  orientation of the FFHFlow training clouds (``ffhflow-method.md`` §12), so every cloud this
  package produces is expressed in it.

A camera pose is ``T_world_camera`` (4, 4): it maps homogeneous points from the camera optical
frame to the world, ``p_world = T_world_camera @ p_camera``; its columns 0..2 are the camera's
x (right), y (down) and z (viewing direction) axes in the world, column 3 its position [m].

Pixels follow the OpenCV / ROS ``CameraInfo`` convention: pixel ``(u, v)`` (column, row) has
its centre at integer coordinates, and a camera point ``(x, y, z)`` projects to
``u = fx x / z + cx``, ``v = fy y / z + cy``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from service.errors import InvalidInput
from service.geometry.rotations import rpy_to_matrix
from service.typed import Float64Array
from service.validation import as_finite_array

DEFAULT_WIDTH = 640
"""Default image width [px]: the VGA depth stream of Kinect-class and RealSense cameras."""

DEFAULT_HEIGHT = 480
"""Default image height [px]."""

DEFAULT_HORIZONTAL_FOV = math.radians(64.0)
"""Default horizontal field of view [rad]: the 64° of the simulated camera of §12."""

# Focal length [px] giving DEFAULT_HORIZONTAL_FOV across DEFAULT_WIDTH pixels (≈ 512.1 px);
# square pixels, so the vertical FOV is 2·atan(240 / 512.1) ≈ 50.2°.
_DEFAULT_FOCAL = (DEFAULT_WIDTH / 2.0) / math.tan(DEFAULT_HORIZONTAL_FOV / 2.0)

DEFAULT_ELEVATION: tuple[float, float] = (math.radians(15.0), math.radians(60.0))
"""Default (min, max) camera elevation above the horizontal [rad] for views around an object."""

DEFAULT_DISTANCE: tuple[float, float] = (0.5, 0.9)
"""Default (min, max) camera distance from the object [m]."""

WORLD_UP: tuple[float, float, float] = (0.0, 0.0, 1.0)
"""The world's up axis (z up, table at z = 0)."""

# §12's camera: ROS pose [x, y, z, roll, pitch, yaw] of a body frame (x forward, y left, z up).
_REFERENCE_XYZ = (0.5, -0.75, 0.35)
_REFERENCE_RPY = (0.0, 0.3, 1.57)
# Columns: the optical x (right), y (down), z (forward) axes in that body frame.
_R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a depth camera without lens distortion.

    The defaults are a 640×480 depth camera with a 64° horizontal field of view (the FOV of
    §12's simulated camera at the resolution of a Kinect / RealSense depth stream): fx = fy ≈
    512.1 px, principal point at the image centre (319.5, 239.5).

    Attributes:
        width: Image width W [px].
        height: Image height H [px].
        fx: Horizontal focal length [px].
        fy: Vertical focal length [px].
        cx: Principal point column [px] (pixel centres at integers).
        cy: Principal point row [px].

    Raises:
        InvalidInput: A non-positive size or focal length, or a non-finite value; the error
            names the field.
    """

    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    fx: float = _DEFAULT_FOCAL
    fy: float = _DEFAULT_FOCAL
    cx: float = (DEFAULT_WIDTH - 1) / 2.0
    cy: float = (DEFAULT_HEIGHT - 1) / 2.0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise InvalidInput(f"{name}: must be a positive integer, got {value!r}", field=name)
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not isinstance(value, int | float | np.floating) or not math.isfinite(value):
                raise InvalidInput(f"{name}: must be a finite number, got {value!r}", field=name)
        for name in ("fx", "fy"):
            if getattr(self, name) <= 0:
                raise InvalidInput(f"{name}: must be positive", field=name)

    @classmethod
    def from_fov(
        cls,
        width: int = DEFAULT_WIDTH,
        height: int = DEFAULT_HEIGHT,
        horizontal_fov: float = DEFAULT_HORIZONTAL_FOV,
    ) -> CameraIntrinsics:
        """Intrinsics with square pixels and a centred principal point.

        Arguments:
            width: Image width [px].
            height: Image height [px].
            horizontal_fov: Full horizontal field of view [rad], in (0, π).

        Raises:
            InvalidInput: ``horizontal_fov`` outside (0, π), or a bad size.
        """
        if not (isinstance(horizontal_fov, int | float) and 0.0 < horizontal_fov < math.pi):
            raise InvalidInput(
                f"horizontal_fov: must be in (0, pi) rad, got {horizontal_fov!r}",
                field="horizontal_fov",
            )
        focal = (width / 2.0) / math.tan(horizontal_fov / 2.0)
        return cls(
            width=width,
            height=height,
            fx=focal,
            fy=focal,
            cx=(width - 1) / 2.0,
            cy=(height - 1) / 2.0,
        )

    @property
    def horizontal_fov(self) -> float:
        """Full horizontal field of view [rad] (for a centred principal point)."""
        return 2.0 * math.atan((self.width / 2.0) / self.fx)

    @property
    def vertical_fov(self) -> float:
        """Full vertical field of view [rad] (for a centred principal point)."""
        return 2.0 * math.atan((self.height / 2.0) / self.fy)

    @property
    def matrix(self) -> Float64Array:
        """The (3, 3) camera matrix K [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict[str, float | int]:
        """The intrinsics as plain numbers (for JSON and ``.npz`` files)."""
        return {
            "width": int(self.width),
            "height": int(self.height),
            "fx": float(self.fx),
            "fy": float(self.fy),
            "cx": float(self.cx),
            "cy": float(self.cy),
        }


def pixel_rays(intrinsics: CameraIntrinsics) -> Float64Array:
    """Unit viewing rays through every pixel centre, in the camera optical frame.

    Arguments:
        intrinsics: The camera.

    Returns:
        (H·W, 3) float, unit norm, row-major over the image (index ``v·W + u``), so
        ``rays.reshape(H, W, 3)[v, u]`` is the ray of pixel (u, v). All have z > 0. A hit at
        range t [m] along ray d has depth (camera z) ``t·d_z``.
    """
    u = np.arange(intrinsics.width, dtype=np.float64)
    v = np.arange(intrinsics.height, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)  # (H, W) each, row-major
    directions = np.stack(
        [
            (uu.ravel() - intrinsics.cx) / intrinsics.fx,
            (vv.ravel() - intrinsics.cy) / intrinsics.fy,
            np.ones(uu.size),
        ],
        axis=1,
    )
    result: Float64Array = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    return result


def project_points(points_camera: ArrayLike, intrinsics: CameraIntrinsics) -> Float64Array:
    """Pixel coordinates (u, v) of camera-frame points (the inverse of :func:`pixel_rays`).

    Arguments:
        points_camera: (N, 3) float [m] in the camera optical frame, z > 0.
        intrinsics: The camera.

    Returns:
        (N, 2) float [px]: column u, row v (pixel centres at integers).

    Raises:
        InvalidInput: Wrong shape, non-finite values or a point with z <= 0.
    """
    points = as_finite_array(points_camera, name="points_camera", shape=(None, 3))
    if np.any(points[:, 2] <= 0):
        raise InvalidInput("points_camera: every point needs z > 0", field="points_camera")
    u = intrinsics.fx * points[:, 0] / points[:, 2] + intrinsics.cx
    v = intrinsics.fy * points[:, 1] / points[:, 2] + intrinsics.cy
    return np.stack([u, v], axis=1)


def look_at(
    eye: ArrayLike, target: ArrayLike, up: Sequence[float] | ArrayLike = WORLD_UP
) -> Float64Array:
    """Pose of a camera at ``eye`` looking at ``target``, in the optical convention.

    The camera's z axis points from ``eye`` to ``target``, x is ``z × up`` (right in the
    image) and y is ``z × x`` (down in the image), so ``up`` appears upwards in the image.

    Arguments:
        eye: (3,) camera position in the world [m].
        target: (3,) point the optical axis passes through [m].
        up: (3,) world direction shown upwards in the image; default world +z.

    Returns:
        (4, 4) float ``T_world_camera``.

    Raises:
        InvalidInput: Non-finite or wrongly shaped input, ``eye == target``, or a viewing
            direction parallel to ``up``.
    """
    eye_ = as_finite_array(eye, name="eye", shape=(3,))
    target_ = as_finite_array(target, name="target", shape=(3,))
    up_ = as_finite_array(up, name="up", shape=(3,))
    forward = target_ - eye_
    distance = float(np.linalg.norm(forward))
    if distance < 1e-9:
        raise InvalidInput("target: must differ from eye", field="target")
    z_axis = forward / distance
    right = np.cross(z_axis, up_)
    right_norm = float(np.linalg.norm(right))
    if right_norm < 1e-9 * max(float(np.linalg.norm(up_)), 1e-300):
        raise InvalidInput("up: parallel to the viewing direction (or zero)", field="up")
    x_axis = right / right_norm
    y_axis = np.cross(z_axis, x_axis)
    pose = np.eye(4)
    pose[:3, 0] = x_axis
    pose[:3, 1] = y_axis
    pose[:3, 2] = z_axis
    pose[:3, 3] = eye_
    return pose


def spherical_camera_pose(
    target: ArrayLike, *, azimuth: float, elevation: float, distance: float
) -> Float64Array:
    """Pose of a camera on a sphere around ``target``, looking at it with world z up.

    Arguments:
        target: (3,) point looked at [m].
        azimuth: Angle [rad] of the camera position about world +z, from world +x.
        elevation: Angle [rad] of the camera above the horizontal plane through ``target``;
            in (−π/2, π/2) (straight down is degenerate for a z-up image).
        distance: Distance from ``target`` to the camera [m], > 0.

    Returns:
        (4, 4) float ``T_world_camera``.

    Raises:
        InvalidInput: Out-of-range elevation or distance, or a bad target.
    """
    target_ = as_finite_array(target, name="target", shape=(3,))
    if not (math.isfinite(elevation) and abs(elevation) < math.pi / 2):
        raise InvalidInput("elevation: must be in (-pi/2, pi/2) rad", field="elevation")
    if not (math.isfinite(distance) and distance > 0):
        raise InvalidInput("distance: must be positive", field="distance")
    if not math.isfinite(azimuth):
        raise InvalidInput("azimuth: must be finite", field="azimuth")
    offset = distance * np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        ]
    )
    return look_at(target_ + offset, target_)


def _check_range(value: tuple[float, float], name: str, low: float, high: float) -> None:
    """Raise InvalidInput unless ``low <= value[0] <= value[1] <= high`` (finite)."""
    try:
        first, second = (float(value[0]), float(value[1]))
    except (TypeError, ValueError, IndexError) as error:
        raise InvalidInput(f"{name}: expected a (min, max) pair", field=name) from error
    if len(value) != 2 or not (low <= first <= second <= high):
        raise InvalidInput(
            f"{name}: expected min <= max within [{low}, {high}], got {value!r}", field=name
        )


def camera_poses_around(
    target: ArrayLike,
    n_views: int,
    *,
    distance: tuple[float, float] = DEFAULT_DISTANCE,
    elevation: tuple[float, float] = DEFAULT_ELEVATION,
    seed: int = 0,
) -> Float64Array:
    """Deterministic camera poses around an object on the table, all looking at ``target``.

    Azimuths are evenly spaced around the object with a random phase (so K views cover all
    sides); elevation and distance are drawn uniformly from their ranges. The defaults bracket
    §12's camera (≈ 0.83 m away, 17° pitch, ≈ 25° above the object) and add steeper views from
    above the table; 0.5 m keeps a Kinect/RealSense-class sensor well beyond its minimum range.

    Arguments:
        target: (3,) world point looked at [m], e.g. the centre of the object's bounds.
        n_views: Number of poses K >= 1.
        distance: (min, max) camera distance from ``target`` [m], min > 0.
        elevation: (min, max) angle above the horizontal [rad], within (−π/2, π/2).
        seed: Seed of the random generator; equal seeds give equal poses.

    Returns:
        (K, 4, 4) float: ``T_world_camera`` for each view.

    Raises:
        InvalidInput: ``n_views`` < 1, or a range that is empty or out of bounds.
    """
    target_ = as_finite_array(target, name="target", shape=(3,))
    if isinstance(n_views, bool) or not isinstance(n_views, int | np.integer) or n_views < 1:
        raise InvalidInput(f"n_views: must be a positive integer, got {n_views!r}", field="n_views")
    _check_range(distance, "distance", 1e-6, math.inf)
    limit = math.pi / 2 - 1e-6
    _check_range(elevation, "elevation", -limit, limit)
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0.0, 2.0 * math.pi)
    azimuths = phase + 2.0 * math.pi * np.arange(n_views) / n_views
    elevations = rng.uniform(elevation[0], elevation[1], size=n_views)
    distances = rng.uniform(distance[0], distance[1], size=n_views)
    return np.stack(
        [
            spherical_camera_pose(target_, azimuth=float(a), elevation=float(e), distance=float(d))
            for a, e, d in zip(azimuths, elevations, distances, strict=True)
        ]
    )


def reference_camera_pose() -> Float64Array:
    """§12's data-generation camera as an optical-frame pose ``T_world_camera``.

    The original's pose [x, y, z, roll, pitch, yaw] = [0.5, −0.75, 0.35, 0, 0.3, 1.57] is that
    of a ROS body frame (x forward, y left, z up): the camera looks along world +y, pitched
    0.3 rad (≈ 17°) down, at objects placed around x ∈ [0.25, 0.65] m, y ∈ [−0.2, 0.2] m.

    Returns:
        (4, 4) float ``T_world_camera`` in the optical convention (x right, y down, z forward).
    """
    pose = np.eye(4)
    pose[:3, :3] = rpy_to_matrix(*_REFERENCE_RPY) @ _R_BODY_OPTICAL
    pose[:3, 3] = _REFERENCE_XYZ
    return pose
