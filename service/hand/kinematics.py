"""Vectorised forward kinematics of the DLR-HIT Hand II, derived from :data:`HAND_PARAMS`.

Frames: a grasp is the pose ``T_F_palm`` of ``palm_link`` in some frame F (e.g. the point
cloud's). The hand's root is ``base_link``, with ``palm_link`` fixed in it at
:func:`palm_to_base` = ``T_base_palm``; so the base pose is ``T_F_palm @ inv(T_base_palm)``.

All functions work on batches: poses (N, 4, 4), joints (N, 15) or (N, 20). A single (4, 4)
pose or (15,) / (20,) configuration is accepted and treated as N = 1 (a batch of one is
broadcast against the other argument). The only Python loop is over the four joints of a
finger; the five fingers and all N grasps are processed together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.errors import InvalidInput
from service.hand.joints import (
    FINGERS,
    array_ndim,
    check_joint_limits,
    check_joint_limits_20,
    expand_15_to_20,
)
from service.hand.params import HAND_PARAMS, origin_matrix, translation_matrix
from service.hand.urdf import LINK_NAMES, collision_shapes
from service.typed import Float64Array
from service.validation import as_finite_array

ROTATION_TOLERANCE = 1e-6
"""Largest accepted deviation of ``R^T R`` from identity, ``det R`` from 1 and of the bottom
row from (0, 0, 0, 1); looser than float64 round-off, tight enough to reject non-rotations."""

APPROACH_AXIS: Float64Array = np.array([0.0, 0.0, -1.0])
"""(3,) float, the approach direction in ``palm_link``: -z, the palm's inner side (base_link
+x to within 18 degrees). A grasp approaches an object with the palm facing it, palm_link +z
along the *outward* surface normal; the open fingers then lie along +x, across the surface,
and close over the object toward -z. Measured in our simulator (``docs/hand.md``): the
original reading, +x into the surface, puts 99 % of the heuristic grasps in collision (the
open fingers reach 15 cm along +x), while palm-facing grasps lift objects (the power grasp of
``tests/sim/test_trial.py``)."""

FLEXION_SIDE: Float64Array = np.array([0.0, 0.0, -1.0])
"""(3,) float, in ``palm_link``: the four fingers flex toward -z (toward the thumb); this is
the palm's inner normal (base_link +x) to within 18 degrees, and the approach axis."""

_T_BASE_PALM = origin_matrix(HAND_PARAMS.palm_link_origin)
_T_PALM_BASE = np.linalg.inv(_T_BASE_PALM)
# Joint origins per chain level: (5, 4, 4) for the per-finger roots, (4, 4) afterwards.
_JOINT_ORIGINS: tuple[Float64Array, ...] = (
    np.stack([origin_matrix(root) for root in HAND_PARAMS.finger_roots]),
    *(origin_matrix(j.origin) for j in HAND_PARAMS.joints[1:] if j.origin is not None),
)
_T_DISTAL_TIP = translation_matrix(HAND_PARAMS.tip_offset)
_LINK_INDEX = {name: i for i, name in enumerate(LINK_NAMES)}


@dataclass(frozen=True)
class LinkPoses:
    """Poses of every link frame of a batch of hands.

    Attributes:
        link_names: The L link names, :data:`~service.hand.urdf.LINK_NAMES`.
        poses: (N, L, 4, 4) float64 [m], link frames in the frame F of the palm poses.
    """

    link_names: tuple[str, ...]
    poses: Float64Array

    def pose(self, link: str) -> Float64Array:
        """(N, 4, 4) float [m], the poses of one link by name."""
        return self.poses[:, self.link_names.index(link)]


def palm_to_base() -> Float64Array:
    """(4, 4) float [m], ``T_base_palm``: the fixed pose of ``palm_link`` in ``base_link``.

    Given a grasp pose ``T_F_palm``, the hand base sits at ``T_F_palm @ inv(palm_to_base())``.
    """
    return _T_BASE_PALM.copy()


