"""Tests of service.pipeline.collision: constructed cases, backend cross-checks, validation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("fcl")

from service.errors import InvalidInput, InvalidPointCloud  # noqa: E402
from service.hand.shapes import CollisionShape  # noqa: E402
from service.pipeline.collision import (  # noqa: E402
    CollisionScene,
    ObstacleBox,
    ObstacleMesh,
    SupportPlane,
    check_collisions,
    check_hand_collisions,
    octree_binary_data,
)

TABLE = SupportPlane(normal=np.array([0.0, 0.0, 1.0]), offset=0.0)


def pose(translation=(0.0, 0.0, 0.0), rotation=None):
    matrix = np.eye(4)
    if rotation is not None:
        matrix[:3, :3] = rotation
    matrix[:3, 3] = translation
    return matrix


def box_shape(name, half):
    return CollisionShape(name, f"{name}_link", "box", np.eye(4), half_extents=np.asarray(half))


def capsule_shape(name, radius, length):
    return CollisionShape(name, f"{name}_link", "capsule", np.eye(4), radius=radius, length=length)


def cube_mesh(name, centre, half):
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    faces = np.array(
        [
            [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
            [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
        ]
    )  # fmt: skip
    return ObstacleMesh(name, corners * half + np.asarray(centre), faces)


# ---------------------------------------------------------------------------------------------
# Brute force: every point against every shape, no culling, written independently
# ---------------------------------------------------------------------------------------------


def brute_distance(shape, shape_pose, points):
    """Exact signed distance (P,) of points to one shape."""
    local = (points - shape_pose[:3, 3]) @ shape_pose[:3, :3]
    if shape.kind == "box":
        half = np.asarray(shape.half_extents)
        clamped = np.clip(local, -half, half)
        outside = np.linalg.norm(local - clamped, axis=1)
        depth = np.min(half - np.abs(local), axis=1)
        return np.where(outside > 0.0, outside, -depth)
    a = np.array([0.0, 0.0, -0.5 * shape.length])
    b = -a
    t = np.clip(((local - a) @ (b - a)) / max(float((b - a) @ (b - a)), 1e-30), 0.0, 1.0)
    closest = a + t[:, None] * (b - a)
    return np.linalg.norm(local - closest, axis=1) - shape.radius


def brute_cloud(shapes, poses, cloud):
    """(N, S) minimum signed distance of the cloud points to each shape."""
    return np.array(
        [[brute_distance(s, poses[n, i], cloud).min() for i, s in enumerate(shapes)]
         for n in range(len(poses))]
    )  # fmt: skip


def random_scene(rng, num_grasps=5):
    num_points = int(rng.integers(50, 400))
    cloud = rng.uniform(-0.03, 0.03, size=(num_points, 3))
    shapes = []
    for i in range(4):
        if rng.random() < 0.5:
            shapes.append(box_shape(f"b{i}", rng.uniform(0.003, 0.02, size=3)))
        else:
            shapes.append(capsule_shape(f"c{i}", rng.uniform(0.003, 0.012), rng.uniform(0, 0.04)))
    rotations = Rotation.random(num_grasps * len(shapes), random_state=rng).as_matrix()
    poses = np.tile(np.eye(4), (num_grasps, len(shapes), 1, 1))
    poses[..., :3, :3] = rotations.reshape(num_grasps, len(shapes), 3, 3)
    poses[..., :3, 3] = rng.uniform(-0.05, 0.05, size=(num_grasps, len(shapes), 3))
    return tuple(shapes), poses, cloud


def hit_sets(result):
    return [set(c) for c in result.contacts]


# ---------------------------------------------------------------------------------------------
# Constructed cases
# ---------------------------------------------------------------------------------------------


def test_box_inside_obstacle_box_collides():
    shapes = (box_shape("palm", [0.01, 0.01, 0.01]),)
    scene = CollisionScene(boxes=(ObstacleBox("crate", np.array([0.1, 0.1, 0.1]), pose()),))
    result = check_collisions(shapes, pose()[None, None], scene)
    assert result.in_collision.tolist() == [True]
    assert result.contacts[0] == (("palm_link", "crate"),)
    assert result.links_in_collision(0) == {"palm_link"}


def test_shapes_one_metre_away_do_not_collide():
    rng = np.random.default_rng(1)
    shapes = (box_shape("a", [0.02, 0.03, 0.01]), capsule_shape("b", 0.01, 0.04))
    scene = CollisionScene(
        cloud=rng.uniform(-0.05, 0.05, size=(1000, 3)) + [0, 0, 0.05],
        plane=TABLE,
        boxes=(ObstacleBox("crate", np.array([0.05, 0.05, 0.05]), pose((0.2, 0, 0.05))),),
        meshes=(cube_mesh("cube", (-0.2, 0.0, 0.05), 0.05),),
    )
    poses = np.stack(
        [pose((0, 0, 1.0)), pose((0.05, 0, 1.0), Rotation.random(random_state=2).as_matrix())]
    )
    for backend in ("numpy", "fcl"):
        result = check_collisions(shapes, poses[None], scene, cloud_backend=backend)
        assert not result.in_collision.any()
        assert result.contacts == ((),)
    result = check_collisions(shapes, poses[None], scene, compute_distance=True, distance_cap=2.0)
    assert result.min_distance is not None
    assert result.min_distance[0] > 0.8


@pytest.mark.parametrize("plane_backend", ["analytic", "fcl"])
def test_capsule_slightly_into_plane_collides_and_names_link(plane_backend):
    shapes = (box_shape("other", [0.01, 0.01, 0.01]), capsule_shape("tip", 0.01, 0.04))
    # Capsule lying flat (axis along x), its lowest point 0.5 mm below the table.
    lying = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    poses = np.stack([pose((0, 0, 0.2)), pose((0.1, 0, 0.0095), lying)])[None]
    scene = CollisionScene(plane=TABLE)
    result = check_collisions(shapes, poses, scene, plane_backend=plane_backend)
    assert result.in_collision.tolist() == [True]
    assert result.contacts[0] == (("tip_link", "plane"),)


@pytest.mark.parametrize("plane_backend", ["analytic", "fcl"])
def test_capsule_one_millimetre_above_plane_is_free(plane_backend):
    shapes = (capsule_shape("tip", 0.01, 0.04),)
    upright = pose((0, 0, 0.02 + 0.01 + 0.001))
    scene = CollisionScene(plane=TABLE)
    result = check_collisions(shapes, upright[None, None], scene, plane_backend=plane_backend)
    assert result.in_collision.tolist() == [False]
    distance = check_collisions(shapes, upright[None, None], scene, compute_distance=True)
    np.testing.assert_allclose(distance.min_distance, [0.001], atol=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "fcl"])
def test_box_surrounded_by_cloud_collides_via_cloud(backend):
    rng = np.random.default_rng(3)
    cloud = rng.uniform(-0.05, 0.05, size=(5000, 3))
    shapes = (box_shape("palm", [0.01, 0.02, 0.005]), box_shape("far", [0.01, 0.01, 0.01]))
    poses = np.stack([pose(), pose((0.5, 0, 0))])[None]
    scene = CollisionScene(cloud=cloud, plane=SupportPlane(np.array([0, 0, 1.0]), -1.0))
    result = check_collisions(shapes, poses, scene, cloud_backend=backend)
    assert result.in_collision.tolist() == [True]
    assert result.contacts[0] == (("palm_link", "cloud"),)


def test_box_in_empty_pocket_of_cloud_is_free():
    # Points on a sphere of radius 5 cm around a 1 cm cube: the cube is surrounded but free.
    rng = np.random.default_rng(4)
    directions = rng.normal(size=(3000, 3))
    cloud = 0.05 * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    shapes = (box_shape("palm", [0.01, 0.01, 0.01]),)
    for backend in ("numpy", "fcl"):
        scene = CollisionScene(cloud=cloud)
        result = check_collisions(shapes, pose()[None, None], scene, cloud_backend=backend)
        assert result.in_collision.tolist() == [False]


def test_shape_inside_closed_mesh_collides():
    shapes = (box_shape("palm", [0.005, 0.005, 0.005]),)
    scene = CollisionScene(meshes=(cube_mesh("cube", (0, 0, 0), 0.05),))
    result = check_collisions(shapes, pose()[None, None], scene)
    assert result.contacts[0] == (("palm_link", "cube"),)
    crossing = check_collisions(shapes, pose((0.05, 0, 0))[None, None], scene)
    assert crossing.in_collision.tolist() == [True]
    outside = check_collisions(shapes, pose((0.06, 0, 0))[None, None], scene)
    assert outside.in_collision.tolist() == [False]


def test_report_links_false_gives_same_verdicts_without_contacts():
    rng = np.random.default_rng(5)
    shapes, poses, cloud = random_scene(rng, num_grasps=20)
    poses[::2, :, 0, 3] += 0.2  # half the grasps away from the cloud
    scene = CollisionScene(cloud=cloud, plane=SupportPlane(np.array([0, 0, 1.0]), -0.03))
    full = check_collisions(shapes, poses, scene)
    fast = check_collisions(shapes, poses, scene, report_links=False)
    np.testing.assert_array_equal(full.in_collision, fast.in_collision)
    assert all(c == () for c in fast.contacts)
    assert 0 < full.in_collision.sum() < len(poses)


def test_empty_batch():
    shapes = (box_shape("palm", [0.01, 0.01, 0.01]),)
    result = check_collisions(shapes, np.zeros((0, 1, 4, 4)), CollisionScene(plane=TABLE))
    assert result.in_collision.shape == (0,)
    assert result.contacts == ()


# ---------------------------------------------------------------------------------------------
# Cross-checks: numpy backend, FCL backend and brute force on random scenes
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(60))
def test_cloud_backends_agree_with_brute_force(seed):
    rng = np.random.default_rng(seed)
    shapes, poses, cloud = random_scene(rng)
    radius = float(rng.choice([0.0, 0.002, 0.003]))
    scene = CollisionScene(cloud=cloud, cloud_radius=radius, octree_resolution=0.0015)
    clearance = brute_cloud(shapes, poses, cloud) - radius  # (N, S)
    expected = [{(shapes[s].link, "cloud") for s in np.flatnonzero(row < 0.0)} for row in clearance]
    numpy_result = check_collisions(shapes, poses, scene, cloud_backend="numpy")
    assert hit_sets(numpy_result) == expected
    np.testing.assert_array_equal(numpy_result.in_collision, (clearance < 0).any(axis=1))
    boolean = check_collisions(shapes, poses, scene, report_links=False)
    np.testing.assert_array_equal(boolean.in_collision, numpy_result.in_collision)

    # The octree backend is exact outside a band of half a voxel diagonal around the boundary.
    fcl_result = check_collisions(shapes, poses, scene, cloud_backend="fcl")
    half_diagonal = 0.0015 * np.sqrt(3) / 2
    band = max(half_diagonal, 2 * half_diagonal - radius) + 1e-6
    for n, row in enumerate(clearance):
        got = {link for link, _ in fcl_result.contacts[n]}
        for s, value in enumerate(row):
            if value < -band:
                assert shapes[s].link in got
            elif value > band:
                assert shapes[s].link not in got

    distance = check_collisions(shapes, poses, scene, compute_distance=True, distance_cap=0.05)
    assert distance.min_distance is not None
    np.testing.assert_allclose(distance.min_distance, np.minimum(clearance.min(axis=1), 0.05))
    assert hit_sets(distance) == expected


def test_fcl_backend_matches_on_clear_cases():
    """Over many scenes, the FCL backend has enough unambiguous cases to be tested."""
    unambiguous = 0
    for seed in range(20):
        rng = np.random.default_rng(1000 + seed)
        shapes, poses, cloud = random_scene(rng)
        scene = CollisionScene(cloud=cloud, octree_resolution=0.001)
        clearance = brute_cloud(shapes, poses, cloud) - scene.cloud_radius
        result = check_collisions(shapes, poses, scene, cloud_backend="fcl", report_links=False)
        clear = np.all(np.abs(clearance) > 0.001, axis=1)
        unambiguous += int(clear.sum())
        np.testing.assert_array_equal(
            result.in_collision[clear], (clearance < 0).any(axis=1)[clear]
        )
    assert unambiguous > 30


@pytest.mark.parametrize("seed", range(10))
def test_plane_backends_agree(seed):
    rng = np.random.default_rng(200 + seed)
    shapes, poses, _ = random_scene(rng, num_grasps=20)
    scene = CollisionScene(plane=SupportPlane(rng.normal(size=3), rng.uniform(-0.02, 0.02)))
    analytic = check_collisions(shapes, poses, scene)
    via_fcl = check_collisions(shapes, poses, scene, plane_backend="fcl")
    assert analytic.contacts == via_fcl.contacts
    assert 0 < analytic.in_collision.sum()


def test_octree_stream_marks_exactly_the_given_voxels():
    import fcl

    res = 0.01
    keys = np.array([[0, 0, 0], [3, -2, 1], [-5, -5, -5], [7, 7, -1]]) + 32768
    tree = fcl.OcTree(res, data=np.frombuffer(octree_binary_data(keys), np.int8).tolist())
    octree = fcl.CollisionObject(tree, fcl.Transform())
    probe = fcl.CollisionObject(fcl.Box(0.002, 0.002, 0.002), fcl.Transform())
    occupied = {tuple(k) for k in (keys - 32768).tolist()}
    for key in np.ndindex(15, 15, 15):
        k = np.array(key) - 7
        probe.setTranslation((k + 0.5) * res)
        hit = fcl.collide(probe, octree, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
        assert hit == (tuple(k.tolist()) in occupied), k


# ---------------------------------------------------------------------------------------------
# Distances
# ---------------------------------------------------------------------------------------------


def test_distances_match_analytic_values():
    shapes = (box_shape("palm", [0.01, 0.02, 0.03]), capsule_shape("tip", 0.005, 0.02))
    far = pose((5.0, 5.0, 5.0))
    # Box above the table: clearance = height - half height.
    above = np.stack([pose((0, 0, 0.05)), far])[None]
    result = check_collisions(shapes, above, CollisionScene(plane=TABLE), compute_distance=True)
    np.testing.assert_allclose(result.min_distance, [0.02], atol=1e-12)
    # Capsule 2 mm into the table: minus the penetration depth.
    into = np.stack([far, pose((0, 0, 0.01 + 0.005 - 0.002))])[None]
    result = check_collisions(shapes, into, CollisionScene(plane=TABLE), compute_distance=True)
    np.testing.assert_allclose(result.min_distance, [-0.002], atol=1e-12)
    # Capsule end-on to one cloud point: distance - capsule radius - cloud radius.
    scene = CollisionScene(cloud=np.array([[0.0, 0.0, 0.05]]), cloud_radius=0.003)
    end_on = np.stack([far, pose()])[None]
    result = check_collisions(shapes, end_on, scene, compute_distance=True)
    np.testing.assert_allclose(result.min_distance, [0.05 - 0.01 - 0.005 - 0.003], atol=1e-12)
    # Box 7 mm from a box obstacle, and 4 mm into it.
    crate = ObstacleBox("crate", np.array([0.05, 0.05, 0.05]), pose((0.0, 0.0, -0.08)))
    gap = np.stack([pose((0, 0, -0.03 + 0.03 + 0.007)), far])[None]
    result = check_collisions(shapes, gap, CollisionScene(boxes=(crate,)), compute_distance=True)
    np.testing.assert_allclose(result.min_distance, [0.007], atol=1e-6)
    deep = np.stack([pose((0, 0, -0.03 + 0.03 - 0.004)), far])[None]
    result = check_collisions(shapes, deep, CollisionScene(boxes=(crate,)), compute_distance=True)
    assert result.in_collision.tolist() == [True]
    np.testing.assert_allclose(result.min_distance, [-0.004], atol=1e-6)
    # Box 1 cm beside a cube mesh.
    cube = CollisionScene(meshes=(cube_mesh("cube", (0.0, 0.0, 0.0), 0.05),))
    beside = np.stack([pose((0.05 + 0.01 + 0.01, 0, 0)), far])[None]
    result = check_collisions(shapes, beside, cube, compute_distance=True)
    np.testing.assert_allclose(result.min_distance, [0.01], atol=1e-6)


def test_distance_is_capped():
    shapes = (box_shape("palm", [0.01, 0.01, 0.01]),)
    scene = CollisionScene(cloud=np.zeros((1, 3)), plane=TABLE)
    result = check_collisions(shapes, pose((0, 0, 3.0))[None, None], scene, compute_distance=True)
    np.testing.assert_allclose(result.min_distance, [0.1])


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------


def _raises(error, field, call):
    with pytest.raises(error) as info:
        call()
    assert info.value.field == field
    assert field in str(info.value)


def test_bad_inputs_name_the_argument():
    shapes = (box_shape("palm", [0.01, 0.01, 0.01]),)
    scene = CollisionScene(plane=TABLE)
    good = pose()[None, None]
    nan = good.copy()
    nan[0, 0, 0, 3] = np.nan
    scaled = good.copy()
    scaled[0, 0, :3, :3] *= 2.0
    mirrored = good.copy()
    mirrored[0, 0, 0, 0] = -1.0
    _raises(InvalidInput, "shape_poses", lambda: check_collisions(shapes, nan, scene))
    _raises(InvalidInput, "shape_poses", lambda: check_collisions(shapes, good[0], scene))
    _raises(InvalidInput, "shape_poses", lambda: check_collisions(shapes, scaled, scene))
    _raises(InvalidInput, "shape_poses", lambda: check_collisions(shapes, mirrored, scene))
    two = np.tile(good, (1, 2, 1, 1))
    _raises(InvalidInput, "shape_poses", lambda: check_collisions(shapes, two, scene))
    _raises(InvalidInput, "shapes", lambda: check_collisions((), good, scene))
    _raises(InvalidInput, "scene", lambda: check_collisions(shapes, good, object()))
    _raises(
        InvalidInput,
        "cloud_backend",
        lambda: check_collisions(shapes, good, scene, cloud_backend="gpu"),
    )
    _raises(
        InvalidInput,
        "distance_cap",
        lambda: check_collisions(shapes, good, scene, distance_cap=-1.0),
    )


def test_bad_scenes_name_the_field():
    _raises(InvalidPointCloud, "cloud", lambda: CollisionScene(cloud=np.zeros((0, 3))))
    _raises(InvalidPointCloud, "cloud", lambda: CollisionScene(cloud=[]))
    _raises(InvalidPointCloud, "cloud", lambda: CollisionScene(cloud=np.full((3, 3), np.inf)))
    _raises(InvalidPointCloud, "cloud", lambda: CollisionScene(cloud=np.zeros((3, 2))))
    _raises(InvalidInput, "cloud_radius", lambda: CollisionScene(cloud_radius=-0.001))
    _raises(InvalidInput, "plane.normal", lambda: SupportPlane(np.zeros(3), 0.0))
    _raises(InvalidInput, "plane.normal", lambda: SupportPlane(np.array([0, 0, np.nan]), 0.0))
    _raises(InvalidInput, "box.half_extents", lambda: ObstacleBox("b", np.array([1, 0, 1.0])))
    _raises(InvalidInput, "box.pose", lambda: ObstacleBox("b", np.ones(3), np.ones((4, 4))))
    _raises(InvalidInput, "box.name", lambda: ObstacleBox("cloud", np.ones(3)))
    _raises(
        InvalidInput,
        "mesh.faces",
        lambda: ObstacleMesh("m", np.zeros((3, 3)), np.array([[0, 1, 3]])),
    )
    box = ObstacleBox("dup", np.ones(3))
    _raises(InvalidInput, "boxes", lambda: CollisionScene(boxes=(box, box)))


def test_plane_normal_is_normalised():
    plane = SupportPlane(np.array([0.0, 0.0, 2.0]), 0.5)
    np.testing.assert_allclose(plane.normal, [0, 0, 1])
    assert plane.offset == pytest.approx(0.25)


# ---------------------------------------------------------------------------------------------
# The hand
# ---------------------------------------------------------------------------------------------

hand = pytest.importorskip("service.hand")


def test_palm_inside_big_box_collides():
    scene = CollisionScene(boxes=(ObstacleBox("wall", np.array([0.5, 0.5, 0.5])),))
    result = check_hand_collisions(pose()[None], hand.OPEN_PRESHAPE[None], scene)
    assert result.in_collision.tolist() == [True]
    assert "base_link" in result.links_in_collision(0)
    assert result.parts_in_collision(0) == {"wall"}


def test_hand_one_metre_from_cloud_and_plane_is_free():
    rng = np.random.default_rng(7)
    cloud = rng.uniform(-0.05, 0.05, size=(2000, 3)) + [0, 0, 0.05]
    scene = CollisionScene(cloud=cloud, plane=TABLE)
    palms = np.stack(
        [pose((0, 0, 1.0)), pose((0.3, 0.2, 1.0), Rotation.random(random_state=8).as_matrix())]
    )
    joints = np.stack([hand.OPEN_PRESHAPE, hand.HALF_CLOSED_PRESHAPE])
    for backend in ("numpy", "fcl"):
        result = check_hand_collisions(palms, joints, scene, cloud_backend=backend)
        assert result.in_collision.tolist() == [False, False]


def _support(shapes, poses, direction):
    """(S,) how far each box shape reaches along ``direction``."""
    reach = []
    for shape, shape_pose in zip(shapes, poses, strict=True):
        along = shape_pose[:3, :3].T @ direction
        reach.append(shape_pose[:3, 3] @ direction + np.abs(along) @ shape.half_extents)
    return np.array(reach)


@pytest.mark.parametrize("finger", ["Thumb", "Index", "Little"])
def test_fingertip_touching_plane_names_the_distal_link(finger):
    shapes = hand.collision_shapes()
    assert all(s.kind == "box" for s in shapes)  # _support assumes boxes
    joints = hand.OPEN_PRESHAPE
    poses = hand.collision_shape_poses(pose()[None], joints[None])[0]
    distal = next(i for i, s in enumerate(shapes) if s.link == f"{finger}_distal_link")
    # Search directions towards the fingertip for one where it alone reaches farthest.
    centre = poses[:, :3, 3].mean(axis=0)
    tip = poses[distal, :3, 3]
    rng = np.random.default_rng(9)
    best = None
    for _ in range(400):
        direction = tip - centre + rng.normal(scale=0.03, size=3)
        direction /= np.linalg.norm(direction)
        reach = _support(shapes, poses, direction)
        order = np.argsort(reach)[::-1]
        if order[0] == distal and reach[order[0]] - reach[order[1]] > 0.004:
            best = direction, reach[order[0]]
            break
    assert best is not None, "no direction isolates the fingertip"
    direction, farthest = best
    # Rotate `direction` onto -z; put the fingertip 1 mm below the table.
    rotation, _ = Rotation.align_vectors([[0, 0, -1.0]], [direction])
    palm = pose((0, 0, farthest - 0.001), rotation.as_matrix())
    result = check_hand_collisions(palm[None], joints[None], CollisionScene(plane=TABLE))
    assert result.contacts[0] == ((f"{finger}_distal_link", "plane"),)
    lifted = palm.copy()
    lifted[2, 3] += 0.002
    result = check_hand_collisions(lifted[None], joints[None], CollisionScene(plane=TABLE))
    assert result.in_collision.tolist() == [False]


def test_hand_level_matches_generic_check():
    rng = np.random.default_rng(10)
    cloud = rng.uniform(-0.05, 0.05, size=(3000, 3))
    scene = CollisionScene(cloud=cloud, plane=SupportPlane(np.array([0, 0, 1.0]), -0.06))
    palms = np.tile(np.eye(4), (30, 1, 1))
    palms[:, :3, :3] = Rotation.random(30, random_state=rng).as_matrix()
    palms[:, :3, 3] = rng.uniform(-0.15, 0.15, size=(30, 3))
    joints = np.tile(hand.OPEN_PRESHAPE, (30, 1))
    result = check_hand_collisions(palms, joints, scene)
    poses = hand.collision_shape_poses(palms, joints)
    generic = check_collisions(hand.collision_shapes(), poses, scene)
    assert result.contacts == generic.contacts
    assert 0 < result.in_collision.sum() < 30


def test_hand_level_validates_arguments():
    scene = CollisionScene(plane=TABLE)
    _raises(
        InvalidInput,
        "palm_poses",
        lambda: check_hand_collisions(np.ones((1, 4, 4)), hand.OPEN_PRESHAPE[None], scene),
    )
    _raises(
        InvalidInput,
        "joints15",
        lambda: check_hand_collisions(pose()[None], np.zeros((1, 14)), scene),
    )


def test_a_cloud_only_scene_shares_the_cloud_and_its_tree():
    from service.pipeline.collision import CollisionScene, SupportPlane

    cloud = np.random.default_rng(0).normal(size=(50, 3))
    scene = CollisionScene(
        cloud=cloud, cloud_radius=0.004, plane=SupportPlane(normal=np.array([0.0, 0.0, 1.0]))
    )
    only = scene.cloud_only()
    assert only is scene.cloud_only()  # built once
    assert only.plane is None and not only.boxes and not only.meshes
    assert only.cloud_radius == 0.004 and np.array_equal(only.cloud, scene.cloud)
    assert only.kdtree() is scene.kdtree()
