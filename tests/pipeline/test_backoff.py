"""The back-off: colliding placements moved back along their own approach axis (palm_link
+z) to their first free distance, free ones untouched, hopeless ones left as they were."""

from __future__ import annotations

import numpy as np
import pytest

from service.errors import InvalidInput
from service.geometry.rotations import rpy_to_matrix
from service.hand import OPEN_PRESHAPE
from service.pipeline.backoff import BackoffRule, back_off, moved_back
from service.pipeline.collision import CollisionScene, SupportPlane, check_hand_collisions
from tests.pipeline.test_closing import CUBE_SIZE, POWER_GRASP, cube_surface, palms


@pytest.fixture(scope="module")
def cube_scene() -> CollisionScene:
    table = SupportPlane(normal=np.array([0.0, 0.0, 1.0]), offset=-CUBE_SIZE / 2)
    return CollisionScene(cloud=cube_surface(), plane=table)


def verdicts(poses: np.ndarray, scene: CollisionScene) -> np.ndarray:
    joints = np.repeat(OPEN_PRESHAPE[None], len(poses), axis=0)
    return check_hand_collisions(poses, joints, scene, report_links=False).in_collision


def run(poses: np.ndarray, scene: CollisionScene, rule: BackoffRule):
    joints = np.repeat(OPEN_PRESHAPE[None], len(poses), axis=0)
    return back_off(poses, joints, verdicts(poses, scene), scene, rule)


def test_the_rule_lists_its_distances_and_refuses_a_step_beyond_the_maximum():
    np.testing.assert_allclose(BackoffRule(0.005, 0.02).distances, [0.005, 0.01, 0.015, 0.02])
    np.testing.assert_allclose(BackoffRule(0.01, 0.025).distances, [0.01, 0.02])
    for step, most in ((0.03, 0.02), (0.0, 0.02), (-0.01, 0.02)):
        with pytest.raises(InvalidInput) as info:
            BackoffRule(step, most)
        assert info.value.field == "ranking.backoff"


def test_moved_back_goes_along_each_palms_own_plus_z():
    poses = palms(np.zeros(3), np.zeros(3))
    poses[1, :3, :3] = rpy_to_matrix(np.pi / 2, 0.0, 0.0)  # palm +z = world -y
    moved = moved_back(poses, np.array([0.01, 0.02]))
    np.testing.assert_allclose(moved[0, :3, 3], [0.0, 0.0, 0.01], atol=1e-12)
    np.testing.assert_allclose(moved[1, :3, 3], [0.0, -0.02, 0.0], atol=1e-12)
    np.testing.assert_array_equal(moved[:, :3, :3], poses[:, :3, :3])


def test_a_palm_pushed_into_the_cube_comes_back_to_its_first_free_step(cube_scene):
    rule = BackoffRule(0.005, 0.04)
    free = POWER_GRASP
    sunk = POWER_GRASP - np.array([0.0, 0.0, 0.038])  # 38 mm lower: into the cube and table
    poses = palms(free, sunk)
    assert list(verdicts(poses, cube_scene)) == [False, True]
    result = run(poses, cube_scene, rule)
    assert not result.in_collision.any()
    assert result.backoff_m[0] == 0.0
    np.testing.assert_array_equal(result.palm_poses[0], poses[0])
    distance = result.backoff_m[1]
    assert distance > 0 and np.isclose(distance / rule.step_m, round(distance / rule.step_m))
    np.testing.assert_allclose(result.palm_poses[1, :3, 3], sunk + [0.0, 0.0, distance])
    # the smallest free step: one step less still collides
    closer = moved_back(poses[1:], distance - rule.step_m)
    assert verdicts(closer, cube_scene)[0]


def test_a_placement_that_no_back_off_frees_keeps_its_pose_and_verdict(cube_scene):
    buried = palms(np.zeros(3))  # the palm at the cube's centre
    result = run(buried, cube_scene, BackoffRule(0.005, 0.01))
    assert result.in_collision[0] and result.backoff_m[0] == 0.0
    np.testing.assert_array_equal(result.palm_poses, buried)


def test_a_sideways_palm_backs_off_sideways():
    # the power grasp turned a quarter about x around the cube (no table): palm +z = -y
    cube = CollisionScene(cloud=cube_surface())
    pose = palms(np.array([-0.06, -0.06 + 0.038, 0.005]))  # 38 mm into the -y face
    pose[0, :3, :3] = rpy_to_matrix(np.pi / 2, 0.0, 0.0)
    assert verdicts(pose, cube)[0]
    result = run(pose, cube, BackoffRule(0.005, 0.05))
    assert not result.in_collision[0] and result.backoff_m[0] > 0
    step = result.palm_poses[0, :3, 3] - pose[0, :3, 3]
    np.testing.assert_allclose(step, [0.0, -result.backoff_m[0], 0.0], atol=1e-12)