def validate_poses(value: object, *, name: str) -> Float64Array:
    """Check (N, 4, 4) or (4, 4) rigid transforms; returns (N, 4, 4) float64.

    Raises:
        InvalidInput: Wrong shape, NaN/inf, a bottom row other than (0, 0, 0, 1), or a
            rotation block that is not orthonormal with determinant +1 (within
            :data:`ROTATION_TOLERANCE`). The message names ``name``.
    """
    single = array_ndim(value) == 2
    poses = as_finite_array(value, name=name, shape=(4, 4) if single else (None, 4, 4))
    poses = poses[None] if single else poses
    rotations = poses[:, :3, :3]
    gram_error = np.abs(rotations.transpose(0, 2, 1) @ rotations - np.eye(3)).max(initial=0.0)
    det_error = np.abs(np.linalg.det(rotations) - 1.0).max(initial=0.0)
    row_error = np.abs(poses[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(initial=0.0)
    if max(gram_error, det_error) > ROTATION_TOLERANCE:
        raise InvalidInput(f"{name}: rotation part is not a proper rotation", field=name)
    if row_error > ROTATION_TOLERANCE:
        raise InvalidInput(f"{name}: bottom row must be (0, 0, 0, 1)", field=name)
    return poses


def _as_joints(value: object, *, width: int, name: str) -> Float64Array:
    """Validate (width,) or (N, width) finite joint values, naming ``name`` on failure."""
    shape: tuple[int | None, ...] = (width,) if array_ndim(value) == 1 else (None, width)
    return as_finite_array(value, name=name, shape=shape)


def _broadcast_batch(
    poses: Float64Array, joints: Float64Array
) -> tuple[Float64Array, Float64Array]:
    """Broadcast a batch of one against the other argument's N, or reject mismatched N."""
    n_poses, n_joints = len(poses), len(joints)
    if n_poses != n_joints and 1 not in (n_poses, n_joints):
        raise InvalidInput(
            f"palm_poses and joints: batch sizes differ ({n_poses} vs {n_joints})",
            field="palm_poses",
        )
    n = max(n_poses, n_joints)
    return np.broadcast_to(poses, (n, 4, 4)), np.broadcast_to(joints, (n, joints.shape[1]))


def _rotate_z_inplace(frames: Float64Array, angles: Float64Array) -> Float64Array:
    """Right-multiply (N, 5, 4, 4) ``frames`` by ``Rz(angles)`` (N, 5) [rad], in place.

    A z rotation only mixes the first two columns, so it is applied in closed form instead
    of building and multiplying (N, 5, 4, 4) rotation matrices.
    """
    cos, sin = np.cos(angles)[..., None], np.sin(angles)[..., None]
    col_x, col_y = frames[..., :, 0].copy(), frames[..., :, 1]
    frames[..., :, 0] = cos * col_x + sin * col_y
    frames[..., :, 1] = cos * col_y - sin * col_x
    return frames


def _finger_chain(base: Float64Array, q20: Float64Array) -> Float64Array:
    """(N, 5, 5, 4, 4): basecover, proximal, medial, distal and tip frame of each finger.

    Each level is ``parent @ joint_origin @ Rz(q)``; the constant origin is multiplied first.
    """
    per_finger = q20.reshape(len(q20), len(FINGERS), 4)
    chain = np.zeros((len(q20), len(FINGERS), 5, 4, 4))
    parent = base[:, None]
    for level, origin in enumerate(_JOINT_ORIGINS):
        parent = _rotate_z_inplace(parent @ origin, per_finger[:, :, level])
        chain[:, :, level] = parent
    chain[:, :, 4] = parent @ _T_DISTAL_TIP
    return chain


def _link_poses(palm_poses: Float64Array, q20: Float64Array) -> LinkPoses:
    """Assemble all link poses from validated (N, 4, 4) palm poses and (N, 20) joints."""
    base = palm_poses @ _T_PALM_BASE
    fingers = _finger_chain(base, q20).reshape(len(base), -1, 4, 4)
    poses = np.concatenate([base[:, None], palm_poses[:, None], fingers], axis=1)
    return LinkPoses(link_names=LINK_NAMES, poses=poses)


def forward_kinematics(
    palm_poses: object, joints15: object, *, check_limits: bool = True
) -> LinkPoses:
    """Poses of every link for grasps given as palm poses and 15 controlled joints.

    Arguments:
        palm_poses: (N, 4, 4) or (4, 4) float [m], ``palm_link`` poses in a frame F.
        joints15: (N, 15) or (15,) float [rad], :data:`JOINT_NAMES_15` order; the coupled
            value drives both medial and distal joints.
        check_limits: Reject joint values outside the limits (``JointLimitError``).

    Returns:
        :class:`LinkPoses` with poses (N, L, 4, 4) in frame F.

    Raises:
        InvalidInput: Bad shape, NaN/inf or non-rigid pose, naming the argument.
        JointLimitError: A joint is out of its limits, naming the joint and ``joints15``.
    """
    poses = validate_poses(palm_poses, name="palm_poses")
    if check_limits:
        check_joint_limits(joints15, name="joints15")
    joints = np.atleast_2d(expand_15_to_20(_as_joints(joints15, width=15, name="joints15")))
    poses, joints = _broadcast_batch(poses, joints)
    return _link_poses(poses, joints)


def forward_kinematics_20(
    palm_poses: object, joints20: object, *, check_limits: bool = True
) -> LinkPoses:
    """Like :func:`forward_kinematics` with all 20 joints (medial and distal independent).

    Arguments:
        palm_poses: (N, 4, 4) or (4, 4) float [m], ``palm_link`` poses in a frame F.
        joints20: (N, 20) or (20,) float [rad], :data:`JOINT_NAMES_20` order.
        check_limits: Reject joint values outside the limits (``JointLimitError``).
    """
    poses = validate_poses(palm_poses, name="palm_poses")
    if check_limits:
        check_joint_limits_20(joints20, name="joints20")
    joints = np.atleast_2d(_as_joints(joints20, width=20, name="joints20"))
    poses, joints = _broadcast_batch(poses, joints)
    return _link_poses(poses, joints)


_SHAPE_LINKS = np.array([_LINK_INDEX[shape.link] for shape in collision_shapes()])
_SHAPE_ORIGINS = np.stack([shape.origin for shape in collision_shapes()])


def shape_poses_from_links(link_poses: LinkPoses) -> Float64Array:
    """(N, S, 4, 4) float [m], every collision shape frame, in :func:`collision_shapes` order."""
    return link_poses.poses[:, _SHAPE_LINKS] @ _SHAPE_ORIGINS


def collision_shape_poses(
    palm_poses: object, joints15: object, *, check_limits: bool = True
) -> Float64Array:
    """World poses of every collision shape of a batch of grasps.

    Arguments:
        palm_poses: (N, 4, 4) or (4, 4) float [m], ``palm_link`` poses in a frame F.
        joints15: (N, 15) or (15,) float [rad], :data:`JOINT_NAMES_15` order.
        check_limits: Reject joint values outside the limits.

    Returns:
        (N, S, 4, 4) float [m]: pose of shape s = ``link pose @ collision_shapes()[s].origin``.
    """
    return shape_poses_from_links(
        forward_kinematics(palm_poses, joints15, check_limits=check_limits)
    )
