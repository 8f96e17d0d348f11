"""One benchmark trial's scene: the settled object, its partial view, frames, visibility.

Per (object, trial) (method doc §10, our simulator):

1. **Seeds**: ``SeedSequence(seed, spawn_key=(crc32(object_id), trial))`` gives the yaw, the
   camera, the depth noise and the methods' sampling seed, so a trial is the same whatever
   ran before it, in whichever process (:func:`trial_seeds`).
2. **Pose**: the object is spawned at the world origin with a uniform random yaw and settles
   on the table in a :class:`~service.sim.trial.TrialWorld` (the lift test's own world, so
   the settled pose is exactly where the grasps are executed).
3. **View**: one camera from the data generator's sampling
   (:func:`~service.geometry.camera.camera_poses_around` through
   :func:`~service.data.datagen.render_views`: distance 0.5-0.9 m, elevation 15-60°, random
   azimuth, 640 × 480, Kinect-style depth noise, the table occluding). A view with fewer than
   50 object points is redrawn with the next camera seed (at most :data:`MAX_VIEW_ATTEMPTS`).
4. **Frames** (``docs/frames.md``): the methods read the cloud in the camera optical frame
   and return ``T_camera_palm``; the table is the plane z = 0 of the world, i.e. the point
   ``T_camera_world @ 0`` with normal ``R_camera_world @ e_z`` in the camera frame; a grasp is
   executed in the object frame at ``T_object_palm = inv(T_world_object) @ T_world_camera @
   T_camera_palm``.

View visibility of a grasp (the x-axis of the view-uncertainty analysis), two measures:

- ``visible_fraction``: the object's surface is sampled (:data:`SURFACE_SAMPLES` points,
  seeded) at its settled pose; a sample is *seen* when an observed point lies within
  :data:`SEEN_RADIUS_M` of it. The hand's *approach region* is the set of samples within
  :data:`REGION_RADIUS_M` of the grasp centre (``palm_link`` point
  :data:`~service.pipeline.closing.GRASP_CENTRE_PALM`,
  under the proximal phalanges, 2 cm below the palm plane) whose outward normal faces the
  palm (n · palm +z > 0). ``visible_fraction`` = seen samples / region samples (NaN for an
  empty region: the hand is nowhere near the surface).
- ``approach_alignment`` = (1 + a · d) / 2 with a = the approach direction (palm −z) and d
  the unit direction from the camera to the cloud's centroid: 1 = the hand comes from the
  camera's side (the seen side), 0 = from behind the object.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from service.data.datagen import ObjectSeeds, ViewData, ViewSettings, render_views
from service.errors import InvalidInput
from service.geometry.grasps import GraspBatch
from service.geometry.rotations import invert_transform
from service.pipeline.closing import grasp_centres as palm_grasp_centres
from service.sim.trial import TrialSettings, TrialWorld
from service.typed import Float32Array, Float64Array
from service.types import SceneSpec

MAX_VIEW_ATTEMPTS = 5
SURFACE_SAMPLES = 2000
SEEN_RADIUS_M = 0.005
REGION_RADIUS_M = 0.04


@dataclass(frozen=True)
class TrialSeeds:
    """The seeds of one trial (uint32 each)."""

    pose: int
    camera: int
    noise: int
    method: int


def trial_seeds(seed: int, object_id: str, trial: int) -> TrialSeeds:
    """Seeds of trial ``trial`` of ``object_id``; independent of every other trial."""
    sequence = np.random.SeedSequence(seed, spawn_key=(zlib.crc32(object_id.encode()), trial))
    values = [int(s.generate_state(1, np.uint32)[0]) for s in sequence.spawn(4)]
    return TrialSeeds(pose=values[0], camera=values[1], noise=values[2], method=values[3])


def yaw_pose(yaw: float) -> Float64Array:
    """(4, 4) spawn pose: upright at the world origin, turned by ``yaw`` about z."""
    pose = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    pose[:2, :2] = [[c, -s], [s, c]]
    return pose


@dataclass
class TrialScene:
    """The settled object in its trial world and the partial view of it.

    Attributes:
        world: The lift-test world (owned: :meth:`close` it).
        view: The rendered view (centred points, transforms).
        yaw: The spawn yaw [rad].
        camera_attempts: Cameras drawn until one saw enough of the object.
    """

    world: TrialWorld
    view: ViewData
    yaw: float
    camera_attempts: int
    points_camera: Float32Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.points_camera = self.view.points_camera

    @property
    def T_world_object(self) -> Float64Array:  # noqa: N802 (frame-name convention)
        """(4, 4) settled object pose."""
        return self.world.object_pose

    @property
    def T_world_camera(self) -> Float64Array:  # noqa: N802
        """(4, 4) camera pose (optical convention)."""
        return self.view.T_world_camera

    def scene_spec(self) -> SceneSpec:
        """The collision scene in the camera frame: the table plane and the cloud."""
        return self.view.camera_scene()

    def to_object(self, grasps: GraspBatch) -> GraspBatch:
        """Camera-frame grasps in the object frame (what the trial world executes)."""
        T_object_camera = invert_transform(self.T_world_object) @ self.T_world_camera
        return grasps.transformed(T_object_camera, frame_id="object")

    def to_world(self, grasps: GraspBatch) -> GraspBatch:
        """Camera-frame grasps in the world frame."""
        return grasps.transformed(self.T_world_camera, frame_id="world")

    def close(self) -> None:
        """Release the PyBullet world."""
        self.world.close()


def build_scene(
    urdf: Path,
    seeds: TrialSeeds,
    *,
    trial_settings: TrialSettings,
    view_settings: ViewSettings,
) -> TrialScene:
    """Settle the object at a random yaw and render one partial view of it.

    Raises:
        InvalidInput: No camera of :data:`MAX_VIEW_ATTEMPTS` saw 50 object points
            (``field="views"``).
    """
    yaw = float(np.random.default_rng(seeds.pose).uniform(0.0, 2.0 * math.pi))
    world = TrialWorld(urdf, trial_settings, object_pose=yaw_pose(yaw))
    try:
        single = view_settings.model_copy(update={"count": 1})
        error: InvalidInput | None = None
        for attempt in range(MAX_VIEW_ATTEMPTS):
            object_seeds = ObjectSeeds(
                cameras=(seeds.camera + attempt) % 2**32, views=(seeds.noise,), grasps=0
            )
            try:
                view = render_views(urdf, world.object_pose, single, object_seeds)[0]
            except InvalidInput as failure:
                if failure.field != "views":
                    raise
                error = failure
                continue
            return TrialScene(world=world, view=view, yaw=yaw, camera_attempts=attempt + 1)
        assert error is not None
        raise InvalidInput(
            f"views: no camera of {MAX_VIEW_ATTEMPTS} saw the object ({error.message})",
            field="views",
        )
    except BaseException:
        world.close()
        raise


def scene_cloud(urdf: Path, seeds: TrialSeeds) -> Float64Array | None:
    """The (N, 3) camera-frame cloud [m] of one benchmark scene with the default trial and
    view settings (:func:`build_scene`), or None when no camera saw the object; the scene's
    world is closed. For what reads a trial's view without executing grasps."""
    try:
        scene = build_scene(
            urdf, seeds, trial_settings=TrialSettings(), view_settings=ViewSettings(count=1)
        )
    except InvalidInput as error:
        if error.field != "views":
            raise
        return None
    try:
        return np.asarray(scene.points_camera, dtype=np.float64)
    finally:
        scene.close()


