"""The parameter table of the DLR-HIT Hand II: every number the hand model uses, in one place.

The facts come from ``docs/hand-dlr-hit-ii.md`` (frames, joint origins, limits, efforts,
masses, centres of mass, link extents). The URDF, the numpy forward kinematics and the
collision shapes are all *derived* from :data:`HAND_PARAMS`; nothing else hard-codes them.

Two kinds of values here are ours, not published facts, and are marked as such:

- inertia tensors: computed as a solid box of the link's extent and mass, placed at the
  link's centre of mass (the true mass distribution is unknown);
- the basecover extent: the documentation only says "small cover at the finger root".

Units: metres, radians, kilograms, newton-metres, radians per second.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.geometry import rotations
from service.typed import Float64Array

Vec3 = tuple[float, float, float]

FINGER_NAMES: tuple[str, ...] = ("Thumb", "Index", "Middle", "Ring", "Little")
"""Anatomical finger order used everywhere in the model (not the datasets' alphabetical one)."""

LINK_ROLES: tuple[str, ...] = ("basecover", "proximal", "medial", "distal")
"""Per-finger body links, root to tip; the joint ``<F>_i`` moves the link ``LINK_ROLES[i]``."""


@dataclass(frozen=True)
class Origin:
    """A URDF origin: translation ``xyz`` [m] and fixed-axis ``rpy`` [rad] in the parent."""

    xyz: Vec3
    rpy: Vec3


@dataclass(frozen=True)
class JointParams:
    """One revolute joint of a finger (rotation about its local z).

    Attributes:
        index: Position in the finger chain (``<F>_<index>``), 0 = abduction.
        lower: Lower limit [rad].
        upper: Upper limit [rad].
        effort: Effort limit [N m].
        velocity: Velocity limit [rad/s].
        damping: Viscous damping [N m s/rad].
        origin: Origin in the parent link; ``None`` for joint 0, whose origin is per finger.
    """

    index: int
    lower: float
    upper: float
    effort: float
    velocity: float
    damping: float
    origin: Origin | None


@dataclass(frozen=True)
class LinkParams:
    """A rigid link: mass, centre of mass and the axis-aligned extent of its shape.

    Attributes:
        role: ``"palm"`` or one of :data:`LINK_ROLES`.
        mass: Mass [kg].
        com: Centre of mass in the link frame [m].
        extent_min: Lower corner of the link's extent in its own frame [m].
        extent_max: Upper corner of the link's extent in its own frame [m].
    """

    role: str
    mass: float
    com: Vec3
    extent_min: Vec3
    extent_max: Vec3

    @property
    def size(self) -> Float64Array:
        """(3,) float [m], edge lengths of the extent box."""
        return np.subtract(self.extent_max, self.extent_min, dtype=np.float64)

    @property
    def inertia(self) -> Float64Array:
        """(3, 3) float [kg m^2], inertia about the centre of mass.

        An approximation: a solid box of the extent's size and the link's mass,
        ``I_xx = m (dy^2 + dz^2) / 12`` etc., with axes along the link frame.
        """
        dx, dy, dz = self.size
        factor = self.mass / 12.0
        return np.diag(
            [factor * (dy**2 + dz**2), factor * (dx**2 + dz**2), factor * (dx**2 + dy**2)]
        )


@dataclass(frozen=True)
class HandParams:
    """The whole hand. See the module docstring for which values are facts and which are ours.

    Attributes:
        fingers: Finger names in model order.
        palm: The palm body (``base_link``); its extent is the palm bounding box.
        palm_link_origin: Origin of the grasp frame ``palm_link`` in ``base_link``.
        finger_roots: Origin of each finger's joint 0 in ``base_link``, in ``fingers`` order.
        joints: The four joints of a finger, root to tip (identical for all fingers).
        links: The four links of a finger, root to tip (identical for all fingers).
        tip_offset: Fingertip frame in the distal link frame [m]; the distal link points
            along its own +y, so the tip is 0.025 m along +y.
        friction: Lateral contact friction coefficient of every link.
        frame_mass: Mass [kg] given to frame-only links (``palm_link``, tips) because
            PyBullet would otherwise assume 1 kg.
        frame_inertia: Diagonal inertia [kg m^2] of frame-only links.
    """

    fingers: tuple[str, ...]
    palm: LinkParams
    palm_link_origin: Origin
    finger_roots: tuple[Origin, ...]
    joints: tuple[JointParams, ...]
    links: tuple[LinkParams, ...]
    tip_offset: Vec3
    friction: float
    frame_mass: float
    frame_inertia: float


_DAMPING = 0.5
_VELOCITY = 3.14
# The documentation gives rpy 1.5708 / -1.570796 (rounded pi/2); we keep the figures as
# published so that our URDF matches the original description to the digit.
_HALF_PI_ROLL = 1.5708
_HALF_PI_YAW = -1.570796

HAND_PARAMS = HandParams(
    fingers=FINGER_NAMES,
    palm=LinkParams(
        role="palm",
        mass=1.1485,
        com=(0.0112, 0.0, 0.0566),
        extent_min=(-0.038, -0.062, -0.012),
        extent_max=(0.087, 0.065, 0.132),
    ),
    palm_link_origin=Origin(xyz=(0.02, 0.0, 0.06), rpy=(-0.15, -1.3, 0.0)),
    finger_roots=(
        Origin((0.06217593, 0.044372912, 0.078734808), (0.225810, -1.083656, 0.411355)),
        Origin((-0.002529881, 0.03680013, 0.107783545), (3.054326, -1.570796, 0.0)),
        Origin((-0.0037, 0.01, 0.117783545), (-3.141593, -1.570796, 0.0)),
        Origin((0.0, -0.01680013, 0.11258354), (-3.054326, -1.570796, 0.0)),
        Origin((0.000971571, -0.0433963, 0.093583545), (-2.967060, -1.570796, 0.0)),
    ),
    joints=(
        JointParams(0, -0.261799, 0.261799, 15.0, _VELOCITY, _DAMPING, None),
        JointParams(
            1, 0.0, 1.48353, 1.15, _VELOCITY, _DAMPING, Origin((0, 0, 0), (_HALF_PI_ROLL, 0, 0))
        ),
        JointParams(2, 0.0, 1.13446, 0.6, _VELOCITY, _DAMPING, Origin((0.055, 0, 0), (0, 0, 0))),
        JointParams(
            3, 0.0, 1.13446, 0.35, _VELOCITY, _DAMPING, Origin((0.025, 0, 0), (0, 0, _HALF_PI_YAW))
        ),
    ),
    links=(
        # Basecover extent is our guess: a knuckle-sized block around the flexion axis, kept
        # short so that it does not stick out of a flexed finger.
        LinkParams(
            "basecover", 0.0176, (0.02749, 0.0, 0.0), (-0.005, -0.011, -0.011), (0.02, 0.011, 0.011)
        ),
        LinkParams(
            "proximal",
            0.0232,
            (0.03076, 0.00297, 0.0),
            (-0.004, -0.022, -0.012),
            (0.065, 0.015, 0.012),
        ),
        LinkParams(
            "medial",
            0.0158,
            (0.0097, -0.00036, 0.0),
            (-0.011, -0.015, -0.010),
            (0.033, 0.014, 0.011),
        ),
        LinkParams(
            "distal",
            0.0137,
            (0.00072, 0.00717, 0.0),
            (-0.012, -0.010, -0.011),
            (0.013, 0.027, 0.011),
        ),
    ),
    tip_offset=(0.0, 0.025, 0.0),
    friction=0.8,
    frame_mass=1e-5,
    frame_inertia=1e-9,
)
"""The one parameter table of the hand."""


def rpy_to_matrix(rpy: Vec3) -> Float64Array:
    """(3, 3) float rotation of URDF fixed-axis roll-pitch-yaw: ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    return rotations.rpy_to_matrix(*rpy)


def origin_matrix(origin: Origin) -> Float64Array:
    """(4, 4) float homogeneous transform of ``origin`` (child frame in the parent) [m]."""
    transform = np.eye(4)
    transform[:3, :3] = rpy_to_matrix(origin.rpy)
    transform[:3, 3] = origin.xyz
    return transform


def translation_matrix(xyz: Vec3 | Float64Array) -> Float64Array:
    """(4, 4) float pure translation by ``xyz`` [m]."""
    transform = np.eye(4)
    transform[:3, 3] = xyz
    return transform
