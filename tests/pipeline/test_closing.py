"""The closing check: fingers swept closed against the cloud, the reach test, the order."""

from __future__ import annotations

import numpy as np
import pytest

from service.errors import InvalidInput
from service.hand import FINGERS, HALF_CLOSED_PRESHAPE, OPEN_PRESHAPE, UPPER_15
from service.pipeline.closing import (
    CLOSING_STEPS_RAD,
    GRASP_CENTRE_PALM,
    ClosingRule,
    check_closing,
    closing_contacts,
    closing_joints,
    grasp_centres,
    preferred_order,
)
from service.pipeline.collision import CollisionScene, SupportPlane, check_hand_collisions

CUBE_SIZE = 0.06
# The reference power grasp of tests/sim/test_trial.py (it lifts the cube in the simulator):
# palm facing down, palm_link axes = cube axes, palm origin above the cube's top face.
POWER_GRASP = np.array([-0.06, 0.005, 0.06])


def cube_surface(size: float = CUBE_SIZE, spacing: float = 0.004) -> np.ndarray:
    """(P, 3) points on the six faces of a cube centred on the origin [m]."""
    half = size / 2
    grid = np.arange(-half, half + 1e-9, spacing)
    a, b = (g.ravel() for g in np.meshgrid(grid, grid))
    faces = []
    for axis in range(3):
        others = [i for i in range(3) if i != axis]
        for sign in (-1.0, 1.0):
            face = np.zeros((len(a), 3))
            face[:, axis], face[:, others[0]], face[:, others[1]] = sign * half, a, b
            faces.append(face)
    return np.unique(np.round(np.concatenate(faces), 9), axis=0)


def palms(*positions: np.ndarray) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(positions), 1, 1))
    poses[:, :3, 3] = positions
    return poses


@pytest.fixture(scope="module")
def cube_scene() -> CollisionScene:
    table = SupportPlane(normal=np.array([0.0, 0.0, 1.0]), offset=-CUBE_SIZE / 2)
    return CollisionScene(cloud=cube_surface(), plane=table)


def test_the_reference_power_grasp_closes_four_fingers_on_the_cube(cube_scene):
    poses = palms(POWER_GRASP)
    joints = OPEN_PRESHAPE[None]
    assert not check_hand_collisions(poses, joints, cube_scene).in_collision[0]
    closure = closing_contacts(poses, joints, cube_scene).closure_rad[0]
    touching = dict(zip(FINGERS, np.isfinite(closure), strict=True))
    # the four fingers hook over the far side; the thumb closes beside the cube
    assert touching == {"Thumb": False, "Index": True, "Middle": True, "Ring": True, "Little": True}
    assert np.all(closure[1:] > 0.0) and np.all(closure[1:] <= CLOSING_STEPS_RAD[-1])


def test_a_hand_ten_centimetres_above_touches_nothing(cube_scene):
    poses = palms(POWER_GRASP + [0.0, 0.0, 0.10])
    closure = closing_contacts(poses, OPEN_PRESHAPE[None], cube_scene).closure_rad
    assert np.isinf(closure).all()


def test_a_closer_preshape_touches_earlier(cube_scene):
    poses = palms(POWER_GRASP + [0.0, 0.0, 0.01])
    both = np.stack([OPEN_PRESHAPE, HALF_CLOSED_PRESHAPE])
    closure = closing_contacts(np.repeat(poses, 2, axis=0), both, cube_scene).closure_rad
    hit = np.isfinite(closure).all(axis=0)
    assert hit[1:].all()
    assert np.all(closure[1, hit] < closure[0, hit])


def test_closing_joints_advance_only_the_flexion_and_stop_at_the_limits():
    closed = closing_joints(OPEN_PRESHAPE[None], (0.5, 10.0))
    assert closed.shape == (2, 1, 15)
    abduction = [i for i in range(15) if i % 3 == 0]
    flexion = [i for i in range(15) if i % 3 != 0]
    assert np.array_equal(closed[:, 0, abduction], np.tile(OPEN_PRESHAPE[abduction], (2, 1)))
    assert np.allclose(
        closed[0, 0, flexion], np.minimum(OPEN_PRESHAPE[flexion] + 0.5, UPPER_15[flexion])
    )
    assert np.array_equal(closed[1, 0, flexion], UPPER_15[flexion])


