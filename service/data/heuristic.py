"""The heuristic grasp sampler of the original data generation (method doc §12), adapted to
our hand model by measurement in our simulator.

For a point cloud with outward surface normals, each grasp is built from one cloud point
``p`` with normal ``n``. With the defaults (``approach="palm"``):

- **orientation**: the palm faces the surface: ``palm_link`` +z along ``n``, so the palm's
  inner side (``-z``, :data:`service.hand.APPROACH_AXIS`) points into the surface; palm +y
  (across the fingers) along a *reference direction* projected into the tangent plane, so
  the fingers (palm +x) lie across it; then noise rotations of ±0.7 rad about the approach
  axis (roll) and ±0.3 / ±0.3 rad about palm +y and palm +x (the two tilts), applied in the
  palm frame (``R = R0 Rz(roll) Ry(pitch) Rx(yaw)``) and **about the grasp point** below;
- **position**: the *grasp point* ``g = (grasp_offset_m, 0)`` of the palm plane (6.5 cm
  along the fingers, under the proximal phalanges, see :data:`GRASP_OFFSET_M`) is put at
  ``p + d n``, ``d ~ U[0.5, 2.5] cm`` (the gap between palm plane and surface), plus uniform
  noise of ±1 cm on each axis. With ``centre_on_cloud`` (default) the hand is then slid along
  its finger axis (palm +x) so that the cloud's centroid lies 6 cm along it: the fingers hook
  the far side of the object and press it against the thumb base;
- **pre-shape**: a random convex mix ``(1 - w) OPEN + w HALF_CLOSED``, ``w ~ U[0, 1]`` per grasp
  (the original mixes eigengrasps; ours are the hand model's two canonical pre-shapes).

The reference direction (the base roll) follows the original, which aligned palm +y with the
longer side of the object's bounding-box face: with ``base_roll="principal_axis"`` it is the
cloud's principal axis (largest variance; the second axis where the first is nearly parallel
to the approach axis), so the fingers close around the object's short side; its sign (which
side the thumb is on, a half turn about the approach axis) is drawn at random per grasp, since
a cloud has no reliable "up". ``base_roll="uniform"`` draws the base roll uniformly in [0, 2π).
Points are drawn without replacement while ``num_grasps`` does not exceed the cloud size.

Optionally (``reject_collisions=True``) candidates whose pre-shaped hand overlaps the cloud
(points inflated by 3 mm) or the ``support_plane`` are discarded with
:func:`service.pipeline.collision.check_hand_collisions` and new ones drawn.

Departures from the original recipe, and why (measured with ``benchmarks/heuristic_sweep.py``
on 2 objects of each train family and the 8 YCB objects, 40 grasps each; the tables are in
``docs/data.md`` § "Heuristic grasps"; rates over all sampled grasps)
------------------------------------------------------------------------------------------
1. **Approach axis.** The original aligned "the palm's axis" with the normal; taken as
   ``palm_link`` +x (the finger direction) into the surface at 4.5-11.5 cm, 99.1 % of the
   grasps on the train families (99.4 % on YCB) start in collision and none succeeds: the
   open fingers reach 15 cm along +x and the thumb-finger aperture is only ~5 cm.
   ``approach="fingers"`` keeps that variant.
2. **Standoff.** With the palm facing the surface at 4.5-11.5 cm the closing fingers reach at
   most ~5 cm below the palm plane: 0 % success, 32 % failures (no contact or slip), 68 %
   collisions. The power grasp of a 6 cm cube (``tests/sim/test_trial.py``) and a grid on a
   7 cm train box succeed only with a 2-3 cm gap between palm plane and surface and the object
   top 6-7 cm along the fingers; hence ``d ~ U[1.5, 3.5] cm`` (moved closer in 6.), measured
   at the grasp point :data:`GRASP_OFFSET_M`, not at the palm origin (0.9 % success, 89 %
   collisions).
3. **Noise pivot.** Roll and tilts rotate the hand about the grasp point rather than the
   ``palm_link`` origin, 6.5 cm away from it (a ±0.7 rad roll about the origin would move the
   grasp point by up to 4.5 cm).
4. **Centring along the fingers** (``centre_on_cloud``): successes need the object's far side
   within reach of the finger hooks. Among the collision-free grasps, aligning the cloud
   centroid at 6 cm along the fingers raised success from 1.9 % to 3.9 % (train, one object per
   family) and from 8.3 % to 11.7 % (similar split); over all grasps without rejection the
   difference is within the noise (0.5 % vs 0.9 %). Weak evidence; kept as the default.
5. **Collision rejection** (``reject_collisions``, off by default to keep exactly
   ``num_grasps`` grasps): the cheap checker agrees with the simulator's placement check on
   98 % of the grasps (it is slightly conservative: 3 mm inflated points); with it (and the
   1.5-3.5 cm standoff, the old pre-shapes and trial) 4.9 % of the returned grasps succeeded
   on the train families and 2.5 % on YCB (5 % / 2.5 % collisions).

6. **Closer standoff** (``d ~ U[0.5, 2.5] cm`` instead of 1.5-3.5 cm), measured after the
   thumb pre-shape and trial changes (thumb abducted to its limit, a 0.1 s squeeze before the
   lift, torsional friction of the finger pads): with rejection on, success rose from 9.0 %
   to 12.2 % (train, 20 grasps per object) and from 6.9 % to 13.1 % (YCB); most of the
   remaining failures close on nothing (the fingers reach at most ~5 cm below the palm
   plane) or lose the object during the lift. 0-2 cm gave the same within noise and more
   rejected candidates.

Rates of the final defaults are in ``docs/data.md``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.spatial.transform import Rotation

from service.errors import InvalidInput
from service.geometry.grasps import GraspBatch
from service.hand.joints import HALF_CLOSED_PRESHAPE, JOINT_NAMES_15, OPEN_PRESHAPE
from service.typed import BoolArray, Float64Array
from service.validation import as_finite_array, as_points

BaseRoll = Literal["principal_axis", "uniform"]
Approach = Literal["palm", "fingers"]

GRASP_OFFSET_M: tuple[float, float] = (0.065, -0.005)
"""(x, y) [m] in ``palm_link`` of the grasp point in the palm plane (z = 0): under the
proximal phalanges of the middle fingers, where a grid of palm-down grasps of a 6-7 cm box puts
the top of the object in the successful grasps (``tests/sim/test_trial.py``: cube centre at
(0.06, -0.005, -0.06))."""

_PARALLEL_LIMIT = 0.3
"""A reference direction whose tangent-plane projection is shorter than this (|sin| of its
angle to the normal, i.e. within ~17 degrees of it) is replaced by the next one."""


class HeuristicSettings(BaseModel):
    """Parameters of the heuristic sampler; defaults are our measured adaptation of the
    original's (method doc §12), see the module docstring for each departure."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    approach: Approach = "palm"
    """``"palm"``: palm_link +z along the outward normal (the palm faces the surface).
    ``"fingers"``: palm_link +x along the inward normal, the literal original reading."""
    min_distance_m: float = Field(default=0.005, ge=0.0)
    """Closest distance [m] of the grasp point from the surface point along the normal
    (the original: 0.045, measured at the palm origin)."""
    max_distance_m: float = Field(default=0.025, ge=0.0)
    """Farthest distance [m] of the grasp point from the surface point along the normal
    (the original: 0.115)."""
    grasp_offset_m: tuple[float, float] = GRASP_OFFSET_M
    """(x, y) [m] in palm_link of the point placed over the surface point (``"palm"`` only;
    ``"fingers"`` places the palm origin, as the original)."""
    centre_on_cloud: bool = True
    """``"palm"`` only: slide the hand along palm +x so that the cloud centroid lies at
    ``centre_along_fingers_m`` along the fingers."""
    centre_along_fingers_m: float = 0.06
    """[m] along palm +x where ``centre_on_cloud`` puts the cloud centroid."""
    position_noise_m: float = Field(default=0.01, ge=0.0)
    """Half-width of the uniform noise added to each palm coordinate [m]."""
    roll_noise_rad: float = Field(default=0.7, ge=0.0)
    """Half-width of the uniform roll noise about the approach axis [rad]."""
    pitch_noise_rad: float = Field(default=0.3, ge=0.0)
    """Half-width of the uniform tilt noise about palm +y [rad]."""
    yaw_noise_rad: float = Field(default=0.3, ge=0.0)
    """Half-width of the uniform tilt noise about the third palm axis [rad] (palm +x for
    ``"palm"``, palm +z for ``"fingers"``)."""
    base_roll: BaseRoll = "principal_axis"
    """How the roll about the approach axis is centred, see the module docstring."""
    min_half_closed: float = Field(default=0.0, ge=0.0, le=1.0)
    """Lower end of the pre-shape weight ``w`` (0 = open)."""
    max_half_closed: float = Field(default=1.0, ge=0.0, le=1.0)
    """Upper end of the pre-shape weight ``w`` (1 = half closed)."""
    reject_collisions: bool = False
    """Discard candidates whose pre-shaped hand overlaps the cloud or ``support_plane``
    (cheap checker) and draw new ones; fewer than ``num_grasps`` grasps are returned when
    ``max_candidates_per_grasp * num_grasps`` draws do not give enough."""
    support_plane: tuple[float, float, float, float] | None = None
    """``(nx, ny, nz, offset)`` of the table in the cloud's frame (points ``p`` with
    ``n @ p < offset`` are inside), checked with ``reject_collisions``."""
    max_candidates_per_grasp: int = Field(default=100, ge=1)
    """Draw limit per requested grasp with ``reject_collisions``."""

    @model_validator(mode="after")
    def _ordered(self) -> HeuristicSettings:
        if self.max_distance_m < self.min_distance_m:
            raise ValueError("max_distance_m must be >= min_distance_m")
        if self.max_half_closed < self.min_half_closed:
            raise ValueError("max_half_closed must be >= min_half_closed")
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
    normals: Float64Array,
    axes: Float64Array,
    rng: np.random.Generator,
    base_roll: BaseRoll,
    approach: Approach,
) -> Float64Array:
    """(M, 3, 3) palm orientations before noise.

    ``"palm"``: z = n, y from the reference direction, x = y × z. ``"fingers"``: x = -n,
    y from the reference direction, z = x × y. Then the base roll about the approach axis.
    """
    axis = normals if approach == "palm" else -normals
    y = _reference_y(axis, axes)
    if base_roll == "uniform":
        angle = rng.uniform(0.0, 2.0 * np.pi, len(axis))
    else:  # only which side the thumb is on
        angle = np.pi * rng.integers(0, 2, len(axis)).astype(np.float64)
    other = np.cross(axis, y)
    y = np.cos(angle)[:, None] * y + np.sin(angle)[:, None] * other
    if approach == "palm":
        return np.stack([np.cross(y, axis), y, axis], axis=2)
    return np.stack([axis, y, np.cross(axis, y)], axis=2)


