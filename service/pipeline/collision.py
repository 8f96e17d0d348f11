"""Collision checking of hand shapes against a scene: point cloud, support plane, boxes, meshes.

Everything is expressed in **one frame**, the frame of the grasps (the point cloud's frame):
the scene parts, the hand-shape poses and the results. Units are metres.

The checker is generic: it takes a tuple of :class:`~service.hand.shapes.CollisionShape`
(boxes and capsules, FCL conventions) and their world poses, ``(N, S, 4, 4)`` for ``N``
grasps; :func:`check_hand_collisions` is the thin hand-level entry point that gets both from
the hand model.

How each scene part is tested
-----------------------------
- **cloud**: every point is a ball of radius ``cloud_radius``. Two backends:

  - ``"numpy"`` (default, the faster one; see ``benchmarks/bench_collision.py``): each shape
    is covered by a few cells; a (slightly approximate, 1.5x) nearest-neighbour query of a
    :class:`scipy.spatial.cKDTree` of the cloud per cell classifies it as a sure hit (a point
    in its inscribed ball, or the point found lies in the shape), a sure miss (no point in its
    bounding ball) or open; open cells are split once more, and the last open ones get their
    candidate points from ``query_ball_point`` and an *exact* vectorised point-to-shape
    signed distance. Verdicts are exact; the tests compare them with a brute-force check.
  - ``"fcl"``: the cloud as an ``fcl.OcTree`` (written through octomap's binary data
    stream). Voxels of side ``octree_resolution`` whose centre lies within ``cloud_radius`` of
    a point (and the voxel holding each point) are occupied. This approximates the union of
    balls to within ``h = octree_resolution * sqrt(3) / 2``: clearances outside
    ``[cloud_radius - h, cloud_radius + h]`` are classified exactly as by ``"numpy"``.

- **plane**: the shape's support function along the plane normal gives its exact signed
  distance in numpy (``plane_backend="analytic"``, the default). ``plane_backend="fcl"`` sends
  the shapes this cull puts in the half-space to FCL ``Halfspace`` queries instead: same
  verdicts (the tests cross-check them), but ~15 us of Python and FCL per candidate shape,
  about 14 ms per batch of 100 randomly oriented grasps near a table, against ~0.1 ms.
  ``fcl.distance`` against a half-space crashes in python-fcl 0.7.0.11, so plane distances
  are always the analytic ones.
- **boxes**: a vectorised sphere-versus-oriented-box cull, then ``fcl.collide`` (``fcl.Box``).
- **meshes**: a sphere-versus-AABB cull, then ``fcl.collide`` against an ``fcl.BVHModel``. An
  FCL mesh is a surface: for a watertight mesh a shape lying entirely inside it is caught by
  a point-in-mesh test of the shape's centre (trimesh); open meshes have no inside.

Only this module imports ``fcl`` (guideline 9); a missing python-fcl raises
:class:`~service.errors.DependencyMissing` on first use.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from service.errors import DependencyMissing, InvalidInput, InvalidPointCloud
from service.hand.shapes import CollisionShape
from service.typed import BoolArray, Float64Array, IntArray
from service.validation import as_finite_array, as_points

CloudBackend = Literal["numpy", "fcl"]
PlaneBackend = Literal["analytic", "fcl"]

DEFAULT_CLOUD_RADIUS = 0.003
"""Default inflation of each cloud point [m]: about the sensor noise of a depth camera."""

DEFAULT_DISTANCE_CAP = 0.1
"""Clearances above this [m] are reported as this value (keeps the distance query local)."""

CLOUD_PART = "cloud"
PLANE_PART = "plane"
_RESERVED_PARTS = frozenset({CLOUD_PART, PLANE_PART})

_ROTATION_TOL = 1e-5
"""Allowed deviation of ``R^T R`` from identity and of ``det R`` from 1 in input poses."""

_PLANE_CULL_MARGIN = 1e-9
"""[m] shapes whose analytic plane clearance is below this are sent to FCL for the verdict."""

_OCTREE_HALF_KEYS = 32768
"""octomap keys are 16 bit, centred: key = floor(coordinate / resolution) + 32768."""

_OCTREE_DEPTH = 16


# --------------------------------------------------------------------------------------------
# Optional dependency
# --------------------------------------------------------------------------------------------


@functools.cache
def _fcl() -> Any:
    """Import python-fcl on first use, with an actionable error when it is missing."""
    try:
        import fcl
    except ImportError as error:  # pragma: no cover - exercised only without the extra
        raise DependencyMissing(
            "collision checking needs python-fcl: install ffhflow-service[collision]"
        ) from error
    return fcl


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------


def _check_rigid(poses: Float64Array, name: str) -> None:
    """Raise :class:`InvalidInput` unless every ``(..., 4, 4)`` pose is a rigid transform."""
    if poses.size == 0:
        return
    bottom = poses[..., 3, :]
    if not np.allclose(bottom, [0.0, 0.0, 0.0, 1.0], atol=_ROTATION_TOL):
        raise InvalidInput(f"{name}: last row of every pose must be [0, 0, 0, 1]", field=name)
    rot = poses[..., :3, :3]
    gram = np.einsum("...ji,...jk->...ik", rot, rot)
    orthonormal = np.abs(gram - np.eye(3)).max(axis=(-2, -1)) <= _ROTATION_TOL
    proper = np.abs(np.linalg.det(rot) - 1.0) <= _ROTATION_TOL
    if not np.all(orthonormal & proper):
        bad = np.argwhere(~(orthonormal & proper))[0]
        raise InvalidInput(
            f"{name}: rotation part of pose {tuple(int(i) for i in bad)} is not a rotation "
            "(orthonormal, det +1)",
            field=name,
        )


def _as_pose(value: object, name: str) -> Float64Array:
    pose = as_finite_array(value, name=name, shape=(4, 4))
    _check_rigid(pose, name)
    return pose


def _check_name(name: object, what: str) -> str:
    if not isinstance(name, str) or not name:
        raise InvalidInput(f"{what}.name: must be a non-empty string", field=f"{what}.name")
    if name in _RESERVED_PARTS:
        raise InvalidInput(
            f"{what}.name: {name!r} is reserved for the scene's cloud/plane part",
            field=f"{what}.name",
        )
    return name


# --------------------------------------------------------------------------------------------
# Scene description
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class SupportPlane:
    """A support surface (table): the half-space below the plane is solid.

    Attributes:
        normal: (3,) float, plane normal pointing out of the solid (normalised on
            construction).
        offset: Plane offset [m]: points ``p`` with ``normal @ p < offset`` are inside.
    """

    normal: Float64Array
    offset: float = 0.0

    def __post_init__(self) -> None:
        normal = as_finite_array(self.normal, name="plane.normal", shape=(3,))
        norm = float(np.linalg.norm(normal))
        if norm < 1e-9:
            raise InvalidInput("plane.normal: must be non-zero", field="plane.normal")
        offset = as_finite_array(self.offset, name="plane.offset", shape=())
        object.__setattr__(self, "normal", normal / norm)
        object.__setattr__(self, "offset", float(offset) / norm)


@dataclass(frozen=True, eq=False)
class ObstacleBox:
    """A solid box obstacle.

    Attributes:
        name: Scene-part name reported in contacts (not ``"cloud"`` or ``"plane"``).
        half_extents: (3,) float [m], all positive, along the box frame's axes.
        pose: (4, 4) float, the box frame (centred) in the grasps' frame.
    """

    name: str
    half_extents: Float64Array
    pose: Float64Array = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        _check_name(self.name, "box")
        half = as_finite_array(self.half_extents, name="box.half_extents", shape=(3,))
        if np.any(half <= 0.0):
            raise InvalidInput("box.half_extents: must all be positive", field="box.half_extents")
        object.__setattr__(self, "half_extents", half)
        object.__setattr__(self, "pose", _as_pose(self.pose, "box.pose"))


@dataclass(frozen=True, eq=False)
class ObstacleMesh:
    """A triangle-mesh obstacle, vertices already in the grasps' frame.

    Attributes:
        name: Scene-part name reported in contacts (not ``"cloud"`` or ``"plane"``).
        vertices: (V, 3) float [m].
        faces: (F, 3) int, indices into ``vertices``.
    """

    name: str
    vertices: Float64Array
    faces: IntArray

    def __post_init__(self) -> None:
        _check_name(self.name, "mesh")
        vertices = as_finite_array(self.vertices, name="mesh.vertices", shape=(None, 3))
        if len(vertices) < 3:
            raise InvalidInput("mesh.vertices: needs at least 3 vertices", field="mesh.vertices")
        faces = np.asarray(self.faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise InvalidInput(
                f"mesh.faces: expected shape (F, 3) with F >= 1, got {faces.shape}",
                field="mesh.faces",
            )
        if not np.issubdtype(faces.dtype, np.integer):
            raise InvalidInput("mesh.faces: must be integers", field="mesh.faces")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise InvalidInput("mesh.faces: index out of range", field="mesh.faces")
        object.__setattr__(self, "vertices", vertices)
        object.__setattr__(self, "faces", faces.astype(np.int64))


@dataclass(frozen=True, eq=False)
class CollisionScene:
    """Everything a grasp may collide with, in the grasps' frame.

    Derived structures (KD-tree, octree, FCL objects) are built lazily on first use and kept
    with the scene, so reuse one scene for many batches.

    Attributes:
        cloud: (P, 3) float [m] observed points, or ``None`` for no cloud. An empty array is
            rejected: pass ``None``.
        cloud_radius: Inflation of each point [m] (default :data:`DEFAULT_CLOUD_RADIUS`,
            3 mm); a shape collides with the cloud when it comes closer than this to a point.
        plane: Optional support plane.
        boxes: Box obstacles.
        meshes: Mesh obstacles.
        octree_resolution: Voxel side [m] of the ``"fcl"`` cloud backend; ``None`` uses
            ``cloud_radius`` (or 1 mm when that is 0).
    """

    cloud: Float64Array | None = None
    cloud_radius: float = DEFAULT_CLOUD_RADIUS
    plane: SupportPlane | None = None
    boxes: tuple[ObstacleBox, ...] = ()
    meshes: tuple[ObstacleMesh, ...] = ()
    octree_resolution: float | None = None
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.cloud is not None:
            try:
                empty = np.asarray(self.cloud, dtype=np.float64).size == 0
            except (TypeError, ValueError):
                empty = False  # not numeric: as_points names the problem below
            if empty:
                raise InvalidPointCloud(
                    "cloud: empty point cloud; pass cloud=None for a scene without points",
                    field="cloud",
                )
            object.__setattr__(self, "cloud", as_points(self.cloud, name="cloud"))
        radius = float(as_finite_array(self.cloud_radius, name="cloud_radius", shape=()))
        if radius < 0.0:
            raise InvalidInput("cloud_radius: must be >= 0", field="cloud_radius")
        object.__setattr__(self, "cloud_radius", radius)
        if self.octree_resolution is not None:
            res = float(as_finite_array(self.octree_resolution, name="octree_resolution", shape=()))
            if res <= 0.0:
                raise InvalidInput("octree_resolution: must be > 0", field="octree_resolution")
            object.__setattr__(self, "octree_resolution", res)
        if self.plane is not None and not isinstance(self.plane, SupportPlane):
            raise InvalidInput("plane: must be a SupportPlane or None", field="plane")
        object.__setattr__(self, "boxes", tuple(self.boxes))
        object.__setattr__(self, "meshes", tuple(self.meshes))
        if not all(isinstance(b, ObstacleBox) for b in self.boxes):
            raise InvalidInput("boxes: must all be ObstacleBox", field="boxes")
        if not all(isinstance(m, ObstacleMesh) for m in self.meshes):
            raise InvalidInput("meshes: must all be ObstacleMesh", field="meshes")
        parts: tuple[ObstacleBox | ObstacleMesh, ...] = (*self.boxes, *self.meshes)
        names = [part.name for part in parts]
        if len(set(names)) != len(names):
            raise InvalidInput("boxes/meshes: part names must be unique", field="boxes")

    @property
    def resolution(self) -> float:
        """Voxel side [m] used by the ``"fcl"`` cloud backend."""
        if self.octree_resolution is not None:
            return self.octree_resolution
        return self.cloud_radius if self.cloud_radius > 0.0 else 1e-3

    def _cached(self, key: str, build: Any) -> Any:
        if key not in self._cache:
            self._cache[key] = build()
        return self._cache[key]

    def bounds(self) -> tuple[Float64Array, Float64Array]:
        """Lower and upper corners (3,) [m] of the cloud's axis-aligned bounding box."""
        assert self.cloud is not None
        cloud = self.cloud
        lower, upper = self._cached("bounds", lambda: (cloud.min(axis=0), cloud.max(axis=0)))
        return lower, upper

    def kdtree(self) -> cKDTree:
        """The cloud's KD-tree (built once). Requires a cloud."""
        assert self.cloud is not None
        cloud = self.cloud
        # Unbalanced, non-compact nodes: half the build time on a 20k-point cloud (7.8 -> 3.9
        # ms) for 5 % slower ball queries; the tree is built once per request and queried
        # once, so the build dominates.
        return self._cached(
            "kdtree", lambda: cKDTree(cloud, balanced_tree=False, compact_nodes=False)
        )

    def cloud_only(self) -> CollisionScene:
        """The same cloud and radius without the plane, boxes and meshes (built once; it
        shares this scene's KD-tree and bounds). Requires a cloud."""
        assert self.cloud is not None

        def build() -> CollisionScene:
            only = CollisionScene(cloud=self.cloud, cloud_radius=self.cloud_radius)
            only._cache["kdtree"] = self.kdtree()
            only._cache["bounds"] = self.bounds()
            return only

        scene: CollisionScene = self._cached("cloud_only", build)
        return scene

    def octree(self) -> Any:
        """The cloud as an ``fcl.CollisionObject`` wrapping an ``fcl.OcTree`` (built once)."""
        assert self.cloud is not None
        cloud, radius, res = self.cloud, self.cloud_radius, self.resolution
        return self._cached("octree", lambda: _octree_object(cloud, radius, res))


