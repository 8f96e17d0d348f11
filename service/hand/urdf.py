"""The hand's link tree, its collision shapes and their URDF serialisation.

Everything is derived from :data:`~service.hand.params.HAND_PARAMS`. The collision shapes
come from one function, :func:`collision_shapes`, used both here (URDF ``<collision>`` and
``<visual>`` elements) and by :mod:`service.hand.kinematics` (shape poses for collision
checking), so the simulated and the numpy hand cannot disagree.

The URDF has one root, ``base_link`` (the palm body), a fixed ``palm_link`` (the grasp
frame), and per finger ``<F>_basecover_link -> <F>_proximal_link -> <F>_medial_link ->
<F>_distal_link`` moved by the revolute joints ``<F>_0 .. <F>_3`` (about local z), plus a
fixed ``<F>_tip_link``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from service.hand.params import (
    HAND_PARAMS,
    LINK_ROLES,
    LinkParams,
    Origin,
    Vec3,
    translation_matrix,
)
from service.hand.shapes import CollisionShape
from service.typed import Float64Array

BASE_LINK = "base_link"
PALM_LINK = "palm_link"


def finger_link_names(finger: str) -> tuple[str, ...]:
    """The five link names of ``finger``, root to tip (basecover .. distal, then the tip)."""
    return (*(f"{finger}_{role}_link" for role in LINK_ROLES), f"{finger}_tip_link")


LINK_NAMES: tuple[str, ...] = (
    BASE_LINK,
    PALM_LINK,
    *(name for finger in HAND_PARAMS.fingers for name in finger_link_names(finger)),
)
"""All 27 link frames: ``base_link``, ``palm_link``, then per finger (Thumb, Index, Middle,
Ring, Little) ``<F>_basecover_link``, ``<F>_proximal_link``, ``<F>_medial_link``,
``<F>_distal_link``, ``<F>_tip_link``. The order of :class:`LinkPoses` poses."""

# Palm boxes in base_link, as (min corner, max corner) [m], all inside the palm bounding
# box. The four finger roots sit near x = 0 at z = 0.094-0.118 and the thumb root at
# (0.062, 0.044, 0.079); the boxes stop short of every finger's links in the open hand so
# that no finger starts inside the palm shape. The layout is our simplification.
PALM_BOXES: tuple[tuple[Vec3, Vec3], ...] = (
    # palm body below the finger roots; its front face x = 0.02 holds the palm_link origin
    ((-0.038, -0.062, -0.012), (0.020, 0.065, 0.085)),
    # back plate rising behind the finger roots (the fingers' backs reach x = -0.026)
    ((-0.038, -0.062, 0.085), (-0.028, 0.065, 0.132)),
    # thumb base in front of the palm, below the thumb root
    ((0.020, 0.015, 0.0), (0.075, 0.065, 0.065)),
)


def _box(name: str, link: str, lower: Vec3, upper: Vec3) -> CollisionShape:
    """An axis-aligned box spanning ``lower`` .. ``upper`` in the ``link`` frame."""
    low, high = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    return CollisionShape(
        name=name,
        link=link,
        kind="box",
        origin=translation_matrix(0.5 * (low + high)),
        half_extents=0.5 * (high - low),
    )


def _finger_shapes(finger: str) -> tuple[CollisionShape, ...]:
    """One box per body link of ``finger``, exactly the link's documented extent."""
    return tuple(
        _box(link, link, params.extent_min, params.extent_max)
        for link, params in zip(finger_link_names(finger), HAND_PARAMS.links, strict=False)
    )


def collision_shapes() -> tuple[CollisionShape, ...]:
    """Every collision shape of the hand: the palm boxes, then each finger's links.

    Returns:
        ``palm_box_0 .. palm_box_2`` on ``base_link``, then per finger (model order) one box
        named like its link on ``<F>_basecover_link``, ``<F>_proximal_link``,
        ``<F>_medial_link`` and ``<F>_distal_link`` (23 shapes). Tips have no shape.
    """
    palm = tuple(
        _box(f"palm_box_{i}", BASE_LINK, low, high) for i, (low, high) in enumerate(PALM_BOXES)
    )
    return palm + tuple(s for finger in HAND_PARAMS.fingers for s in _finger_shapes(finger))


def _num(value: float) -> str:
    """One float with full precision (``repr`` of a Python float round-trips exactly)."""
    return repr(float(value))


def _fmt(values: Float64Array | Vec3 | tuple[float, ...]) -> str:
    """Space-separated floats with full precision."""
    return " ".join(_num(v) for v in values)


def _origin_xml(origin: Origin) -> str:
    return f'<origin xyz="{_fmt(origin.xyz)}" rpy="{_fmt(origin.rpy)}"/>'


