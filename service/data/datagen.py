"""The training dataset: partial views of each object plus simulated, labelled heuristic grasps.

Per object (method doc §12, our simulator):

1. **Rest pose.** The object is spawned upright at the world origin on the table and settles
   under gravity in the trial world (:class:`service.sim.trial.TrialWorld`); its settled pose
   ``T_world_object`` is where the views are rendered and the grasps executed.
2. **Views.** ``K`` cameras around the object (:func:`~service.geometry.camera.
   camera_poses_around`) ray-cast partial views with depth noise
   (:func:`~service.geometry.render.render_partial_view`); each cloud is optionally
   voxel-thinned and capped, then centred: the *centroid frame* has its origin at the cloud's
   mean and the camera's optical axes (x right, y down, z forward).
3. **Grasps.** ``M`` heuristic grasps (:func:`~service.data.heuristic.sample_heuristic_grasps`,
   default settings) are drawn from the **union of the K stored views expressed in the object
   frame** (their camera-facing normals are outward on the visible surface), so every grasp
   approaches a surface some camera saw. With ``reject_collisions`` (the CLI's default) the
   sampler discards candidates whose hand overlaps the cloud or the table (the plane z = 0
   expressed in the object frame at the settled pose) and may return fewer than ``M``; an
   object without any collision-free candidate is stored with zero grasps and a note.
4. **Labels.** Every grasp runs the lift test (:mod:`service.sim.trial`): ``success``,
   ``failure`` (executed, not lifted) or ``collision`` (the placed hand overlaps the object or
   table; rejected by the placement check without simulating).

Grasps are stored once per object in the object frame, with the per-view transforms (the
original's layout: mesh-frame grasps plus mesh -> centroid transforms), so a grasp maps into
any view's centroid frame by ``T_centroid_palm = T_centroid_object @ T_object_palm`` with
``T_centroid_object = inv(T_camera_centroid) @ inv(T_world_camera) @ T_world_object``
(:func:`load_example`).

Everything is deterministic from the dataset seed: each object draws its camera, noise and
grasp seeds from ``SeedSequence(seed, spawn_key=(crc32(object_id),))``, independent of the
order, the number of processes and the machine that simulates it. Files are written through a
temporary name and renamed; an object's ``done.json`` is written last, so an interrupted run
resumes by redoing only the objects without a valid marker. The on-disk format is described
in ``docs/data.md`` ("The dataset"); :data:`SCHEMA_VERSION` is bumped on any incompatible
change.

Trials run either in local processes (one PyBullet world per object, ``workers`` processes) or
through the sim job queue (``docs/sim-queue.md``): each object's grasps become ``validate``
jobs with the object sent inline, so workers on many machines share one generation run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import itertools
import json
import math
import multiprocessing
import os
import time
import zipfile
import zlib
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, get_args

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from service.data.heuristic import HeuristicSettings, sample_heuristic_grasps
from service.data.model_sampler import ModelSamplerSettings
from service.data.objects import SPLITS, Manifest, ObjectSpec, load_manifest, object_path
from service.errors import GraspServiceError, InvalidInput
from service.geometry.camera import (
    DEFAULT_DISTANCE,
    DEFAULT_ELEVATION,
    DEFAULT_HEIGHT,
    DEFAULT_HORIZONTAL_FOV,
    DEFAULT_WIDTH,
    CameraIntrinsics,
    camera_poses_around,
)
from service.geometry.clouds import CENTROID_FRAME, centre_cloud
from service.geometry.grasps import GraspBatch
from service.geometry.render import DepthNoise, load_object_mesh, render_partial_view
from service.geometry.rotations import invert_transform
from service.hand.joints import JOINT_NAMES_15
from service.sim.messages import MAX_GRASPS, MAX_TIMEOUT_S
from service.sim.trial import FailureReason, TrialSettings
from service.typed import BoolArray, Float32Array, Float64Array, IntArray
from service.types import SceneSpec

if TYPE_CHECKING:
    from service.sim.queue import QueueSettings

SCHEMA_VERSION = 1
"""Version of the on-disk layout (``dataset.json``, ``done.json``, the ``.npz`` keys)."""

GENERATOR_VERSION = 1
"""Bumped whenever the generation procedure changes the data for equal settings."""

LABELS: tuple[str, ...] = ("success", "failure", "collision")
"""Trial labels; ``grasps.npz["label"]`` holds indices into this tuple."""

FAILURE_REASONS: tuple[str, ...] = tuple(get_args(FailureReason))
"""Failure reasons; ``grasps.npz["failure_reason"]`` holds indices into this (-1 = none)."""

DATASET_FILE = "dataset.json"
GRASPS_FILE = "grasps.npz"
DONE_FILE = "done.json"

DEFAULT_VIEWS = 20
"""Views per object (the original rendered 50; see "Sizing" in ``docs/data.md``)."""

DEFAULT_GRASPS = 1200
"""Heuristic grasps per object (see "Sizing" in ``docs/data.md``)."""

MIN_VIEW_POINTS = 50
"""A view with fewer object points than this is an error (the camera missed the object)."""

_CROP_MARGIN_PX = 2
"""Pixels added around the object's projected bounding box when cropping the ray cast."""

_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
"""Fixed time stamp of ``.npz`` members, so equal arrays give byte-identical files."""


def view_file(view: int) -> str:
    """File name of view ``view`` of an object, ``view_007.npz``."""
    return f"view_{view:03d}.npz"


# ----------------------------------------------------------------------------- settings


class ViewSettings(BaseModel):
    """How the partial views are rendered and stored (immutable)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    count: int = Field(default=DEFAULT_VIEWS, ge=1, le=1000)
    """Views K per object."""
    distance_m: tuple[float, float] = DEFAULT_DISTANCE
    """(min, max) camera distance from the centre of the object's bounds [m]."""
    elevation_rad: tuple[float, float] = DEFAULT_ELEVATION
    """(min, max) camera elevation above the horizontal [rad]."""
    width_px: int = Field(default=DEFAULT_WIDTH, ge=1)
    """Image width [px]."""
    height_px: int = Field(default=DEFAULT_HEIGHT, ge=1)
    """Image height [px]."""
    horizontal_fov_rad: float = Field(default=DEFAULT_HORIZONTAL_FOV, gt=0.0, lt=math.pi)
    """Horizontal field of view [rad]; square pixels, centred principal point."""
    noise_sigma_base_m: float = Field(default=DepthNoise.sigma_base, ge=0.0)
    """Depth noise at the reference depth [m] (:class:`~service.geometry.render.DepthNoise`)."""
    noise_sigma_quadratic: float = Field(default=DepthNoise.sigma_quadratic, ge=0.0)
    """Growth of the depth noise with the squared distance from the reference depth [m/m²]."""
    noise_reference_depth_m: float = Field(default=DepthNoise.reference_depth, ge=0.0)
    """Depth of least noise [m]."""
    noise_dropout: float = Field(default=DepthNoise.dropout, ge=0.0, lt=1.0)
    """Probability that a pixel returns nothing."""
    voxel_size_m: float = Field(default=0.0, ge=0.0)
    """Keep one point per voxel of this edge [m] (the first in pixel order); 0 keeps all."""
    max_points: int = Field(default=0, ge=0)
    """Keep at most this many points per view (a seeded random subset, in pixel order);
    0 keeps all. Applied after ``voxel_size_m``."""

    @model_validator(mode="after")
    def _ranges(self) -> ViewSettings:
        for name in ("distance_m", "elevation_rad"):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"{name}: min must not exceed max")
        if self.distance_m[0] <= 0.0:
            raise ValueError("distance_m: must be positive")
        if not -math.pi / 2 < self.elevation_rad[0] <= self.elevation_rad[1] < math.pi / 2:
            raise ValueError("elevation_rad: must lie in (-pi/2, pi/2)")
        return self

    def intrinsics(self) -> CameraIntrinsics:
        """The camera."""
        return CameraIntrinsics.from_fov(self.width_px, self.height_px, self.horizontal_fov_rad)

    def noise(self) -> DepthNoise:
        """The depth noise model."""
        return DepthNoise(
            sigma_base=self.noise_sigma_base_m,
            sigma_quadratic=self.noise_sigma_quadratic,
            reference_depth=self.noise_reference_depth_m,
            dropout=self.noise_dropout,
        )