# --------------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CollisionResult:
    """Collision verdicts for a batch of ``N`` grasps.

    Attributes:
        in_collision: (N,) bool.
        contacts: Per grasp, the sorted unique ``(hand link, scene part)`` pairs that hit;
            scene parts are ``"cloud"``, ``"plane"`` or a box/mesh name. Empty tuples for
            every grasp when the check ran with ``report_links=False``.
        min_distance: (N,) float [m] or ``None`` (only with ``compute_distance=True``).
            Collision-free grasps: the clearance to the nearest scene part, exact up to
            ``distance_cap`` and reported as ``distance_cap`` above it. Colliding grasps: minus
            the deepest penetration depth found (exact for cloud and plane, FCL's signed
            distance for boxes, 0 for meshes, whose depth FCL does not give).
    """

    in_collision: BoolArray
    contacts: tuple[tuple[tuple[str, str], ...], ...]
    min_distance: Float64Array | None = None

    def links_in_collision(self, i: int) -> set[str]:
        """The hand links of grasp ``i`` that hit anything."""
        return {link for link, _ in self.contacts[i]}

    def parts_in_collision(self, i: int) -> set[str]:
        """The scene parts that grasp ``i`` hits."""
        return {part for _, part in self.contacts[i]}


# --------------------------------------------------------------------------------------------
# Shapes: arrays and sub-spheres
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _ShapeArrays:
    """Per-shape parameters as arrays, ``S`` shapes.

    Attributes:
        is_box: (S,) bool.
        half_extents: (S, 3) [m], boxes (zeros for capsules).
        half_length: (S,) [m] half cylinder length, capsules (0 for boxes).
        radius: (S,) [m] capsule radius (0 for boxes).
        bounding: (S,) [m] bounding-sphere radius about the shape frame's origin.
        sub_shape: (K,) int, the shape of each initial cell (see :func:`_initial_cells`).
        sub_offset: (K, 3) [m] cell centre in the shape frame.
        sub_half: (K, 3) [m] cell half extents.
        sub_rounding: (K,) [m] cell rounding radius.
        sub_radius: (K,) [m] radius of the cell's bounding sphere.
        sub_start: (S,) int, index of each shape's first cell (cells are in shape order).
        sub_count: (S,) int, number of cells of each shape.
    """

    is_box: BoolArray
    half_extents: Float64Array
    half_length: Float64Array
    radius: Float64Array
    bounding: Float64Array
    sub_shape: IntArray
    sub_offset: Float64Array
    sub_half: Float64Array
    sub_rounding: Float64Array
    sub_radius: Float64Array
    sub_start: IntArray
    sub_count: IntArray


