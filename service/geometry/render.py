"""Ray-cast partial views of objects on a table, as a depth camera sees them.

Frames (see ``docs/frames.md`` and :mod:`service.geometry.camera`):

- **object**: the mesh's own frame (for a URDF, its link frame, as PyBullet loads it).
- **world**: z up, table top is the plane z = 0; ``T_world_object`` places the object.
- **camera optical frame**: x right, y down, z forward; ``T_world_camera`` is the camera pose.

Every pixel casts one ray through its centre (embree via ``embreex``; 640×480 rays take tens of
milliseconds). The first hit of each ray is kept (``multiple_hits=False``), so surfaces hidden
behind others, the object's far side and anything under the table produce no points: a partial
view. The table is a thin box whose top face is z = 0, added to every scene so that it occludes
and produces table points, which the object labels (or :func:`~service.geometry.clouds.
remove_plane`) then remove.

Depth images hold the camera z coordinate [m] of each pixel's hit, 0 where there is no return
(the convention of depth cameras and ROS ``depth/image_raw``).
"""

from __future__ import annotations

import functools
import math
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import ArrayLike

from service.errors import InvalidInput
from service.geometry.camera import CameraIntrinsics, pixel_rays
from service.geometry.clouds import centre_cloud
from service.geometry.rotations import check_transform, invert_transform, rpy_to_matrix
from service.typed import BoolArray, Float64Array, IntArray

NO_HIT = -1
"""``hit_id`` of a pixel whose ray hit nothing."""

TABLE_ID = 0
"""``hit_id`` of a pixel that sees the table; mesh ``i`` of a scene has ``hit_id`` i + 1."""

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
"""Mesh file types :func:`load_object_mesh` reads directly (besides ``.urdf``)."""

DEFAULT_TABLE_SIZE = 2.0
"""Edge length [m] of the square table around the objects."""

_TABLE_THICKNESS = 0.02  # [m]; only its top face (z = 0) is ever seen from above


