"""Point-cloud processing over (N, 3) arrays: transforms, table removal, crops, voxels, normals.

Frames (see ``docs/frames.md`` and :mod:`service.geometry.camera`):

- **camera optical frame**: x right, y down, z forward.
- **object-centroid frame** (``"centroid"``): origin at the cloud's centroid, axes parallel to
  the camera optical frame. The networks read clouds in this frame (§2, §3, §14 row 8).
  ``T_camera_centroid`` is a pure translation by the centroid.

Transforms are (4, 4) homogeneous matrices named ``T_a_b``: they map points from frame b to
frame a, ``p_a = T_a_b @ p_b``. Lengths are metres. Every public function validates its inputs
and raises :class:`~service.errors.InvalidPointCloud` / :class:`~service.errors.InvalidInput`
naming the argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from service.errors import InvalidInput, InvalidPointCloud
from service.geometry.rotations import check_transform
from service.typed import BoolArray, Float32Array, Float64Array
from service.validation import as_finite_array, as_points

CENTROID_FRAME = "centroid"
"""``frame_id`` of clouds in the object-centroid frame."""

CAMERA_FRAME = "camera"
"""``frame_id`` of clouds in the camera optical frame."""

WORLD_FRAME = "world"
"""``frame_id`` of clouds in the world frame (z up, table at z = 0)."""

# Pairwise point-to-plane distances are scored in blocks of about this many entries, so RANSAC
# on a full 640×480 view (≈ 300k points) stays at tens of MB.
_RANSAC_BLOCK_ENTRIES = 4_000_000

# Least-squares refits of the RANSAC winner on its inliers.
_REFIT_ROUNDS = 3

# Default tolerance [rad] on the table normal when remove_plane is given an expected axis.
_DEFAULT_MAX_ANGLE = math.radians(15.0)


def transform_points(T: ArrayLike, points: ArrayLike) -> Float64Array:
    """Apply a homogeneous transform to points.

    Arguments:
        T: (4, 4) rigid transform ``T_a_b``.
        points: (N, 3) float [m] in frame b; N may be 0.

    Returns:
        (N, 3) float [m] in frame a.

    Raises:
        InvalidInput: ``T`` is not a rigid (4, 4) transform.
        InvalidPointCloud: ``points`` is not a finite (N, 3) array.
    """
    matrix = check_transform(T, name="T")
    points_ = as_points(points, name="points", min_points=0)
    result: Float64Array = points_ @ matrix[:3, :3].T + matrix[:3, 3]
    return result


def transform_directions(T: ArrayLike, directions: ArrayLike) -> Float64Array:
    """Rotate direction vectors (e.g. normals) by a transform's rotation; no translation.

    Arguments:
        T: (4, 4) rigid transform ``T_a_b``.
        directions: (N, 3) float in frame b.

    Returns:
        (N, 3) float in frame a.
    """
    matrix = check_transform(T, name="T")
    directions_ = as_points(directions, name="directions", min_points=0)
    result: Float64Array = directions_ @ matrix[:3, :3].T
    return result


def centre_cloud(points_camera: ArrayLike) -> tuple[Float64Array, Float64Array]:
    """Move a camera-frame cloud into the object-centroid frame (translation only).

    The rotation stays that of the camera optical frame: the models were trained on clouds in
    camera orientation (§12, §14 row 8), so rotating them would move them off-distribution.

    Arguments:
        points_camera: (N, 3) float [m] in the camera optical frame, N >= 1.

    Returns:
        points_centred: (N, 3) float [m], ``points_camera − centroid`` (mean zero).
        T_camera_centroid: (4, 4) float, identity rotation and translation = centroid [m];
            ``points_camera = transform_points(T_camera_centroid, points_centred)``.

    Raises:
        InvalidPointCloud: Empty, non-finite or not (N, 3).
    """
    points = as_points(points_camera, name="points_camera")
    centroid = points.mean(axis=0)
    transform = np.eye(4)
    transform[:3, 3] = centroid
    return points - centroid, transform


def in_box(points: ArrayLike, lower: ArrayLike, upper: ArrayLike) -> BoolArray:
    """Mask of points inside an axis-aligned box (bounds included).

    Arguments:
        points: (N, 3) float [m].
        lower: (3,) float, box minimum [m]; ``-inf`` leaves an axis open.
        upper: (3,) float, box maximum [m]; ``inf`` leaves an axis open.

    Returns:
        (N,) bool.

    Raises:
        InvalidPointCloud: Bad ``points``.
        InvalidInput: Bad bounds or ``lower > upper`` on an axis.
    """
    points_ = as_points(points, name="points", min_points=0)
    lower_ = _as_bound(lower, name="lower")
    upper_ = _as_bound(upper, name="upper")
    if np.any(lower_ > upper_):
        raise InvalidInput("lower: exceeds upper on some axis", field="lower")
    mask: BoolArray = np.all((points_ >= lower_) & (points_ <= upper_), axis=1)
    return mask


def crop_box(points: ArrayLike, lower: ArrayLike, upper: ArrayLike) -> Float64Array:
    """The points inside an axis-aligned box; see :func:`in_box` for the mask and arguments.

    Returns:
        (M, 3) float [m], M <= N, in input order.
    """
    points_ = as_points(points, name="points", min_points=0)
    result: Float64Array = points_[in_box(points_, lower, upper)]
    return result


def _is_count(value: object) -> bool:
    """True for a Python or numpy integer (bool excluded)."""
    return not isinstance(value, bool) and isinstance(value, int | np.integer)


def _as_bound(value: ArrayLike, *, name: str) -> Float64Array:
    """A (3,) bound that may hold ±inf but no NaN."""
    try:
        bound = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InvalidInput(f"{name}: not a numeric array", field=name) from error
    if bound.shape != (3,) or np.any(np.isnan(bound)):
        raise InvalidInput(f"{name}: expected shape (3,) without NaN", field=name)
    return bound


def voxel_downsample(points: ArrayLike, voxel_size: float) -> Float64Array:
    """Replace the points of each occupied voxel by their centroid.

    Voxels are the cubes ``floor(p / voxel_size)`` of a grid anchored at the origin, so a
    centroid always lies inside its voxel.

    Arguments:
        points: (N, 3) float [m], N >= 1.
        voxel_size: Edge length [m], > 0.

    Returns:
        (M, 3) float [m], one point per occupied voxel (M <= N), sorted by voxel index.

    Raises:
        InvalidPointCloud: Bad ``points``.
        InvalidInput: ``voxel_size`` not positive and finite.
    """
    points_ = as_points(points, name="points")
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise InvalidInput("voxel_size: must be positive and finite", field="voxel_size")
    keys = np.floor(points_ / voxel_size).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, points_)
    result: Float64Array = sums / counts[:, None]
    return result


def estimate_normals(
    points: ArrayLike, k: int = 30, toward: ArrayLike = (0.0, 0.0, 0.0)
) -> Float64Array:
    """Unit surface normals by PCA over each point's k nearest neighbours.

    The normal is the eigenvector of the smallest eigenvalue of the neighbourhood covariance,
    flipped to face ``toward`` (the viewpoint: the origin for a camera-frame cloud), as the
    original orients its normals to the camera (§12).

    Arguments:
        points: (N, 3) float [m], N >= 3.
        k: Neighbours per point including itself, >= 3 (clipped to N).
        toward: (3,) viewpoint [m] in the cloud's frame.

    Returns:
        (N, 3) float, unit norm, ``dot(n, toward − p) >= 0``.

    Raises:
        InvalidPointCloud: Bad ``points`` or fewer than 3.
        InvalidInput: ``k`` < 3 or a bad ``toward``.
    """
    points_ = as_points(points, name="points", min_points=3)
    if not _is_count(k) or k < 3:
        raise InvalidInput(f"k: must be an integer >= 3, got {k!r}", field="k")
    viewpoint = as_finite_array(toward, name="toward", shape=(3,))
    neighbours = min(int(k), len(points_))
    _, index = cKDTree(points_).query(points_, k=neighbours)
    patches = points_[index]  # (N, k, 3)
    centred = patches - patches.mean(axis=1, keepdims=True)
    covariance = np.einsum("nki,nkj->nij", centred, centred)
    _, vectors = np.linalg.eigh(covariance)  # ascending eigenvalues
    normals = vectors[:, :, 0]
    facing = np.einsum("ni,ni->n", normals, viewpoint - points_)
    normals = np.where((facing < 0)[:, None], -normals, normals)
    result: Float64Array = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    return result


class PlaneSegmentation(NamedTuple):
    """Result of :func:`remove_plane`.

    Attributes:
        kept: (M, 3) float [m], the points off the plane, in input order.
        plane: (4,) float ``(a, b, c, d)`` with unit normal (a, b, c): points on the plane
            satisfy ``a x + b y + c z + d = 0``; the distance of p is ``n·p + d`` [m].
        inliers: (N,) bool, True for the plane's points (``kept = points[~inliers]``).
    """

    kept: Float64Array
    plane: Float64Array
    inliers: BoolArray


def remove_plane(
    points: ArrayLike,
    *,
    distance: float = 0.01,
    iterations: int = 100,
    seed: int = 0,
    axis: ArrayLike | None = None,
    max_angle: float = _DEFAULT_MAX_ANGLE,
) -> PlaneSegmentation:
    """Find the dominant plane by RANSAC and remove its points (table segmentation).

    Like the original's segmentation (§12: distance 0.01 m, 3 points per hypothesis) but with
    more hypotheses by default, least-squares refits on the winning inliers, and an optional
    constraint on the plane's orientation so that a large object face cannot win over the
    table.

    Arguments:
        points: (N, 3) float [m], N >= 3.
        distance: Inlier threshold [m], > 0.
        iterations: Number of 3-point hypotheses, >= 1.
        seed: Seed of the random generator (equal seeds give equal results).
        axis: Optional (3,) expected plane normal in the cloud's frame (e.g. world up expressed
            in the camera frame); hypotheses further than ``max_angle`` from ±axis are skipped.
        max_angle: Largest accepted angle [rad] between the plane normal and ``axis``.

    Returns:
        :class:`PlaneSegmentation` (kept points, plane, inlier mask).

    Raises:
        InvalidPointCloud: Bad ``points`` or fewer than 3.
        InvalidInput: Bad ``distance``, ``iterations`` or ``axis``, or no hypothesis met the
            ``axis`` constraint.
    """
    points_ = as_points(points, name="points", min_points=3)
    if not (np.isfinite(distance) and distance > 0):
        raise InvalidInput("distance: must be positive and finite", field="distance")
    if not _is_count(iterations) or iterations < 1:
        raise InvalidInput("iterations: must be a positive integer", field="iterations")
    rng = np.random.default_rng(seed)
    normals, offsets = _plane_hypotheses(points_, iterations, rng)
    if axis is not None:
        direction = as_finite_array(axis, name="axis", shape=(3,))
        norm = float(np.linalg.norm(direction))
        if norm == 0:
            raise InvalidInput("axis: must be non-zero", field="axis")
        aligned = np.abs(normals @ (direction / norm)) >= np.cos(max_angle)
        if not np.any(aligned):
            raise InvalidInput("axis: no plane hypothesis within max_angle", field="axis")
        normals, offsets = normals[aligned], offsets[aligned]
    best = int(np.argmax(_count_inliers(points_, normals, offsets, distance)))
    plane = np.append(normals[best], offsets[best])
    inliers = np.abs(points_ @ plane[:3] + plane[3]) <= distance
    # A plane through 3 noisy points is tilted by millimetres, which matters far from them;
    # least-squares refits on the inliers converge to the table within a few rounds. (Do not
    # keep the refit only if it gains support: a tilted plane that cuts into the object's base
    # often has more inliers than the true one.)
    for _ in range(_REFIT_ROUNDS):
        if inliers.sum() < 3:
            break
        plane = _refit_plane(points_[inliers], plane[:3])
        inliers = np.abs(points_ @ plane[:3] + plane[3]) <= distance
    return PlaneSegmentation(kept=points_[~inliers], plane=plane, inliers=inliers)


def _plane_hypotheses(
    points: Float64Array, iterations: int, rng: np.random.Generator
) -> tuple[Float64Array, Float64Array]:
    """Unit normals (K, 3) and offsets (K,) of planes through random point triples.

    Degenerate (collinear) triples are dropped, so K <= iterations; K >= 1 unless every
    point is collinear, in which case one arbitrary plane through the first point is used.
    """
    triples = points[rng.integers(0, len(points), size=(iterations, 3))]  # (K, 3, 3)
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    lengths = np.linalg.norm(normals, axis=1)
    good = lengths > 1e-12
    if not np.any(good):
        normal = np.array([0.0, 0.0, 1.0])
        return normal[None], np.array([-normal @ points[0]])
    normals = normals[good] / lengths[good, None]
    offsets = -np.einsum("ki,ki->k", normals, triples[good, 0])
    return normals, offsets


def _count_inliers(
    points: Float64Array, normals: Float64Array, offsets: Float64Array, distance: float
) -> Float64Array:
    """Inlier count of each plane hypothesis, (K,), scored in memory-bounded blocks."""
    block = max(1, _RANSAC_BLOCK_ENTRIES // len(points))
    counts = np.zeros(len(normals))
    for start in range(0, len(normals), block):
        residuals = points @ normals[start : start + block].T + offsets[start : start + block]
        counts[start : start + block] = (np.abs(residuals) <= distance).sum(axis=0)
    return counts


def _refit_plane(inliers: Float64Array, reference: Float64Array) -> Float64Array:
    """Least-squares plane (4,) through ``inliers``, normal oriented like ``reference``."""
    centroid = inliers.mean(axis=0)
    _, _, vt = np.linalg.svd(inliers - centroid, full_matrices=False)
    normal = vt[-1]
    if normal @ reference < 0:
        normal = -normal
    return np.append(normal, -normal @ centroid)


@dataclass(frozen=True)
class PointCloud:
    """A validated point cloud in a named frame.

    Attributes:
        points: (N, 3) float32 [m], N >= 1, finite.
        frame_id: Name of the frame the points are in, e.g. ``"camera"`` (optical: x right,
            y down, z forward), ``"centroid"`` or ``"world"``.
        normals: Optional (N, 3) float32 unit normals in the same frame.

    Raises:
        InvalidPointCloud: ``points`` or ``normals`` empty, non-finite or wrongly shaped (the
            error names the field).
        InvalidInput: Empty ``frame_id``.
    """

    points: Float32Array
    frame_id: str
    normals: Float32Array | None = None

    def __post_init__(self) -> None:
        points = as_points(self.points, name="points").astype(np.float32)
        points.setflags(write=False)
        object.__setattr__(self, "points", points)
        if not isinstance(self.frame_id, str) or not self.frame_id:
            raise InvalidInput("frame_id: must be a non-empty string", field="frame_id")
        if self.normals is not None:
            normals = as_points(self.normals, name="normals").astype(np.float32)
            if len(normals) != len(points):
                raise InvalidPointCloud(
                    f"normals: expected {len(points)} rows like points, got {len(normals)}",
                    field="normals",
                )
            normals.setflags(write=False)
            object.__setattr__(self, "normals", normals)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def transformed(self, T: ArrayLike, frame_id: str) -> PointCloud:
        """This cloud mapped by ``T`` (``T_new_old``) into frame ``frame_id``."""
        normals = None if self.normals is None else transform_directions(T, self.normals)
        return PointCloud(
            points=transform_points(T, self.points).astype(np.float32),
            frame_id=frame_id,
            normals=None if normals is None else normals.astype(np.float32),
        )