class DatagenSettings(BaseModel):
    """Everything that determines the data (immutable); stored in ``dataset.json``.

    Which objects are generated (splits, limit) and how (processes, queue) are not settings:
    they change what is in the folder or how fast, never the content of an object.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    seed: int = Field(default=0, ge=0, lt=2**63)
    """Dataset seed; each object derives its own seeds from it and its id."""
    grasps: int = Field(default=DEFAULT_GRASPS, ge=1, le=100_000)
    """Heuristic grasps M per object, all simulated."""
    views: ViewSettings = Field(default_factory=ViewSettings)
    """Rendering and storage of the partial views."""
    heuristic: HeuristicSettings = Field(default_factory=HeuristicSettings)
    """The grasp sampler's settings (its defaults unless given)."""
    trial: TrialSettings = Field(default_factory=TrialSettings)
    """The lift test's settings (its defaults unless given)."""
    reject_collisions: bool = False
    """Sample with the sampler's ``reject_collisions`` and the table as ``support_plane``
    (:func:`sampler_settings`): fewer than ``grasps`` grasps per object may be stored. False
    here so that a ``dataset.json`` from before the field reads as what made it;
    :func:`make_settings` and the CLI default to True."""
    sampler: ModelSamplerSettings | None = None
    """None: the heuristic samples the grasps. Else a served model samples
    ``sampler.samples_per_view`` grasps on every view and its collision-free ones are
    simulated (:mod:`service.data.model_sampler`); ``grasps``, ``heuristic`` and
    ``reject_collisions`` are then unused."""

    def digest(self) -> str:
        """sha256 over the generator and schema versions and every setting.

        ``reject_collisions=False`` is left out of the hashed settings, so datasets made
        before the field existed keep their digest (and resume with it off).
        """
        exclude: dict[str, Any] = {} if self.reject_collisions else {"reject_collisions": True}
        # The same for ``sampler=None`` (heuristic datasets keep their digest); a model's
        # location on disk is not part of what it makes.
        exclude["sampler"] = True if self.sampler is None else {"model_dir"}
        payload = {
            "schema_version": SCHEMA_VERSION,
            "generator_version": GENERATOR_VERSION,
            "settings": self.model_dump(mode="json", exclude=exclude),
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def make_settings(
    *,
    seed: int = 0,
    views: int = DEFAULT_VIEWS,
    grasps: int = DEFAULT_GRASPS,
    max_points: int = 0,
    voxel_size_m: float = 0.0,
    reject_collisions: bool = True,
    sampler: ModelSamplerSettings | None = None,
) -> DatagenSettings:
    """Validated settings from the command-line knobs (the rest at their defaults).

    Raises:
        InvalidInput: A value out of range; ``field`` names it (``seed``, ``views``,
            ``grasps``, ``max_points``, ``voxel_size_m``).
    """
    try:
        view_settings = ViewSettings(count=views, max_points=max_points, voxel_size_m=voxel_size_m)
        return DatagenSettings(
            seed=seed,
            grasps=grasps,
            views=view_settings,
            reject_collisions=bool(reject_collisions),
            sampler=sampler,
        )
    except ValidationError as error:
        location = error.errors()[0]["loc"]
        name = str(location[-1]) if location else "settings"
        field = "views" if name == "count" else name  # ViewSettings.count is the views knob
        raise InvalidInput(f"{field}: {error.errors()[0]['msg']}", field=field) from error


# ------------------------------------------------------------------------ file helpers


def _write_atomic(path: Path, data: bytes) -> None:
    """Write via a temporary file and rename, so an interrupted run leaves no half file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_bytes(data)
    os.replace(temporary, path)


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write a compressed ``.npz`` atomically and byte-reproducibly (fixed member dates).

    ``numpy.load`` reads it; no array may hold Python objects (``allow_pickle=False``).
    """
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, array in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            with archive.open(info, "w", force_zip64=True) as handle:
                np.lib.format.write_array(handle, np.asarray(array), allow_pickle=False)
    _write_atomic(path, buffer.getvalue())


def _write_json(path: Path, model: BaseModel) -> None:
    """Sorted, indented JSON of a pydantic model, written atomically."""
    text = json.dumps(model.model_dump(mode="json"), indent=2, sort_keys=True) + "\n"
    _write_atomic(path, text.encode())


def _file_digest(path: Path) -> str:
    """sha256 of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ------------------------------------------------------------------------------- seeds


@dataclass(frozen=True)
class ObjectSeeds:
    """The seeds of one object, derived from the dataset seed and the object id.

    Attributes:
        cameras: Seed of :func:`~service.geometry.camera.camera_poses_around`.
        views: (K,) seeds of each view's depth noise and point subset.
        grasps: Seed of the heuristic sampler's generator.
    """

    cameras: int
    views: tuple[int, ...]
    grasps: int


def object_seeds(seed: int, object_id: str, views: int) -> ObjectSeeds:
    """Seeds of ``object_id`` for ``views`` views; independent of every other object."""
    sequence = np.random.SeedSequence(seed, spawn_key=(zlib.crc32(object_id.encode()),))
    cameras, noise, grasps = sequence.spawn(3)
    view_seeds = noise.generate_state(views, np.uint32)
    return ObjectSeeds(
        cameras=int(cameras.generate_state(1, np.uint32)[0]),
        views=tuple(int(value) for value in view_seeds),
        grasps=int(grasps.generate_state(1, np.uint32)[0]),
    )


# ------------------------------------------------------------------------------- views


@dataclass(frozen=True)
class ViewData:
    """One stored partial view (the content of ``view_<k>.npz``).

    Attributes:
        points: (N, 3) float32 [m], the object's visible points in the view's centroid frame
            (origin at their mean, camera optical axes: x right, y down, z forward).
        normals: (N, 3) float32, unit face normals facing the camera (outward on the visible
            surface), in the same orientation; stored as float16.
        T_camera_centroid: (4, 4) float64, pure translation by the centroid [m].
        T_world_camera: (4, 4) float64, camera pose (optical convention).
        T_world_object: (4, 4) float64, the object's settled pose.
        intrinsics: The full camera (the cast is cropped to the object; points are the same).
        rendered_points: Object points the camera saw, before thinning and capping.
    """

    points: Float32Array
    normals: Float32Array
    T_camera_centroid: Float64Array
    T_world_camera: Float64Array
    T_world_object: Float64Array
    intrinsics: CameraIntrinsics
    rendered_points: int

    @property
    def points_camera(self) -> Float32Array:
        """(N, 3) float32 [m], the stored points back in the camera optical frame (what a
        robot would send the server)."""
        centroid = self.T_camera_centroid[:3, 3]
        result: Float32Array = (self.points.astype(np.float64) + centroid).astype(np.float32)
        return result

    def camera_scene(self) -> SceneSpec:
        """The collision scene in the camera frame: the table plane (world z = 0, up +z) and
        the object's own cloud."""
        T_camera_world = invert_transform(self.T_world_camera)
        return SceneSpec(
            support_plane_point=T_camera_world[:3, 3].copy(),
            support_plane_normal=T_camera_world[:3, :3] @ np.array([0.0, 0.0, 1.0]),
            use_cloud=True,
        )

    @property
    def T_camera_object(self) -> Float64Array:
        """(4, 4) float64, object frame -> camera optical frame."""
        result: Float64Array = invert_transform(self.T_world_camera) @ self.T_world_object
        return result

    @property
    def T_centroid_object(self) -> Float64Array:
        """(4, 4) float64, object frame -> this view's centroid frame."""
        result: Float64Array = invert_transform(self.T_camera_centroid) @ self.T_camera_object
        return result


def _crop(
    camera: CameraIntrinsics, T_world_camera: Float64Array, corners_world: Float64Array
) -> CameraIntrinsics:
    """The sub-image holding the projection of the object's bounding box (plus a margin).

    The cropped camera casts exactly the full image's rays for those pixels (same focal
    lengths, principal point shifted by the crop's integer offset), about 10x fewer rays.
    """
    T_camera_world = invert_transform(T_world_camera)
    local = corners_world @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]
    if np.any(local[:, 2] <= 1e-3):  # the box reaches behind the camera: cast everything
        return camera
    u = camera.fx * local[:, 0] / local[:, 2] + camera.cx
    v = camera.fy * local[:, 1] / local[:, 2] + camera.cy
    u0 = int(np.clip(np.floor(u.min()) - _CROP_MARGIN_PX, 0, camera.width - 1))
    u1 = int(np.clip(np.ceil(u.max()) + _CROP_MARGIN_PX + 1, u0 + 1, camera.width))
    v0 = int(np.clip(np.floor(v.min()) - _CROP_MARGIN_PX, 0, camera.height - 1))
    v1 = int(np.clip(np.ceil(v.max()) + _CROP_MARGIN_PX + 1, v0 + 1, camera.height))
    return CameraIntrinsics(
        width=u1 - u0,
        height=v1 - v0,
        fx=camera.fx,
        fy=camera.fy,
        cx=camera.cx - u0,
        cy=camera.cy - v0,
    )