def _inertial_xml(mass: float, com: Vec3, inertia: Float64Array) -> str:
    ixx, iyy, izz = np.diag(inertia)
    return (
        f'<inertial><origin xyz="{_fmt(com)}" rpy="0 0 0"/><mass value="{_num(mass)}"/>'
        f'<inertia ixx="{_num(ixx)}" ixy="0" ixz="0" iyy="{_num(iyy)}" iyz="0"'
        f' izz="{_num(izz)}"/></inertial>'
    )


def _geometry_xml(shape: CollisionShape) -> str:
    xyz = shape.origin[:3, 3]
    origin = f'<origin xyz="{_fmt(xyz)}" rpy="0 0 0"/>'
    if shape.kind == "box":
        geometry = f'<box size="{_fmt(2.0 * shape.half_extents)}"/>'
    else:
        geometry = f'<capsule radius="{_num(shape.radius)}" length="{_num(shape.length)}"/>'
    body = f"{origin}<geometry>{geometry}</geometry>"
    visual = f'<visual name="{shape.name}">{body}</visual>'
    return f'{visual}<collision name="{shape.name}">{body}</collision>'


def _link_xml(name: str, params: LinkParams | None, shapes: tuple[CollisionShape, ...]) -> str:
    """A ``<link>``; frame-only links (``params`` None) get a tiny mass, see HandParams."""
    if params is None:
        frame_inertia = np.eye(3) * HAND_PARAMS.frame_inertia
        inertial = _inertial_xml(HAND_PARAMS.frame_mass, (0.0, 0.0, 0.0), frame_inertia)
    else:
        inertial = _inertial_xml(params.mass, params.com, params.inertia)
    geometry = "".join(_geometry_xml(s) for s in shapes if s.link == name)
    contact = f'<contact><lateral_friction value="{_num(HAND_PARAMS.friction)}"/></contact>'
    return f'  <link name="{name}">{inertial}{geometry}{contact}</link>\n'


def _joint_xml(name: str, parent: str, child: str, origin: Origin, index: int | None) -> str:
    """A revolute joint ``<F>_<index>`` about z, or a fixed joint when ``index`` is None."""
    head = f'  <joint name="{name}" type="{"fixed" if index is None else "revolute"}">'
    links = f'<parent link="{parent}"/><child link="{child}"/>{_origin_xml(origin)}'
    if index is None:
        return f"{head}{links}</joint>\n"
    joint = HAND_PARAMS.joints[index]
    limits = (
        f'<axis xyz="0 0 1"/><limit lower="{_num(joint.lower)}" upper="{_num(joint.upper)}" '
        f'effort="{_num(joint.effort)}" velocity="{_num(joint.velocity)}"/>'
        f'<dynamics damping="{_num(joint.damping)}" friction="0"/>'
    )
    return f"{head}{links}{limits}</joint>\n"


def _finger_xml(finger: str, root: Origin, shapes: tuple[CollisionShape, ...]) -> str:
    """Links and joints of one finger, attached to ``base_link`` at ``root``."""
    names = finger_link_names(finger)
    parts = [_link_xml(n, p, shapes) for n, p in zip(names, HAND_PARAMS.links, strict=False)]
    parts.append(_link_xml(names[-1], None, shapes))
    parents = (BASE_LINK, *names[:3])
    for joint, parent, child in zip(HAND_PARAMS.joints, parents, names, strict=False):
        origin = root if joint.origin is None else joint.origin
        parts.append(_joint_xml(f"{finger}_{joint.index}", parent, child, origin, joint.index))
    tip = Origin(xyz=HAND_PARAMS.tip_offset, rpy=(0.0, 0.0, 0.0))
    parts.append(_joint_xml(f"{finger}_tip_joint", names[3], names[4], tip, None))
    return "".join(parts)


def urdf_string(robot_name: str = "dlr_hit_hand_ii") -> str:
    """The URDF document of the hand (generated, ours; see ``docs/hand.md``)."""
    shapes = collision_shapes()
    palm_joint = _joint_xml("palm_joint", BASE_LINK, PALM_LINK, HAND_PARAMS.palm_link_origin, None)
    parts = [
        '<?xml version="1.0"?>\n',
        "<!-- Generated by service.hand.urdf from service/hand/params.py; do not edit. -->\n",
        f'<robot name="{robot_name}">\n',
        _link_xml(BASE_LINK, HAND_PARAMS.palm, shapes),
        _link_xml(PALM_LINK, None, shapes),
        palm_joint,
        *(
            _finger_xml(finger, root, shapes)
            for finger, root in zip(HAND_PARAMS.fingers, HAND_PARAMS.finger_roots, strict=True)
        ),
        "</robot>\n",
    ]
    return "".join(parts)


def write_urdf(path: str | Path) -> Path:
    """Write :func:`urdf_string` to ``path`` (parents created); returns the path."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(urdf_string(), encoding="utf-8")
    return target
