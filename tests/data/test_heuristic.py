"""The heuristic grasp sampler: geometry of the samples, joints, determinism, validation."""

from __future__ import annotations

import numpy as np
import pytest

from service.data.heuristic import HeuristicSettings, sample_heuristic_grasps
from service.errors import InvalidInput, InvalidPointCloud
from service.hand.joints import (
    HALF_CLOSED_PRESHAPE,
    JOINT_NAMES_15,
    LOWER_15,
    OPEN_PRESHAPE,
    UPPER_15,
)
from service.hand.kinematics import APPROACH_AXIS

NOISE = 0.01
# Pitch and yaw noise tilt the approach axis: its x component stays >= cos(0.3)^2.
MIN_ALIGNMENT = np.cos(0.3) ** 2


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


def test_palms_lie_4_5_to_11_5_cm_along_the_normal_of_a_plane() -> None:
    points, normals = plane()
    batch = sample_heuristic_grasps(points, normals, 2000, seed=1)
    height = batch.translations[:, 2]  # distance along the normal +z
    assert height.min() >= 0.045 - NOISE and height.max() <= 0.115 + NOISE
    assert height.min() < 0.05 and height.max() > 0.11  # the whole range is used


def test_palms_lie_at_the_right_distance_from_a_sphere() -> None:
    radius = 0.04
    batch = sample_heuristic_grasps(sphere(radius), sphere(radius) / radius, 2000, seed=2)
    # The surface point is p, the palm p + d n + noise with |noise| <= sqrt(3) cm.
    gap = np.linalg.norm(batch.translations, axis=1) - radius
    bound = NOISE * np.sqrt(3)
    assert gap.min() >= 0.045 - bound and gap.max() <= 0.115 + bound


def test_approach_axes_point_into_the_object() -> None:
    points = sphere()
    batch = sample_heuristic_grasps(points, points, 1000, seed=3)
    approach = approach_axes(batch.rotations)
    inward = -batch.translations / np.linalg.norm(batch.translations, axis=1, keepdims=True)
    # Against the outward normal of the chosen point, hence roughly toward the centre.
    assert np.all(np.einsum("ni,ni->n", approach, inward) > 0.8)
    points_plane, normals_plane = plane()
    flat = sample_heuristic_grasps(points_plane, normals_plane, 1000, seed=3)
    down = approach_axes(flat.rotations) @ np.array([0.0, 0.0, -1.0])
    assert down.min() >= MIN_ALIGNMENT - 1e-9
    assert down.min() < 0.95  # the pitch / yaw noise is there


def test_roll_is_centred_on_the_principal_axis() -> None:
    rng = np.random.default_rng(4)
    points = np.column_stack([rng.uniform(-0.08, 0.08, 600), rng.uniform(-0.02, 0.02, 600)])
    points = np.column_stack([points, np.zeros(600)])  # a long strip along x, normals +z
    normals = np.tile([0.0, 0.0, 1.0], (600, 1))
    batch = sample_heuristic_grasps(points, normals, 3000, seed=4)
    y = batch.rotations[:, :, 1]
    # Angle of palm +y from the strip's long axis, ignoring the random thumb side (mod pi).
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
