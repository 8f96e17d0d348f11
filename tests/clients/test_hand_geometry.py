"""The client's hand data file is exported from service.hand and its FK matches the server's."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

import numpy as np
from ffhflow_client import hand as client_hand

from service.hand import JOINT_NAMES_15, LINK_NAMES, LOWER_15, UPPER_15, forward_kinematics
from service.hand.kinematics import collision_shape_poses
from service.hand.urdf import collision_shapes

ROOT = Path(__file__).resolve().parents[2]
TOOL = ROOT / "clients/python/tools/export_hand_geometry.py"
JSON = ROOT / "clients/python/ffhflow_client/hand_geometry.json"


def exporter() -> ModuleType:
    spec = importlib.util.spec_from_file_location("export_hand_geometry", TOOL)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def random_poses(n: int, rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )
    poses[:, :3, 3] = rng.normal(scale=0.5, size=(n, 3))
    return poses


def test_committed_json_is_up_to_date() -> None:
    tool = exporter()
    committed = json.loads(JSON.read_text())
    assert tool.same_geometry(committed, json.loads(tool.render(tool.build_geometry()))), (
        "hand_geometry.json is stale: run clients/python/tools/export_hand_geometry.py"
    )
    assert tool.main(["--check"]) == 0


def test_the_rounding_tolerance_still_sees_a_real_change(tmp_path: Path) -> None:
    tool = exporter()
    text = JSON.read_text()
    committed = json.loads(text)
    assert tool.same_geometry(committed, committed)
    changed_text = text.replace("0.9635581854171927", "0.9635581864171927", 1)
    changed = json.loads(changed_text)
    assert changed != committed and not tool.same_geometry(committed, changed)
    stale = tmp_path / "hand_geometry.json"
    stale.write_text(changed_text)
    assert tool.main(["--check", "--out", str(stale)]) == 1


def test_client_fk_matches_service_fk() -> None:
    rng = np.random.default_rng(2024)
    geometry = client_hand.load_geometry()
    assert geometry.link_names == LINK_NAMES
    assert geometry.joint_names_15 == JOINT_NAMES_15
    assert geometry.shape_names == tuple(s.name for s in collision_shapes())
    for n in (1, 7, 64):
        poses = random_poses(n, rng)
        joints = LOWER_15 + (UPPER_15 - LOWER_15) * rng.uniform(size=(n, 15))
        expected = forward_kinematics(poses, joints).poses
        got = client_hand.forward_kinematics(poses, joints)
        assert np.abs(got - expected).max() < 1e-9
        shapes = client_hand.shape_poses(got)
        assert np.abs(shapes - collision_shape_poses(poses, joints)).max() < 1e-9
        # joint values in another (named) order give the same hand
        order = rng.permutation(15)
        names = [JOINT_NAMES_15[i] for i in order]
        shuffled = client_hand.forward_kinematics(poses, joints[:, order], names)
        assert np.abs(shuffled - expected).max() < 1e-9


def test_box_corners_span_the_link_boxes() -> None:
    pose = np.eye(4)
    corners = client_hand.box_corners(pose, np.zeros(15))
    shapes = collision_shapes()
    assert corners.shape == (1, len(shapes), 8, 3)
    for s, shape in enumerate(shapes):
        edges = np.linalg.norm(corners[0, s, 1] - corners[0, s, 0])
        assert abs(edges - 2 * shape.half_extents[2]) < 1e-12