_MAX_SPLIT = 4
"""At most this many initial cells along each axis of a shape."""


def _initial_cells(shape: CollisionShape) -> tuple[Float64Array, Float64Array, Float64Array]:
    """Cover a shape with a few rounded-box cells whose union is the shape.

    A cell is a box of half extents ``half`` about ``centre`` (shape frame), grown by a
    ``rounding`` radius: boxes split into near-cubic sub-boxes (rounding 0), capsules into
    pieces of their segment (half extents ``(0, 0, l)``) with the capsule radius.

    Returns:
        centres (k, 3) [m], halves (k, 3) [m], roundings (k,) [m].
    """
    if shape.kind == "box":
        half = np.asarray(shape.half_extents, dtype=np.float64)
        splits = np.clip(np.round(half / half.min()), 1, _MAX_SPLIT).astype(int)
        sub_half = half / splits
        axes = [(np.arange(k) * 2 + 1 - k) * sub_half[i] for i, k in enumerate(splits.tolist())]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return centres, np.tile(sub_half, (len(centres), 1)), np.zeros(len(centres))
    half_length = 0.5 * shape.length
    k = int(np.clip(np.ceil(half_length / max(shape.radius, 1e-9)), 1, _MAX_SPLIT))
    piece = half_length / k
    z = (np.arange(k) * 2 + 1 - k) * piece
    centres = np.stack([np.zeros(k), np.zeros(k), z], axis=-1)
    halves = np.tile([0.0, 0.0, piece], (k, 1))
    return centres, halves, np.full(k, shape.radius)


_SHAPE_ARRAYS: dict[tuple[object, ...], _ShapeArrays] = {}
"""Memo of :func:`_shape_arrays`: the hand's shapes are the same in every request (5-6 ms
saved per request with 20 grasps, measured 2026-12-17)."""


def _shape_arrays(shapes: tuple[CollisionShape, ...]) -> _ShapeArrays:
    """The per-shape and per-cell arrays of ``shapes`` (shape frames: origins play no part),
    memoised on what they are built from; the arrays are read-only."""
    key = tuple(
        (s.name, s.kind, np.asarray(s.half_extents, dtype=float).tobytes(), s.radius, s.length)
        for s in shapes
    )
    arrays = _SHAPE_ARRAYS.get(key)
    if arrays is None:
        arrays = _build_shape_arrays(shapes)
        for value in vars(arrays).values():
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
        if len(_SHAPE_ARRAYS) < 32:  # a few hand models at most; never unbounded
            _SHAPE_ARRAYS[key] = arrays
    return arrays


def _build_shape_arrays(shapes: tuple[CollisionShape, ...]) -> _ShapeArrays:
    cells = [_initial_cells(s) for s in shapes]
    sub_half = np.concatenate([h for _, h, _ in cells])
    sub_rounding = np.concatenate([r for _, _, r in cells])
    counts = np.array([len(r) for _, _, r in cells])
    return _ShapeArrays(
        is_box=np.array([s.kind == "box" for s in shapes]),
        half_extents=np.array(
            [s.half_extents if s.kind == "box" else np.zeros(3) for s in shapes], dtype=float
        ).reshape(-1, 3),
        half_length=np.array([0.5 * s.length if s.kind != "box" else 0.0 for s in shapes]),
        radius=np.array([s.radius if s.kind != "box" else 0.0 for s in shapes]),
        bounding=np.array([s.bounding_radius for s in shapes]),
        sub_shape=np.concatenate([np.full(len(r), i) for i, (_, _, r) in enumerate(cells)]),
        sub_offset=np.concatenate([c for c, _, _ in cells]),
        sub_half=sub_half,
        sub_rounding=sub_rounding,
        sub_radius=np.linalg.norm(sub_half, axis=-1) + sub_rounding,
        sub_start=np.cumsum(counts) - counts,
        sub_count=counts,
    )