@dataclass(frozen=True)
class DepthNoise:
    """Axial depth noise of a structured-light / stereo depth camera, plus pixel dropout.

    Each hit's depth z is replaced by ``z + N(0, sigma(z)²)`` with
    ``sigma(z) = sigma_base + sigma_quadratic · (z − reference_depth)²`` [m], moving the point
    along its pixel's ray (the pixel stays the same). The quadratic law and its 0.0019 m/m²
    coefficient are the Kinect axial-noise model of Nguyen, Izadi and Lovell, "Modeling Kinect
    sensor noise for improved 3D reconstruction and tracking" (3DIMPVT 2012), valid for surface
    angles under about 60°; their constant term is 1.2 mm, rounded here to 1 mm, about the
    RMS error of a RealSense D4xx at 0.5–1 m. Each pixel is then dropped (no return) with
    probability ``dropout``.

    Attributes:
        sigma_base: Noise at ``reference_depth`` [m], >= 0.
        sigma_quadratic: Growth [m / m²] with the squared distance from ``reference_depth``.
        reference_depth: Depth of least noise [m].
        dropout: Probability in [0, 1) that a pixel returns nothing.

    Raises:
        InvalidInput: A negative or non-finite parameter, or ``dropout`` outside [0, 1).
    """

    sigma_base: float = 0.001
    sigma_quadratic: float = 0.0019
    reference_depth: float = 0.4
    dropout: float = 0.0

    def __post_init__(self) -> None:
        for name in ("sigma_base", "sigma_quadratic", "reference_depth", "dropout"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise InvalidInput(f"{name}: must be finite and >= 0, got {value!r}", field=name)
        if self.dropout >= 1.0:
            raise InvalidInput("dropout: must be below 1", field="dropout")

    @classmethod
    def none(cls) -> DepthNoise:
        """A noise model that changes nothing (exact, complete depth)."""
        return cls(sigma_base=0.0, sigma_quadratic=0.0, dropout=0.0)

    @property
    def is_zero(self) -> bool:
        """True when this model neither perturbs nor drops anything."""
        return self.sigma_base == 0 and self.sigma_quadratic == 0 and self.dropout == 0

    def sigma(self, depth: ArrayLike) -> Float64Array:
        """Standard deviation [m] of the depth noise at ``depth`` [m] (any shape)."""
        z = np.asarray(depth, dtype=np.float64)
        result: Float64Array = (
            self.sigma_base + self.sigma_quadratic * (z - self.reference_depth) ** 2
        )
        return result


@dataclass(frozen=True)
class DepthImage:
    """A rendered depth image with per-pixel hit information.

    Attributes:
        depth: (H, W) float [m], camera z of each pixel's hit, noise applied; 0 = no return.
        hit_id: (H, W) int32: :data:`NO_HIT`, :data:`TABLE_ID`, or i + 1 for scene mesh i.
        face_index: (H, W) int64, the hit triangle's index in its own mesh; −1 = none.
        points_camera: (H, W, 3) float [m], each pixel's hit in the camera optical frame
            (noise applied); zeros where there is no return.
        normals_camera: (H, W, 3) float, unit face normals of the hit triangles, flipped to
            face the camera (``dot(n, −ray) > 0``); zeros where there is no return.
    """

    depth: Float64Array
    hit_id: IntArray
    face_index: IntArray
    points_camera: Float64Array
    normals_camera: Float64Array

    @property
    def valid(self) -> BoolArray:
        """(H, W) bool, True where the pixel has a return."""
        mask: BoolArray = self.hit_id != NO_HIT
        return mask


@dataclass(frozen=True)
class RenderedView:
    """One partial view of one object: its visible points, seen from one camera.

    Attributes:
        points_camera: (N, 3) float [m], the object's visible points in the camera optical
            frame (x right, y down, z forward), noise applied; segmented by the renderer's
            per-pixel labels, so no table point is included.
        normals_camera: (N, 3) float, unit normals of the hit triangles in the camera frame,
            oriented toward the camera (``dot(n, −p) > 0`` for a noise-free point p).
        pixels: (N, 2) int64, the pixel (u = column, v = row) of each point.
        table_points_camera: (M, 3) float [m], the visible table points in the camera frame.
        T_world_camera: (4, 4) float, the camera pose.
        T_world_object: (4, 4) float, the object pose (mesh frame to world).
        depth: (H, W) float [m], the full depth image (object and table); 0 = no return.
        hit_id: (H, W) int32, :data:`NO_HIT`, :data:`TABLE_ID` or 1 (the object).
        intrinsics: The camera.
    """

    points_camera: Float64Array
    normals_camera: Float64Array
    pixels: IntArray
    table_points_camera: Float64Array
    T_world_camera: Float64Array
    T_world_object: Float64Array
    depth: Float64Array
    hit_id: IntArray
    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics)

    @property
    def points_world(self) -> Float64Array:
        """(N, 3) float [m], the object points in the world frame."""
        rotation, translation = self.T_world_camera[:3, :3], self.T_world_camera[:3, 3]
        result: Float64Array = self.points_camera @ rotation.T + translation
        return result

    @property
    def points_object(self) -> Float64Array:
        """(N, 3) float [m], the object points in the object (mesh) frame."""
        T_object_camera = invert_transform(self.T_world_object) @ self.T_world_camera
        rotation, translation = T_object_camera[:3, :3], T_object_camera[:3, 3]
        result: Float64Array = self.points_camera @ rotation.T + translation
        return result

    def centred(self) -> tuple[Float64Array, Float64Array]:
        """The object points in the object-centroid frame and ``T_camera_centroid``.

        See :func:`service.geometry.clouds.centre_cloud`; raises InvalidPointCloud when the
        view holds no object point.
        """
        return centre_cloud(self.points_camera)


