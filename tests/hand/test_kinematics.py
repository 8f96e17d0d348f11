"""Forward kinematics, frames, collision shapes and input validation (numpy only)."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from service.errors import InvalidInput, JointLimitError
from service.hand import (
    APPROACH_AXIS,
    FINGERS,
    HALF_CLOSED_PRESHAPE,
    HAND_PARAMS,
    JOINT_NAMES_15,
    JOINT_NAMES_20,
    LINK_NAMES,
    LOWER_15,
    OPEN_PRESHAPE,
    UPPER_15,
    collision_shape_poses,
    collision_shapes,
    expand_15_to_20,
    forward_kinematics,
    forward_kinematics_20,
    palm_to_base,
)
from service.hand.kinematics import FLEXION_SIDE
from service.hand.params import rpy_to_matrix

RNG = np.random.default_rng(7)


def _random_poses(n: int, seed: int = 0) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = np.random.default_rng(seed).uniform(-0.5, 0.5, size=(n, 3))
    return poses


def _random_q15(n: int) -> np.ndarray:
    return LOWER_15 + RNG.uniform(size=(n, 15)) * (UPPER_15 - LOWER_15)


def _in_base(link: str, q15: np.ndarray = OPEN_PRESHAPE) -> np.ndarray:
    """(4, 4) pose of ``link`` in base_link."""
    poses = forward_kinematics(palm_to_base(), q15)
    return poses.pose(link)[0]


def test_link_names() -> None:
    assert LINK_NAMES[:2] == ("base_link", "palm_link")
    assert len(LINK_NAMES) == 2 + 5 * len(FINGERS)
    assert "Index_tip_link" in LINK_NAMES and "Little_basecover_link" in LINK_NAMES


def test_rpy_matches_scipy_fixed_axis() -> None:
    for rpy in RNG.uniform(-np.pi, np.pi, size=(20, 3)):
        expected = Rotation.from_euler("xyz", rpy).as_matrix()
        np.testing.assert_allclose(rpy_to_matrix(tuple(rpy)), expected, atol=1e-12)


def test_palm_link_frame_in_base_link() -> None:
    expected = Rotation.from_euler("xyz", [-0.15, -1.3, 0.0]).as_matrix()
    for palm in (palm_to_base(), _random_poses(1)[0]):
        poses = forward_kinematics(palm, OPEN_PRESHAPE)
        relative = np.linalg.inv(poses.pose("base_link")[0]) @ poses.pose("palm_link")[0]
        np.testing.assert_allclose(relative[:3, 3], [0.02, 0.0, 0.06], atol=1e-12)
        np.testing.assert_allclose(relative[:3, :3], expected, atol=1e-12)
        np.testing.assert_allclose(poses.pose("palm_link")[0], palm, atol=1e-12)
    # with the palm at palm_to_base(), base_link is the identity
    np.testing.assert_allclose(_in_base("base_link"), np.eye(4), atol=1e-12)


def test_finger_roots_match_table() -> None:
    zero = np.zeros(15)
    for finger, root in zip(FINGERS, HAND_PARAMS.finger_roots, strict=True):
        pose = _in_base(f"{finger}_basecover_link", zero)
        np.testing.assert_allclose(pose[:3, 3], root.xyz, atol=1e-12)
        np.testing.assert_allclose(
            pose[:3, :3], Rotation.from_euler("xyz", root.rpy).as_matrix(), atol=1e-12
        )


def test_phalanx_offsets_and_tip() -> None:
    q = HALF_CLOSED_PRESHAPE
    for finger in FINGERS:
        prox, med, dist, tip = (
            _in_base(f"{finger}_{r}_link", q) for r in ("proximal", "medial", "distal", "tip")
        )
        np.testing.assert_allclose(np.linalg.inv(prox) @ med[:, 3], [0.055, 0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(np.linalg.inv(med) @ dist[:, 3], [0.025, 0, 0, 1], atol=1e-12)
        tip_in_distal = (np.linalg.inv(dist) @ tip[:, 3])[:3]
        np.testing.assert_allclose(tip_in_distal, [0.0, 0.025, 0.0], atol=1e-12)
        # the tip lies inside the distal extent, which points along the distal +y
        distal = HAND_PARAMS.links[3]
        assert np.all(tip_in_distal >= distal.extent_min) and np.all(
            tip_in_distal <= distal.extent_max
        )


def test_distal_points_along_medial_x() -> None:
    for finger in FINGERS:
        med, dist = (_in_base(f"{finger}_{r}_link", np.zeros(15)) for r in ("medial", "distal"))
        np.testing.assert_allclose(dist[:3, 1], med[:3, 0], atol=1e-6)


def test_batch_equals_single_and_broadcasts() -> None:
    palms, q = _random_poses(6), _random_q15(6)
    batch = forward_kinematics(palms, q).poses
    assert batch.shape == (6, len(LINK_NAMES), 4, 4) and batch.dtype == np.float64
    for i in range(6):
        np.testing.assert_allclose(forward_kinematics(palms[i], q[i]).poses[0], batch[i])
    shared_palm = forward_kinematics(palms[0], q).poses
    np.testing.assert_allclose(shared_palm[2], forward_kinematics(palms[0], q[2]).poses[0])
    shared_q = forward_kinematics(palms, q[0]).poses
    np.testing.assert_allclose(shared_q[3], forward_kinematics(palms[3], q[0]).poses[0])


def test_coupled_fk_equals_20_joint_fk() -> None:
    palms, q = _random_poses(5), _random_q15(5)
    np.testing.assert_array_equal(
        forward_kinematics(palms, q).poses, forward_kinematics_20(palms, expand_15_to_20(q)).poses
    )


def test_out_of_limit_joint_raises_naming_joint() -> None:
    q = np.tile(OPEN_PRESHAPE, (3, 1))
    q[1, JOINT_NAMES_15.index("Middle_2")] = 1.5
    with pytest.raises(JointLimitError) as info:
        forward_kinematics(_random_poses(3), q)
    assert "Middle_2" in info.value.message and info.value.field == "joints15"
    forward_kinematics(_random_poses(3), q, check_limits=False)
    q20 = expand_15_to_20(OPEN_PRESHAPE)
    q20[JOINT_NAMES_20.index("Ring_3")] = -0.1
    with pytest.raises(JointLimitError, match="Ring_3"):
        forward_kinematics_20(np.eye(4), q20)


def test_nan_inputs_name_argument() -> None:
    q = OPEN_PRESHAPE.copy()
    q[4] = np.nan
    with pytest.raises(InvalidInput) as info:
        forward_kinematics(np.eye(4), q)
    assert info.value.field == "joints15"
    palm = np.eye(4)
    palm[0, 3] = np.inf
    with pytest.raises(InvalidInput) as info:
        forward_kinematics(palm, OPEN_PRESHAPE)
    assert info.value.field == "palm_poses"


@pytest.mark.parametrize(
    "palm",
    [
        np.diag([2.0, 1.0, 1.0, 1.0]),  # scaled
        np.diag([-1.0, 1.0, 1.0, 1.0]),  # reflection, det = -1
        np.array([[1.0, 0.1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]),  # sheared
        np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]),  # bottom row
        np.eye(3),  # wrong shape
    ],
)
def test_non_rigid_palm_pose_rejected(palm: np.ndarray) -> None:
    with pytest.raises(InvalidInput) as info:
        forward_kinematics(palm, OPEN_PRESHAPE)
    assert info.value.field == "palm_poses"


def test_batch_size_mismatch_rejected() -> None:
    with pytest.raises(InvalidInput, match="batch sizes"):
        forward_kinematics(_random_poses(3), _random_q15(2))


def test_shape_poses_are_link_pose_times_origin() -> None:
    palms, q = _random_poses(4), _random_q15(4)
    links = forward_kinematics(palms, q)
    shapes = collision_shapes()
    poses = collision_shape_poses(palms, q)
    assert poses.shape == (4, len(shapes), 4, 4)
    for s, shape in enumerate(shapes):
        np.testing.assert_allclose(poses[:, s], links.pose(shape.link) @ shape.origin, atol=1e-14)


def _corners(shape_origin: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a box in its link frame."""
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))
    return (shape_origin[:3, :3] @ (signs * half_extents).T).T + shape_origin[:3, 3]


