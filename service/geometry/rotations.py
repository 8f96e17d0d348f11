"""Rotation conversions with every convention named in the API.

Quaternion order is always an explicit argument: ``"xyzw"`` (ROS, scipy, our wire format) or
``"wxyz"`` (transforms3d, MuJoCo). The paper's Euler convention is transforms3d's ``sxyz``:
static (extrinsic) axes x, then y, then z, i.e. ``R = Rz(c) @ Ry(b) @ Rx(a)``; in scipy that is
``Rotation.from_euler("xyz", ...)`` with lower-case axes. The 6-D representation is the first
two columns of R (Zhou et al., "On the Continuity of Rotation Representations", CVPR 2019),
decoded by Gram-Schmidt.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from service.errors import InvalidInput
from service.typed import Float64Array
from service.validation import as_finite_array

QuaternionOrder = Literal["xyzw", "wxyz"]

ROTATION_TOLERANCE = 1e-6
"""Max deviation of R^T R from I (and of det R from 1) accepted as a rotation; float32 round
trips of unit quaternions stay well below it."""


def check_rotations(value: object, *, name: str = "rotations") -> Float64Array:
    """Validate a (N, 3, 3) stack of proper rotation matrices.

    Raises:
        InvalidInput: Wrong shape, NaN/inf, not orthonormal or a reflection (det = -1).
    """
    rotations = as_finite_array(value, name=name, shape=(None, 3, 3))
    gram = np.einsum("nji,njk->nik", rotations, rotations)
    orthonormal_error = np.abs(gram - np.eye(3)).max(axis=(1, 2), initial=0.0)
    det_error = np.abs(np.linalg.det(rotations) - 1.0) if len(rotations) else np.zeros(0)
    bad = np.flatnonzero(
        (orthonormal_error > ROTATION_TOLERANCE) | (det_error > ROTATION_TOLERANCE)
    )
    if bad.size:
        raise InvalidInput(
            f"{name}: entries {bad[:5].tolist()} are not proper rotation matrices "
            f"(orthonormal with det +1, tolerance {ROTATION_TOLERANCE})",
            field=name,
        )
    return rotations


def _check_order(order: str) -> None:
    if order not in ("xyzw", "wxyz"):
        raise InvalidInput(f"order: must be 'xyzw' or 'wxyz', got {order!r}", field="order")


def matrix_to_quaternion(rotations: object, *, order: QuaternionOrder) -> Float64Array:
    """(N, 3, 3) rotations -> (N, 4) unit quaternions in ``order``, with w >= 0."""
    _check_order(order)
    quaternions = Rotation.from_matrix(check_rotations(rotations)).as_quat(canonical=True)
    return quaternions if order == "xyzw" else np.roll(quaternions, 1, axis=1)


def quaternion_to_matrix(
    quaternions: object, *, order: QuaternionOrder, name: str = "quaternions"
) -> Float64Array:
    """(N, 4) quaternions in ``order`` -> (N, 3, 3) rotations.

    Raises:
        InvalidInput: Wrong shape, NaN/inf, or a norm far from 1 (|q| outside [0.9, 1.1]);
            near-unit quaternions are normalised.
    """
    _check_order(order)
    q = as_finite_array(quaternions, name=name, shape=(None, 4))
    norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > 0.1)
    if bad.size:
        raise InvalidInput(
            f"{name}: entries {bad[:5].tolist()} are not unit quaternions (norms "
            f"{np.round(norms[bad[:5]], 4).tolist()})",
            field=name,
        )
    xyzw = q if order == "xyzw" else np.roll(q, -1, axis=1)
    return np.asarray(Rotation.from_quat(xyzw).as_matrix(), dtype=np.float64)


def matrix_to_rot6d(rotations: object) -> Float64Array:
    """(N, 3, 3) rotations -> (N, 6): first column then second column of each R."""
    r = check_rotations(rotations)
    return np.concatenate([r[:, :, 0], r[:, :, 1]], axis=1)


def rot6d_to_matrix(rot6d: object, *, name: str = "rot6d") -> Float64Array:
    """(N, 6) -> (N, 3, 3) by Gram-Schmidt on the two columns (Zhou et al. 2019).

    Raises:
        InvalidInput: Wrong shape, NaN/inf, or degenerate (zero or parallel) columns.
    """
    v = as_finite_array(rot6d, name=name, shape=(None, 6))
    a, b = v[:, :3], v[:, 3:]
    a_norm = np.linalg.norm(a, axis=1, keepdims=True)
    b_perp = b - np.sum(a * b, axis=1, keepdims=True) * a / np.maximum(a_norm, 1e-12) ** 2
    b_norm = np.linalg.norm(b_perp, axis=1, keepdims=True)
    if np.any(a_norm < 1e-9) or np.any(b_norm < 1e-9 * np.maximum(a_norm, 1.0)):
        raise InvalidInput(
            f"{name}: degenerate 6-D rotation (zero or parallel columns)", field=name
        )
    x = a / a_norm
    y = b_perp / b_norm
    return np.stack([x, y, np.cross(x, y)], axis=2)


def matrix_to_euler_sxyz(rotations: object) -> Float64Array:
    """(N, 3, 3) -> (N, 3) angles (a, b, c) [rad] with R = Rz(c) Ry(b) Rx(a) (the paper's).

    Angles lie in (-pi, pi] for a, c and [-pi/2, pi/2] for b; singular at b = +-pi/2.
    """
    angles = Rotation.from_matrix(check_rotations(rotations)).as_euler("xyz")
    return np.asarray(angles, dtype=np.float64)


def euler_sxyz_to_matrix(angles: object, *, name: str = "euler") -> Float64Array:
    """(N, 3) angles (a, b, c) [rad] -> (N, 3, 3) with R = Rz(c) Ry(b) Rx(a)."""
    checked = as_finite_array(angles, name=name, shape=(None, 3))
    return np.asarray(Rotation.from_euler("xyz", checked).as_matrix(), dtype=np.float64)


def make_transforms(rotations: Float64Array, translations: Float64Array) -> Float64Array:
    """Stack (N, 3, 3) rotations and (N, 3) translations [m] into (N, 4, 4) transforms."""
    transforms = np.zeros((len(rotations), 4, 4))
    transforms[:, :3, :3] = rotations
    transforms[:, :3, 3] = translations
    transforms[:, 3, 3] = 1.0
    return transforms


def check_transforms(value: object, *, name: str = "transforms") -> Float64Array:
    """Validate (N, 4, 4) rigid transforms: proper rotation block, bottom row (0, 0, 0, 1).

    Raises:
        InvalidInput: Wrong shape, NaN/inf, a non-rotation block or a bad bottom row.
    """
    transforms = as_finite_array(value, name=name, shape=(None, 4, 4))
    if np.abs(transforms[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(initial=0.0) > 1e-9:
        raise InvalidInput(f"{name}: bottom row must be (0, 0, 0, 1)", field=name)
    check_rotations(transforms[:, :3, :3], name=name)
    return transforms


def invert_transforms(transforms: Float64Array) -> Float64Array:
    """Inverse of (N, 4, 4) rigid transforms, using R^T rather than a general inverse."""
    rotations_t = np.swapaxes(transforms[:, :3, :3], 1, 2)
    translations = -np.einsum("nij,nj->ni", rotations_t, transforms[:, :3, 3])
    return make_transforms(rotations_t, translations)


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> Float64Array:
    """(3, 3) rotation of URDF / ROS fixed-axis roll-pitch-yaw: ``Rz(yaw) Ry(pitch) Rx(roll)``.

    The same convention as the paper's ``sxyz`` Euler angles (:func:`euler_sxyz_to_matrix`).
    """
    matrix: Float64Array = euler_sxyz_to_matrix([[roll, pitch, yaw]], name="rpy")[0]
    return matrix


def check_transform(value: object, *, name: str) -> Float64Array:
    """Validate one (4, 4) rigid transform (see :func:`check_transforms`)."""
    matrix = as_finite_array(value, name=name, shape=(4, 4))
    checked: Float64Array = check_transforms(matrix[None], name=name)[0]
    return checked


def invert_transform(transform: object, *, name: str = "T") -> Float64Array:
    """Inverse ``T_b_a`` of one rigid (4, 4) transform ``T_a_b`` (R^T, not a general inverse)."""
    inverse: Float64Array = invert_transforms(check_transform(transform, name=name)[None])[0]
    return inverse
