"""The heuristic grasp sampler of the original data generation (method doc §12).

For a point cloud with outward surface normals, each grasp is built from one cloud point
``p`` with normal ``n``:

- **position**: the palm (``palm_link`` origin) at ``p + d n`` with ``d ~ U[4.5, 11.5] cm``,
  plus uniform noise of ±1 cm on each axis;
- **orientation**: the approach axis, ``palm_link`` +x (:data:`service.hand.APPROACH_AXIS`),
  along ``-n`` (into the surface); palm +y (across the fingers, toward the thumb side) along
  a *reference direction* projected into the tangent plane; then roll about the palm's x,
  pitch about its y and yaw about its z, each uniform noise of ±0.7 / ±0.3 / ±0.3 rad
  (applied in the palm frame, so roll turns the hand about its approach axis and pitch/yaw
  tilt the approach axis by at most ~0.42 rad);
- **pre-shape**: a random convex mix ``(1 - w) OPEN + w HALF_CLOSED``, ``w ~ U[0, 1]`` per grasp
  (the original mixes eigengrasps; ours are the hand model's two canonical pre-shapes).

The reference direction (the base roll) follows the original, which aligned palm +y with the
longer side of the object's bounding-box face: with ``base_roll="principal_axis"`` it is the
cloud's principal axis (largest variance; the second axis where the first is nearly parallel
to ``n``), so the fingers spread along the object's long side and close around its short
side; its sign (which side the thumb is on) is drawn at random per grasp, since a cloud has
no reliable "up". ``base_roll="uniform"`` draws the base roll uniformly in [0, 2π) instead.
Points are drawn without replacement while ``num_grasps`` does not exceed the cloud size.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.spatial.transform import Rotation

from service.errors import InvalidInput
from service.geometry.grasps import GraspBatch
from service.hand.joints import HALF_CLOSED_PRESHAPE, JOINT_NAMES_15, OPEN_PRESHAPE
from service.typed import Float64Array
from service.validation import as_finite_array, as_points

BaseRoll = Literal["principal_axis", "uniform"]

_PARALLEL_LIMIT = 0.3
"""A reference direction whose tangent-plane projection is shorter than this (|sin| of its
angle to the normal, i.e. within ~17 degrees of it) is replaced by the next one."""


class HeuristicSettings(BaseModel):
    """Parameters of the heuristic sampler; defaults are the original's (method doc §12)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    min_distance_m: float = Field(default=0.045, ge=0.0)
    """Closest palm distance from the surface point along the normal [m]."""
    max_distance_m: float = Field(default=0.115, ge=0.0)
    """Farthest palm distance from the surface point along the normal [m]."""
    position_noise_m: float = Field(default=0.01, ge=0.0)
    """Half-width of the uniform noise added to each palm coordinate [m]."""
    roll_noise_rad: float = Field(default=0.7, ge=0.0)
    """Half-width of the uniform roll noise about the approach axis [rad]."""
    pitch_noise_rad: float = Field(default=0.3, ge=0.0)
    """Half-width of the uniform pitch noise about palm +y [rad]."""
    yaw_noise_rad: float = Field(default=0.3, ge=0.0)
    """Half-width of the uniform yaw noise about palm +z [rad]."""
    base_roll: BaseRoll = "principal_axis"
    """How the roll about the approach axis is centred, see the module docstring."""

    @model_validator(mode="after")
    def _ordered(self) -> HeuristicSettings:
        if self.max_distance_m < self.min_distance_m:
            raise ValueError("max_distance_m must be >= min_distance_m")
        return self


def _validate(
    points: object, normals: object, num_grasps: object
) -> tuple[Float64Array, Float64Array, int]:
    """Check the cloud, its normals and the grasp count; returns unit normals."""
    cloud = as_points(points, name="points")
    vectors = as_finite_array(normals, name="normals", shape=(len(cloud), 3))
    lengths = np.linalg.norm(vectors, axis=1)
    if np.any(lengths < 1e-9):
        raise InvalidInput("normals: zero-length normal(s)", field="normals")
    if isinstance(num_grasps, bool) or not isinstance(num_grasps, int | np.integer):
        raise InvalidInput(
            f"num_grasps: must be an integer, got {num_grasps!r}", field="num_grasps"
        )
    if num_grasps <= 0:
        raise InvalidInput(f"num_grasps: must be >= 1, got {num_grasps}", field="num_grasps")
    return cloud, vectors / lengths[:, None], int(num_grasps)


def _make_rng(rng: np.random.Generator | None, seed: int | None) -> np.random.Generator:
    if rng is not None and seed is not None:
        raise InvalidInput("seed: give either rng or seed, not both", field="seed")
    if rng is not None:
        if not isinstance(rng, np.random.Generator):
            raise InvalidInput("rng: must be a numpy.random.Generator", field="rng")
        return rng
    return np.random.default_rng(seed)


