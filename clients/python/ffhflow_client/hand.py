"""The DLR-HIT Hand II for pictures: forward kinematics from the bundled ``hand_geometry.json``.

The JSON is exported from the server's hand model (``service.hand``) by
``clients/python/tools/export_hand_geometry.py``; ``tests/clients/test_hand_geometry.py``
checks it is current and that :func:`forward_kinematics` matches the server's to 1e-9.

Frames: a grasp is the pose ``T_F_palm`` of ``palm_link`` in a frame F; the hand's root
``base_link`` is at ``T_F_palm @ T_palm_base``. Each finger is a chain of four revolute
joints about their local +z (abduction, proximal, medial, distal flexion); the 15 controlled
joints drive the 20 physical ones through the coupling ``<F>_3 = <F>_2``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class HandGeometry:
    """The hand's kinematic tree and boxes (arrays are read-only)."""

    fingers: tuple[str, ...]
    link_names: tuple[str, ...]
    joint_names_15: tuple[str, ...]
    joint_names_20: tuple[str, ...]
    lower_15: FloatArray
    upper_15: FloatArray
    coupling_20_from_15: npt.NDArray[np.int64]
    T_palm_base: FloatArray
    finger_roots: FloatArray
    """(5, 4, 4) origin of each finger's joint 0 in ``base_link``."""
    joint_origins: FloatArray
    """(3, 4, 4) origins of joints 1..3 in their parent link."""
    tip_offset: FloatArray
    shape_names: tuple[str, ...]
    shape_links: npt.NDArray[np.int64]
    """(S,) index into ``link_names`` of each box's link."""
    shape_origins: FloatArray
    """(S, 4, 4) box centre frames in their links."""
    half_extents: FloatArray
    """(S, 3) [m]."""
    approach_axis: FloatArray
    """(3,) approach direction of a grasp in ``palm_link`` (the palm's inner side)."""


def _frozen(value: Any, dtype: Any = np.float64) -> Any:
    array = np.array(value, dtype=dtype)
    array.setflags(write=False)
    return array


@lru_cache(maxsize=1)
def load_geometry() -> HandGeometry:
    """The bundled geometry (parsed once)."""
    text = resources.files("ffhflow_client").joinpath("hand_geometry.json").read_text()
    data = json.loads(text)
    links = tuple(data["link_names"])
    shapes = data["shapes"]
    return HandGeometry(
        fingers=tuple(data["fingers"]),
        link_names=links,
        joint_names_15=tuple(data["joint_names_15"]),
        joint_names_20=tuple(data["joint_names_20"]),
        lower_15=_frozen(data["lower_15"]),
        upper_15=_frozen(data["upper_15"]),
        coupling_20_from_15=_frozen(data["coupling_20_from_15"], np.int64),
        T_palm_base=_frozen(data["T_palm_base"]),
        finger_roots=_frozen(data["finger_root_origins"]),
        joint_origins=_frozen(data["joint_origins"]),
        tip_offset=_frozen(data["tip_offset"]),
        shape_names=tuple(s["name"] for s in shapes),
        shape_links=_frozen([links.index(s["link"]) for s in shapes], np.int64),
        shape_origins=_frozen([s["origin"] for s in shapes]),
        half_extents=_frozen([s["half_extents"] for s in shapes]),
        approach_axis=_frozen(data["approach_axis"]),
    )


def _rz(angles: FloatArray) -> FloatArray:
    """(..., 4, 4) rotations about z by ``angles`` [rad]."""
    out = np.zeros((*angles.shape, 4, 4))
    cos, sin = np.cos(angles), np.sin(angles)
    out[..., 0, 0], out[..., 0, 1] = cos, -sin
    out[..., 1, 0], out[..., 1, 1] = sin, cos
    out[..., 2, 2] = out[..., 3, 3] = 1.0
    return out


def reorder_15(
    joints: npt.ArrayLike, joint_names: Sequence[str] | None, geometry: HandGeometry
) -> FloatArray:
    """(N, 15) joints in the model's order, from ``joint_names`` order (None = already)."""
    q = np.atleast_2d(np.asarray(joints, dtype=np.float64))
    if joint_names is None or tuple(joint_names) == geometry.joint_names_15:
        return q
    index = [list(joint_names).index(name) for name in geometry.joint_names_15]
    return q[:, index]


def forward_kinematics(
    palm_poses: npt.ArrayLike,
    joints15: npt.ArrayLike,
    joint_names: Sequence[str] | None = None,
) -> FloatArray:
    """Poses of every link for grasps (palm poses + 15 controlled joints).

    Arguments:
        palm_poses: (N, 4, 4) or (4, 4) ``palm_link`` poses in a frame F [m].
        joints15: (N, 15) or (15,) [rad], in ``joint_names`` order (default: the model's,
            ``HandGeometry.joint_names_15``).
        joint_names: The order of ``joints15`` (e.g. ``Grasp.joint_names``).

    Returns:
        (N, L, 4, 4) float64 link frames in F, in ``HandGeometry.link_names`` order.
    """
    geometry = load_geometry()
    poses = np.asarray(palm_poses, dtype=np.float64).reshape(-1, 4, 4)
    q15 = reorder_15(joints15, joint_names, geometry)
    n = max(len(poses), len(q15))
    poses = np.broadcast_to(poses, (n, 4, 4))
    q20 = np.broadcast_to(q15, (n, 15))[:, geometry.coupling_20_from_15]
    fingers = len(geometry.fingers)
    per_finger = q20.reshape(n, fingers, 4)
    base = poses @ geometry.T_palm_base
    chain = np.zeros((n, fingers, 5, 4, 4))
    parent = base[:, None] @ geometry.finger_roots[None]
    parent = parent @ _rz(per_finger[:, :, 0])
    chain[:, :, 0] = parent
    for level in range(1, 4):
        parent = parent @ geometry.joint_origins[level - 1] @ _rz(per_finger[:, :, level])
        chain[:, :, level] = parent
    chain[:, :, 4] = parent @ geometry.tip_offset
    return np.concatenate([base[:, None], poses[:, None], chain.reshape(n, -1, 4, 4)], axis=1)


def shape_poses(link_poses: FloatArray) -> FloatArray:
    """(N, S, 4, 4) box centre frames from (N, L, 4, 4) link poses."""
    geometry = load_geometry()
    result: FloatArray = link_poses[:, geometry.shape_links] @ geometry.shape_origins
    return result


_UNIT_CORNERS = np.array(
    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
)
BOX_FACES: tuple[tuple[int, int, int, int], ...] = (
    (0, 1, 3, 2),
    (4, 5, 7, 6),
    (0, 1, 5, 4),
    (2, 3, 7, 6),
    (0, 2, 6, 4),
    (1, 3, 7, 5),
)
"""Corner indices of the six faces of a box from :func:`box_corners`."""


def box_corners(
    palm_poses: npt.ArrayLike, joints15: npt.ArrayLike, joint_names: Sequence[str] | None = None
) -> FloatArray:
    """(N, S, 8, 3) corners [m] of every hand box, in the frame of the palm poses."""
    geometry = load_geometry()
    frames = shape_poses(forward_kinematics(palm_poses, joints15, joint_names))
    local = _UNIT_CORNERS[None, :, :] * geometry.half_extents[:, None, :]  # (S, 8, 3)
    rotated = np.einsum("nsij,skj->nski", frames[..., :3, :3], local)
    corners: FloatArray = rotated + frames[:, :, None, :3, 3]
    return corners