def _draw(
    cloud: Float64Array,
    unit_normals: Float64Array,
    count: int,
    config: HeuristicSettings,
    generator: np.random.Generator,
    frame_id: str,
) -> GraspBatch:
    """``count`` candidates, without collision rejection."""
    index = generator.choice(len(cloud), size=count, replace=count > len(cloud))
    anchor, normal = cloud[index], unit_normals[index]
    distance = generator.uniform(config.min_distance_m, config.max_distance_m, count)
    noise = generator.uniform(-config.position_noise_m, config.position_noise_m, (count, 3))
    base = _base_rotations(
        normal, principal_axes(cloud), generator, config.base_roll, config.approach
    )
    angles = np.stack(
        [
            generator.uniform(-config.roll_noise_rad, config.roll_noise_rad, count),
            generator.uniform(-config.pitch_noise_rad, config.pitch_noise_rad, count),
            generator.uniform(-config.yaw_noise_rad, config.yaw_noise_rad, count),
        ],
        axis=1,
    )
    # Intrinsic, about the palm's own axes: roll about the approach axis first.
    order = "ZYX" if config.approach == "palm" else "XYZ"
    rotations = np.einsum("nij,njk->nik", base, Rotation.from_euler(order, angles).as_matrix())
    translations = anchor + distance[:, None] * normal + noise
    if config.approach == "palm":
        offset = np.array([*config.grasp_offset_m, 0.0])
        translations = translations - rotations @ offset  # rotated about the grasp point
        if config.centre_on_cloud:
            fingers = rotations[:, :, 0]
            along = np.einsum("ni,ni->n", cloud.mean(axis=0) - translations, fingers)
            translations = translations + (along - config.centre_along_fingers_m)[:, None] * fingers
    weight = generator.uniform(config.min_half_closed, config.max_half_closed, count)[:, None]
    joints = (1.0 - weight) * OPEN_PRESHAPE + weight * HALF_CLOSED_PRESHAPE
    return GraspBatch(rotations, translations, joints, frame_id, JOINT_NAMES_15)