def _validate_shapes(shapes: object) -> tuple[CollisionShape, ...]:
    if not isinstance(shapes, Sequence) or len(shapes) == 0:
        raise InvalidInput(
            "shapes: expected a non-empty sequence of CollisionShape", field="shapes"
        )
    result = tuple(shapes)
    for i, shape in enumerate(result):
        if not isinstance(shape, CollisionShape) or shape.kind not in ("box", "capsule"):
            raise InvalidInput(f"shapes[{i}]: not a box or capsule CollisionShape", field="shapes")
        if shape.kind == "box":
            half = np.asarray(shape.half_extents, dtype=float)
            ok = half.shape == (3,) and bool(np.all(np.isfinite(half))) and bool(np.all(half > 0))
        else:
            ok = bool(np.isfinite([shape.radius, shape.length]).all()) and shape.radius > 0.0
            ok = ok and shape.length >= 0.0
        if not ok:
            raise InvalidInput(f"shapes[{i}] ({shape.name}): invalid dimensions", field="shapes")
    return result


# --------------------------------------------------------------------------------------------
# Exact point-to-shape signed distance (numpy)
# --------------------------------------------------------------------------------------------


def _signed_distance_local(
    local: Float64Array,
    is_box: BoolArray,
    half_extents: Float64Array,
    half_length: Float64Array,
    radius: Float64Array,
) -> Float64Array:
    """Signed distance [m] of points to shapes, points given in each shape's frame.

    Arguments:
        local: (M, 3) point in its shape's frame [m].
        is_box: (M,) bool, the shape is a box (else a capsule).
        half_extents: (M, 3) box half extents [m].
        half_length: (M,) capsule half cylinder length [m].
        radius: (M,) capsule radius [m].

    Returns:
        (M,) signed distance [m]: positive outside, negative inside (minus the depth).
    """
    q = np.abs(local) - half_extents
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    box = outside + np.minimum(q.max(axis=-1), 0.0)
    axial = np.clip(local[:, 2], -half_length, half_length)
    radial = local.copy()
    radial[:, 2] -= axial
    capsule = np.linalg.norm(radial, axis=-1) - radius
    distance: Float64Array = np.where(is_box, box, capsule)
    return distance


def _pair_distances(
    arrays: _ShapeArrays,
    poses: Float64Array,
    instance: IntArray,
    points: Float64Array,
) -> Float64Array:
    """Signed distance (M,) [m] of ``points`` (M, 3) to shape instances ``instance`` (M,).

    ``instance`` indexes the flattened ``(N * S)`` poses; ``poses`` is (N * S, 4, 4).
    """
    num_shapes = len(arrays.is_box)
    shape_idx = instance % num_shapes
    pose = poses[instance]
    delta = points - pose[:, :3, 3]
    local = np.einsum("mi,mij->mj", delta, pose[:, :3, :3])
    return _signed_distance_local(
        local,
        arrays.is_box[shape_idx],
        arrays.half_extents[shape_idx],
        arrays.half_length[shape_idx],
        arrays.radius[shape_idx],
    )


def _ball_pairs(
    tree: cKDTree, centres: Float64Array, radii: Float64Array
) -> tuple[IntArray, IntArray]:
    """All (query, point) index pairs with the point within ``radii`` of ``centres``."""
    if len(centres) == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    lists = tree.query_ball_point(centres, radii, return_sorted=False)
    lengths = np.fromiter(map(len, lists), dtype=np.intp, count=len(lists))
    total = int(lengths.sum())
    points = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.intp, count=total)
    queries = np.repeat(np.arange(len(centres)), lengths)
    return queries, points


def _sub_sphere_queries(
    arrays: _ShapeArrays, poses: Float64Array, grasps: IntArray
) -> tuple[Float64Array, IntArray, IntArray]:
    """World centres (Q, 3), sub-sphere index (Q,) and shape instance (Q,) for ``grasps``."""
    num_shapes = len(arrays.is_box)
    instance = (grasps[:, None] * num_shapes + arrays.sub_shape[None, :]).reshape(-1)
    sub = np.broadcast_to(np.arange(len(arrays.sub_shape)), (len(grasps), len(arrays.sub_shape)))
    sub = sub.reshape(-1)
    pose = poses[instance]
    centres = np.einsum("qij,qj->qi", pose[:, :3, :3], arrays.sub_offset[sub]) + pose[:, :3, 3]
    return centres, sub, instance


_CELL_LEVELS = 1
"""Refinement levels of the numpy cloud test before the exact test of the remaining cells."""

_SIGNS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)


@dataclass(frozen=True, eq=False)
class _Cells:
    """Rounded-box cells (C,) of shape instances, in their shape frames (see `_initial_cells`)."""

    instance: IntArray
    centre: Float64Array
    half: Float64Array
    rounding: Float64Array

    def take(self, mask: BoolArray) -> _Cells:
        return _Cells(self.instance[mask], self.centre[mask], self.half[mask], self.rounding[mask])

    def split(self) -> _Cells:
        """Halve every cell along its axes longer than half its longest one."""
        axes = self.half >= 0.5 * self.half.max(axis=1, keepdims=True)
        axes &= self.half > 0.0
        child_half = np.where(axes, 0.5 * self.half, self.half)
        # Children that differ only in the sign of an unsplit axis would be duplicates.
        valid = np.all(axes[:, None, :] | (_SIGNS[None, :, :] > 0), axis=-1)
        offsets = _SIGNS[None, :, :] * np.where(axes, child_half, 0.0)[:, None, :]
        parent, child = np.nonzero(valid)
        return _Cells(
            self.instance[parent],
            self.centre[parent] + offsets[parent, child],
            child_half[parent],
            self.rounding[parent],
        )