def load_object_mesh(path: str | Path) -> trimesh.Trimesh:
    """Load an object as one triangle mesh in its own frame [m].

    Arguments:
        path: A mesh file (``.obj``, ``.stl``, ``.ply``, ...) or a URDF. For a URDF the first
            ``<visual>`` mesh (in document order) is used, with its ``scale`` and
            ``<origin>`` applied, so the result is in the link frame PyBullet uses; when no
            visual mesh file exists the first ``<collision>`` mesh is used instead. Mesh
            file names are relative to the URDF (``package://pkg/`` and ``file://`` prefixes
            are stripped).

    Returns:
        The mesh; vertices in metres, as stored (no unit conversion).

    Raises:
        InvalidInput: Missing or unreadable file, unsupported type, a URDF without a usable
            mesh, or an empty mesh (``field="path"``).
    """
    path_ = Path(path)
    if not path_.is_file():
        raise InvalidInput(f"path: no such file {str(path_)!r}", field="path")
    suffix = path_.suffix.lower()
    if suffix == ".urdf":
        return _load_urdf_mesh(path_)
    if suffix not in MESH_SUFFIXES:
        raise InvalidInput(
            f"path: unsupported file type {suffix!r}; use .urdf or one of {MESH_SUFFIXES}",
            field="path",
        )
    return _load_mesh_file(path_)


def _load_mesh_file(path: Path) -> trimesh.Trimesh:
    """Read a mesh file and flatten any scene into one Trimesh."""
    try:
        loaded = trimesh.load(str(path), force="mesh")
    except Exception as error:  # trimesh raises many types for bad files
        message = f"path: cannot read mesh {str(path)!r} ({error})"
        raise InvalidInput(message, field="path") from error
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InvalidInput(f"path: {str(path)!r} holds no triangles", field="path")
    mesh: trimesh.Trimesh = loaded
    return mesh