def test_shapes_lie_within_link_extents() -> None:
    extents = {f"{f}_{p.role}_link": p for f in FINGERS for p in HAND_PARAMS.links}
    extents["base_link"] = HAND_PARAMS.palm
    shapes = collision_shapes()
    assert len({s.name for s in shapes}) == len(shapes)
    assert {s.link for s in shapes} == set(extents)  # every body link has a shape
    for shape in shapes:
        assert shape.kind == "box"  # all boxes, so the check below is exact
        corners = _corners(shape.origin, shape.half_extents)
        params = extents[shape.link]
        assert np.all(corners >= np.asarray(params.extent_min) - 1e-12), shape.name
        assert np.all(corners <= np.asarray(params.extent_max) + 1e-12), shape.name


def test_phalanx_boxes_equal_documented_extents() -> None:
    for shape in collision_shapes():
        if shape.link.endswith(("proximal_link", "medial_link", "distal_link")):
            params = next(p for p in HAND_PARAMS.links if shape.link.endswith(f"{p.role}_link"))
            corners = _corners(shape.origin, shape.half_extents)
            np.testing.assert_allclose(corners.min(axis=0), params.extent_min, atol=1e-12)
            np.testing.assert_allclose(corners.max(axis=0), params.extent_max, atol=1e-12)