def _cloud_numpy_hits(
    scene: CollisionScene,
    arrays: _ShapeArrays,
    poses: Float64Array,
    grasps: IntArray,
    *,
    per_grasp: bool,
) -> IntArray:
    """Shape instances (flattened ``n * S + s``, unique) that hit the cloud (numpy backend).

    Cells covering each shape are classified with one nearest-neighbour query each: a point
    inside the cell's inscribed ball (grown by ``cloud_radius``) is a sure hit, no point
    inside its bounding ball a sure miss; the rest are split and classified again, and after
    :data:`_CELL_LEVELS` levels their candidate points get the exact distance test. An
    instance stops being examined at its first hit (``per_grasp``: a grasp at its first hit).

    Arguments:
        scene: The scene (with a cloud).
        arrays: The shapes' parameters.
        poses: (N * S, 4, 4) flattened shape poses.
        grasps: (G,) the grasps to examine.
        per_grasp: Stop at a grasp's first hit instead of a shape's.
    """
    assert scene.cloud is not None
    tree, radius = scene.kdtree(), scene.cloud_radius
    num_shapes = len(arrays.is_box)
    hit = np.zeros(len(poses), dtype=bool)
    instance = (grasps[:, None] * num_shapes + np.arange(num_shapes)[None, :]).reshape(-1)
    gap = _sphere_aabb_gap(
        poses[instance, :3, 3], arrays.bounding[instance % num_shapes] + radius, *scene.bounds()
    )
    cells = _whole_cells(arrays, instance[gap < 0.0])
    for level in range(_CELL_LEVELS + 2):
        if len(cells.instance) == 0:
            break
        pose = poses[cells.instance]
        world = np.einsum("cij,cj->ci", pose[:, :3, :3], cells.centre) + pose[:, :3, 3]
        inner = cells.half.min(axis=1) + cells.rounding + radius
        outer = np.linalg.norm(cells.half, axis=1) + cells.rounding + radius
        nearest, index = _approximate_nearest(tree, world, outer)
        sure = nearest < inner
        # The point found is often inside the shape even when not in the inscribed ball.
        found = np.flatnonzero(~sure & np.isfinite(nearest))
        exact = _pair_distances(arrays, poses, cells.instance[found], scene.cloud[index[found]])
        sure[found[exact < radius]] = True
        hit[cells.instance[sure]] = True
        if per_grasp:
            done = np.repeat(hit.reshape(-1, num_shapes).any(axis=1), num_shapes)
        else:
            done = hit
        open_cells = ~sure & (nearest < (1.0 + _NN_EPS) * outer) & ~done[cells.instance]
        if level == 0:
            cells = _first_cells(arrays, cells.instance[open_cells])
        elif level <= _CELL_LEVELS:
            cells = cells.take(open_cells).split()
        else:
            queries, points = _ball_pairs(tree, world[open_cells], outer[open_cells])
            pair_instance = cells.instance[open_cells][queries]
            dist = _pair_distances(arrays, poses, pair_instance, scene.cloud[points])
            hit[pair_instance[dist < radius]] = True
    return np.flatnonzero(hit)


_NN_EPS = 0.5
"""Relative slack of the nearest-neighbour queries that classify cells (3-4x faster than exact
ones); the classification stays exact, a few more cells are refined."""


def _approximate_nearest(
    tree: cKDTree, points: Float64Array, bound: Float64Array
) -> tuple[Float64Array, IntArray]:
    """A cloud point at most ``1 + _NN_EPS`` times farther than the nearest one.

    Arguments:
        tree: KD-tree of the cloud.
        points: (Q, 3) query points [m].
        bound: (Q,) [m] search radius; points farther than it need not be found.

    Returns:
        Distances (Q,) [m] (``inf`` where none was found) and point indices (Q,) (valid
        where the distance is finite). Queries are split by their bound (the KD-tree prunes
        with one bound per call).
    """
    nearest = np.full(len(points), np.inf)
    index = np.zeros(len(points), dtype=np.intp)
    if len(points) == 0:
        return nearest, index
    small = bound <= np.median(bound)
    for group in (small, ~small):
        if group.any():
            limit = (1.0 + _NN_EPS) * float(bound[group].max())
            nearest[group], index[group] = tree.query(
                points[group], k=1, eps=_NN_EPS, distance_upper_bound=limit
            )
    index[~np.isfinite(nearest)] = 0
    return nearest, index


def _whole_cells(arrays: _ShapeArrays, instance: IntArray) -> _Cells:
    """One cell per shape instance: the whole shape."""
    shape = instance % len(arrays.is_box)
    half = arrays.half_extents[shape].copy()
    half[:, 2] += arrays.half_length[shape]
    return _Cells(instance, np.zeros((len(instance), 3)), half, arrays.radius[shape])


def _first_cells(arrays: _ShapeArrays, instance: IntArray) -> _Cells:
    """The initial cells (see :func:`_initial_cells`) of each shape instance."""
    shape = instance % len(arrays.is_box)
    counts = arrays.sub_count[shape]
    within = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    cell = np.repeat(arrays.sub_start[shape], counts) + within
    return _Cells(
        np.repeat(instance, counts),
        arrays.sub_offset[cell],
        arrays.sub_half[cell],
        arrays.sub_rounding[cell],
    )