def principal_axes(points: Float64Array) -> Float64Array:
    """(3, 3) float: the cloud's principal directions as rows, largest variance first.

    Arguments:
        points: (N, 3) float [m].
    """
    centred = points - points.mean(axis=0)
    _, vectors = np.linalg.eigh(centred.T @ centred)
    axes: Float64Array = vectors[:, ::-1].T.copy()
    return axes


def _reference_y(approach: Float64Array, axes: Float64Array) -> Float64Array:
    """(M, 3) unit palm +y: the first of ``axes`` (then the rest, then world axes) that is
    not nearly parallel to the approach, projected into the plane normal to ``approach``."""
    candidates = np.concatenate([axes, np.eye(3)], axis=0)  # (6, 3)
    projected = (
        candidates[None]
        - np.einsum("mi,ci->mc", approach, candidates)[:, :, None] * approach[:, None, :]
    )  # (M, 6, 3)
    lengths = np.linalg.norm(projected, axis=2)
    first = np.argmax(lengths > _PARALLEL_LIMIT, axis=1)  # some world axis always qualifies
    rows = np.arange(len(approach))
    chosen: Float64Array = projected[rows, first] / lengths[rows, first, None]
    return chosen


def _base_rotations(
    normals: Float64Array, axes: Float64Array, rng: np.random.Generator, base_roll: BaseRoll
) -> Float64Array:
    """(M, 3, 3) palm orientations before noise: x = -n, y from the reference direction."""
    x = -normals
    y = _reference_y(x, axes)
    if base_roll == "uniform":
        angle = rng.uniform(0.0, 2.0 * np.pi, len(x))
    else:  # only which side the thumb is on
        angle = np.pi * rng.integers(0, 2, len(x)).astype(np.float64)
    z0 = np.cross(x, y)
    y = np.cos(angle)[:, None] * y + np.sin(angle)[:, None] * z0
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=2)


def sample_heuristic_grasps(
    points: object,
    normals: object,
    num_grasps: int,
    *,
    rng: np.random.Generator | None = None,
    seed: int | None = None,
    frame_id: str = "object",
    settings: HeuristicSettings | None = None,
) -> GraspBatch:
    """Sample grasps around a (partial) point cloud with the original heuristic.

    Arguments:
        points: (N, 3) float [m], the observed cloud in some frame F.
        normals: (N, 3) float, the **outward** surface normal at each point, in F (need not
            be unit length; for a camera view, normals oriented toward the camera are
            outward on the visible surface).
        num_grasps: M >= 1, the number of grasps.
        rng: Random generator to draw from (advanced in place); or give ``seed``.
        seed: Seed for a fresh generator; with neither, the draw is not reproducible.
        frame_id: The name of F, stored in the batch.
        settings: Distances and noise (defaults: the original's, :class:`HeuristicSettings`).

    Returns:
        A :class:`GraspBatch` of M grasps in F: ``palm_link`` poses and 15 pre-shape joints in
        :data:`~service.hand.joints.JOINT_NAMES_15` order.

    Raises:
        InvalidPointCloud: ``points`` is not a finite (N, 3) array with N >= 1.
        InvalidInput: ``normals`` does not match ``points`` or has NaN/inf or zero rows;
            ``num_grasps`` is not an integer >= 1; both ``rng`` and ``seed`` are given; an
            empty ``frame_id``. Each names the argument.
    """
    cloud, unit_normals, count = _validate(points, normals, num_grasps)
    config = settings if settings is not None else HeuristicSettings()
    generator = _make_rng(rng, seed)
    if not frame_id:
        raise InvalidInput("frame_id: must name the frame of the cloud", field="frame_id")
    index = generator.choice(len(cloud), size=count, replace=count > len(cloud))
    anchor, normal = cloud[index], unit_normals[index]
    distance = generator.uniform(config.min_distance_m, config.max_distance_m, count)
    noise = generator.uniform(-config.position_noise_m, config.position_noise_m, (count, 3))
    translations = anchor + distance[:, None] * normal + noise
    base = _base_rotations(normal, principal_axes(cloud), generator, config.base_roll)
    angles = np.stack(
        [
            generator.uniform(-config.roll_noise_rad, config.roll_noise_rad, count),
            generator.uniform(-config.pitch_noise_rad, config.pitch_noise_rad, count),
            generator.uniform(-config.yaw_noise_rad, config.yaw_noise_rad, count),
        ],
        axis=1,
    )
    # Intrinsic x-y-z: R = R0 Rx(roll) Ry(pitch) Rz(yaw), each about the palm's own axes.
    noise_rotation = Rotation.from_euler("XYZ", angles).as_matrix()
    rotations = np.einsum("nij,njk->nik", base, noise_rotation)
    weight = generator.uniform(0.0, 1.0, count)[:, None]
    joints = (1.0 - weight) * OPEN_PRESHAPE + weight * HALF_CLOSED_PRESHAPE
    return GraspBatch(rotations, translations, joints, frame_id, JOINT_NAMES_15)
