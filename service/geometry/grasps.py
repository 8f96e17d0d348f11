"""The grasp batch: palm poses plus pre-shape joints, with the frame they are expressed in.

A grasp is the pose of the hand's ``palm_link`` frame (see ``docs/hand.md``) in some frame
``frame_id`` plus the 15 controlled joint values of the open pre-shape, named and ordered by
``joint_names`` (default :data:`service.hand.joints.JOINT_NAMES_15`). ``docs/frames.md``
describes the frames in use.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from service.errors import InvalidInput
from service.geometry import rotations as rot
from service.hand.joints import JOINT_NAMES_15, reorder_joints
from service.typed import Float64Array
from service.validation import as_finite_array


@dataclass(frozen=True)
class GraspBatch:
    """N grasps for the DLR-HIT Hand II, all in one frame.

    Attributes:
        rotations: (N, 3, 3) float64, orientation of ``palm_link`` in ``frame_id``.
        translations: (N, 3) float64 [m], origin of ``palm_link`` in ``frame_id``.
        joints: (N, 15) float64 [rad], pre-shape joint values in ``joint_names`` order.
        frame_id: Name of the frame the poses are expressed in (e.g. ``"camera"``,
            ``"object_centroid"``, ``"world"``).
        joint_names: The 15 joint names, in the order of ``joints``' columns.

    Raises:
        InvalidInput: On construction, for wrong shapes, NaN/inf, non-rotations, an empty
            ``frame_id`` or joint names that are not the hand's 15.
    """

    rotations: Float64Array = field(repr=False)
    translations: Float64Array = field(repr=False)
    joints: Float64Array = field(repr=False)
    frame_id: str
    joint_names: tuple[str, ...] = JOINT_NAMES_15

    def __post_init__(self) -> None:
        rotations = rot.check_rotations(self.rotations, name="rotations")
        n = len(rotations)
        translations = as_finite_array(self.translations, name="translations", shape=(n, 3))
        joints = as_finite_array(self.joints, name="joints", shape=(n, len(JOINT_NAMES_15)))
        if not self.frame_id:
            raise InvalidInput("frame_id: must name the frame of the poses", field="frame_id")
        if sorted(self.joint_names) != sorted(JOINT_NAMES_15):
            raise InvalidInput(
                f"joint_names: expected the hand's 15 joints {list(JOINT_NAMES_15)}, "
                f"got {list(self.joint_names)}",
                field="joint_names",
            )
        # Frozen dataclass: normalise the arrays once, here, so every consumer sees float64.
        object.__setattr__(self, "rotations", rotations)
        object.__setattr__(self, "translations", translations)
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "joint_names", tuple(self.joint_names))

    def __len__(self) -> int:
        return len(self.rotations)

    def __getitem__(self, index: int | slice | Sequence[int] | np.ndarray) -> GraspBatch:
        """A sub-batch (an integer index keeps the batch dimension)."""
        if isinstance(index, int | np.integer):
            index = [int(index)]
        return GraspBatch(
            self.rotations[index],
            self.translations[index],
            self.joints[index],
            self.frame_id,
            self.joint_names,
        )

    @classmethod
    def from_matrices(
        cls,
        transforms: object,
        joints: object,
        *,
        frame_id: str,
        joint_names: Sequence[str] = JOINT_NAMES_15,
    ) -> GraspBatch:
        """Build from (N, 4, 4) palm poses [m] and (N, 15) joints [rad]."""
        poses = rot.check_transforms(transforms, name="transforms")
        return cls(
            poses[:, :3, :3], poses[:, :3, 3], np.asarray(joints), frame_id, tuple(joint_names)
        )

    @classmethod
    def from_positions_quaternions(
        cls,
        positions: object,
        quaternions: object,
        joints: object,
        *,
        order: rot.QuaternionOrder,
        frame_id: str,
        joint_names: Sequence[str] = JOINT_NAMES_15,
    ) -> GraspBatch:
        """Build from (N, 3) positions [m], (N, 4) quaternions in ``order`` and (N, 15) joints."""
        rotations = rot.quaternion_to_matrix(quaternions, order=order)
        return cls(
            rotations, np.asarray(positions), np.asarray(joints), frame_id, tuple(joint_names)
        )

    def as_matrices(self) -> Float64Array:
        """(N, 4, 4) palm poses in ``frame_id`` [m]."""
        return rot.make_transforms(self.rotations, self.translations)

    def quaternions(self, *, order: rot.QuaternionOrder) -> Float64Array:
        """(N, 4) unit quaternions in the named order, w >= 0."""
        return rot.matrix_to_quaternion(self.rotations, order=order)

    def rot6d(self) -> Float64Array:
        """(N, 6) first two columns of each rotation."""
        return rot.matrix_to_rot6d(self.rotations)

    def euler_sxyz(self) -> Float64Array:
        """(N, 3) the paper's Euler angles [rad] (static x, y, z; see ``rotations``)."""
        return rot.matrix_to_euler_sxyz(self.rotations)

    def joints_in_order(self, joint_names: Sequence[str]) -> Float64Array:
        """(N, 15) joints reordered to ``joint_names`` (matched by name, never by position)."""
        return reorder_joints(self.joints, self.joint_names, tuple(joint_names))

    def transformed(self, transform: object, *, frame_id: str) -> GraspBatch:
        """Re-express the batch in another frame.

        Arguments:
            transform: (4, 4) pose of the current frame in the new one, T_new_current, so that
                ``T_new_palm = T_new_current @ T_current_palm``.
            frame_id: Name of the new frame.
        """
        t_new_current = rot.check_transforms(np.asarray(transform)[None], name="transform")[0]
        poses = np.einsum("ij,njk->nik", t_new_current, self.as_matrices())
        return GraspBatch(
            poses[:, :3, :3], poses[:, :3, 3], self.joints, frame_id, self.joint_names
        )
