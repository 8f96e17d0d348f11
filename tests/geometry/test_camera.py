"""Camera model: intrinsics, pixel rays, look-at poses in the optical convention."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.errors import InvalidInput
from service.geometry.camera import (
    CameraIntrinsics,
    camera_poses_around,
    look_at,
    pixel_rays,
    project_points,
    reference_camera_pose,
    spherical_camera_pose,
)


def assert_rigid(pose: np.ndarray) -> None:
    rotation = pose[:3, :3]
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_array_equal(pose[3], [0, 0, 0, 1])


def test_default_intrinsics_are_640x480_with_64_degree_fov():
    camera = CameraIntrinsics()
    assert (camera.width, camera.height) == (640, 480)
    assert math.degrees(camera.horizontal_fov) == pytest.approx(64.0)
    assert camera.fx == pytest.approx(512.1, abs=0.1)
    assert camera.fx == camera.fy
    assert (camera.cx, camera.cy) == (319.5, 239.5)
    np.testing.assert_allclose(
        camera.matrix, [[camera.fx, 0, 319.5], [0, camera.fy, 239.5], [0, 0, 1]]
    )


def test_from_fov_round_trips():
    camera = CameraIntrinsics.from_fov(160, 120, math.radians(50.0))
    assert camera.horizontal_fov == pytest.approx(math.radians(50.0))
    assert camera.to_dict()["width"] == 160


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"width": 0}, "width"),
        ({"height": -3}, "height"),
        ({"width": 64.5}, "width"),
        ({"fx": 0.0}, "fx"),
        ({"fy": float("nan")}, "fy"),
        ({"cx": float("inf")}, "cx"),
    ],
)
def test_bad_intrinsics_name_the_field(kwargs, field):
    with pytest.raises(InvalidInput) as caught:
        CameraIntrinsics(**kwargs)
    assert caught.value.field == field


def test_from_fov_rejects_bad_fov():
    with pytest.raises(InvalidInput) as caught:
        CameraIntrinsics.from_fov(64, 48, math.pi)
    assert caught.value.field == "horizontal_fov"


def test_pixel_rays_are_unit_row_major_and_project_back_to_their_pixels():
    camera = CameraIntrinsics.from_fov(9, 7, math.radians(60.0))
    rays = pixel_rays(camera)
    assert rays.shape == (63, 3)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    assert np.all(rays[:, 2] > 0)
    grid = rays.reshape(7, 9, 3)
    np.testing.assert_allclose(grid[3, 4], [0.0, 0.0, 1.0], atol=1e-15)  # principal point
    assert grid[3, 8, 0] > 0  # right column: +x is right
    assert grid[6, 4, 1] > 0  # bottom row: +y is down
    uv = project_points(rays, camera)
    u, v = np.meshgrid(np.arange(9), np.arange(7))
    np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], axis=1), atol=1e-9)
    # The image edge (half a pixel beyond the first pixel centre) is at half the FOV.
    slope = -grid[3, 0, 0] / grid[3, 0, 2] * 4.5 / 4.0
    assert math.degrees(2 * math.atan(slope)) == pytest.approx(60.0)


def test_look_at_is_optical_x_right_y_down_z_forward():
    pose = look_at([0.0, -1.0, 0.0], [0.0, 0.0, 0.0])
    assert_rigid(pose)
    np.testing.assert_allclose(pose[:3, 2], [0, 1, 0], atol=1e-12)  # forward along +y
    np.testing.assert_allclose(pose[:3, 0], [1, 0, 0], atol=1e-12)  # right is +x
    np.testing.assert_allclose(pose[:3, 1], [0, 0, -1], atol=1e-12)  # down is -z
    np.testing.assert_allclose(pose[:3, 3], [0, -1, 0])


def test_look_at_puts_the_target_on_the_optical_axis():
    eye, target = np.array([0.4, -0.3, 0.5]), np.array([0.05, 0.02, 0.1])
    pose = look_at(eye, target)
    assert_rigid(pose)
    in_camera = pose[:3, :3].T @ (target - pose[:3, 3])
    np.testing.assert_allclose(in_camera[:2], 0.0, atol=1e-12)
    assert in_camera[2] == pytest.approx(np.linalg.norm(target - eye))
    assert pose[2, 0] == pytest.approx(0.0, abs=1e-12)  # no roll: image x stays horizontal
    assert pose[2, 1] < 0  # image down points down in the world


@pytest.mark.parametrize(
    ("eye", "target", "up", "field"),
    [
        ([0, 0, 1], [0, 0, 0], [0, 0, 1], "up"),
        ([0, 0, 1], [0, 0, 1], [0, 0, 1], "target"),
        ([0, 0, np.nan], [0, 0, 0], [0, 0, 1], "eye"),
        ([0, 0, 1, 2], [0, 0, 0], [0, 0, 1], "eye"),
    ],
)
def test_look_at_rejects_degenerate_input(eye, target, up, field):
    with pytest.raises(InvalidInput) as caught:
        look_at(eye, target, up)
    assert caught.value.field == field


def test_look_at_straight_down_needs_another_up():
    pose = look_at([0, 0, 1], [0, 0, 0], up=[0, 1, 0])
    np.testing.assert_allclose(pose[:3, 2], [0, 0, -1], atol=1e-12)


def test_spherical_pose_distance_and_elevation():
    pose = spherical_camera_pose([0.1, 0.2, 0.0], azimuth=0.3, elevation=0.5, distance=0.7)
    offset = pose[:3, 3] - [0.1, 0.2, 0.0]
    assert np.linalg.norm(offset) == pytest.approx(0.7)
    assert math.asin(offset[2] / 0.7) == pytest.approx(0.5)
    assert math.atan2(offset[1], offset[0]) == pytest.approx(0.3)


def test_camera_poses_around_are_deterministic_and_in_range():
    target = np.array([0.0, 0.0, 0.05])
    poses = camera_poses_around(target, 6, distance=(0.5, 0.8), elevation=(0.2, 0.9), seed=3)
    assert poses.shape == (6, 4, 4)
    np.testing.assert_array_equal(
        poses, camera_poses_around(target, 6, distance=(0.5, 0.8), elevation=(0.2, 0.9), seed=3)
    )
    assert not np.allclose(
        poses, camera_poses_around(target, 6, distance=(0.5, 0.8), elevation=(0.2, 0.9), seed=4)
    )
    for pose in poses:
        assert_rigid(pose)
        offset = pose[:3, 3] - target
        distance = np.linalg.norm(offset)
        assert 0.5 <= distance <= 0.8
        assert 0.2 <= math.asin(offset[2] / distance) <= 0.9
        in_camera = pose[:3, :3].T @ (target - pose[:3, 3])
        np.testing.assert_allclose(in_camera[:2], 0.0, atol=1e-12)
    azimuths = np.sort(np.mod(np.arctan2(poses[:, 1, 3], poses[:, 0, 3]), 2 * np.pi))
    np.testing.assert_allclose(np.diff(azimuths), 2 * np.pi / 6, atol=1e-9)  # all sides covered


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"n_views": 0}, "n_views"),
        ({"n_views": 2, "distance": (0.9, 0.5)}, "distance"),
        ({"n_views": 2, "distance": (-1.0, 0.5)}, "distance"),
        ({"n_views": 2, "elevation": (0.0, 2.0)}, "elevation"),
    ],
)
def test_camera_poses_around_rejects_bad_ranges(kwargs, field):
    with pytest.raises(InvalidInput) as caught:
        camera_poses_around([0, 0, 0], **kwargs)
    assert caught.value.field == field


def test_reference_camera_looks_along_y_17_degrees_down():
    pose = reference_camera_pose()
    assert_rigid(pose)
    np.testing.assert_allclose(pose[:3, 3], [0.5, -0.75, 0.35])
    forward = pose[:3, 2]
    assert math.degrees(math.asin(-forward[2])) == pytest.approx(17.19, abs=0.01)
    assert forward[1] > 0.95
    np.testing.assert_allclose(pose[:3, 0], [1, 0, 0], atol=1e-3)  # right is world +x