def test_palm_boxes_leave_finger_roots_free() -> None:
    palm_boxes = [s for s in collision_shapes() if s.link == "base_link"]
    assert len(palm_boxes) >= 2
    for finger, root in zip(FINGERS, HAND_PARAMS.finger_roots, strict=True):
        for box in palm_boxes:
            offset = np.abs(np.asarray(root.xyz) - box.origin[:3, 3]) - box.half_extents
            assert offset.max() > 0.005, (finger, box.name)  # root at least 5 mm outside


def test_palm_link_approach_axis() -> None:
    """The hand approaches along palm_link -z (palm facing the object); fingers lie along +x
    and flex toward -z, the approach side."""
    for preshape in (OPEN_PRESHAPE, HALF_CLOSED_PRESHAPE):
        poses = forward_kinematics(np.eye(4), preshape)  # expressed in palm_link
        tips = np.stack([poses.pose(f"{f}_tip_link")[0, :3, 3] for f in FINGERS])
        # the fingertips lie ahead along +x, across the approach axis
        assert np.all(tips[:, 0] > 0.1)
        assert np.all(np.abs(tips @ APPROACH_AXIS) < 0.07)
    open_poses = forward_kinematics(np.eye(4), np.zeros(15))
    bent_poses = forward_kinematics(np.eye(4), np.where(np.arange(15) % 3 == 1, 0.2, 0.0))
    for finger in FINGERS[1:]:
        tip = f"{finger}_tip_link"
        move = bent_poses.pose(tip)[0, :3, 3] - open_poses.pose(tip)[0, :3, 3]
        assert move @ FLEXION_SIDE > 0.5 * np.linalg.norm(move)  # mostly toward -z
        assert move @ APPROACH_AXIS > 0.5 * np.linalg.norm(move)  # onto the approached object
    # the thumb root lies on the -z (object) side, the finger roots on +z
    roots = {f: open_poses.pose(f"{f}_basecover_link")[0, :3, 3] for f in FINGERS}
    assert roots["Thumb"][2] < 0.0 < min(roots[f][2] for f in FINGERS[1:])
    # the palm's inner normal (base_link +x, the side the fingers flex toward) is -z
    inner = palm_to_base()[:3, :3].T @ np.array([1.0, 0.0, 0.0])
    assert np.degrees(np.arccos(inner @ FLEXION_SIDE)) < 20.0
    assert np.degrees(np.arccos(inner @ APPROACH_AXIS)) < 20.0


def test_open_preshape_fingers_do_not_overlap() -> None:
    fcl = pytest.importorskip("fcl")
    shapes = collision_shapes()
    poses = collision_shape_poses(np.eye(4), OPEN_PRESHAPE)[0]
    objects = []
    for shape, pose in zip(shapes, poses, strict=True):
        geometry = fcl.Box(*(2.0 * shape.half_extents))
        objects.append(fcl.CollisionObject(geometry, fcl.Transform(pose[:3, :3], pose[:3, 3])))
    owner = [s.link.split("_")[0] if s.link != "base_link" else "palm" for s in shapes]
    for i, j in itertools.combinations(range(len(shapes)), 2):
        if owner[i] == owner[j]:
            continue  # links of one finger touch at their joints by construction
        result = fcl.CollisionResult()
        fcl.collide(objects[i], objects[j], fcl.CollisionRequest(), result)
        assert not result.is_collision, (shapes[i].name, shapes[j].name)


def test_fk_is_vectorised() -> None:
    palms, q = _random_poses(100), _random_q15(100)
    collision_shape_poses(palms, q)
    start = time.perf_counter()
    for _ in range(20):
        forward_kinematics(palms, q)
    per_call = (time.perf_counter() - start) / 20
    # ~0.4 ms on a laptop core; the generous bound only catches a Python loop over N
    assert per_call < 0.01


def test_hand_package_does_not_import_pybullet() -> None:
    import subprocess
    import sys

    code = "import sys, service.hand, service.hand.cli; print('pybullet' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
