"""The heuristic grasp sampler: geometry of the samples, joints, determinism, validation."""

from __future__ import annotations

import numpy as np
import pytest

from service.data.heuristic import GRASP_OFFSET_M, HeuristicSettings, sample_heuristic_grasps
from service.errors import InvalidInput, InvalidPointCloud
from service.geometry.grasps import GraspBatch
from service.hand.joints import (
    HALF_CLOSED_PRESHAPE,
    JOINT_NAMES_15,
    LOWER_15,
    OPEN_PRESHAPE,
    UPPER_15,
)
from service.hand.kinematics import APPROACH_AXIS

NOISE = 0.01
# Pitch and yaw noise tilt the approach axis: its alignment with -n stays >= cos(0.3)^2.
MIN_ALIGNMENT = np.cos(0.3) ** 2
FIXED = HeuristicSettings(centre_on_cloud=False)  # the grasp point stays over the surface point
OFFSET = np.array([*GRASP_OFFSET_M, 0.0])


def sphere(radius: float = 0.04, count: int = 500, seed: int = 0) -> np.ndarray:
    """(count, 3) points on a sphere about the origin (their outward normals are p / r)."""
    directions = np.random.default_rng(seed).normal(size=(count, 3))
    return radius * directions / np.linalg.norm(directions, axis=1, keepdims=True)


