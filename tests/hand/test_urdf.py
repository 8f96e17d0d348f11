"""The generated URDF, checked against PyBullet: structure, dynamics and FK parity."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from service.cli import main
from service.hand import (
    FINGERS,
    HAND_PARAMS,
    JOINT_NAMES_20,
    LINK_NAMES,
    LOWER_15,
    LOWER_20,
    UPPER_15,
    UPPER_20,
    collision_shapes,
    expand_15_to_20,
    forward_kinematics_20,
    palm_to_base,
    urdf_string,
    write_urdf,
)

pybullet = pytest.importorskip("pybullet")
pytestmark = pytest.mark.sim

N_CONFIGS = 120
POSITION_TOL = 1e-6  # m
# rad; PyBullet itself carries up to ~6e-7 rad on fixed-joint origins (already on palm_link,
# whose world pose it derives from our exact base pose), our FK is exact to ~1e-15.
ANGLE_TOL = 1e-6


@pytest.fixture(scope="module")
def urdf_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_urdf(tmp_path_factory.mktemp("hand") / "hand.urdf")


@pytest.fixture
def client() -> Iterator[int]:
    cid = pybullet.connect(pybullet.DIRECT)
    yield cid
    pybullet.disconnect(cid)


def _load(path: Path, client: int, *, fixed: bool = True, flags: int = 0) -> int:
    return pybullet.loadURDF(str(path), useFixedBase=fixed, flags=flags, physicsClientId=client)


def _joint_info(body: int, client: int) -> dict[str, tuple]:
    count = pybullet.getNumJoints(body, physicsClientId=client)
    infos = [pybullet.getJointInfo(body, i, physicsClientId=client) for i in range(count)]
    return {info[1].decode(): info for info in infos}


def _link_index(body: int, client: int) -> dict[str, int]:
    return {info[12].decode(): info[0] for info in _joint_info(body, client).values()}


def test_urdf_is_well_formed_xml() -> None:
    root = ET.fromstring(urdf_string())
    assert [link.get("name") for link in root.iter("link")] == list(LINK_NAMES)
    revolute = [j.get("name") for j in root.iter("joint") if j.get("type") == "revolute"]
    assert sorted(revolute) == sorted(JOINT_NAMES_20)
    assert "pybullet" not in urdf_string()


def test_loads_with_20_documented_revolute_joints(urdf_path: Path, client: int) -> None:
    body = _load(urdf_path, client)
    info = _joint_info(body, client)
    revolute = {n: i for n, i in info.items() if i[2] == pybullet.JOINT_REVOLUTE}
    assert sorted(revolute) == sorted(JOINT_NAMES_20)
    assert len(info) == 20 + 1 + len(FINGERS)  # plus the fixed palm and tip joints
    for name, joint_info in revolute.items():
        spec = HAND_PARAMS.joints[int(name[-1])]
        assert joint_info[6] == pytest.approx(spec.damping)
        assert (joint_info[8], joint_info[9]) == pytest.approx((spec.lower, spec.upper))
        assert joint_info[10] == pytest.approx(spec.effort)
        assert joint_info[11] == pytest.approx(spec.velocity)
        assert joint_info[13] == pytest.approx((0.0, 0.0, 1.0))
    assert info["Index_1"][12].decode() == "Index_proximal_link"
    assert info["Thumb_0"][16] == -1  # finger roots hang off base_link


def test_masses_friction_and_inertia(urdf_path: Path, client: int) -> None:
    body = _load(urdf_path, client, fixed=False, flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
    base = pybullet.getDynamicsInfo(body, -1, physicsClientId=client)
    assert base[0] == pytest.approx(1.1485)
    assert base[1] == pytest.approx(0.8)
    assert base[3] == pytest.approx((0.0112, 0.0, 0.0566))
    links = _link_index(body, client)
    for finger in FINGERS:
        for params in HAND_PARAMS.links:
            dynamics = pybullet.getDynamicsInfo(body, links[f"{finger}_{params.role}_link"])
            assert dynamics[0] == pytest.approx(params.mass)
            assert dynamics[1] == pytest.approx(HAND_PARAMS.friction)
            assert dynamics[2] == pytest.approx(tuple(np.diag(params.inertia)), rel=1e-6)
            assert dynamics[3] == pytest.approx(params.com)
        tip = pybullet.getDynamicsInfo(body, links[f"{finger}_tip_link"])
        assert tip[0] == pytest.approx(HAND_PARAMS.frame_mass)


def test_collision_shapes_reach_pybullet(urdf_path: Path, client: int) -> None:
    body = _load(urdf_path, client)
    links = _link_index(body, client)
    links["base_link"] = -1
    per_link: dict[str, int] = {}
    for shape in collision_shapes():
        per_link[shape.link] = per_link.get(shape.link, 0) + 1
    for link, count in per_link.items():
        data = pybullet.getCollisionShapeData(body, links[link], physicsClientId=client)
        assert len(data) == count
        assert all(d[2] == pybullet.GEOM_BOX for d in data)


def _set_base(body: int, client: int, base_pose: np.ndarray) -> None:
    """Place base_link's *frame* at ``base_pose``; PyBullet's base pose is the inertial frame."""
    com = np.asarray(HAND_PARAMS.palm.com)
    position = base_pose[:3, :3] @ com + base_pose[:3, 3]
    orientation = Rotation.from_matrix(base_pose[:3, :3]).as_quat()
    pybullet.resetBasePositionAndOrientation(body, position, orientation, physicsClientId=client)


def _random_configs(n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(42)
    palms = np.tile(np.eye(4), (n, 1, 1))
    palms[:, :3, :3] = Rotation.random(n, random_state=1).as_matrix()
    palms[:, :3, 3] = rng.uniform(-1.0, 1.0, size=(n, 3))
    uncoupled = LOWER_20 + rng.uniform(size=(n, 20)) * (UPPER_20 - LOWER_20)
    coupled = expand_15_to_20(LOWER_15 + rng.uniform(size=(n, 15)) * (UPPER_15 - LOWER_15))
    q20 = np.where(np.arange(n)[:, None] % 2 == 0, uncoupled, coupled)
    return palms, q20


def _angle(quat_xyzw: tuple[float, ...], rotation: np.ndarray) -> float:
    delta = Rotation.from_quat(quat_xyzw).inv() * Rotation.from_matrix(rotation)
    return float(delta.magnitude())


def test_fk_matches_pybullet(urdf_path: Path, client: int) -> None:
    body = _load(urdf_path, client)
    joints = {n: i[0] for n, i in _joint_info(body, client).items()}
    links = _link_index(body, client)
    palms, q20 = _random_configs(N_CONFIGS)
    ours = forward_kinematics_20(palms, q20)
    base_link_frames = palms @ np.linalg.inv(palm_to_base())
    worst_position, worst_angle = 0.0, 0.0
    for k in range(N_CONFIGS):
        _set_base(body, client, base_link_frames[k])
        for name, value in zip(JOINT_NAMES_20, q20[k], strict=True):
            pybullet.resetJointState(body, joints[name], value, physicsClientId=client)
        for name in LINK_NAMES[1:]:
            state = pybullet.getLinkState(
                body, links[name], computeForwardKinematics=True, physicsClientId=client
            )
            pose = ours.pose(name)[k]
            worst_position = max(
                worst_position, float(np.linalg.norm(np.subtract(state[4], pose[:3, 3])))
            )
            worst_angle = max(worst_angle, _angle(state[5], pose[:3, :3]))
        np.testing.assert_allclose(ours.pose("base_link")[k], base_link_frames[k], atol=1e-12)
    assert worst_position < POSITION_TOL
    assert worst_angle < ANGLE_TOL


def test_cli_writes_loadable_urdf(
    tmp_path: Path, client: int, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "out" / "hand.urdf"
    assert main(["hand", "urdf", "-o", str(target)]) == 0
    assert target.read_text() == urdf_string()
    body = _load(target, client)
    assert pybullet.getNumJoints(body, physicsClientId=client) == 26
    assert main(["hand", "joints"]) == 0
    listing = capsys.readouterr().out
    assert "Thumb_0" in listing and "Little_3" in listing