class Visibility:
    """How much of each grasp's approach region the view saw (module docstring).

    Arguments:
        mesh: The object's visual mesh in its own frame (trimesh).
        scene: The trial scene.
        seed: Seed of the surface samples.
    """

    def __init__(self, mesh: Any, scene: TrialScene, *, seed: int) -> None:
        import trimesh

        samples, faces = trimesh.sample.sample_surface(mesh, SURFACE_SAMPLES, seed=seed)
        pose = scene.T_world_object
        self.samples = np.asarray(samples, dtype=np.float64) @ pose[:3, :3].T + pose[:3, 3]
        self.normals = np.asarray(mesh.face_normals, dtype=np.float64)[faces] @ pose[:3, :3].T
        T_wc = scene.T_world_camera
        observed = scene.points_camera.astype(np.float64) @ T_wc[:3, :3].T + T_wc[:3, 3]
        distance, _ = cKDTree(observed).query(self.samples, distance_upper_bound=SEEN_RADIUS_M)
        self.seen = np.isfinite(distance)
        direction = observed.mean(axis=0) - T_wc[:3, 3]
        self.view_direction = direction / np.linalg.norm(direction)

    def of(self, grasps_world: GraspBatch) -> tuple[Float64Array, Float64Array]:
        """(K,) ``visible_fraction`` and (K,) ``approach_alignment`` of world-frame grasps."""
        centres = grasp_centres(grasps_world)
        palm_z = grasps_world.rotations[:, :, 2]
        near = (
            np.linalg.norm(self.samples[None, :, :] - centres[:, None, :], axis=2) < REGION_RADIUS_M
        )
        facing = palm_z @ self.normals.T > 0.0
        region = near & facing
        counts = region.sum(axis=1)
        seen = (region & self.seen[None, :]).sum(axis=1)
        fraction = np.where(counts > 0, seen / np.maximum(counts, 1), math.nan)
        alignment = (1.0 - palm_z @ self.view_direction) / 2.0
        return fraction.astype(np.float64), alignment.astype(np.float64)


def grasp_centres(grasps: GraspBatch) -> Float64Array:
    """(K, 3) [m] the grasp centre (``GRASP_CENTRE_PALM``) of each grasp, in its frame."""
    return palm_grasp_centres(grasps.rotations, grasps.translations)


def rotation_angles(a: Float64Array, b: Float64Array) -> Float64Array:
    """(N, M) geodesic angles [rad] between rotations a (N, 3, 3) and b (M, 3, 3)."""
    trace = np.einsum("nij,mij->nm", a, b)
    angles: Float64Array = np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))
    return angles


def mean_pairwise(grasps: GraspBatch) -> tuple[float, float]:
    """Mean pairwise grasp-centre distance [m] and rotation angle [rad]; NaN below 2 grasps."""
    if len(grasps) < 2:
        return math.nan, math.nan
    centres = grasp_centres(grasps)
    distance = np.linalg.norm(centres[:, None, :] - centres[None, :, :], axis=2)
    angles = rotation_angles(grasps.rotations, grasps.rotations)
    upper = np.triu_indices(len(grasps), k=1)
    return float(distance[upper].mean()), float(angles[upper].mean())