def _select_points(points: Float64Array, settings: ViewSettings, seed: int) -> IntArray:
    """Indices (ascending) of the points kept: one per voxel, then a seeded random cap."""
    index = np.arange(len(points))
    if settings.voxel_size_m > 0.0:
        keys = np.floor(points / settings.voxel_size_m).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        index = np.sort(first)
    if 0 < settings.max_points < len(index):
        rng = np.random.default_rng(seed)
        index = np.sort(rng.choice(index, size=settings.max_points, replace=False))
    return index


def _box_corners(mesh_vertices: Float64Array, T_world_object: Float64Array) -> Float64Array:
    """(8, 3) [m] corners of the world-frame bounding box of the placed object."""
    world = mesh_vertices @ T_world_object[:3, :3].T + T_world_object[:3, 3]
    bounds = np.stack([world.min(axis=0), world.max(axis=0)])  # (2, 3): low, high
    return np.array([bounds[list(pick), [0, 1, 2]] for pick in itertools.product((0, 1), repeat=3)])


def render_views(
    object_file: Path, T_world_object: Float64Array, settings: ViewSettings, seeds: ObjectSeeds
) -> list[ViewData]:
    """Render, thin and centre the K partial views of one object at its settled pose.

    Arguments:
        object_file: The object's URDF (or mesh), in its own frame [m].
        T_world_object: (4, 4) float, the settled object pose.
        settings: Views, camera, noise and point budget.
        seeds: The object's seeds (cameras, per-view noise).

    Returns:
        K :class:`ViewData`, in camera order.

    Raises:
        InvalidInput: A view sees fewer than :data:`MIN_VIEW_POINTS` object points.
    """
    mesh = load_object_mesh(object_file)
    corners = _box_corners(np.asarray(mesh.vertices, dtype=np.float64), T_world_object)
    poses = camera_poses_around(
        corners.mean(axis=0),
        settings.count,
        distance=settings.distance_m,
        elevation=settings.elevation_rad,
        seed=seeds.cameras,
    )
    camera, noise = settings.intrinsics(), settings.noise()
    views = []
    for k, (pose, seed) in enumerate(zip(poses, seeds.views, strict=True)):
        rendered = render_partial_view(
            mesh,
            pose,
            _crop(camera, pose, corners),
            T_world_object=T_world_object,
            noise=noise,
            seed=seed,
        )
        if len(rendered.points_camera) < MIN_VIEW_POINTS:
            raise InvalidInput(
                f"views: view {k} sees {len(rendered.points_camera)} object points, fewer "
                f"than {MIN_VIEW_POINTS}",
                field="views",
            )
        keep = _select_points(rendered.points_camera, settings, seed)
        centred, T_camera_centroid = centre_cloud(rendered.points_camera[keep])
        views.append(
            ViewData(
                points=centred.astype(np.float32),
                # float16 as stored, so what is sampled from is what the files hold
                normals=rendered.normals_camera[keep].astype(np.float16).astype(np.float32),
                T_camera_centroid=T_camera_centroid,
                T_world_camera=rendered.T_world_camera,
                T_world_object=np.asarray(T_world_object, dtype=np.float64),
                intrinsics=camera,
                rendered_points=len(rendered.points_camera),
            )
        )
    return views


def _intrinsics_array(camera: CameraIntrinsics) -> Float64Array:
    """(6,) float64: width, height [px], fx, fy, cx, cy [px]."""
    return np.array(
        [camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy],
        dtype=np.float64,
    )


def write_view(path: Path, view: ViewData) -> None:
    """Write one view as ``view_<k>.npz`` (keys in ``docs/data.md``)."""
    write_npz(
        path,
        {
            "points": view.points.astype(np.float32),
            "normals": view.normals.astype(np.float16),
            "T_camera_centroid": view.T_camera_centroid,
            "T_world_camera": view.T_world_camera,
            "T_world_object": view.T_world_object,
            "T_camera_object": view.T_camera_object,
            "T_centroid_object": view.T_centroid_object,
            "intrinsics": _intrinsics_array(view.intrinsics),
            "rendered_points": np.array(view.rendered_points, dtype=np.int64),
        },
    )


# ------------------------------------------------------------------------------ grasps


def table_plane(T_world_object: Float64Array) -> tuple[float, float, float, float]:
    """The table (world plane z = 0) in the object frame, as the sampler's ``support_plane``.

    With ``T_world_object = (R, t)``: ``up = R.T @ e_z`` and ``offset = -up @ (R.T @ t)``
    (= ``-t_z``); object-frame points ``p`` with ``up @ p < offset`` are below the table.
    """
    pose = np.asarray(T_world_object, dtype=np.float64)
    rotation, translation = pose[:3, :3], pose[:3, 3]
    up = rotation.T @ np.array([0.0, 0.0, 1.0])
    offset = -float(up @ (rotation.T @ translation))
    return (float(up[0]), float(up[1]), float(up[2]), offset)


def sampler_settings(settings: DatagenSettings, T_world_object: Float64Array) -> HeuristicSettings:
    """The sampler's settings for an object settled at ``T_world_object``.

    ``settings.heuristic`` as given; with ``settings.reject_collisions`` also
    ``reject_collisions=True`` and the table (:func:`table_plane`; none with
    ``trial.table=False``) as ``support_plane``.
    """
    if not settings.reject_collisions:
        return settings.heuristic
    plane = table_plane(T_world_object) if settings.trial.table else None
    return settings.heuristic.model_copy(update={"reject_collisions": True, "support_plane": plane})


def _no_grasps() -> GraspBatch:
    """An empty batch in the object frame."""
    return GraspBatch(
        np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros((0, len(JOINT_NAMES_15))), "object"
    )


