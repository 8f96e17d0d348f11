"""Our own model of the DLR-HIT Hand II: parameter table -> URDF, vectorised FK, shapes.

Finger order is anatomical (:data:`FINGERS`); joint values are mapped by name with
:func:`reorder_joints`. The grasp frame is ``palm_link``; see ``docs/hand.md``.
This package never imports pybullet (only the tests and ``service.sim`` do).
"""

from service.hand.joints import (
    CLOSING_DIRECTION,
    FINGERS,
    HALF_CLOSED_PRESHAPE,
    JOINT_NAMES_15,
    JOINT_NAMES_20,
    LOWER_15,
    LOWER_20,
    OPEN_PRESHAPE,
    UPPER_15,
    UPPER_20,
    check_joint_limits,
    check_joint_limits_20,
    expand_15_to_20,
    reduce_20_to_15,
    reorder_joints,
)
from service.hand.kinematics import (
    APPROACH_AXIS,
    LinkPoses,
    collision_shape_poses,
    forward_kinematics,
    forward_kinematics_20,
    palm_to_base,
)
from service.hand.params import HAND_PARAMS
from service.hand.shapes import CollisionShape
from service.hand.urdf import LINK_NAMES, collision_shapes, urdf_string, write_urdf

__all__ = [
    "APPROACH_AXIS",
    "CLOSING_DIRECTION",
    "FINGERS",
    "HALF_CLOSED_PRESHAPE",
    "HAND_PARAMS",
    "JOINT_NAMES_15",
    "JOINT_NAMES_20",
    "LINK_NAMES",
    "LOWER_15",
    "LOWER_20",
    "OPEN_PRESHAPE",
    "UPPER_15",
    "UPPER_20",
    "CollisionShape",
    "LinkPoses",
    "check_joint_limits",
    "check_joint_limits_20",
    "collision_shape_poses",
    "collision_shapes",
    "expand_15_to_20",
    "forward_kinematics",
    "forward_kinematics_20",
    "palm_to_base",
    "reduce_20_to_15",
    "reorder_joints",
    "urdf_string",
    "write_urdf",
]