def test_the_reach_test_measures_the_grasp_centre_against_the_observed_top(cube_scene):
    poses = palms(POWER_GRASP, POWER_GRASP + [0.0, 0.0, 0.10])
    joints = np.tile(OPEN_PRESHAPE, (2, 1))
    check = check_closing(poses, joints, np.zeros(2, bool), cube_scene, ClosingRule())
    top = CUBE_SIZE / 2
    expected = grasp_centres(poses[:, :3, :3], poses[:, :3, 3])[:, 2] - top
    assert np.allclose(check.above_top_m, expected)
    assert check.above_top_m[0] == pytest.approx(POWER_GRASP[2] + GRASP_CENTRE_PALM[2] - top)
    # 1 cm above the top, within the default margin; the raised hand fails both tests
    assert check.passes.tolist() == [True, False]
    assert check.finger_names(0) == ("Index", "Middle", "Ring", "Little")
    strict = check_closing(poses, joints, np.zeros(2, bool), cube_scene, ClosingRule(4, 0.005))
    assert strict.passes.tolist() == [False, False]
    five = check_closing(poses, joints, np.zeros(2, bool), cube_scene, ClosingRule(5, None))
    assert five.passes.tolist() == [False, False]


def test_grasps_in_collision_are_not_checked_and_without_a_plane_reach_is_skipped(cube_scene):
    poses = palms(POWER_GRASP, POWER_GRASP)
    joints = np.tile(OPEN_PRESHAPE, (2, 1))
    check = check_closing(poses, joints, np.array([True, False]), cube_scene, ClosingRule())
    assert check.checked.tolist() == [False, True]
    assert not check.touching[0].any() and np.isnan(check.above_top_m[0])
    assert check.passes.tolist() == [False, True]
    no_plane = CollisionScene(cloud=cube_scene.cloud)
    raised = palms(POWER_GRASP + [0.0, 0.0, 0.012])  # the fingers still reach the cube
    check = check_closing(raised, OPEN_PRESHAPE[None], np.zeros(1, bool), no_plane, ClosingRule())
    assert np.isnan(check.above_top_m[0]) and check.passes[0]
    assert not check_closing(
        raised, OPEN_PRESHAPE[None], np.zeros(1, bool), cube_scene, ClosingRule()
    ).passes[0]


def test_without_a_cloud_nothing_is_checked():
    scene = CollisionScene(plane=SupportPlane(normal=np.array([0.0, 0.0, 1.0])))
    check = check_closing(
        palms(POWER_GRASP), OPEN_PRESHAPE[None], np.zeros(1, bool), scene, ClosingRule(0)
    )
    assert not check.checked.any() and not check.passes.any()


def test_preferred_order_moves_passing_grasps_first_and_keeps_the_order_within_groups(
    cube_scene,
):
    away = POWER_GRASP + [0.0, 0.0, 0.10]
    poses = palms(away, POWER_GRASP, away, POWER_GRASP - [0.0, 0.0, 0.002])
    joints = np.tile(OPEN_PRESHAPE, (4, 1))
    check = check_closing(poses, joints, np.zeros(4, bool), cube_scene, ClosingRule())
    assert check.passes.tolist() == [False, True, False, True]
    order = preferred_order(check)
    assert order.tolist() == [1, 3, 0, 2]
    assert check.take(order).passes.tolist() == [True, True, False, False]


@pytest.mark.parametrize(
    ("steps", "field"), [((), "steps_rad"), ((0.0, 0.1), "steps_rad"), ((0.2, 0.1), "steps_rad")]
)
def test_bad_steps_are_refused(cube_scene, steps, field):
    with pytest.raises(InvalidInput) as error:
        closing_contacts(palms(POWER_GRASP), OPEN_PRESHAPE[None], cube_scene, steps_rad=steps)
    assert error.value.field == field


def test_bad_rules_and_joints_are_refused(cube_scene):
    with pytest.raises(InvalidInput, match="min_fingers"):
        ClosingRule(6)
    with pytest.raises(InvalidInput, match="reach_margin_m"):
        ClosingRule(4, float("nan"))
    with pytest.raises(InvalidInput, match="joints15"):
        closing_contacts(palms(POWER_GRASP), np.zeros((1, 14)), cube_scene)