def sample_object_grasps(
    views: Sequence[ViewData], count: int, settings: HeuristicSettings, seed: int
) -> GraspBatch:
    """Heuristic grasps on the union of the views, in the object frame.

    Arguments:
        views: The object's stored views.
        count: Grasps M >= 1.
        settings: The sampler's settings.
        seed: Seed of the sampler's generator.

    Returns:
        M grasps, ``frame_id="object"`` (fewer with ``settings.reject_collisions``).

    Raises:
        InvalidInput: With ``settings.reject_collisions``, no collision-free candidate at all
            (``field="settings"``).
    """
    points, normals = [], []
    for view in views:
        T_object_centroid = invert_transform(view.T_centroid_object)
        rotation, translation = T_object_centroid[:3, :3], T_object_centroid[:3, 3]
        points.append(view.points.astype(np.float64) @ rotation.T + translation)
        normals.append(view.normals.astype(np.float64) @ rotation.T)
    return sample_heuristic_grasps(
        np.vstack(points),
        np.vstack(normals),
        count,
        rng=np.random.default_rng(seed),
        frame_id="object",
        settings=settings,
    )


class _Outcome(Protocol):
    """What datagen reads from a trial result (:class:`TrialResult` or a queue outcome)."""

    @property
    def label(self) -> str: ...

    @property
    def failure_reason(self) -> str | None: ...

    @property
    def lift_height_m(self) -> float: ...


@dataclass(frozen=True)
class Labels:
    """The outcomes of an object's M grasps as arrays.

    Attributes:
        label: (M,) int8, index into :data:`LABELS`.
        failure_reason: (M,) int8, index into :data:`FAILURE_REASONS`; -1 for successes.
        lift_height: (M,) float32 [m], rise of the object during the trial (0 for collisions).
    """

    label: IntArray
    failure_reason: IntArray
    lift_height: Float32Array

    @classmethod
    def from_outcomes(cls, outcomes: Sequence[_Outcome]) -> Labels:
        """Encode trial outcomes.

        Raises:
            InvalidInput: An unknown label or failure reason (``field="results"``).
        """
        try:
            label = [LABELS.index(o.label) for o in outcomes]
            reason = [
                -1 if o.failure_reason is None else FAILURE_REASONS.index(o.failure_reason)
                for o in outcomes
            ]
        except ValueError as error:
            raise InvalidInput(f"results: {error}", field="results") from error
        return cls(
            label=np.array(label, dtype=np.int8),
            failure_reason=np.array(reason, dtype=np.int8),
            lift_height=np.array([o.lift_height_m for o in outcomes], dtype=np.float32),
        )

    def counts(self) -> dict[str, int]:
        """Grasps per label (every label present, zeros included)."""
        return {name: int(np.sum(self.label == k)) for k, name in enumerate(LABELS)}

    def reasons(self) -> dict[str, int]:
        """Grasps per failure reason (only the reasons that occur)."""
        counted = Counter(int(code) for code in self.failure_reason if code >= 0)
        return {FAILURE_REASONS[code]: n for code, n in sorted(counted.items())}


def write_grasps(
    path: Path,
    grasps: GraspBatch,
    labels: Labels,
    *,
    T_world_object: Float64Array,
    T_world_object_requested: Float64Array,
) -> None:
    """Write an object's ``grasps.npz`` (keys in ``docs/data.md``)."""
    write_npz(
        path,
        {
            "T_object_palm": grasps.as_matrices(),
            "joints": grasps.joints_in_order(JOINT_NAMES_15),
            "joint_names": np.array(JOINT_NAMES_15),
            "label": labels.label,
            "label_names": np.array(LABELS),
            "failure_reason": labels.failure_reason,
            "failure_reason_names": np.array(FAILURE_REASONS),
            "lift_height": labels.lift_height,
            "T_world_object": T_world_object,
            "T_world_object_requested": T_world_object_requested,
        },
    )


# ----------------------------------------------------------------------- object records


class ObjectRecord(BaseModel):
    """An object's ``done.json``: written last, it marks the object complete."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    schema_version: int = SCHEMA_VERSION
    object_id: str
    split: str
    family: str
    config_digest: str
    """:meth:`DatagenSettings.digest` of the run that made the object."""
    object_digest: str
    """sha256 of the object's URDF file (its geometry, mass and friction)."""
    views: int
    """Views K written."""
    points: list[int]
    """Stored points per view."""
    rendered_points: list[int]
    """Object points each camera saw, before thinning and capping."""
    grasps: int
    """Grasps simulated and stored (fewer than ``requested_grasps`` with collision rejection)."""
    requested_grasps: int | None = None
    """Grasps M asked of the sampler (None in records from before the field: = ``grasps``)."""
    sampler_note: str | None = None
    """Why the object has no grasps (no collision-free candidate), else None."""
    labels: dict[str, int]
    """Grasps per label."""
    failure_reasons: dict[str, int]
    """Grasps per failure reason."""
    seconds: dict[str, float]
    """Wall time [s] of ``prepare`` (settle, render, sample) and ``trials`` (local runs)."""


@dataclass(frozen=True)
class ObjectTask:
    """One object to generate.

    Attributes:
        spec: The object's manifest entry.
        urdf: Absolute path of its URDF.
        folder: Its output folder ``<out>/<split>/<object_id>``.
    """

    spec: ObjectSpec
    urdf: Path
    folder: Path


@dataclass(frozen=True)
class PreparedObject:
    """An object whose views are written and whose grasps wait for their trials.

    Attributes:
        task: The object.
        views: Its views.
        grasps: The sampled grasps in the object frame (M, or fewer with collision
            rejection; none when no candidate was collision-free).
        T_world_object: (4, 4) settled pose; ``T_world_object_requested``: the spawn pose.
        seconds: Wall time [s] spent so far.
        requested_grasps: M asked of the sampler.
        sampler_note: Why there are no grasps (the sampler's message), else None.
    """

    task: ObjectTask
    views: tuple[ViewData, ...]
    grasps: GraspBatch
    T_world_object: Float64Array
    T_world_object_requested: Float64Array
    seconds: float
    requested_grasps: int = 0
    sampler_note: str | None = None


def requested_pose() -> Float64Array:
    """(4, 4) spawn pose of every object: upright at the world origin (it settles from there).

    The views go all around the object, so a random yaw would add nothing.
    """
    return np.eye(4)


def prepare_object(
    task: ObjectTask, settings: DatagenSettings, T_world_object: Float64Array
) -> PreparedObject:
    """Render and write the views of ``task`` at its settled pose and sample its grasps.

    A previous ``done.json`` is removed first, so an interruption leaves no stale marker.
    """
    started = time.perf_counter()
    (task.folder / DONE_FILE).unlink(missing_ok=True)
    seeds = object_seeds(settings.seed, task.spec.id, settings.views.count)
    views = render_views(task.urdf, T_world_object, settings.views, seeds)
    for k, view in enumerate(views):
        write_view(task.folder / view_file(k), view)
    note = None
    if settings.sampler is not None:
        from service.data.model_sampler import sample_model_grasps

        grasps = sample_model_grasps(views, settings.sampler, seeds.grasps)
        requested = len(views) * settings.sampler.samples_per_view
        if not len(grasps):
            note = f"no collision-free sample of {settings.sampler.model}"
    else:
        sampler = sampler_settings(settings, T_world_object)
        requested = settings.grasps
        try:
            grasps = sample_object_grasps(views, settings.grasps, sampler, seeds.grasps)
        except InvalidInput as error:
            if not (sampler.reject_collisions and error.field == "settings"):
                raise
            grasps, note = _no_grasps(), f"no collision-free grasp: {error.message}"
    return PreparedObject(
        task=task,
        views=tuple(views),
        grasps=grasps,
        T_world_object=np.asarray(T_world_object, dtype=np.float64),
        T_world_object_requested=requested_pose(),
        seconds=time.perf_counter() - started,
        requested_grasps=requested,
        sampler_note=note,
    )