def _cloud_distances(
    scene: CollisionScene,
    arrays: _ShapeArrays,
    poses: Float64Array,
    num_grasps: int,
    cap: float,
) -> tuple[Float64Array, IntArray]:
    """Exact cloud clearance per grasp (capped) and the colliding shape instances.

    Returns:
        (N,) float [m], signed clearance ``min(point-to-shape distance) - cloud_radius``,
        exact where below ``cap``; and the unique flattened instances that hit the cloud.
    """
    assert scene.cloud is not None
    num_shapes = len(arrays.is_box)
    tree = scene.kdtree()
    radius = scene.cloud_radius
    centres = poses[:, :3, 3]
    _, nearest = tree.query(centres, k=1)
    everything = np.arange(len(centres))
    upper = _pair_distances(arrays, poses, everything, scene.cloud[nearest])
    best = upper.reshape(num_grasps, num_shapes).min(axis=1)
    # A point closer than `extent` to shape s lies within sub_radius + extent of one of the
    # sub-sphere centres; extent >= radius also returns every colliding pair.
    extent = np.maximum(np.minimum(best, cap + radius), radius)
    grasps = np.arange(num_grasps)
    sub_centres, sub, instance = _sub_sphere_queries(arrays, poses, grasps)
    radii = arrays.sub_radius[sub] + extent[instance // num_shapes]
    queries, points = _ball_pairs(tree, sub_centres, radii)
    pair_instance = instance[queries]
    dist = _pair_distances(arrays, poses, pair_instance, scene.cloud[points])
    per_grasp = best.copy()
    np.minimum.at(per_grasp, pair_instance // num_shapes, dist)
    hits = np.unique(pair_instance[dist < radius])
    return np.minimum(per_grasp - radius, cap), hits


# --------------------------------------------------------------------------------------------
# The octree (fcl backend for the cloud)
# --------------------------------------------------------------------------------------------


def _occupied_keys(points: Float64Array, radius: float, resolution: float) -> IntArray:
    """Unique octomap voxel keys (K, 3) occupied by the inflated cloud.

    A voxel is occupied when its centre is within ``radius`` of a point or it holds a point.
    """
    base = np.floor(points / resolution).astype(np.int64)
    reach = int(np.ceil(radius / resolution)) + 1
    steps = np.arange(-reach, reach + 1)
    offsets = np.stack(np.meshgrid(steps, steps, steps, indexing="ij"), axis=-1).reshape(-1, 3)
    chunks = [base]
    for start in range(0, len(points), 4096):
        keys = base[start : start + 4096, None, :] + offsets[None, :, :]
        centres = (keys + 0.5) * resolution
        near = np.linalg.norm(centres - points[start : start + 4096, None, :], axis=-1) <= radius
        chunks.append(keys[near])
    keys = np.unique(np.concatenate(chunks), axis=0) + _OCTREE_HALF_KEYS
    if keys.min() < 0 or keys.max() >= 2 * _OCTREE_HALF_KEYS:
        raise InvalidPointCloud(
            f"cloud: points beyond the octree's range of +-{_OCTREE_HALF_KEYS * resolution:.1f} m",
            field="cloud",
        )
    return keys


def _morton(keys: IntArray) -> NDArray[np.uint64]:
    """Interleave 16-bit keys into octomap child order (bit 0 = x, 1 = y, 2 = z per level)."""
    k = keys.astype(np.uint64)
    code = np.zeros(len(k), dtype=np.uint64)
    for level in range(_OCTREE_DEPTH):
        for axis in range(3):
            bit = (k[:, axis] >> np.uint64(level)) & np.uint64(1)
            code |= bit << np.uint64(3 * level + axis)
    return code


def octree_binary_data(keys: IntArray) -> bytes:
    """Serialise occupied leaf voxels as octomap's binary data stream (``readBinaryData``).

    Each inner node is written depth first as two bytes holding its eight children, two bits
    each (child ``i`` at bits ``2 i`` of byte ``i // 4``): ``00`` unknown, ``01`` free,
    ``10`` occupied leaf, ``11`` inner node. Leaves sit at the full depth of 16.

    Arguments:
        keys: (K, 3) int octomap keys in [0, 65536), ``key = floor(x / res) + 32768``.

    Returns:
        The stream (2 bytes per inner node), without the ``# Octomap OcTree binary file``
        header that ``readBinary`` would expect.
    """
    codes = np.unique(_morton(keys))
    node_codes, node_depths, node_words = [], [], []
    for depth in range(_OCTREE_DEPTH):
        children = np.unique(codes >> np.uint64(3 * (_OCTREE_DEPTH - 1 - depth)))
        parents, inverse = np.unique(children >> np.uint64(3), return_inverse=True)
        child_index = (children & np.uint64(7)).astype(np.int64)
        kind = 0b10 if depth == _OCTREE_DEPTH - 1 else 0b11
        words = np.zeros(len(parents), dtype=np.int64)
        np.add.at(words, inverse, kind << (2 * child_index))  # children are unique: add == or
        # Pre-order = sort by the node's code padded to full depth, then by depth.
        node_codes.append(parents << np.uint64(3 * (_OCTREE_DEPTH - depth)))
        node_depths.append(np.full(len(parents), depth))
        node_words.append(words)
    order = np.lexsort((np.concatenate(node_depths), np.concatenate(node_codes)))
    words = np.concatenate(node_words)[order]
    return np.stack([words & 0xFF, words >> 8], axis=-1).astype(np.uint8).tobytes()


def _octree_object(points: Float64Array, radius: float, resolution: float) -> Any:
    fcl = _fcl()
    data = octree_binary_data(_occupied_keys(points, radius, resolution))
    signed = np.frombuffer(data, dtype=np.int8).tolist()  # python-fcl wants signed chars
    tree = fcl.OcTree(resolution, data=signed)
    return fcl.CollisionObject(tree, fcl.Transform())


# --------------------------------------------------------------------------------------------
# FCL objects
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _FclShapes:
    """One reusable ``fcl.CollisionObject`` per hand shape; transforms are set per query."""

    objects: tuple[Any, ...]

    @staticmethod
    def build(shapes: tuple[CollisionShape, ...]) -> _FclShapes:
        fcl = _fcl()
        objects = []
        for shape in shapes:
            if shape.kind == "box":
                geometry = fcl.Box(*(2.0 * np.asarray(shape.half_extents, dtype=float)))
            else:
                geometry = fcl.Capsule(shape.radius, shape.length)
            objects.append(fcl.CollisionObject(geometry, fcl.Transform()))
        return _FclShapes(tuple(objects))

    def placed(self, shape: int, pose: Float64Array) -> Any:
        obj = self.objects[shape]
        obj.setTransform(_fcl().Transform(pose[:3, :3], pose[:3, 3]))
        return obj


def _collides(a: Any, b: Any) -> bool:
    fcl = _fcl()
    return bool(fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult()) > 0)


def _signed_fcl_distance(a: Any, b: Any) -> float:
    fcl = _fcl()
    request = fcl.DistanceRequest(enable_signed_distance=True)
    return float(fcl.distance(a, b, request, fcl.DistanceResult()))


def _plane_object(plane: SupportPlane) -> Any:
    fcl = _fcl()
    return fcl.CollisionObject(fcl.Halfspace(plane.normal, plane.offset), fcl.Transform())


def _box_object(box: ObstacleBox) -> Any:
    fcl = _fcl()
    geometry = fcl.Box(*(2.0 * box.half_extents))
    return fcl.CollisionObject(geometry, fcl.Transform(box.pose[:3, :3], box.pose[:3, 3]))


@dataclass(frozen=True, eq=False)
class _MeshPart:
    """A mesh obstacle ready for queries: FCL object, AABB and (if closed) a trimesh."""

    obj: Any
    lower: Float64Array
    upper: Float64Array
    solid: Any | None

    @staticmethod
    def build(mesh: ObstacleMesh) -> _MeshPart:
        import trimesh

        fcl = _fcl()
        bvh = fcl.BVHModel()
        bvh.beginModel(len(mesh.vertices), len(mesh.faces))
        bvh.addSubModel(mesh.vertices, mesh.faces)
        bvh.endModel()
        solid = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
        return _MeshPart(
            obj=fcl.CollisionObject(bvh, fcl.Transform()),
            lower=mesh.vertices.min(axis=0),
            upper=mesh.vertices.max(axis=0),
            solid=solid if solid.is_watertight else None,
        )


def _scene_fcl(scene: CollisionScene) -> dict[str, Any]:
    """FCL objects of the scene's plane, boxes and meshes (built once per scene)."""

    def build() -> dict[str, Any]:
        return {
            "plane": None if scene.plane is None else _plane_object(scene.plane),
            "boxes": tuple(_box_object(b) for b in scene.boxes),
            "meshes": tuple(_MeshPart.build(m) for m in scene.meshes),
        }

    result: dict[str, Any] = scene._cached("fcl", build)
    return result


# --------------------------------------------------------------------------------------------
# Culls (numpy) and per-part checks
# --------------------------------------------------------------------------------------------


def _plane_clearance(
    arrays: _ShapeArrays, poses: Float64Array, plane: SupportPlane
) -> Float64Array:
    """Exact signed clearance (N, S) [m] of each shape above the plane (support function)."""
    rot = poses[..., :3, :3]
    along = np.einsum("i,nsij->nsj", plane.normal, rot)  # normal in each shape frame
    box_reach = np.sum(np.abs(along) * arrays.half_extents, axis=-1)
    capsule_reach = np.abs(along[..., 2]) * arrays.half_length + arrays.radius
    reach = np.where(arrays.is_box, box_reach, capsule_reach)
    height = poses[..., :3, 3] @ plane.normal - plane.offset
    clearance: Float64Array = height - reach
    return clearance


def _sphere_obb_gap(centres: Float64Array, radii: Float64Array, box: ObstacleBox) -> Float64Array:
    """Lower bound (N, S) [m] on the clearance of shapes (bounding spheres) to a box."""
    local = np.einsum("nsi,ij->nsj", centres - box.pose[:3, 3], box.pose[:3, :3])
    outside = np.linalg.norm(np.maximum(np.abs(local) - box.half_extents, 0.0), axis=-1)
    gap: Float64Array = outside - radii
    return gap


def _sphere_aabb_gap(
    centres: Float64Array, radii: Float64Array, lower: Float64Array, upper: Float64Array
) -> Float64Array:
    """Lower bound (N, S) [m] on the clearance of bounding spheres to an axis-aligned box."""
    excess = np.maximum(np.maximum(lower - centres, centres - upper), 0.0)
    gap: Float64Array = np.linalg.norm(excess, axis=-1) - radii
    return gap


@dataclass
class _Accumulator:
    """Mutable per-batch bookkeeping while parts are checked."""

    hit: BoolArray
    pairs: list[set[tuple[str, str]]]
    links: tuple[str, ...]
    report_links: bool
    distance: Float64Array | None

    def record(self, grasp: int, shape: int, part: str) -> None:
        self.hit[grasp] = True
        if self.report_links:
            self.pairs[grasp].add((self.links[shape], part))

    def record_many(self, instances: IntArray, part: str) -> None:
        num_shapes = len(self.links)
        for instance in instances.tolist():
            self.record(instance // num_shapes, instance % num_shapes, part)

    def skip(self, grasp: int) -> bool:
        """Whether grasp ``grasp`` needs no more work (boolean-only and already hit)."""
        return bool(self.hit[grasp]) and not self.report_links and self.distance is None


def _candidates(mask: BoolArray, acc: _Accumulator) -> list[tuple[int, int]]:
    """(grasp, shape) index pairs of ``mask`` (N, S), minus grasps that need no more work."""
    if not acc.report_links and acc.distance is None:
        mask = mask & ~acc.hit[:, None]
    return [(int(n), int(s)) for n, s in np.argwhere(mask)]


def _check_plane(
    scene: CollisionScene,
    arrays: _ShapeArrays,
    fcl_shapes: _FclShapes,
    poses: Float64Array,
    acc: _Accumulator,
    plane_backend: PlaneBackend,
) -> None:
    """Plane part: the analytic support-function test, or FCL ``Halfspace`` on the cull."""
    assert scene.plane is not None
    clearance = _plane_clearance(arrays, poses, scene.plane)
    if acc.distance is not None:
        np.minimum(acc.distance, clearance.min(axis=1), out=acc.distance)
    if plane_backend == "analytic":
        acc.record_many(np.flatnonzero(clearance < 0.0), PLANE_PART)
        return
    plane_obj = _scene_fcl(scene)["plane"]
    for n, s in _candidates(clearance < _PLANE_CULL_MARGIN, acc):
        if acc.skip(n):
            continue
        if _collides(fcl_shapes.placed(s, poses[n, s]), plane_obj):
            acc.record(n, s, PLANE_PART)


def _check_boxes(
    scene: CollisionScene,
    arrays: _ShapeArrays,
    fcl_shapes: _FclShapes,
    poses: Float64Array,
    acc: _Accumulator,
    cap: float,
) -> None:
    centres = poses[..., :3, 3]
    for box, box_obj in zip(scene.boxes, _scene_fcl(scene)["boxes"], strict=True):
        gap = _sphere_obb_gap(centres, arrays.bounding, box)
        for n, s in _candidates(gap < 0.0, acc):
            if acc.skip(n):
                continue
            if _collides(fcl_shapes.placed(s, poses[n, s]), box_obj):
                acc.record(n, s, box.name)
        if acc.distance is not None:
            _refine_distance(acc.distance, gap, cap, fcl_shapes, poses, box_obj, signed=True)


def _check_meshes(
    scene: CollisionScene,
    arrays: _ShapeArrays,
    fcl_shapes: _FclShapes,
    poses: Float64Array,
    acc: _Accumulator,
    cap: float,
) -> None:
    centres = poses[..., :3, 3]
    for mesh, part in zip(scene.meshes, _scene_fcl(scene)["meshes"], strict=True):
        gap = _sphere_aabb_gap(centres, arrays.bounding, part.lower, part.upper)
        candidates = _candidates(gap < 0.0, acc)
        inside = np.zeros(len(candidates), dtype=bool)
        if part.solid is not None and candidates:
            index = np.array(candidates)
            inside = np.asarray(part.solid.contains(centres[index[:, 0], index[:, 1]]))
        for (n, s), centre_inside in zip(candidates, inside.tolist(), strict=True):
            if acc.skip(n):
                continue
            if centre_inside or _collides(fcl_shapes.placed(s, poses[n, s]), part.obj):
                acc.record(n, s, mesh.name)
        if acc.distance is not None:
            _refine_distance(acc.distance, gap, cap, fcl_shapes, poses, part.obj, signed=False)


def _refine_distance(
    distance: Float64Array,
    lower_bound: Float64Array,
    cap: float,
    fcl_shapes: _FclShapes,
    poses: Float64Array,
    obj: Any,
    *,
    signed: bool,
) -> None:
    """Lower ``distance`` (N,) in place with FCL distances to ``obj``, pruned by bounds.

    Shapes are visited per grasp in order of their lower bound (N, S) and skipped once the
    bound exceeds the best value so far (or the cap).
    """
    order = np.argsort(lower_bound, axis=1)
    for n in range(len(distance)):
        for s in order[n].tolist():
            if lower_bound[n, s] >= min(distance[n], cap):
                break
            value = _signed_fcl_distance(fcl_shapes.placed(s, poses[n, s]), obj)
            # Signed distance is only meaningful for primitives; for meshes FCL returns -1
            # when the objects intersect, and the depth is unknown: report 0.
            if value < 0.0 and not signed:
                value = 0.0
            distance[n] = min(distance[n], value)


def _check_cloud_fcl(
    scene: CollisionScene,
    arrays: _ShapeArrays,
    fcl_shapes: _FclShapes,
    poses: Float64Array,
    acc: _Accumulator,
) -> None:
    assert scene.cloud is not None
    octree = scene.octree()
    margin = scene.cloud_radius + scene.resolution
    lower = scene.cloud.min(axis=0) - margin
    upper = scene.cloud.max(axis=0) + margin
    gap = _sphere_aabb_gap(poses[..., :3, 3], arrays.bounding, lower, upper)
    for n, s in _candidates(gap < 0.0, acc):
        if acc.skip(n):
            continue
        if _collides(fcl_shapes.placed(s, poses[n, s]), octree):
            acc.record(n, s, CLOUD_PART)


# --------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------


def _validate_poses(value: object, num_shapes: int) -> Float64Array:
    poses = as_finite_array(value, name="shape_poses", shape=(None, num_shapes, 4, 4))
    _check_rigid(poses, "shape_poses")
    return poses


def check_collisions(
    shapes: Sequence[CollisionShape],
    shape_poses: object,
    scene: CollisionScene,
    *,
    report_links: bool = True,
    compute_distance: bool = False,
    distance_cap: float = DEFAULT_DISTANCE_CAP,
    cloud_backend: CloudBackend = "numpy",
    plane_backend: PlaneBackend = "analytic",
) -> CollisionResult:
    """Check ``N`` placements of ``S`` hand shapes against a scene.

    Arguments:
        shapes: The ``S`` box/capsule shapes (FCL conventions, see
            :mod:`service.hand.shapes`); their ``link`` names are reported.
        shape_poses: (N, S, 4, 4) float, each shape frame's pose in the scene frame [m].
        scene: The obstacles, in the same frame.
        report_links: Report every (link, part) pair that hits (default). ``False`` stops at
            the first hit per grasp and leaves ``contacts`` empty.
        compute_distance: Also compute ``min_distance`` (N,) [m] (slower; implies a full
            check of every part).
        distance_cap: [m] clearances above this are reported as this value.
        cloud_backend: ``"numpy"`` (exact; KD-tree + vectorised distances) or ``"fcl"``
            (octree; see the module docstring for its tolerance). Distances to the cloud are
            always computed with the exact numpy code.
        plane_backend: ``"analytic"`` (exact support-function test in numpy) or ``"fcl"``
            (``fcl.Halfspace`` queries for the shapes that reach the plane).

    Returns:
        The :class:`CollisionResult` for the batch.

    Raises:
        InvalidInput: Bad shapes, poses (shape, NaN/inf, non-rotation), scene or options;
            the message and ``field`` name the argument.
        DependencyMissing: python-fcl is not installed.
    """
    shape_tuple = _validate_shapes(shapes)
    poses = _validate_poses(shape_poses, len(shape_tuple))
    if not isinstance(scene, CollisionScene):
        raise InvalidInput("scene: must be a CollisionScene", field="scene")
    if cloud_backend not in ("numpy", "fcl"):
        raise InvalidInput(
            f"cloud_backend: expected 'numpy' or 'fcl', got {cloud_backend!r}",
            field="cloud_backend",
        )
    cap = float(as_finite_array(distance_cap, name="distance_cap", shape=()))
    if cap <= 0.0:
        raise InvalidInput("distance_cap: must be > 0", field="distance_cap")
    if plane_backend not in ("analytic", "fcl"):
        raise InvalidInput(
            f"plane_backend: expected 'analytic' or 'fcl', got {plane_backend!r}",
            field="plane_backend",
        )
    backends = (cloud_backend, plane_backend)
    return _check(shape_tuple, poses, scene, report_links, compute_distance, cap, backends)


def _check(
    shapes: tuple[CollisionShape, ...],
    poses: Float64Array,
    scene: CollisionScene,
    report_links: bool,
    compute_distance: bool,
    cap: float,
    backends: tuple[CloudBackend, PlaneBackend],
) -> CollisionResult:
    num_grasps, num_shapes = poses.shape[:2]
    arrays = _shape_arrays(shapes)
    fcl_shapes = _FclShapes.build(shapes)
    acc = _Accumulator(
        hit=np.zeros(num_grasps, dtype=bool),
        pairs=[set() for _ in range(num_grasps)],
        links=tuple(s.link for s in shapes),
        report_links=report_links,
        distance=np.full(num_grasps, cap) if compute_distance else None,
    )
    if num_grasps > 0:
        _check_parts(scene, arrays, fcl_shapes, poses, acc, cap, backends)
    contacts = tuple(tuple(sorted(p)) for p in acc.pairs)
    return CollisionResult(in_collision=acc.hit, contacts=contacts, min_distance=acc.distance)


def _check_parts(
    scene: CollisionScene,
    arrays: _ShapeArrays,
    fcl_shapes: _FclShapes,
    poses: Float64Array,
    acc: _Accumulator,
    cap: float,
    backends: tuple[CloudBackend, PlaneBackend],
) -> None:
    """Run every part's check, cheapest first so boolean-only checks can skip grasps."""
    cloud_backend, plane_backend = backends
    if scene.plane is not None:
        _check_plane(scene, arrays, fcl_shapes, poses, acc, plane_backend)
    if scene.cloud is not None:
        flat = poses.reshape(-1, 4, 4)
        if acc.distance is not None:
            cloud_distance, hits = _cloud_distances(scene, arrays, flat, len(acc.hit), cap)
            np.minimum(acc.distance, cloud_distance, out=acc.distance)
            if cloud_backend == "numpy":
                acc.record_many(hits, CLOUD_PART)
        elif cloud_backend == "numpy":
            todo = np.flatnonzero(~acc.hit) if not acc.report_links else np.arange(len(acc.hit))
            hits = _cloud_numpy_hits(scene, arrays, flat, todo, per_grasp=not acc.report_links)
            acc.record_many(hits, CLOUD_PART)
        if cloud_backend == "fcl":
            _check_cloud_fcl(scene, arrays, fcl_shapes, poses, acc)
    if scene.boxes:
        _check_boxes(scene, arrays, fcl_shapes, poses, acc, cap)
    if scene.meshes:
        _check_meshes(scene, arrays, fcl_shapes, poses, acc, cap)


def check_hand_collisions(
    palm_poses: object,
    joints15: object,
    scene: CollisionScene,
    **kwargs: Any,
) -> CollisionResult:
    """Check ``N`` hand placements (palm pose + pre-shape joints) against a scene.

    Arguments:
        palm_poses: (N, 4, 4) float, pose of ``palm_link`` (the grasp frame) in the scene
            frame [m].
        joints15: (N, 15) float [rad], the pre-shape in the hand model's joint order.
        scene: The obstacles, in the same frame as ``palm_poses``.
        **kwargs: Passed to :func:`check_collisions` (``report_links``,
            ``compute_distance``, ``distance_cap``, ``cloud_backend``, ``plane_backend``).

    Returns:
        The :class:`CollisionResult`; links are the hand model's link names.

    Raises:
        InvalidInput: Bad poses, joints (including joint limits, from the hand model) or
            scene, naming the argument.
    """
    from service.hand import collision_shape_poses, collision_shapes

    palms = as_finite_array(palm_poses, name="palm_poses", shape=(None, 4, 4))
    _check_rigid(palms, "palm_poses")
    joints = as_finite_array(joints15, name="joints15", shape=(len(palms), 15))
    shapes = collision_shapes()
    poses = collision_shape_poses(palms, joints)
    return check_collisions(shapes, poses, scene, **kwargs)
