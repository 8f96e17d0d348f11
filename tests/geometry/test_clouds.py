"""Cloud helpers: transforms, centring, RANSAC plane removal, crops, voxels, normals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from service.errors import InvalidInput, InvalidPointCloud
from service.geometry.clouds import (
    PointCloud,
    centre_cloud,
    crop_box,
    estimate_normals,
    in_box,
    remove_plane,
    transform_directions,
    transform_points,
    voxel_downsample,
)
from service.geometry.rotations import invert_transform, rpy_to_matrix


def pose(rpy, xyz):
    transform = np.eye(4)
    transform[:3, :3] = rpy_to_matrix(*rpy)
    transform[:3, 3] = xyz
    return transform


def table_and_box(rng, n_table=4000, n_box=1500, noise=0.002):
    """A noisy table plane z = 0 (0.6 m square) and points on a 10 cm box standing on it."""
    table = np.column_stack(
        [
            rng.uniform(-0.3, 0.3, n_table),
            rng.uniform(-0.3, 0.3, n_table),
            rng.normal(0, noise, n_table),
        ]
    )
    box = rng.uniform([-0.05, -0.05, 0.02], [0.05, 0.05, 0.1], size=(n_box, 3))
    return table, box


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def test_transform_points_and_inverse(rng):
    T = pose((0.1, -0.4, 1.2), (0.3, -0.2, 0.5))
    points = rng.normal(size=(50, 3))
    moved = transform_points(T, points)
    np.testing.assert_allclose(moved, points @ T[:3, :3].T + T[:3, 3])
    np.testing.assert_allclose(transform_points(invert_transform(T), moved), points, atol=1e-12)
    np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(transform_directions(T, points), points @ T[:3, :3].T)
    assert transform_points(T, np.zeros((0, 3))).shape == (0, 3)


def test_transform_points_rejects_non_rigid():
    with pytest.raises(InvalidInput) as caught:
        transform_points(np.diag([2.0, 1.0, 1.0, 1.0]), np.zeros((1, 3)))
    assert caught.value.field == "T"


def test_centre_cloud_is_a_pure_translation(rng):
    points = rng.normal([0.1, -0.05, 0.7], 0.03, size=(300, 3))
    centred, T_camera_centroid = centre_cloud(points)
    centroid = points.mean(axis=0)
    np.testing.assert_allclose(centred, points - centroid)
    np.testing.assert_allclose(centred.mean(axis=0), 0.0, atol=1e-15)
    np.testing.assert_array_equal(T_camera_centroid[:3, :3], np.eye(3))
    np.testing.assert_allclose(T_camera_centroid[:3, 3], centroid)
    np.testing.assert_allclose(transform_points(T_camera_centroid, centred), points, atol=1e-15)


@settings(max_examples=30, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 40), st.just(3)), elements=st.floats(-5, 5)))
def test_centre_cloud_round_trip_property(points):
    centred, T = centre_cloud(points)
    np.testing.assert_allclose(centred.mean(axis=0), 0.0, atol=1e-9)
    np.testing.assert_allclose(centred + T[:3, 3], points, atol=1e-9)


def test_remove_plane_finds_the_table(rng):
    table, box = table_and_box(rng)
    points = np.vstack([table, box])
    result = remove_plane(points, distance=0.01, seed=1)
    normal, offset = result.plane[:3], result.plane[3]
    assert np.linalg.norm(normal) == pytest.approx(1.0)
    assert abs(normal[2]) > 0.999
    assert abs(offset) < 1e-3
    assert result.inliers[: len(table)].all()
    assert not result.inliers[len(table) :].any()
    np.testing.assert_array_equal(result.kept, box)
    assert remove_plane(points, seed=1).plane.tolist() == result.plane.tolist()  # seeded


def test_remove_plane_finds_a_tilted_plane_in_another_frame(rng):
    table, box = table_and_box(rng, noise=0.001)
    T = pose((2.0, 0.3, -0.7), (0.1, 0.2, 0.8))
    points = transform_points(T, np.vstack([table, box]))
    result = remove_plane(points, seed=2)
    expected_normal = T[:3, :3] @ [0, 0, 1]
    assert abs(result.plane[:3] @ expected_normal) > 0.999
    assert result.inliers.sum() == len(table)


def test_remove_plane_axis_keeps_a_big_wall_from_winning(rng):
    # A dense vertical wall has more points than the table: without a hint it wins.
    table, _ = table_and_box(rng, n_table=1000)
    wall = np.column_stack(
        [np.full(3000, 0.2), rng.uniform(-0.3, 0.3, 3000), rng.uniform(0, 0.3, 3000)]
    )
    points = np.vstack([table, wall])
    assert abs(remove_plane(points, seed=0).plane[0]) > 0.99
    hinted = remove_plane(points, seed=0, axis=[0, 0, 1])
    assert abs(hinted.plane[2]) > 0.999
    assert hinted.inliers[: len(table)].all()


def test_in_box_and_crop_box(rng):
    points = rng.uniform(-1, 1, size=(500, 3))
    mask = in_box(points, [-0.5, -np.inf, 0.0], [0.5, np.inf, 1.0])
    expected = (np.abs(points[:, 0]) <= 0.5) & (points[:, 2] >= 0)
    np.testing.assert_array_equal(mask, expected)
    np.testing.assert_array_equal(
        crop_box(points, [-0.5, -np.inf, 0.0], [0.5, np.inf, 1.0]), points[expected]
    )
    with pytest.raises(InvalidInput) as caught:
        in_box(points, [1, 0, 0], [0, 1, 1])
    assert caught.value.field == "lower"


def test_voxel_downsample_reduces_and_keeps_points_in_their_voxels(rng):
    points = rng.uniform(0, 0.2, size=(5000, 3))
    voxel = 0.02
    down = voxel_downsample(points, voxel)
    keys_in = {tuple(key) for key in np.floor(points / voxel).astype(int)}
    keys_out = [tuple(key) for key in np.floor(down / voxel).astype(int)]
    assert len(down) == len(keys_in) < len(points)
    assert len(set(keys_out)) == len(keys_out)  # one point per voxel
    assert set(keys_out) == keys_in  # each centroid lies inside its own voxel
    first = next(iter(keys_in))
    members = points[np.all(np.floor(points / voxel).astype(int) == first, axis=1)]
    np.testing.assert_allclose(down[keys_out.index(first)], members.mean(axis=0))


def test_voxel_downsample_rejects_bad_size():
    with pytest.raises(InvalidInput) as caught:
        voxel_downsample(np.zeros((3, 3)), 0.0)
    assert caught.value.field == "voxel_size"


def test_estimate_normals_on_a_plane_face_the_viewpoint(rng):
    plane = np.column_stack(
        [rng.uniform(-0.1, 0.1, 800), rng.uniform(-0.1, 0.1, 800), np.zeros(800)]
    )
    normals = estimate_normals(plane, k=20, toward=(0.0, 0.0, -1.0))
    np.testing.assert_allclose(normals, np.tile([0, 0, -1.0], (800, 1)), atol=1e-9)


def test_estimate_normals_on_a_sphere_are_radial(rng):
    directions = rng.normal(size=(3000, 3))
    sphere = 0.05 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    normals = estimate_normals(sphere, k=15, toward=(0.0, 0.0, 0.0))
    inward = -sphere / 0.05
    assert np.all(np.einsum("ni,ni->n", normals, inward) > 0.95)


def test_estimate_normals_rejects_small_k():
    with pytest.raises(InvalidInput) as caught:
        estimate_normals(np.random.default_rng(0).normal(size=(10, 3)), k=2)
    assert caught.value.field == "k"


BAD_CLOUDS = {
    "nan": np.array([[0.0, 0.0, np.nan], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "inf": np.array([[0.0, 0.0, np.inf], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
    "wrong_shape": np.zeros((5, 2)),
    "flat": np.zeros(3),
    "empty": np.zeros((0, 3)),
    "text": [["a", "b", "c"]],
}

FUNCTIONS = {
    "centre_cloud": (lambda points: centre_cloud(points), "points_camera"),
    "remove_plane": (lambda points: remove_plane(points), "points"),
    "voxel_downsample": (lambda points: voxel_downsample(points, 0.01), "points"),
    "estimate_normals": (lambda points: estimate_normals(points), "points"),
    "transform_points": (lambda points: transform_points(np.eye(4), points), "points"),
    "crop_box": (lambda points: crop_box(points, [0, 0, 0], [1, 1, 1]), "points"),
    "PointCloud": (lambda points: PointCloud(points, frame_id="camera"), "points"),
}


@pytest.mark.parametrize("bad", BAD_CLOUDS, ids=list(BAD_CLOUDS))
@pytest.mark.parametrize("function", FUNCTIONS, ids=list(FUNCTIONS))
def test_bad_clouds_raise_invalid_point_cloud_naming_the_argument(function, bad):
    call, field = FUNCTIONS[function]
    if bad == "empty" and function in ("transform_points", "crop_box"):
        assert len(call(BAD_CLOUDS[bad])) == 0  # an empty selection is a valid answer here
        return
    with pytest.raises(InvalidPointCloud) as caught:
        call(BAD_CLOUDS[bad])
    assert caught.value.field == field
    assert field in caught.value.message


def test_point_cloud_stores_float32_and_validates_normals(rng):
    points = rng.normal(size=(10, 3))
    cloud = PointCloud(points, frame_id="camera", normals=np.tile([0.0, 0.0, -1.0], (10, 1)))
    assert cloud.points.dtype == np.float32 and cloud.normals is not None
    assert cloud.normals.dtype == np.float32 and len(cloud) == 10
    with pytest.raises(ValueError):
        cloud.points[0, 0] = 1.0  # read-only
    with pytest.raises(InvalidPointCloud) as caught:
        PointCloud(points, frame_id="camera", normals=np.zeros((9, 3)))
    assert caught.value.field == "normals"
    with pytest.raises(InvalidPointCloud) as caught:
        PointCloud(points, frame_id="camera", normals=np.full((10, 3), np.nan))
    assert caught.value.field == "normals"
    with pytest.raises(InvalidInput) as caught:
        PointCloud(points, frame_id="")
    assert caught.value.field == "frame_id"


def test_point_cloud_transformed(rng):
    T = pose((0.3, 0.2, 0.1), (1.0, 2.0, 3.0))
    cloud = PointCloud(
        rng.normal(size=(5, 3)), frame_id="camera", normals=np.tile([1.0, 0, 0], (5, 1))
    )
    world = cloud.transformed(T, "world")
    assert world.frame_id == "world"
    np.testing.assert_allclose(world.points, transform_points(T, cloud.points), atol=1e-6)
    assert world.normals is not None
    np.testing.assert_allclose(world.normals[0], T[:3, 0], atol=1e-6)