def finish_object(
    prepared: PreparedObject,
    outcomes: Sequence[_Outcome],
    settings: DatagenSettings,
    *,
    trial_seconds: float = 0.0,
) -> ObjectRecord:
    """Write ``grasps.npz`` with the trial outcomes, then ``done.json``; returns the record."""
    task = prepared.task
    if len(outcomes) != len(prepared.grasps):
        raise InvalidInput(
            f"results: {len(outcomes)} outcomes for {len(prepared.grasps)} grasps",
            field="results",
        )
    labels = Labels.from_outcomes(outcomes)
    write_grasps(
        task.folder / GRASPS_FILE,
        prepared.grasps,
        labels,
        T_world_object=prepared.T_world_object,
        T_world_object_requested=prepared.T_world_object_requested,
    )
    record = ObjectRecord(
        object_id=task.spec.id,
        split=task.spec.split,
        family=task.spec.family,
        config_digest=settings.digest(),
        object_digest=_file_digest(task.urdf),
        views=len(prepared.views),
        points=[len(view.points) for view in prepared.views],
        rendered_points=[view.rendered_points for view in prepared.views],
        grasps=len(prepared.grasps),
        requested_grasps=prepared.requested_grasps or len(prepared.grasps),
        sampler_note=prepared.sampler_note,
        labels=labels.counts(),
        failure_reasons=labels.reasons(),
        seconds={"prepare": round(prepared.seconds, 4), "trials": round(trial_seconds, 4)},
    )
    _write_json(task.folder / DONE_FILE, record)
    return record


def generate_object(task: ObjectTask, settings: DatagenSettings) -> ObjectRecord:
    """Generate one object completely in this process (one PyBullet world).

    The trial world settles the object once; the views are rendered at that pose and every
    grasp is run from the saved state (``restoreState``; ``run_trials`` and the benchmark
    rebuild the world per grasp instead, which would cost 5x here: ``TrialWorld``).
    """
    from service.sim.trial import TrialWorld

    started = time.perf_counter()
    # Thousands of mostly refused grasps: restore, not rebuild (TrialWorld's isolate_grasps).
    with TrialWorld(
        task.urdf, settings.trial, object_pose=requested_pose(), isolate_grasps=False
    ) as world:
        settle = time.perf_counter() - started
        prepared = prepare_object(task, settings, world.object_pose)
        trials_started = time.perf_counter()
        results = world.run(prepared.grasps)
        trial_seconds = time.perf_counter() - trials_started
    prepared = dataclasses.replace(prepared, seconds=prepared.seconds + settle)
    return finish_object(prepared, results, settings, trial_seconds=trial_seconds)


def read_record(folder: Path) -> ObjectRecord | None:
    """The object's ``done.json``, or None when absent or unreadable."""
    path = folder / DONE_FILE
    try:
        return ObjectRecord.model_validate_json(path.read_bytes())
    except (OSError, ValidationError, ValueError):
        return None


def is_done(task: ObjectTask, settings_digest: str) -> bool:
    """Whether ``task`` has a valid marker for these settings and this object file."""
    record = read_record(task.folder)
    return (
        record is not None
        and record.schema_version == SCHEMA_VERSION
        and record.config_digest == settings_digest
        and record.object_digest == _file_digest(task.urdf)
    )


# -------------------------------------------------------------------------- summaries


class LabelCounts(BaseModel):
    """Counts over a group of objects."""

    model_config = ConfigDict(frozen=True)

    objects: int = 0
    views: int = 0
    requested_grasps: int = 0
    """Grasps asked of the sampler (``grasps`` are those it returned, all simulated)."""
    objects_without_grasps: int = 0
    """Objects where no candidate was collision-free (stored with zero grasps)."""
    grasps: int = 0
    success: int = 0
    failure: int = 0
    collision: int = 0

    @property
    def success_rate(self) -> float:
        """Successes / all grasps (NaN for none)."""
        return self.success / self.grasps if self.grasps else math.nan

    @property
    def executed_success_rate(self) -> float:
        """Successes / executed grasps (success + failure; NaN for none)."""
        executed = self.success + self.failure
        return self.success / executed if executed else math.nan

    def add(self, record: ObjectRecord) -> LabelCounts:
        """These counts plus one object's."""
        requested = record.grasps if record.requested_grasps is None else record.requested_grasps
        return LabelCounts(
            objects=self.objects + 1,
            views=self.views + record.views,
            requested_grasps=self.requested_grasps + requested,
            objects_without_grasps=self.objects_without_grasps + (record.grasps == 0),
            grasps=self.grasps + record.grasps,
            success=self.success + record.labels.get("success", 0),
            failure=self.failure + record.labels.get("failure", 0),
            collision=self.collision + record.labels.get("collision", 0),
        )


class Summary(BaseModel):
    """Counts per label: in total, per split, per family and per split and family."""

    model_config = ConfigDict(frozen=True)

    total: LabelCounts = Field(default_factory=LabelCounts)
    by_split: dict[str, LabelCounts] = Field(default_factory=dict)
    by_family: dict[str, LabelCounts] = Field(default_factory=dict)
    by_split_family: dict[str, dict[str, LabelCounts]] = Field(default_factory=dict)
    failure_reasons: dict[str, int] = Field(default_factory=dict)


def summarize(records: Sequence[ObjectRecord]) -> Summary:
    """Add up the per-object records."""
    total = LabelCounts()
    by_split: dict[str, LabelCounts] = {}
    by_family: dict[str, LabelCounts] = {}
    by_split_family: dict[str, dict[str, LabelCounts]] = {}
    reasons: Counter[str] = Counter()
    for record in records:
        total = total.add(record)
        by_split[record.split] = by_split.get(record.split, LabelCounts()).add(record)
        by_family[record.family] = by_family.get(record.family, LabelCounts()).add(record)
        families = by_split_family.setdefault(record.split, {})
        families[record.family] = families.get(record.family, LabelCounts()).add(record)
        reasons.update(record.failure_reasons)
    return Summary(
        total=total,
        by_split=by_split,
        by_family=by_family,
        by_split_family=by_split_family,
        failure_reasons=dict(sorted(reasons.items())),
    )


def _percent(value: float) -> str:
    """``12.3%``, or ``-`` for NaN (no grasps to divide by)."""
    return "-" if math.isnan(value) else f"{value:.1%}"


