import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from service.errors import InvalidInput
from service.geometry import rotations as rot


def random_rotations(n: int, seed: int = 0) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_matrix()


seeds = st.integers(min_value=0, max_value=2**31 - 1)


@settings(max_examples=30, deadline=None)
@given(seeds)
def test_quaternion_round_trip_both_orders(seed):
    r = random_rotations(20, seed)
    for order in ("xyzw", "wxyz"):
        q = rot.matrix_to_quaternion(r, order=order)
        np.testing.assert_allclose(rot.quaternion_to_matrix(q, order=order), r, atol=1e-12)


def test_quaternion_orders_are_named_not_guessed():
    # A 90 degree turn about z: xyzw = (0, 0, s, c), wxyz = (c, 0, 0, s).
    r = Rotation.from_euler("z", 90, degrees=True).as_matrix()[None]
    c = np.cos(np.pi / 4)
    np.testing.assert_allclose(
        rot.matrix_to_quaternion(r, order="xyzw"), [[0, 0, c, c]], atol=1e-12
    )
    np.testing.assert_allclose(
        rot.matrix_to_quaternion(r, order="wxyz"), [[c, 0, 0, c]], atol=1e-12
    )
    with pytest.raises(InvalidInput, match="order"):
        rot.matrix_to_quaternion(r, order="zyxw")  # type: ignore[arg-type]


def test_quaternion_w_is_non_negative():
    q = rot.matrix_to_quaternion(random_rotations(200), order="wxyz")
    assert (q[:, 0] >= 0).all()


@settings(max_examples=30, deadline=None)
@given(seeds)
def test_rot6d_round_trip(seed):
    r = random_rotations(20, seed)
    np.testing.assert_allclose(rot.rot6d_to_matrix(rot.matrix_to_rot6d(r)), r, atol=1e-12)


def test_rot6d_gram_schmidt_makes_a_rotation_from_any_pair():
    v = np.random.default_rng(1).standard_normal((50, 6)) * 3
    r = rot.rot6d_to_matrix(v)
    rot.check_rotations(r)
    # The first column keeps the direction of the first input vector.
    first = v[:, :3] / np.linalg.norm(v[:, :3], axis=1, keepdims=True)
    np.testing.assert_allclose(r[:, :, 0], first, atol=1e-12)


def test_rot6d_rejects_parallel_columns():
    with pytest.raises(InvalidInput, match="rot6d"):
        rot.rot6d_to_matrix([[1, 0, 0, 2, 0, 0]])


def test_euler_matches_the_papers_static_xyz_convention():
    a, b, c = 0.3, -0.4, 1.2

    def rx(t):
        return np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])

    def ry(t):
        return np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])

    def rz(t):
        return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])

    expected = rz(c) @ ry(b) @ rx(a)
    np.testing.assert_allclose(rot.euler_sxyz_to_matrix([[a, b, c]])[0], expected, atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_euler_sxyz(expected[None])[0], [a, b, c], atol=1e-12)


def test_check_rotations_rejects_reflections_scalings_nan_and_shapes():
    good = random_rotations(3)
    with pytest.raises(InvalidInput, match="rotations"):
        rot.check_rotations(good * np.array([1, 1, -1]))  # det -1
    with pytest.raises(InvalidInput, match="not proper"):
        rot.check_rotations(good * 1.01)
    bad = good.copy()
    bad[1, 0, 0] = np.nan
    with pytest.raises(InvalidInput, match="NaN"):
        rot.check_rotations(bad)
    with pytest.raises(InvalidInput, match=r"\(N, 3, 3\)"):
        rot.check_rotations(np.eye(3))


def test_unit_quaternion_check():
    with pytest.raises(InvalidInput, match="unit quaternions"):
        rot.quaternion_to_matrix([[0, 0, 0, 2.0]], order="xyzw")
    with pytest.raises(InvalidInput, match="quaternions"):
        rot.quaternion_to_matrix([[0, 0, 1.0]], order="xyzw")


def test_transform_inverse_and_validation():
    r = random_rotations(10)
    t = np.random.default_rng(2).standard_normal((10, 3))
    transforms = rot.make_transforms(r, t)
    identity = np.einsum("nij,njk->nik", rot.invert_transforms(transforms), transforms)
    np.testing.assert_allclose(identity, np.broadcast_to(np.eye(4), (10, 4, 4)), atol=1e-12)
    transforms[0, 3, 0] = 1.0
    with pytest.raises(InvalidInput, match="bottom row"):
        rot.check_transforms(transforms)
