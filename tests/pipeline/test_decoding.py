"""Grasp <-> flow-vector encoding (numpy), and its agreement with the torch twin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.errors import InvalidInput
from service.geometry import rotations as rot
from service.geometry.grasps import GraspBatch
from service.hand.joints import JOINT_NAMES_15, LOWER_15, UPPER_15
from service.pipeline import decoding as dec

PE = dec.GraspParameterisation()
FLAT = dec.GraspParameterisation(positional_encoding=False)


def random_grasps(n: int, seed: int = 0, *, joint_names=JOINT_NAMES_15) -> GraspBatch:
    rng = np.random.default_rng(seed)
    euler = np.stack(
        [
            rng.uniform(-math.pi, math.pi, n),
            rng.uniform(-math.pi / 2 + 0.05, math.pi / 2 - 0.05, n),  # away from the singularity
            rng.uniform(-math.pi, math.pi, n),
        ],
        axis=1,
    )
    translations = rng.uniform(dec.TRANSLATION_MIN + 1e-3, dec.TRANSLATION_MAX - 1e-3, (n, 3))
    joints = rng.uniform(LOWER_15, UPPER_15, (n, 15))
    return GraspBatch(
        rot.euler_sxyz_to_matrix(euler), translations, joints, "object_centroid", joint_names
    )


def assert_same_grasps(a: GraspBatch, b: GraspBatch, *, atol: float) -> None:
    np.testing.assert_allclose(a.rotations, b.rotations, atol=atol)
    np.testing.assert_allclose(a.translations, b.translations, atol=atol)
    np.testing.assert_allclose(
        a.joints_in_order(JOINT_NAMES_15), b.joints_in_order(JOINT_NAMES_15), atol=atol
    )


def test_dimensions():
    assert PE.flow_dim == 136 and PE.vector_dim == 22
    assert FLAT.flow_dim == 22


@pytest.mark.parametrize("param", [PE, FLAT], ids=["pe136", "flat22"])
def test_round_trip(param):
    grasps = random_grasps(200)
    encoded = dec.encode_grasps(grasps, param)
    assert encoded.shape == (200, param.flow_dim) and encoded.dtype == np.float32
    decoded = dec.decode_grasps(encoded, param)
    assert decoded.frame_id == "object_centroid"
    assert_same_grasps(grasps, decoded, atol=2e-5)  # float32 encoding


def test_round_trip_keeps_joint_order_by_name():
    names = tuple(reversed(JOINT_NAMES_15))
    param = dec.GraspParameterisation(joint_names=names)
    grasps = random_grasps(20, joint_names=JOINT_NAMES_15)
    encoded = dec.encode_grasps(grasps, param)
    np.testing.assert_allclose(encoded[:, 120:135], grasps.joints_in_order(names), atol=1e-6)
    assert_same_grasps(grasps, dec.decode_grasps(encoded, param), atol=2e-5)


def test_layout_of_the_positional_encoding():
    grasps = random_grasps(5)
    encoded = dec.encode_grasps(grasps, PE).astype(np.float64)
    unit = dec.normalise_pose(grasps.euler_sxyz(), grasps.translations, PE)
    for k in range(6):
        for i in range(10):
            phase = 2 * math.pi * 2**i * unit[:, k]
            np.testing.assert_allclose(encoded[:, 20 * k + 2 * i], np.sin(phase), atol=1e-5)
            np.testing.assert_allclose(encoded[:, 20 * k + 2 * i + 1], np.cos(phase), atol=1e-5)
    np.testing.assert_array_equal(encoded[:, -1], 0.0)  # the zero pad


def test_unwrap_by_sign_covers_the_reference_bug_region():
    # The reference unwrap fails for t < -0.289 m (normalised v < 0.045); ours does not.
    t = np.array([-0.315, -0.30, -0.289, 0.0, 0.26])
    grasps = GraspBatch(
        np.repeat(np.eye(3)[None], 5, axis=0),
        np.stack([t, t, t], axis=1),
        np.zeros((5, 15)),
        "object_centroid",
    )
    decoded = dec.decode_grasps(dec.encode_grasps(grasps, PE), PE)
    np.testing.assert_allclose(decoded.translations, grasps.translations, atol=1e-5)


def test_unwrap_unit_range():
    v = np.linspace(0.0, 0.999, 1000)
    got = dec.unwrap_unit(np.sin(2 * np.pi * v), np.cos(2 * np.pi * v))
    assert np.all((got >= 0.0) & (got < 1.0))
    np.testing.assert_allclose(got, v, atol=1e-9)


def test_off_manifold_samples_decode_to_valid_grasps():
    samples = np.random.default_rng(1).standard_normal((50, 136)) * 3
    grasps = dec.decode_grasps(samples, PE)  # GraspBatch validates the rotations
    assert len(grasps) == 50
    span = (dec.TRANSLATION_MIN, dec.TRANSLATION_MAX)
    assert np.all((grasps.translations >= span[0]) & (grasps.translations <= span[1]))


def test_evaluator_pose_layout():
    grasps = random_grasps(4)
    pose = dec.evaluator_pose(grasps)
    assert pose.shape == (4, 12) and pose.dtype == np.float32
    np.testing.assert_allclose(pose[:, :9].reshape(4, 3, 3), grasps.rotations, atol=1e-6)
    np.testing.assert_allclose(pose[:, 9:], grasps.translations, atol=1e-6)


def test_errors():
    with pytest.raises(InvalidInput, match="frame"):
        dec.encode_grasps(
            GraspBatch(np.eye(3)[None], np.zeros((1, 3)), np.zeros((1, 15)), "cam"), PE
        )
    with pytest.raises(InvalidInput, match="shape"):
        dec.decode_grasps(np.zeros((3, 22)), PE)
    with pytest.raises(InvalidInput, match="NaN"):
        dec.decode_grasps(np.full((3, 136), np.nan), PE)
    with pytest.raises(InvalidInput):
        dec.GraspParameterisation(translation_min=1.0, translation_max=0.0)


def test_parameterisation_dict_round_trip():
    for param in (PE, FLAT):
        assert dec.GraspParameterisation.from_dict(param.to_dict()) == param


@pytest.mark.train
@pytest.mark.parametrize("param", [PE, FLAT], ids=["pe136", "flat22"])
def test_numpy_and_torch_encodings_agree(param):
    torch = pytest.importorskip("torch")
    from service.training import representation as rep

    grasps = random_grasps(64, seed=3)
    vector = rep.vector_from_pose(
        torch.from_numpy(grasps.euler_sxyz()),
        torch.from_numpy(grasps.translations),
        torch.from_numpy(grasps.joints_in_order(param.joint_names)),
        param,
    )
    encoded = rep.encode_vector(vector, param).numpy()
    np.testing.assert_allclose(encoded, dec.encode_grasps(grasps, param), atol=1e-5)


@pytest.mark.train
@pytest.mark.parametrize("param", [PE, FLAT], ids=["pe136", "flat22"])
def test_numpy_and_torch_decodings_agree(param):
    torch = pytest.importorskip("torch")
    from service.training import representation as rep

    samples = np.random.default_rng(4).standard_normal((64, param.flow_dim))
    euler, translations, joints = dec.decode_arrays(samples, param)
    t_euler, t_trans, t_joints = rep.pose_from_vector(
        rep.decode_vector(torch.from_numpy(samples), param), param
    )
    np.testing.assert_allclose(t_euler.numpy(), euler, atol=1e-12)
    np.testing.assert_allclose(t_trans.numpy(), translations, atol=1e-12)
    np.testing.assert_allclose(t_joints.numpy(), joints, atol=1e-12)
    np.testing.assert_allclose(
        rep.euler_sxyz_to_matrix(t_euler).numpy(), rot.euler_sxyz_to_matrix(euler), atol=1e-12
    )


@pytest.mark.train
def test_torch_rot6d_matches_numpy():
    torch = pytest.importorskip("torch")
    from service.training import representation as rep

    v = np.random.default_rng(5).standard_normal((32, 6))
    np.testing.assert_allclose(
        rep.rot6d_to_matrix(torch.from_numpy(v)).numpy(), rot.rot6d_to_matrix(v), atol=1e-12
    )
    r = rot.rot6d_to_matrix(v)
    np.testing.assert_allclose(
        rep.matrix_to_rot6d(torch.from_numpy(r)).numpy(), rot.matrix_to_rot6d(r)
    )