def format_summary(summary: Summary) -> str:
    """The summary as a Markdown table: one row per split and family, then per split."""
    lines = [
        "| split | family | objects | views | grasps | success | failure | collision "
        "| success rate | success / executed |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]

    def row(split: str, family: str, c: LabelCounts) -> str:
        return (
            f"| {split} | {family} | {c.objects} | {c.views} | {c.grasps} | {c.success} "
            f"| {c.failure} | {c.collision} | {_percent(c.success_rate)} "
            f"| {_percent(c.executed_success_rate)} |"
        )

    for split, families in summary.by_split_family.items():
        lines += [row(split, family, counts) for family, counts in sorted(families.items())]
        lines.append(row(f"**{split}**", "all", summary.by_split[split]))
    lines.append(row("**all**", "all", summary.total))
    total = summary.total
    if total.requested_grasps != total.grasps:
        lines.append(
            f"\nCollision rejection: {total.grasps} of {total.requested_grasps} requested grasps "
            f"sampled; {total.objects_without_grasps} objects without any"
        )
    if summary.failure_reasons:
        reasons = ", ".join(f"{name} {n}" for name, n in summary.failure_reasons.items())
        lines.append(f"\nReasons (collision and failure): {reasons}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- dataset.json


class ManifestRef(BaseModel):
    """Which object set the dataset was made from."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    path: str
    """``manifest.json`` as given to the generator (informative; may not exist elsewhere)."""
    digest: str
    """sha256 of the ``manifest.json`` bytes."""
    schema_version: int
    seed: int


class DatasetObject(BaseModel):
    """One complete object of the dataset."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    id: str
    split: str
    family: str
    path: str
    """Its folder relative to the dataset root, ``<split>/<object_id>``."""
    views: int
    grasps: int


class DatasetInfo(BaseModel):
    """``dataset.json``: the settings, the object set, the complete objects and the summary."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    schema_version: int = SCHEMA_VERSION
    generator_version: int = GENERATOR_VERSION
    seed: int
    settings: DatagenSettings
    config_digest: str
    manifest: ManifestRef
    selection: dict[str, Any]
    """The last run's object selection: ``splits`` and ``limit`` (per split)."""
    complete: bool
    """True when every selected object of the last run has its ``done.json``."""
    objects: list[DatasetObject]
    """Every object of the manifest with a valid ``done.json``, in manifest order."""
    failed: dict[str, str] = Field(default_factory=dict)
    """Objects of the last run that raised an error (id -> message); they are redone next."""
    summary: Summary


def load_dataset(root: str | os.PathLike[str]) -> DatasetInfo:
    """Read and validate ``<root>/dataset.json``.

    Raises:
        InvalidInput: No such file, or another ``schema_version`` (``field="root"``).
    """
    path = Path(root) / DATASET_FILE
    if not path.is_file():
        raise InvalidInput(f"root: no {DATASET_FILE} in {root}", field="root")
    raw = json.loads(path.read_text())
    version = raw.get("schema_version") if isinstance(raw, dict) else None
    if version != SCHEMA_VERSION:
        raise InvalidInput(
            f"root: dataset schema_version {version!r}, this code reads {SCHEMA_VERSION}",
            field="root",
        )
    return DatasetInfo.model_validate(raw)


# ------------------------------------------------------------------- the whole dataset


@dataclass(frozen=True)
class ProgressEvent:
    """Progress of a run, reported after each object.

    Attributes:
        done: Objects finished in this run (generated or failed).
        total: Objects to generate in this run (excluding those already complete).
        skipped: Objects already complete, not redone.
        failed: Objects that raised an error.
        trials: Grasps simulated so far in this run.
        elapsed_s: Wall time since the run started [s].
        object_id: The object just finished.
    """

    done: int
    total: int
    skipped: int
    failed: int
    trials: int
    elapsed_s: float
    object_id: str


Progress = Callable[[ProgressEvent], None]


@dataclass(frozen=True)
class RunReport:
    """What a :func:`generate_dataset` call did.

    Attributes:
        info: The ``dataset.json`` written at the end.
        generated: Objects generated in this run.
        skipped: Objects already complete.
        failed: Objects that raised an error (id -> message).
        seconds: Wall time of the run [s].
    """

    info: DatasetInfo
    generated: tuple[str, ...]
    skipped: tuple[str, ...]
    failed: Mapping[str, str]
    seconds: float


def _check_selection(splits: Sequence[str], limit: int | None, workers: int) -> None:
    """Validate the run's selection; each error names its field."""
    if not splits:
        raise InvalidInput("splits: give at least one split", field="splits")
    for split in splits:
        if split not in SPLITS:
            raise InvalidInput(
                f"splits: unknown split {split!r}; expected {', '.join(SPLITS)}", field="splits"
            )
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise InvalidInput(f"limit: must be a positive integer, got {limit!r}", field="limit")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InvalidInput(f"workers: must be a positive integer, got {workers!r}", field="workers")


def load_objects(objects_dir: Path) -> tuple[Manifest, ManifestRef]:
    """The object set's manifest and its reference."""
    path = objects_dir / "manifest.json"
    if not path.is_file():
        raise InvalidInput(f"objects: no manifest.json in {objects_dir}", field="objects")
    manifest = load_manifest(path)
    ref = ManifestRef(
        path=str(path),
        digest=_file_digest(path),
        schema_version=manifest.schema_version,
        seed=manifest.seed,
    )
    return manifest, ref


def plan_tasks(
    objects_dir: Path,
    out_dir: Path,
    manifest: Manifest,
    splits: Sequence[str],
    limit: int | None,
) -> list[ObjectTask]:
    """The selected objects: each split's first ``limit`` objects in manifest order."""
    tasks = []
    for split in SPLITS:
        if split not in splits:
            continue
        specs = manifest.in_split(split)
        for spec in specs[:limit] if limit is not None else specs:
            urdf = object_path(objects_dir, spec, "urdf").resolve()
            tasks.append(ObjectTask(spec=spec, urdf=urdf, folder=out_dir / split / spec.id))
    return tasks


def _check_compatible(out_dir: Path, settings: DatagenSettings, ref: ManifestRef) -> None:
    """Refuse to add to a dataset made with other settings or another object set."""
    if not (out_dir / DATASET_FILE).is_file():
        return
    existing = load_dataset(out_dir)
    if existing.config_digest != settings.digest():
        raise InvalidInput(
            f"out: {out_dir} holds a dataset made with other settings (seed, views, grasps, "
            "point budget, collision rejection, sampler or trial settings); use a new folder "
            "or the same settings",
            field="out",
        )
    if existing.manifest.digest != ref.digest:
        raise InvalidInput(
            f"objects: {out_dir} was made from another object set (manifest digest differs)",
            field="objects",
        )


def _dataset_info(
    out_dir: Path,
    settings: DatagenSettings,
    manifest: Manifest,
    ref: ManifestRef,
    selection: dict[str, Any],
    *,
    complete: bool,
    failed: Mapping[str, str],
) -> DatasetInfo:
    """Scan the folder's valid markers and describe the dataset."""
    digest = settings.digest()
    records = []
    for spec in manifest.objects:
        record = read_record(out_dir / spec.split / spec.id)
        if record is not None and record.config_digest == digest:
            records.append(record)
    objects = [
        DatasetObject(
            id=r.object_id,
            split=r.split,
            family=r.family,
            path=f"{r.split}/{r.object_id}",
            views=r.views,
            grasps=r.grasps,
        )
        for r in records
    ]
    return DatasetInfo(
        seed=settings.seed,
        settings=settings,
        config_digest=digest,
        manifest=ref,
        selection=selection,
        complete=complete,
        objects=objects,
        failed=dict(failed),
        summary=summarize(records),
    )


def _error_text(error: BaseException) -> str:
    """A one-line description of an object's error."""
    return f"{type(error).__name__}: {error}"


def _generate_safely(
    task: ObjectTask, settings: DatagenSettings
) -> tuple[str, ObjectRecord | None, str | None]:
    """:func:`generate_object`, with an error turned into a message (pool workers)."""
    try:
        return task.spec.id, generate_object(task, settings), None
    except Exception as error:  # one bad object must not stop a two-hour run
        return task.spec.id, None, _error_text(error)


def _run_local(
    tasks: Sequence[ObjectTask], settings: DatagenSettings, workers: int
) -> Iterator[tuple[str, ObjectRecord | None, str | None]]:
    """Generate ``tasks`` in this process (1 worker) or a pool of processes, as they finish.

    A pool process that dies (a crash inside PyBullet) breaks the pool: the objects not yet
    finished are reported as failed, and a re-run redoes them.
    """
    if workers == 1 or len(tasks) <= 1:
        for task in tasks:
            yield _generate_safely(task, settings)
        return
    context = multiprocessing.get_context("spawn")  # fresh interpreters: no inherited state
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=context) as pool:
        futures = {pool.submit(_generate_safely, task, settings): task for task in tasks}
        try:
            for future in as_completed(futures):
                try:
                    yield future.result()
                except BrokenProcessPool as error:
                    yield futures[future].spec.id, None, _error_text(error)
        finally:
            for future in futures:
                future.cancel()


def generate_dataset(
    objects_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    settings: DatagenSettings,
    *,
    splits: Sequence[str] = ("train",),
    limit: int | None = None,
    workers: int = 1,
    queue: QueueOptions | None = None,
    progress: Progress | None = None,
) -> RunReport:
    """Generate (or complete) the dataset of an object set.

    Arguments:
        objects_dir: Folder of the object set (``manifest.json``; ``ffhflow objects generate``).
        out_dir: Dataset folder; created. A folder holding a dataset made with other settings
            or from another object set is refused.
        settings: What to generate (:func:`make_settings`).
        splits: Splits to generate, of ``train``, ``similar``, ``novel``.
        limit: At most this many objects per split (the first, in manifest order).
        workers: Local processes, one PyBullet world each (ignored with ``queue``, where the
            sim workers simulate and this process renders).
        queue: Run the trials through the sim job queue instead of locally.
        progress: Called after every object.

    Returns:
        A :class:`RunReport`; ``dataset.json`` is written at the start and at the end.

    Raises:
        InvalidInput: Bad selection or settings, a missing manifest, an incompatible
            ``out_dir``; each names its field.
    """
    started = time.perf_counter()
    _check_selection(splits, limit, workers)
    source, target = Path(objects_dir), Path(out_dir)
    manifest, ref = load_objects(source)
    _check_compatible(target, settings, ref)
    queue_settings = None if queue is None else _queue_settings(queue)
    selection: dict[str, Any] = {"splits": [s for s in SPLITS if s in splits], "limit": limit}
    tasks = plan_tasks(source, target, manifest, splits, limit)
    digest = settings.digest()
    skipped = tuple(t.spec.id for t in tasks if is_done(t, digest))
    todo = [t for t in tasks if t.spec.id not in set(skipped)]
    target.mkdir(parents=True, exist_ok=True)
    info = _dataset_info(target, settings, manifest, ref, selection, complete=False, failed={})
    _write_json(target / DATASET_FILE, info)
    if queue is not None and queue_settings is not None:
        outcomes = _run_queue(todo, settings, queue, queue_settings)
    else:
        outcomes = _run_local(todo, settings, workers)
    generated: list[str] = []
    failed: dict[str, str] = {}
    trials = 0
    for object_id, record, error in outcomes:
        if record is not None:
            generated.append(object_id)
            trials += record.grasps
        else:
            failed[object_id] = error or "unknown error"
        if progress is not None:
            progress(
                ProgressEvent(
                    done=len(generated) + len(failed),
                    total=len(todo),
                    skipped=len(skipped),
                    failed=len(failed),
                    trials=trials,
                    elapsed_s=time.perf_counter() - started,
                    object_id=object_id,
                )
            )
    info = _dataset_info(
        target, settings, manifest, ref, selection, complete=not failed, failed=failed
    )
    _write_json(target / DATASET_FILE, info)
    return RunReport(
        info=info,
        generated=tuple(generated),
        skipped=skipped,
        failed=failed,
        seconds=time.perf_counter() - started,
    )


# ------------------------------------------------------------------------ queue mode


@dataclass(frozen=True)
class QueueOptions:
    """How to reach the sim job queue (``docs/sim-queue.md``).

    Attributes:
        url: ``sqlite:///path.db`` or ``redis://host:port/db``, as given to the workers.
        name: Queue name the workers use.
        in_flight: Objects submitted ahead of their results (bounds memory and queue size).
        poll_s: Seconds between polls of unfinished jobs.
    """

    url: str
    name: str = "ffhflow_sim"
    in_flight: int = 64
    poll_s: float = 0.5


def _urdf_assets(urdf: Path) -> dict[str, bytes]:
    """The files a URDF's meshes name, by file name (they must sit beside it)."""
    import xml.etree.ElementTree as ElementTree

    assets = {}
    for mesh in ElementTree.parse(urdf).getroot().iter("mesh"):
        name = mesh.get("filename", "")
        path = urdf.parent / name
        if "/" in name or not path.is_file():
            raise InvalidInput(
                f"objects: {urdf} names mesh {name!r}; queue jobs need flat file names beside "
                "the URDF",
                field="objects",
            )
        assets[name] = path.read_bytes()
    return assets


def job_ids(object_id: str, settings: DatagenSettings, count: int | None = None) -> list[str]:
    """Queue job ids of an object's grasp chunks (<= ``MAX_GRASPS`` grasps each).

    ``count`` is the number of sampled grasps (default ``settings.grasps``; none: no jobs).
    The ids carry the settings digest, so a resumed run finds its earlier jobs (submission is
    idempotent) and a run with other settings never reuses them.
    """
    chunks = math.ceil((settings.grasps if count is None else count) / MAX_GRASPS)
    key = object_id
    if len(key) > 40 or not all(c.isalnum() or c in "_.-" for c in key):
        key = hashlib.sha256(object_id.encode()).hexdigest()[:16]
    return [f"dg-{settings.digest()[:12]}-{key}-{k}" for k in range(chunks)]


def _submit(prepared: PreparedObject, settings: DatagenSettings, client: Any) -> list[str]:
    """Submit an object's grasps as ``validate`` jobs; returns their ids."""
    from service.errors import QueueFull
    from service.sim.messages import GraspSet, ObjectRef, SimJob

    urdf = prepared.task.urdf
    ref = ObjectRef(urdf_text=urdf.read_text(), assets=_urdf_assets(urdf))
    ids = job_ids(prepared.task.spec.id, settings, len(prepared.grasps))
    for k, job_id in enumerate(ids):
        chunk = prepared.grasps[
            list(range(k * MAX_GRASPS, min(len(prepared.grasps), (k + 1) * MAX_GRASPS)))
        ]
        job = SimJob(
            job_id=job_id,
            object=ref,
            grasps=GraspSet(
                rotations=chunk.rotations.tolist(),
                translations=chunk.translations.tolist(),
                joints=chunk.joints.tolist(),
                joint_names=list(chunk.joint_names),
            ),
            object_pose=prepared.T_world_object_requested.tolist(),
            settings=settings.trial.model_dump(mode="json"),
            timeout_s=min(MAX_TIMEOUT_S, 120.0 + 5.0 * len(chunk)),
        )
        while True:
            try:
                client.submit(job)
                break
            except QueueFull:
                time.sleep(1.0)
    return ids


def _collect(
    pending: dict[str, tuple[PreparedObject, list[str]]],
    settings: DatagenSettings,
    client: Any,
) -> Iterator[tuple[str, ObjectRecord | None, str | None]]:
    """Finish the pending objects whose jobs are all done (removing them from ``pending``)."""
    for object_id, (prepared, ids) in list(pending.items()):
        statuses = [client.status(job_id) for job_id in ids]
        if not all(status.done for status in statuses):
            continue
        del pending[object_id]
        try:
            outcomes = [o for job_id in ids for o in client.result(job_id)]
            yield object_id, finish_object(prepared, outcomes, settings), None
        except GraspServiceError as error:
            yield object_id, None, _error_text(error)


def _queue_settings(options: QueueOptions) -> QueueSettings:
    """The queue's settings from the options.

    Raises:
        InvalidInput: A bad URL or queue name (``field="queue"`` / ``"queue_name"``), or
            ``in_flight`` / ``poll_s`` not positive.
    """
    from service.sim.queue import QueueSettings

    if options.in_flight < 1 or not options.poll_s > 0:
        raise InvalidInput("queue: in_flight and poll_s must be positive", field="queue")
    try:
        return QueueSettings(url=options.url, name=options.name)
    except ValidationError as error:
        first = error.errors()[0]
        field = "queue_name" if first["loc"] and first["loc"][0] == "name" else "queue"
        raise InvalidInput(f"{field}: {first['msg']}", field=field) from error


def _run_queue(
    tasks: Sequence[ObjectTask],
    settings: DatagenSettings,
    options: QueueOptions,
    queue_settings: QueueSettings,
) -> Iterator[tuple[str, ObjectRecord | None, str | None]]:
    """Render here, simulate on the queue's workers; yields objects as they finish."""
    from service.sim.client import SimQueueClient
    from service.sim.trial import rest_pose

    pending: dict[str, tuple[PreparedObject, list[str]]] = {}
    with SimQueueClient(queue_settings) as client:
        for task in tasks:
            while len(pending) >= options.in_flight:
                yield from _collect(pending, settings, client)
                time.sleep(options.poll_s)
            try:
                # the workers settle the object from the same spawn pose with the same
                # settings, so they start from this very pose (PyBullet is deterministic)
                pose = rest_pose(task.urdf, settings.trial, object_pose=requested_pose())
                prepared = prepare_object(task, settings, pose)
                pending[task.spec.id] = (prepared, _submit(prepared, settings, client))
            except GraspServiceError as error:
                yield task.spec.id, None, _error_text(error)
        while pending:
            yield from _collect(pending, settings, client)
            if pending:
                time.sleep(options.poll_s)


# ----------------------------------------------------------------------------- loading


def object_folder(root: str | os.PathLike[str], object_id: str) -> Path:
    """``<root>/<split>/<object_id>`` of a complete object.

    Raises:
        InvalidInput: No complete object ``object_id`` under ``root`` (``field="object_id"``).
    """
    for split in SPLITS:
        folder = Path(root) / split / object_id
        if (folder / DONE_FILE).is_file():
            return folder
    raise InvalidInput(f"object_id: no complete object {object_id!r} in {root}", field="object_id")


@dataclass(frozen=True)
class ObjectGrasps:
    """An object's grasps and labels (``grasps.npz``).

    Attributes:
        grasps: M grasps in the object frame (``frame_id="object"``).
        label: (M,) int8, index into :data:`LABELS`.
        failure_reason: (M,) int8, index into :data:`FAILURE_REASONS`; -1 for successes.
        lift_height: (M,) float32 [m].
        T_world_object: (4, 4) float64, the settled pose the trials started from.
    """

    grasps: GraspBatch
    label: IntArray
    failure_reason: IntArray
    lift_height: Float32Array
    T_world_object: Float64Array


def _recode(codes: IntArray, stored: np.ndarray, current: tuple[str, ...]) -> IntArray:
    """Codes into the file's ``stored`` names re-expressed as codes into ``current``.

    Raises:
        InvalidInput: A stored name this code does not know (``field="root"``).
    """
    names = tuple(str(name) for name in stored)
    if names == current:
        return codes
    unknown = sorted(set(names) - set(current))
    if unknown:
        raise InvalidInput(f"root: unknown label or reason names {unknown}", field="root")
    table = np.array([current.index(name) for name in names] + [-1], dtype=np.int8)
    recoded: IntArray = table[codes]  # code -1 picks the appended -1
    return recoded


def load_object_grasps(root: str | os.PathLike[str], object_id: str) -> ObjectGrasps:
    """Read an object's ``grasps.npz``; codes are re-expressed in :data:`LABELS` and
    :data:`FAILURE_REASONS` should the file list its names in another order."""
    with np.load(object_folder(root, object_id) / GRASPS_FILE, allow_pickle=False) as data:
        names = tuple(str(name) for name in data["joint_names"])
        return ObjectGrasps(
            grasps=GraspBatch.from_matrices(
                data["T_object_palm"], data["joints"], frame_id="object", joint_names=names
            ),
            label=_recode(data["label"], data["label_names"], LABELS),
            failure_reason=_recode(
                data["failure_reason"], data["failure_reason_names"], FAILURE_REASONS
            ),
            lift_height=data["lift_height"],
            T_world_object=data["T_world_object"],
        )


def load_view(root: str | os.PathLike[str], object_id: str, view: int) -> ViewData:
    """Read view ``view`` of an object.

    Raises:
        InvalidInput: No such object or view (``field="object_id"`` / ``"view"``).
    """
    path = object_folder(root, object_id) / view_file(view) if view >= 0 else None
    if path is None or not path.is_file():
        raise InvalidInput(f"view: object {object_id!r} has no view {view}", field="view")
    with np.load(path, allow_pickle=False) as data:
        width, height, fx, fy, cx, cy = (float(v) for v in data["intrinsics"])
        return ViewData(
            points=data["points"],
            normals=data["normals"].astype(np.float32),
            T_camera_centroid=data["T_camera_centroid"],
            T_world_camera=data["T_world_camera"],
            T_world_object=data["T_world_object"],
            intrinsics=CameraIntrinsics(
                width=int(width), height=int(height), fx=fx, fy=fy, cx=cx, cy=cy
            ),
            rendered_points=int(data["rendered_points"]),
        )


@dataclass(frozen=True)
class Example:
    """One training example: a view's centred cloud and the object's grasps in its frame.

    Attributes:
        points: (N, 3) float32 [m], the cloud in the view's centroid frame.
        normals: (N, 3) float32, unit normals in the same orientation.
        grasps: M grasps in the centroid frame (``frame_id="centroid"``).
        label: (M,) int8, index into :data:`LABELS`.
        failure_reason: (M,) int8, index into :data:`FAILURE_REASONS`; -1 for successes.
        lift_height: (M,) float32 [m].
        T_centroid_object: (4, 4) float64, object frame -> centroid frame.
        T_camera_centroid: (4, 4) float64, centroid frame -> camera optical frame.
    """

    points: Float32Array
    normals: Float32Array
    grasps: GraspBatch
    label: IntArray
    failure_reason: IntArray
    lift_height: Float32Array
    T_centroid_object: Float64Array
    T_camera_centroid: Float64Array

    @property
    def success(self) -> BoolArray:
        """(M,) bool, the positives (label ``success``)."""
        mask: BoolArray = self.label == LABELS.index("success")
        return mask


def load_example(root: str | os.PathLike[str], object_id: str, view: int) -> Example:
    """The centred cloud of view ``view`` and every grasp of the object in its centroid frame.

    ``T_centroid_palm = T_centroid_camera @ T_camera_world @ T_world_object @ T_object_palm``,
    with the view's stored transforms.

    Raises:
        InvalidInput: No such object or view.
    """
    stored = load_view(root, object_id, view)
    grasps = load_object_grasps(root, object_id)
    T_centroid_object = stored.T_centroid_object
    return Example(
        points=stored.points,
        normals=stored.normals,
        grasps=grasps.grasps.transformed(T_centroid_object, frame_id=CENTROID_FRAME),
        label=grasps.label,
        failure_reason=grasps.failure_reason,
        lift_height=grasps.lift_height,
        T_centroid_object=T_centroid_object,
        T_camera_centroid=stored.T_camera_centroid,
    )


__all__ = [
    "DATASET_FILE",
    "DEFAULT_GRASPS",
    "DEFAULT_VIEWS",
    "DONE_FILE",
    "FAILURE_REASONS",
    "GRASPS_FILE",
    "LABELS",
    "SCHEMA_VERSION",
    "DatagenSettings",
    "DatasetInfo",
    "Example",
    "Labels",
    "ObjectGrasps",
    "ObjectRecord",
    "ObjectTask",
    "ProgressEvent",
    "QueueOptions",
    "RunReport",
    "Summary",
    "ViewData",
    "ViewSettings",
    "format_summary",
    "generate_dataset",
    "generate_object",
    "load_dataset",
    "load_example",
    "load_object_grasps",
    "load_view",
    "make_settings",
    "object_folder",
    "object_seeds",
    "sampler_settings",
    "summarize",
    "table_plane",
    "view_file",
]