def plane(count: int = 400, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points on z = 0 with normals +z (unnormalised, length 2)."""
    xy = np.random.default_rng(seed).uniform(-0.05, 0.05, (count, 2))
    points = np.column_stack([xy, np.zeros(count)])
    return points, np.tile([0.0, 0.0, 2.0], (count, 1))


def approach_axes(batch_rotations: np.ndarray) -> np.ndarray:
    return batch_rotations @ APPROACH_AXIS


def grasp_points(batch: GraspBatch) -> np.ndarray:
    """(M, 3) the grasp point (GRASP_OFFSET_M in the palm plane) of each grasp."""
    return batch.translations + batch.rotations @ OFFSET


NEAR, FAR = HeuristicSettings().min_distance_m, HeuristicSettings().max_distance_m


def test_default_standoff_is_0_5_to_2_5_cm() -> None:
    assert (NEAR, FAR) == (0.005, 0.025)


def test_grasp_points_lie_at_the_standoff_along_the_normal_of_a_plane() -> None:
    points, normals = plane()
    batch = sample_heuristic_grasps(points, normals, 2000, seed=1, settings=FIXED)
    height = grasp_points(batch)[:, 2]  # distance along the normal +z
    assert height.min() >= NEAR - NOISE and height.max() <= FAR + NOISE
    assert height.min() < NEAR - 0.005 and height.max() > FAR + 0.005  # whole range used


def test_grasp_points_lie_at_the_right_distance_from_a_sphere() -> None:
    radius = 0.04
    points = sphere(radius)
    batch = sample_heuristic_grasps(points, points / radius, 2000, seed=2, settings=FIXED)
    # The surface point is p, the grasp point p + d n + noise with |noise| <= sqrt(3) cm.
    gap = np.linalg.norm(grasp_points(batch), axis=1) - radius
    bound = NOISE * np.sqrt(3)
    assert gap.min() >= NEAR - bound and gap.max() <= FAR + bound


def test_centre_on_cloud_puts_the_centroid_along_the_fingers() -> None:
    points, normals = plane()
    batch = sample_heuristic_grasps(points, normals, 500, seed=3)
    along = np.einsum(
        "ni,ni->n", points.mean(axis=0) - batch.translations, batch.rotations[:, :, 0]
    )
    assert np.allclose(along, 0.06)


def test_the_palm_faces_the_surface() -> None:
    points = sphere()
    batch = sample_heuristic_grasps(points, points, 1000, seed=3, settings=FIXED)
    approach = approach_axes(batch.rotations)
    inward = -grasp_points(batch) / np.linalg.norm(grasp_points(batch), axis=1, keepdims=True)
    # Against the outward normal of the chosen point, hence roughly toward the centre.
    assert np.all(np.einsum("ni,ni->n", approach, inward) > 0.7)
    points_plane, normals_plane = plane()
    flat = sample_heuristic_grasps(points_plane, normals_plane, 1000, seed=3)
    down = approach_axes(flat.rotations) @ np.array([0.0, 0.0, -1.0])
    assert down.min() >= MIN_ALIGNMENT - 1e-9
    assert down.min() < 0.95  # the pitch / yaw noise is there
    # the palm's +z is the outward normal: the fingers lie across the surface
    assert np.all(np.abs(flat.rotations[:, 2, 0]) < np.sin(0.3 * np.sqrt(2)) + 1e-9)


def test_fingers_approach_keeps_the_literal_original() -> None:
    points, normals = plane()
    original = HeuristicSettings(approach="fingers", min_distance_m=0.045, max_distance_m=0.115)
    batch = sample_heuristic_grasps(points, normals, 2000, seed=4, settings=original)
    height = batch.translations[:, 2]  # the palm origin itself, 4.5-11.5 cm out
    assert height.min() >= 0.045 - NOISE and height.max() <= 0.115 + NOISE
    into = batch.rotations[:, :, 0] @ np.array([0.0, 0.0, -1.0])  # palm +x into the surface
    assert into.min() >= MIN_ALIGNMENT - 1e-9


def test_roll_is_centred_on_the_principal_axis() -> None:
    rng = np.random.default_rng(4)
    points = np.column_stack([rng.uniform(-0.08, 0.08, 600), rng.uniform(-0.02, 0.02, 600)])
    points = np.column_stack([points, np.zeros(600)])  # a long strip along x, normals +z
    normals = np.tile([0.0, 0.0, 1.0], (600, 1))
    batch = sample_heuristic_grasps(points, normals, 3000, seed=4)
    y = batch.rotations[:, :, 1]
    # Angle of palm +y from the strip's long axis, ignoring the random thumb side (mod pi):
    # the fingers (palm +x) close across the strip's short side.
    offset = np.mod(np.arctan2(y[:, 1], y[:, 0]) + np.pi / 2, np.pi) - np.pi / 2
    tilt = 0.3 * np.sqrt(2)  # pitch / yaw noise can add a little heading change
    assert np.abs(offset).max() <= 0.7 + tilt
    assert np.abs(offset).max() > 0.6  # the roll noise is there
    assert np.mean(y[:, 0] > 0) == pytest.approx(0.5, abs=0.05)  # both thumb sides
    uniform = sample_heuristic_grasps(
        points, normals, 2000, seed=4, settings=HeuristicSettings(base_roll="uniform")
    )
    heading = np.arctan2(uniform.rotations[:, 1, 1], uniform.rotations[:, 0, 1])
    counts, _ = np.histogram(heading, bins=8, range=(-np.pi, np.pi))
    assert counts.min() > 150  # roughly uniform


def test_collision_rejection_returns_collision_free_grasps() -> None:
    pytest.importorskip("fcl")
    from service.pipeline.collision import CollisionScene, SupportPlane, check_hand_collisions

    points = sphere(0.03, 400) + [0.0, 0.0, 0.03]  # a ball resting on the table z = 0
    normals = points - [0.0, 0.0, 0.03]
    scene = CollisionScene(cloud=points, plane=SupportPlane(np.array([0.0, 0.0, 1.0]), 0.0))
    raw = sample_heuristic_grasps(points, normals, 200, seed=5)
    raw_hits = check_hand_collisions(raw.as_matrices(), raw.joints, scene).in_collision
    assert raw_hits.mean() > 0.3  # without rejection many candidates collide
    settings = HeuristicSettings(reject_collisions=True, support_plane=(0.0, 0.0, 1.0, 0.0))
    kept = sample_heuristic_grasps(points, normals, 50, seed=5, settings=settings)
    assert len(kept) == 50
    assert not check_hand_collisions(kept.as_matrices(), kept.joints, scene).in_collision.any()
    again = sample_heuristic_grasps(points, normals, 50, seed=5, settings=settings)
    assert np.array_equal(kept.translations, again.translations)


def test_rotations_are_proper_and_frame_is_kept() -> None:
    points = sphere()
    batch = sample_heuristic_grasps(points, points, 200, seed=5, frame_id="camera")
    assert batch.frame_id == "camera"
    assert batch.joint_names == JOINT_NAMES_15
    gram = np.einsum("nji,njk->nik", batch.rotations, batch.rotations)
    assert np.allclose(gram, np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(batch.rotations), 1.0)


def test_joints_are_within_limits_and_mixed() -> None:
    points = sphere()
    batch = sample_heuristic_grasps(points, points, 500, seed=6)
    assert np.all(batch.joints >= LOWER_15 - 1e-12) and np.all(batch.joints <= UPPER_15 + 1e-12)
    span = HALF_CLOSED_PRESHAPE - OPEN_PRESHAPE
    moving = span != 0
    weights = (batch.joints - OPEN_PRESHAPE)[:, moving] / span[moving]
    # One convex weight per grasp, shared by every joint.
    assert np.allclose(weights, weights[:, :1], atol=1e-12)
    assert weights.min() >= 0.0 and weights.max() <= 1.0
    assert weights.min() < 0.1 and weights.max() > 0.9
    assert np.ptp(weights) > 0.5


def test_seeded_sampling_is_deterministic() -> None:
    points = sphere()
    first = sample_heuristic_grasps(points, points, 100, seed=7)
    second = sample_heuristic_grasps(points, points, 100, rng=np.random.default_rng(7))
    other = sample_heuristic_grasps(points, points, 100, seed=8)
    for a, b in ((first.rotations, second.rotations), (first.translations, second.translations)):
        assert np.array_equal(a, b)
    assert np.array_equal(first.joints, second.joints)
    assert not np.array_equal(first.translations, other.translations)


def test_more_grasps_than_points() -> None:
    points = sphere(count=5)
    batch = sample_heuristic_grasps(points, points, 50, seed=9)
    assert len(batch) == 50


@pytest.mark.parametrize(
    ("points", "normals", "num_grasps", "field", "error"),
    [
        (np.full((10, 3), np.nan), np.ones((10, 3)), 5, "points", InvalidPointCloud),
        (np.zeros((0, 3)), np.zeros((0, 3)), 5, "points", InvalidPointCloud),
        (np.zeros((10, 2)), np.ones((10, 2)), 5, "points", InvalidPointCloud),
        (np.zeros((10, 3)), np.ones((9, 3)), 5, "normals", InvalidInput),
        (np.zeros((10, 3)), np.full((10, 3), np.inf), 5, "normals", InvalidInput),
        (np.zeros((10, 3)), np.zeros((10, 3)), 5, "normals", InvalidInput),
        (np.zeros((10, 3)), np.ones((10, 3)), 0, "num_grasps", InvalidInput),
        (np.zeros((10, 3)), np.ones((10, 3)), -3, "num_grasps", InvalidInput),
        (np.zeros((10, 3)), np.ones((10, 3)), 2.5, "num_grasps", InvalidInput),
        (np.zeros((10, 3)), np.ones((10, 3)), True, "num_grasps", InvalidInput),
    ],
)
def test_bad_input_names_the_argument(
    points: np.ndarray, normals: np.ndarray, num_grasps: object, field: str, error: type
) -> None:
    with pytest.raises(error) as raised:
        sample_heuristic_grasps(points, normals, num_grasps, seed=0)  # type: ignore[arg-type]
    assert raised.value.field == field
    assert field in str(raised.value)


def test_rng_and_seed_together_are_rejected() -> None:
    points = sphere()
    with pytest.raises(InvalidInput) as raised:
        sample_heuristic_grasps(points, points, 5, seed=1, rng=np.random.default_rng(1))
    assert raised.value.field == "seed"
    with pytest.raises(InvalidInput) as raised:
        sample_heuristic_grasps(points, points, 5, seed=1, frame_id="")
    assert raised.value.field == "frame_id"


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="max_distance_m"):
        HeuristicSettings(min_distance_m=0.2, max_distance_m=0.1)
    with pytest.raises(ValueError, match="max_half_closed"):
        HeuristicSettings(min_half_closed=0.8, max_half_closed=0.2)
    with pytest.raises(ValueError):
        HeuristicSettings(approach="thumb")  # type: ignore[arg-type]
