"""Ray-cast partial views: visibility, depth, noise, normals, frames, YCB objects, CLI."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import trimesh

from service.errors import InvalidInput
from service.geometry import render_cli
from service.geometry.camera import CameraIntrinsics, camera_poses_around, look_at
from service.geometry.clouds import crop_box, remove_plane, transform_points
from service.geometry.render import (
    NO_HIT,
    TABLE_ID,
    DepthNoise,
    load_object_mesh,
    place_on_table,
    render_depth,
    render_partial_view,
)
from tests.conftest import YCB_DIR as YCB

YCB_URDFS = sorted(YCB.glob("*/model.urdf"))
assert len(YCB_URDFS) == 8, "the eight vendored YCB objects are missing"
SMALL = CameraIntrinsics.from_fov(160, 120, math.radians(64.0))
MEDIUM = CameraIntrinsics.from_fov(320, 240, math.radians(64.0))
EXACT = DepthNoise.none()
HALF = 0.1  # half edge of the test cube [m]


@pytest.fixture(scope="module")
def cube():
    """A 0.2 m cube centred at the origin (object frame)."""
    return trimesh.creation.box(extents=(2 * HALF, 2 * HALF, 2 * HALF))


@pytest.fixture(scope="module")
def banana():
    return load_object_mesh(YCB / "YcbBanana" / "model.urdf")


def surface_distance(mesh, points):
    _, distance, _ = trimesh.proximity.closest_point(mesh, points)
    return distance


def test_frontal_view_of_a_cube_sees_only_the_front_face(cube):
    T_world_camera = look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    view = render_partial_view(cube, T_world_camera, SMALL, noise=EXACT, include_table=False)
    world = view.points_world
    assert len(world) > 100
    np.testing.assert_allclose(world[:, 0], HALF, atol=1e-9)  # all on the x = +0.1 face
    # A plane facing the camera at 0.9 m: depth is exactly 0.9 m (camera z, not range).
    np.testing.assert_allclose(view.points_camera[:, 2], 1.0 - HALF, atol=1e-9)
    assert set(np.unique(view.hit_id)) == {NO_HIT, 1}
    np.testing.assert_allclose(view.depth[view.hit_id == 1], 1.0 - HALF, atol=1e-9)
    assert np.all(view.depth[view.hit_id == NO_HIT] == 0)


def test_oblique_view_of_a_cube_sees_three_faces_and_no_far_side(cube):
    T_world_camera = look_at([0.6, 0.5, 0.7], [0.0, 0.0, 0.0])
    view = render_partial_view(cube, T_world_camera, MEDIUM, noise=EXACT, include_table=False)
    world = view.points_world
    on_face = np.abs(world - HALF) < 1e-7  # (N, 3): on the +x, +y, +z faces
    assert np.all(on_face.any(axis=1))
    assert np.all(on_face.sum(axis=0) > 100)
    # Nothing on the three far faces: every hit triangle faces +x, +y or +z.
    normals_world = view.normals_camera @ T_world_camera[:3, :3].T
    assert np.all(np.isclose(normals_world, 1.0).sum(axis=1) == 1)
    assert np.all(normals_world > -1e-12)
    np.testing.assert_allclose(surface_distance(cube, world), 0.0, atol=1e-9)


def test_table_depth_matches_the_analytic_distance(cube):
    # Looking straight down from 1 m: the table (z = 0) fills the image at depth 1 m; the
    # cube is out of view, far to the side, on a table big enough to reach under the camera.
    far_cube = cube.copy().apply_translation([3.0, 0.0, HALF])
    T_world_camera = look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], up=[0.0, 1.0, 0.0])
    image = render_depth(far_cube, T_world_camera, SMALL, table_size=10.0)
    assert np.all(image.hit_id == TABLE_ID)
    np.testing.assert_allclose(image.depth, 1.0, atol=1e-9)
    np.testing.assert_allclose(image.points_camera[..., 2], 1.0, atol=1e-9)
    np.testing.assert_allclose(
        image.normals_camera.reshape(-1, 3), [[0, 0, -1]] * image.depth.size, atol=1e-12
    )


def test_table_occludes_and_is_segmented_away(cube):
    placed_cube, T_world_object = place_on_table(cube)
    assert placed_cube.bounds[0, 2] == pytest.approx(0.0)
    T_world_camera = look_at([0.8, 0.0, 0.4], [0.0, 0.0, HALF])
    view = render_partial_view(
        cube, T_world_camera, SMALL, T_world_object=T_world_object, noise=EXACT
    )
    assert len(view.table_points_camera) > 1000
    table_world = transform_points(T_world_camera, view.table_points_camera)
    np.testing.assert_allclose(table_world[:, 2], 0.0, atol=1e-9)
    assert view.points_world[:, 2].min() > 1e-9  # the cube's bottom is never seen
    labels = set(np.unique(view.hit_id))
    assert labels == {NO_HIT, TABLE_ID, 1}
    # A camera below the table top sees only the table's underside.
    below = render_partial_view(
        cube, look_at([0.8, 0.0, -0.1], [0.0, 0.0, HALF]), SMALL, T_world_object=T_world_object
    )
    assert len(below.points_camera) == 0


def test_noise_free_points_lie_on_the_mesh_and_frames_are_consistent(banana):
    placed, T_world_object = place_on_table(banana, yaw=0.7, xy=(0.1, -0.05))
    T_world_camera = camera_poses_around(placed.bounds.mean(axis=0), 1, seed=5)[0]
    view = render_partial_view(
        banana, T_world_camera, MEDIUM, T_world_object=T_world_object, noise=EXACT
    )
    assert len(view.points_camera) > 300
    sample = np.random.default_rng(0).choice(len(view.points_camera), 300, replace=False)
    # camera -> world lands on the world mesh; camera -> object lands on the object mesh.
    world = transform_points(T_world_camera, view.points_camera[sample])
    assert surface_distance(placed, world).max() < 1e-5
    assert surface_distance(banana, view.points_object[sample]).max() < 1e-5
    np.testing.assert_allclose(view.points_world[sample], world)


def test_normals_point_toward_the_camera(banana):
    placed, T_world_object = place_on_table(banana)
    for T_world_camera in camera_poses_around(placed.bounds.mean(axis=0), 3, seed=2):
        view = render_partial_view(
            banana, T_world_camera, SMALL, T_world_object=T_world_object, noise=EXACT
        )
        normals, points = view.normals_camera, view.points_camera
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)
        assert np.all(np.einsum("ni,ni->n", normals, -points) > 0)


def test_cube_face_normals_are_the_face_normals(cube):
    T_world_camera = look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    view = render_partial_view(cube, T_world_camera, SMALL, noise=EXACT, include_table=False)
    normals_world = view.normals_camera @ T_world_camera[:3, :3].T
    np.testing.assert_allclose(normals_world, [[1.0, 0.0, 0.0]] * len(normals_world), atol=1e-12)


def test_centring_keeps_the_camera_orientation(banana):
    placed, T_world_object = place_on_table(banana)
    T_world_camera = camera_poses_around(placed.bounds.mean(axis=0), 1, seed=1)[0]
    view = render_partial_view(banana, T_world_camera, SMALL, T_world_object=T_world_object, seed=3)
    centred, T_camera_centroid = view.centred()
    np.testing.assert_array_equal(T_camera_centroid[:3, :3], np.eye(3))
    np.testing.assert_allclose(centred, view.points_camera - view.points_camera.mean(axis=0))
    np.testing.assert_allclose(T_camera_centroid[:3, 3], view.points_camera.mean(axis=0))


def test_depth_noise_follows_the_model_along_the_ray(cube):
    T_world_camera = look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    noise = DepthNoise(sigma_base=0.002, sigma_quadratic=0.0019)
    exact = render_partial_view(cube, T_world_camera, MEDIUM, noise=EXACT, include_table=False)
    noisy = render_partial_view(
        cube, T_world_camera, MEDIUM, noise=noise, seed=1, include_table=False
    )
    np.testing.assert_array_equal(exact.pixels, noisy.pixels)  # the pixel stays the same
    errors = noisy.points_camera[:, 2] - exact.points_camera[:, 2]
    expected = noise.sigma(0.9)
    assert float(expected) == pytest.approx(0.002 + 0.0019 * 0.25)
    assert abs(errors.mean()) < 3 * expected / math.sqrt(len(errors))
    assert errors.std() == pytest.approx(expected, rel=0.1)
    # Along the ray: the noisy point is a positive multiple of the exact one.
    cross = np.cross(noisy.points_camera, exact.points_camera)
    np.testing.assert_allclose(cross, 0.0, atol=1e-12)
    again = render_partial_view(
        cube, T_world_camera, MEDIUM, noise=noise, seed=1, include_table=False
    )
    np.testing.assert_array_equal(again.points_camera, noisy.points_camera)
    other = render_partial_view(
        cube, T_world_camera, MEDIUM, noise=noise, seed=2, include_table=False
    )
    assert not np.array_equal(other.points_camera, noisy.points_camera)


def test_dropout_removes_about_that_fraction(cube):
    T_world_camera = look_at([1.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    full = render_partial_view(cube, T_world_camera, MEDIUM, noise=EXACT, include_table=False)
    dropped = render_partial_view(
        cube, T_world_camera, MEDIUM, noise=DepthNoise(dropout=0.3), include_table=False
    )
    assert len(dropped.points_camera) / len(full.points_camera) == pytest.approx(0.7, abs=0.03)
    assert np.count_nonzero(dropped.depth) == len(dropped.points_camera)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"sigma_base": -0.1}, "sigma_base"),
        ({"dropout": 1.0}, "dropout"),
        ({"sigma_quadratic": float("nan")}, "sigma_quadratic"),
    ],
)
def test_bad_noise_names_the_field(kwargs, field):
    with pytest.raises(InvalidInput) as caught:
        DepthNoise(**kwargs)
    assert caught.value.field == field


def test_bad_camera_pose_names_the_argument(cube):
    with pytest.raises(InvalidInput) as caught:
        render_partial_view(cube, np.eye(3), SMALL)
    assert caught.value.field == "T_world_camera"
    with pytest.raises(InvalidInput) as caught:
        render_depth([], np.eye(4), SMALL)
    assert caught.value.field == "meshes"


def test_place_on_table_rests_the_lowest_point_on_z0(banana):
    tilt = trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0])[:3, :3]
    placed, T = place_on_table(banana, yaw=1.0, xy=(0.2, 0.3), rotation=tilt)
    assert placed.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(T[:2, 3], [0.2, 0.3])
    np.testing.assert_allclose(placed.vertices, transform_points(T, banana.vertices))
    with pytest.raises(InvalidInput) as caught:
        place_on_table(banana, rotation=np.eye(3) * 2)
    assert caught.value.field == "rotation"


def test_load_urdf_applies_scale_and_origin():
    chef = load_object_mesh(YCB / "YcbMasterChefCan" / "model.urdf")
    raw = load_object_mesh(YCB / "YcbMasterChefCan" / "visual.obj")
    np.testing.assert_allclose(chef.bounds, raw.bounds * 0.7, atol=1e-12)
    mustard = load_object_mesh(YCB / "YcbMustardBottle" / "model.urdf")
    raw = load_object_mesh(YCB / "YcbMustardBottle" / "visual.obj")
    rz = trimesh.transformations.rotation_matrix(1.57, [0, 0, 1])
    np.testing.assert_allclose(
        mustard.vertices, trimesh.transform_points(raw.vertices, rz), atol=1e-12
    )


def test_load_urdf_falls_back_to_the_collision_mesh(tmp_path):
    trimesh.creation.box(extents=(0.1, 0.2, 0.3)).export(tmp_path / "hull.stl")
    (tmp_path / "model.urdf").write_text(
        '<robot name="r"><link name="base">'
        '<visual><geometry><mesh filename="missing.obj"/></geometry></visual>'
        '<collision><origin xyz="0 0 0.15"/><geometry>'
        '<mesh filename="package://pkg/meshes/hull.stl" scale="2 2 2"/>'
        "</geometry></collision>"
        "</link></robot>"
    )
    mesh = load_object_mesh(tmp_path / "model.urdf")
    np.testing.assert_allclose(mesh.extents, [0.2, 0.4, 0.6])
    np.testing.assert_allclose(mesh.bounds[:, 2], [-0.15, 0.45])


@pytest.mark.parametrize("name", ["nothing.obj", "model.txt"])
def test_load_object_mesh_rejects_bad_paths(tmp_path, name):
    if name.endswith(".txt"):
        (tmp_path / name).write_text("hello")
    with pytest.raises(InvalidInput) as caught:
        load_object_mesh(tmp_path / name)
    assert caught.value.field == "path"


@pytest.mark.parametrize("urdf", YCB_URDFS, ids=[path.parent.name for path in YCB_URDFS])
def test_every_ycb_object_renders_and_segments(urdf):
    mesh = load_object_mesh(urdf)
    placed, T_world_object = place_on_table(mesh, yaw=0.4)
    poses = camera_poses_around(placed.bounds.mean(axis=0), 2, distance=(0.45, 0.7), seed=11)
    for index, T_world_camera in enumerate(poses):
        view = render_partial_view(
            mesh, T_world_camera, MEDIUM, T_world_object=T_world_object, seed=index
        )
        points = view.points_camera
        assert len(points) >= 300, f"{urdf.parent.name}: only {len(points)} points"
        assert np.isfinite(points).all() and np.isfinite(view.normals_camera).all()
        assert points[:, 2].min() > 0.2
        world_z = view.points_world[:, 2]
        assert world_z.min() > -0.005  # label segmentation: no table point (within noise)
        # As for a real camera (§12): crop the workspace, then RANSAC removes the table.
        both = transform_points(T_world_camera, np.vstack([points, view.table_points_camera]))
        workspace = crop_box(both, [-0.4, -0.4, -0.05], [0.4, 0.4, 0.5])
        result = remove_plane(workspace, distance=0.01, seed=0, axis=[0.0, 0.0, 1.0])
        assert abs(result.plane[2]) > 0.9999 and abs(result.plane[3]) < 1e-3  # z = 0
        assert len(result.kept) >= 0.5 * len(points)
        kept_z = result.kept[:, 2]
        assert kept_z.min() > 0.005, f"{urdf.parent.name}: table points survive segmentation"


def test_render_cli_writes_views(tmp_path):
    parser = argparse.ArgumentParser()
    render_cli.add_arguments(parser)
    urdf = YCB / "YcbTennisBall" / "model.urdf"
    args = parser.parse_args(
        [
            "--object",
            str(urdf),
            "--views",
            "2",
            "--out",
            str(tmp_path),
            "--seed",
            "3",
            "--width",
            "160",
            "--height",
            "120",
            "--fov",
            "60",
        ]
    )
    assert render_cli.run(args) == 0
    summary = json.loads((tmp_path / "views.json").read_text())
    assert len(summary["views"]) == 2
    assert set(summary["frames"]) == {"world", "camera", "object", "centroid"}
    assert summary["intrinsics"]["width"] == 160
    for entry in summary["views"]:
        data = np.load(tmp_path / entry["npz"])
        assert (tmp_path / entry["png"]).stat().st_size > 1000
        points = data["points_camera"]
        assert points.shape == (entry["num_points"], 3) and entry["num_points"] > 50
        assert data["normals_camera"].shape == points.shape
        np.testing.assert_allclose(
            data["points_centred"], points - data["T_camera_centroid"][:3, 3], atol=1e-6
        )
        np.testing.assert_array_equal(data["T_camera_centroid"][:3, :3], np.eye(3))
        np.testing.assert_allclose(np.array(entry["T_world_camera"]), data["T_world_camera"])
        assert data["intrinsics"][0] == 160


def test_render_cli_reports_bad_input(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    render_cli.add_arguments(parser)
    args = parser.parse_args(["--object", str(tmp_path / "missing.urdf"), "--out", str(tmp_path)])
    assert render_cli.run(args) == 2
    assert "path" in capsys.readouterr().err


def test_ffhflow_render_subcommand(tmp_path):
    from service.cli import main

    urdf = YCB / "YcbFoamBrick" / "model.urdf"
    code = main(
        [
            "render",
            "--object",
            str(urdf),
            "--views",
            "2",
            "--out",
            str(tmp_path),
            "--width",
            "160",
            "--height",
            "120",
            "--no-png",
        ]
    )
    assert code == 0
    assert sorted(path.name for path in tmp_path.iterdir()) == [
        "view_000.npz",
        "view_001.npz",
        "views.json",
    ]