def _collision_free(
    batch: GraspBatch, cloud: Float64Array, plane: tuple[float, float, float, float] | None
) -> BoolArray:
    """(M,) bool: the candidates whose pre-shaped hand overlaps neither cloud nor plane."""
    from service.pipeline.collision import CollisionScene, SupportPlane, check_hand_collisions

    support = None if plane is None else SupportPlane(np.array(plane[:3]), plane[3])
    scene = CollisionScene(cloud=cloud, plane=support)
    result = check_hand_collisions(batch.as_matrices(), batch.joints, scene, report_links=False)
    free: BoolArray = ~result.in_collision
    return free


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
    """Sample grasps around a (partial) point cloud with the (adapted) original heuristic.

    Arguments:
        points: (N, 3) float [m], the observed cloud in some frame F.
        normals: (N, 3) float, the **outward** surface normal at each point, in F (need not
            be unit length; for a camera view, normals oriented toward the camera are
            outward on the visible surface).
        num_grasps: M >= 1, the number of grasps.
        rng: Random generator to draw from (advanced in place); or give ``seed``.
        seed: Seed for a fresh generator; with neither, the draw is not reproducible.
        frame_id: The name of F, stored in the batch.
        settings: Distances, noise, convention (defaults: :class:`HeuristicSettings`).

    Returns:
        A :class:`GraspBatch` of M grasps in F (fewer only with ``reject_collisions``, when
        not enough collision-free candidates were found): ``palm_link`` poses and 15
        pre-shape joints in :data:`~service.hand.joints.JOINT_NAMES_15` order.

    Raises:
        InvalidPointCloud: ``points`` is not a finite (N, 3) array with N >= 1.
        InvalidInput: ``normals`` does not match ``points`` or has NaN/inf or zero rows;
            ``num_grasps`` is not an integer >= 1; both ``rng`` and ``seed`` are given; an
            empty ``frame_id``; no collision-free candidate at all with
            ``reject_collisions``. Each names the argument.
    """
    cloud, unit_normals, count = _validate(points, normals, num_grasps)
    config = settings if settings is not None else HeuristicSettings()
    generator = _make_rng(rng, seed)
    if not frame_id:
        raise InvalidInput("frame_id: must name the frame of the cloud", field="frame_id")
    if not config.reject_collisions:
        return _draw(cloud, unit_normals, count, config, generator, frame_id)
    kept: list[GraspBatch] = []
    found, drawn = 0, 0
    budget = config.max_candidates_per_grasp * count
    while found < count and drawn < budget:
        size = min(budget - drawn, max(64, 4 * (count - found)))
        batch = _draw(cloud, unit_normals, size, config, generator, frame_id)
        drawn += size
        free = np.flatnonzero(_collision_free(batch, cloud, config.support_plane))
        take = free[: count - found]
        if len(take):
            kept.append(batch[take])
            found += len(take)
    if not kept:
        raise InvalidInput(
            f"settings: no collision-free grasp in {drawn} candidates", field="settings"
        )
    return GraspBatch(
        np.concatenate([b.rotations for b in kept]),
        np.concatenate([b.translations for b in kept]),
        np.concatenate([b.joints for b in kept]),
        frame_id,
        JOINT_NAMES_15,
    )