def _load_urdf_mesh(path: Path) -> trimesh.Trimesh:
    """The first visual (else collision) mesh of a URDF, scaled and placed in its link frame."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as error:
        raise InvalidInput(f"path: invalid URDF XML ({error})", field="path") from error
    for tag in ("visual", "collision"):
        for element in root.iter(tag):
            mesh_element = element.find("geometry/mesh")
            if mesh_element is None or not mesh_element.get("filename"):
                continue
            mesh_path = _resolve_urdf_filename(path.parent, mesh_element.get("filename", ""))
            if mesh_path is None:
                continue
            mesh = _load_mesh_file(mesh_path).copy()
            scale = _parse_floats(mesh_element.get("scale", "1 1 1"), "scale", path)
            mesh.apply_transform(np.diag([*np.broadcast_to(scale, 3), 1.0]))
            mesh.apply_transform(_urdf_origin(element.find("origin"), path))
            return mesh
    raise InvalidInput(
        f"path: URDF {str(path)!r} has no <visual> or <collision> mesh file that exists",
        field="path",
    )


def _resolve_urdf_filename(base: Path, filename: str) -> Path | None:
    """The existing file a URDF mesh ``filename`` names, relative to ``base``; None if none."""
    name = filename.removeprefix("file://")
    candidates = [base / name]
    if name.startswith("package://"):
        # package://<pkg>/<rest>: no ROS package path here, so try <rest> and the bare name.
        rest = name.removeprefix("package://").partition("/")[2]
        candidates = [base / rest, base / Path(rest).name]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return None


def _parse_floats(text: str, what: str, path: Path) -> Float64Array:
    """Whitespace-separated floats of a URDF attribute (1 or 3 values)."""
    try:
        values = np.array([float(token) for token in text.split()])
    except ValueError as error:
        raise InvalidInput(f"path: bad {what} {text!r} in {str(path)!r}", field="path") from error
    if values.size not in (1, 3) or not np.all(np.isfinite(values)):
        raise InvalidInput(f"path: bad {what} {text!r} in {str(path)!r}", field="path")
    return values


def _urdf_origin(origin: ET.Element | None, path: Path) -> Float64Array:
    """(4, 4) transform of a URDF ``<origin xyz rpy>`` (identity when absent)."""
    transform = np.eye(4)
    if origin is None:
        return transform
    xyz = _parse_floats(origin.get("xyz", "0 0 0"), "origin xyz", path)
    rpy = _parse_floats(origin.get("rpy", "0 0 0"), "origin rpy", path)
    transform[:3, :3] = rpy_to_matrix(*np.broadcast_to(rpy, 3))
    transform[:3, 3] = np.broadcast_to(xyz, 3)
    return transform


def place_on_table(
    mesh: trimesh.Trimesh,
    *,
    yaw: float = 0.0,
    xy: Sequence[float] | ArrayLike = (0.0, 0.0),
    rotation: ArrayLike | None = None,
) -> tuple[trimesh.Trimesh, Float64Array]:
    """Rest an object on the table: rotate it, then lift it so its lowest point is at z = 0.

    Arguments:
        mesh: The object in its own frame [m].
        yaw: Rotation [rad] about world +z.
        xy: (2,) world x, y [m] of the object frame's origin.
        rotation: Optional (3, 3) resting orientation applied before the yaw (e.g. lying on
            its side); default upright as modelled.

    Returns:
        mesh_in_world: A transformed copy of ``mesh`` (the input is not modified).
        T_world_object: (4, 4) float, rotation ``Rz(yaw) @ rotation``, translation
            ``(x, y, −min z of the rotated mesh)`` [m].

    Raises:
        InvalidInput: Non-finite ``yaw``/``xy``, or ``rotation`` not a rotation matrix.
    """
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InvalidInput("mesh: must be a non-empty trimesh.Trimesh", field="mesh")
    if not math.isfinite(yaw):
        raise InvalidInput("yaw: must be finite", field="yaw")
    xy_ = np.asarray(xy, dtype=np.float64)
    if xy_.shape != (2,) or not np.all(np.isfinite(xy_)):
        raise InvalidInput("xy: expected 2 finite numbers", field="xy")
    resting = np.eye(4)
    if rotation is not None:
        matrix = np.asarray(rotation, dtype=np.float64)
        if matrix.shape != (3, 3):
            raise InvalidInput("rotation: expected a (3, 3) rotation matrix", field="rotation")
        resting[:3, :3] = matrix
        try:
            check_transform(resting, name="rotation")
        except InvalidInput as error:
            raise InvalidInput("rotation: not a rotation matrix", field="rotation") from error
    transform = np.eye(4)
    transform[:3, :3] = rpy_to_matrix(0.0, 0.0, yaw) @ resting[:3, :3]
    lowest = float((mesh.vertices @ transform[:3, :3].T)[:, 2].min())
    transform[:3, 3] = [xy_[0], xy_[1], -lowest]
    placed = mesh.copy()
    placed.apply_transform(transform)
    return placed, transform


def table_mesh(
    center_xy: Sequence[float] | ArrayLike = (0.0, 0.0), size: float = DEFAULT_TABLE_SIZE
) -> trimesh.Trimesh:
    """The table: a ``size`` × ``size`` box [m] whose top face is the plane z = 0.

    Arguments:
        center_xy: (2,) world x, y of the table's centre [m].
        size: Edge length [m], > 0.
    """
    if not (math.isfinite(size) and size > 0):
        raise InvalidInput("size: must be positive", field="size")
    box: trimesh.Trimesh = trimesh.creation.box(extents=(size, size, _TABLE_THICKNESS))
    centre = np.asarray(center_xy, dtype=np.float64)
    box.apply_translation([centre[0], centre[1], -_TABLE_THICKNESS / 2.0])
    return box


@dataclass(frozen=True)
class _Hits:
    """First hits of a ray cast, one row per ray that hit something (internal)."""

    ray: IntArray  # (M,) pixel index v·W + u
    hit_id: IntArray  # (M,) TABLE_ID or mesh index + 1
    face: IntArray  # (M,) face index within its own mesh
    points_camera: Float64Array  # (M, 3) [m], noise applied
    normals_camera: Float64Array  # (M, 3) unit, facing the camera


@functools.lru_cache(maxsize=8)
def _pixel_rays_cached(intrinsics: CameraIntrinsics) -> Float64Array:
    """:func:`pixel_rays`, computed once per camera (read-only): it is the same every frame."""
    rays = pixel_rays(intrinsics)
    rays.setflags(write=False)
    return rays


def _unit_face_normals(vertices: Float64Array, faces: IntArray) -> Float64Array:
    """(F, 3) unit normals of triangles by the right-hand rule; zero for degenerate ones."""
    triangles = vertices[faces]
    normals = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    result: Float64Array = normals / np.maximum(lengths, 1e-300)
    return result


def _intersector(mesh: trimesh.Trimesh) -> object:
    """Embree's ray intersector for ``mesh``; trimesh's slow pure-numpy one without embreex."""
    if trimesh.ray.has_embree:
        from trimesh.ray import ray_pyembree

        return ray_pyembree.RayMeshIntersector(mesh)
    warnings.warn(
        "embreex is not installed: ray casting falls back to trimesh's ray_triangle, about "
        "200x slower (install embreex)",
        RuntimeWarning,
        stacklevel=3,
    )
    from trimesh.ray import ray_triangle

    return ray_triangle.RayMeshIntersector(mesh)  # type: ignore[no-untyped-call]


def _cast(
    meshes: Sequence[trimesh.Trimesh],
    T_world_camera: Float64Array,
    intrinsics: CameraIntrinsics,
    *,
    include_table: bool,
    table_size: float,
    noise: DepthNoise,
    seed: int,
) -> _Hits:
    """Cast one ray per pixel into the world-frame ``meshes`` (+ table); first hits only."""
    parts = list(meshes)
    ids = [index + 1 for index in range(len(parts))]
    if include_table:
        bounds = np.vstack([part.bounds for part in parts])
        centre = (bounds.min(axis=0) + bounds.max(axis=0))[:2] / 2.0
        parts.append(table_mesh(centre, table_size))
        ids.append(TABLE_ID)
    # One scene of all parts, so one embree BVH resolves occlusion between them.
    offsets = np.cumsum([0] + [len(part.vertices) for part in parts])
    vertices = np.vstack([np.asarray(part.vertices, dtype=np.float64) for part in parts])
    faces = np.vstack(
        [
            np.asarray(part.faces, dtype=np.int64) + offset
            for part, offset in zip(parts, offsets[:-1], strict=True)
        ]
    )
    face_owner = np.concatenate([np.full(len(part.faces), i) for i, part in enumerate(parts)])
    face_start = np.cumsum([0] + [len(part.faces) for part in parts])
    scene = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)

    rotation, origin = T_world_camera[:3, :3], T_world_camera[:3, 3]
    rays_camera = _pixel_rays_cached(intrinsics)
    rays_world = rays_camera @ rotation.T
    origins = np.broadcast_to(origin, rays_world.shape)
    first = _intersector(scene).intersects_first(origins, rays_world)  # type: ignore[attr-defined]
    first = np.asarray(first, dtype=np.int64)
    # Embree only says which triangle each ray hits first; the hit point is the exact float64
    # ray-plane intersection with that triangle (what trimesh's intersects_location computes,
    # without its per-call overhead, which was most of the render time).
    face_normals = _unit_face_normals(vertices, faces)
    hit_rays = np.flatnonzero(first >= 0)
    hit_faces = first[hit_rays]
    normals_world = face_normals[hit_faces]
    directions_world = rays_world[hit_rays]
    denominator = np.einsum("ni,ni->n", normals_world, directions_world)
    # Rays grazing a triangle's plane have no stable intersection: drop them (as trimesh does).
    stable = np.abs(denominator) > 1e-9
    ray, face = hit_rays, hit_faces
    if not stable.all():  # rare: skip three 300k-row copies in the common case
        ray, face = hit_rays[stable], hit_faces[stable]
        normals_world, denominator = normals_world[stable], denominator[stable]
    to_plane = vertices[faces[face, 0]] - origin
    ranges = np.einsum("ni,ni->n", normals_world, to_plane) / denominator
    directions = rays_camera[ray]
    depth = ranges * directions[:, 2]
    rng = np.random.default_rng(seed)
    if not noise.is_zero:
        noisy = depth + rng.normal(size=depth.shape) * noise.sigma(depth)
        # A Gaussian tail can put a point behind the camera; a real sensor never reports that.
        depth = np.maximum(noisy, 1e-6)
    points_camera = directions * (depth / directions[:, 2])[:, None]
    normals_camera = normals_world @ rotation  # world -> camera: R^T n, in row-vector form
    backward = np.einsum("ni,ni->n", normals_camera, directions) > 0
    normals_camera[backward] *= -1.0

    owner = face_owner[face]
    hits = _Hits(
        ray=ray,
        hit_id=np.asarray(ids, dtype=np.int32)[owner],
        face=face - face_start[owner],
        points_camera=points_camera,
        normals_camera=normals_camera,
    )
    if noise.dropout == 0:
        return hits
    keep = rng.random(len(ray)) >= noise.dropout
    return _Hits(
        ray=hits.ray[keep],
        hit_id=hits.hit_id[keep],
        face=hits.face[keep],
        points_camera=hits.points_camera[keep],
        normals_camera=hits.normals_camera[keep],
    )


def _as_meshes(meshes: trimesh.Trimesh | Sequence[trimesh.Trimesh]) -> list[trimesh.Trimesh]:
    """Validate the scene: one or more non-empty meshes."""
    listed = [meshes] if isinstance(meshes, trimesh.Trimesh) else list(meshes)
    if not listed or not all(
        isinstance(item, trimesh.Trimesh) and len(item.faces) > 0 for item in listed
    ):
        raise InvalidInput("meshes: expected one or more non-empty trimesh meshes", field="meshes")
    return listed


def render_depth(
    meshes: trimesh.Trimesh | Sequence[trimesh.Trimesh],
    T_world_camera: ArrayLike,
    intrinsics: CameraIntrinsics | None = None,
    *,
    include_table: bool = True,
    table_size: float = DEFAULT_TABLE_SIZE,
    noise: DepthNoise | None = None,
    seed: int = 0,
) -> DepthImage:
    """Render the depth image of world-frame meshes (and the table) from one camera.

    Arguments:
        meshes: One mesh or a sequence, already in the world frame [m].
        T_world_camera: (4, 4) camera pose, optical convention.
        intrinsics: The camera; default :class:`CameraIntrinsics` (640×480, 64° FOV).
        include_table: Add the table (top face z = 0) under the meshes.
        table_size: Edge length of the table [m].
        noise: Depth noise; default none (exact depth).
        seed: Seed of the noise (equal seeds give equal images).

    Returns:
        :class:`DepthImage` with depth [m], hit ids (:data:`TABLE_ID`, mesh i → i + 1),
        face indices, camera-frame points and camera-facing normals per pixel.

    Raises:
        InvalidInput: Bad meshes or a ``T_world_camera`` that is not a rigid (4, 4) transform.
    """
    camera = intrinsics if intrinsics is not None else CameraIntrinsics()
    hits = _cast(
        _as_meshes(meshes),
        check_transform(T_world_camera, name="T_world_camera"),
        camera,
        include_table=include_table,
        table_size=table_size,
        noise=noise if noise is not None else DepthNoise.none(),
        seed=seed,
    )
    shape = (camera.height, camera.width)
    pixels = camera.height * camera.width
    depth = np.zeros(pixels)
    hit_id = np.full(pixels, NO_HIT, dtype=np.int32)
    face_index = np.full(pixels, -1, dtype=np.int64)
    points = np.zeros((pixels, 3))
    normals = np.zeros((pixels, 3))
    depth[hits.ray] = hits.points_camera[:, 2]
    hit_id[hits.ray] = hits.hit_id
    face_index[hits.ray] = hits.face
    points[hits.ray] = hits.points_camera
    normals[hits.ray] = hits.normals_camera
    return DepthImage(
        depth=depth.reshape(shape),
        hit_id=hit_id.reshape(shape),
        face_index=face_index.reshape(shape),
        points_camera=points.reshape(*shape, 3),
        normals_camera=normals.reshape(*shape, 3),
    )


def render_partial_view(
    mesh: trimesh.Trimesh,
    T_world_camera: ArrayLike,
    intrinsics: CameraIntrinsics | None = None,
    *,
    T_world_object: ArrayLike | None = None,
    noise: DepthNoise | None = None,
    seed: int = 0,
    include_table: bool = True,
    table_size: float = DEFAULT_TABLE_SIZE,
) -> RenderedView:
    """Render one partial view of an object on the table and segment the object's points.

    Typical use::

        mesh = load_object_mesh("YcbBanana/model.urdf")
        _, T_world_object = place_on_table(mesh, yaw=0.3)
        poses = camera_poses_around(T_world_object[:3, 3], 8, seed=1)
        view = render_partial_view(mesh, poses[0], T_world_object=T_world_object, seed=1)

    Arguments:
        mesh: The object in its own frame [m].
        T_world_camera: (4, 4) camera pose, optical convention (x right, y down, z forward).
        intrinsics: The camera; default :class:`CameraIntrinsics` (640×480, 64° FOV).
        T_world_object: (4, 4) object pose; default identity (``mesh`` already in the world).
        noise: Depth noise; default ``DepthNoise()`` (Kinect-style, no dropout). Pass
            ``DepthNoise.none()`` for exact points on the surface.
        seed: Seed of the noise.
        include_table: Add the table (top face z = 0); it occludes and yields table points.
        table_size: Edge length of the table [m].

    Returns:
        :class:`RenderedView`; the object's points are segmented with the renderer's labels
        (exact), the table's are returned apart. The view may hold no object point when the
        object is outside the image.

    Raises:
        InvalidInput: Bad mesh or transforms.
    """
    camera = intrinsics if intrinsics is not None else CameraIntrinsics()
    T_wc = check_transform(T_world_camera, name="T_world_camera")
    T_wo = (
        np.eye(4)
        if T_world_object is None
        else check_transform(T_world_object, name="T_world_object")
    )
    placed = _as_meshes(mesh)[0].copy()
    placed.apply_transform(T_wo)
    hits = _cast(
        [placed],
        T_wc,
        camera,
        include_table=include_table,
        table_size=table_size,
        noise=noise if noise is not None else DepthNoise(),
        seed=seed,
    )
    pixels = camera.height * camera.width
    depth = np.zeros(pixels)
    hit_id = np.full(pixels, NO_HIT, dtype=np.int32)
    depth[hits.ray] = hits.points_camera[:, 2]
    hit_id[hits.ray] = hits.hit_id
    is_object = hits.hit_id == 1
    ray = hits.ray[is_object]
    return RenderedView(
        points_camera=hits.points_camera[is_object],
        normals_camera=hits.normals_camera[is_object],
        pixels=np.stack([ray % camera.width, ray // camera.width], axis=1),
        table_points_camera=hits.points_camera[hits.hit_id == TABLE_ID],
        T_world_camera=T_wc,
        T_world_object=T_wo,
        depth=depth.reshape(camera.height, camera.width),
        hit_id=hit_id.reshape(camera.height, camera.width),
        intrinsics=camera,
    )
