"""Joint names, order, limits, the 15 <-> 20 coupling and canonical pre-shapes.

Finger order is anatomical, :data:`FINGERS` = Thumb, Index, Middle, Ring, Little (the
original datasets use alphabetical order; map with :func:`reorder_joints`, by name).

- 20 joints ``<F>_0 .. <F>_3`` per finger: abduction, proximal, medial, distal flexion.
- 15 controlled joints ``<F>_0, <F>_1, <F>_2``; the third drives both medial and distal
  (``<F>_3 = <F>_2``, a 1:1 coupling).

Every function accepts a single configuration ``(15,)`` / ``(20,)`` or a batch ``(N, 15)`` /
``(N, 20)`` and returns the same rank.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np

from service.errors import InvalidInput, JointLimitError
from service.hand.params import HAND_PARAMS
from service.typed import Float64Array
from service.validation import as_finite_array

FINGERS: tuple[str, ...] = HAND_PARAMS.fingers
"""Finger order of the model: ``("Thumb", "Index", "Middle", "Ring", "Little")``."""

JOINT_NAMES_20: tuple[str, ...] = tuple(
    f"{f}_{j.index}" for f in FINGERS for j in HAND_PARAMS.joints
)
"""All 20 revolute joints, finger-major: ``Thumb_0, Thumb_1, Thumb_2, Thumb_3, Index_0, ...``."""

JOINT_NAMES_15: tuple[str, ...] = tuple(f"{f}_{i}" for f in FINGERS for i in range(3))
"""The 15 controlled joints; ``<F>_2`` is the coupled medial + distal value."""

LOWER_20: Float64Array = np.array([j.lower for _ in FINGERS for j in HAND_PARAMS.joints])
"""(20,) float [rad], lower limits in :data:`JOINT_NAMES_20` order."""
UPPER_20: Float64Array = np.array([j.upper for _ in FINGERS for j in HAND_PARAMS.joints])
"""(20,) float [rad], upper limits in :data:`JOINT_NAMES_20` order."""

# The coupled value must satisfy both the medial and the distal limit.
_LOWER_PER_FINGER_15 = [
    HAND_PARAMS.joints[0].lower,
    HAND_PARAMS.joints[1].lower,
    max(HAND_PARAMS.joints[2].lower, HAND_PARAMS.joints[3].lower),
]
_UPPER_PER_FINGER_15 = [
    HAND_PARAMS.joints[0].upper,
    HAND_PARAMS.joints[1].upper,
    min(HAND_PARAMS.joints[2].upper, HAND_PARAMS.joints[3].upper),
]
LOWER_15: Float64Array = np.tile(_LOWER_PER_FINGER_15, len(FINGERS))
"""(15,) float [rad], lower limits in :data:`JOINT_NAMES_15` order."""
UPPER_15: Float64Array = np.tile(_UPPER_PER_FINGER_15, len(FINGERS))
"""(15,) float [rad], upper limits in :data:`JOINT_NAMES_15` order."""

# Index of the 15-vector feeding each of the 20 joints (the distal copies the medial).
_EXPAND_INDEX = np.array([3 * f + min(j, 2) for f in range(len(FINGERS)) for j in range(4)])

CLOSING_DIRECTION: Float64Array = np.tile([0.0, 1.0, 1.0], len(FINGERS))
"""(15,) float: +1 for flexion joints (closed toward their upper limit), 0 for abduction,
which stays at its pre-shape value while the hand closes."""


def _preshape(thumb: Sequence[float], finger: Sequence[float]) -> Float64Array:
    """(15,) pre-shape: ``thumb`` for the thumb, ``finger`` for the four other fingers."""
    return np.concatenate([np.asarray(thumb, dtype=np.float64)] + [np.asarray(finger)] * 4)


_THUMB_ABDUCTION = 0.261799
# Thumb abduction at its upper limit (+15 degrees). The straight open thumb then lies 7-9 cm
# to the side of the palm centre line (palm_link y) and 2.5 cm below the palm plane, instead
# of 5 cm to the side and 4 cm below at -0.1: objects up to ~10 cm wide fit between it and
# the little finger, and it no longer sits in the way of a palm-down grasp. Its proximal
# flexion stays 0.1 (at 0 it would touch the palm box at this abduction). Closing still
# sweeps its tip across the palm (toward -y, +z) onto the object's side. Measured with
# ``benchmarks/heuristic_sweep.py`` (docs/data.md, "Heuristic grasps"): among abduction
# -0.26, -0.1 and +0.26 this gives the most successes and the fewest placement collisions.

OPEN_PRESHAPE: Float64Array = _preshape(thumb=(_THUMB_ABDUCTION, 0.1, 0.0), finger=(0.0, 0.0, 0.0))
"""(15,) float [rad], the open hand: every finger straight with abduction 0; the thumb
swung out to its abduction limit (+0.26) and flexed 0.1 at the proximal joint, the widest
thumb-to-finger aperture across the palm that keeps it clear of the palm."""

HALF_CLOSED_PRESHAPE: Float64Array = _preshape(
    thumb=(_THUMB_ABDUCTION, 0.6, 0.4), finger=(0.0, 0.6, 0.4)
)
"""(15,) float [rad], half closed: proximal 0.6, medial + distal 0.4 on every finger
(about 40 % of the proximal and 35 % of the medial range), the thumb abducted as in
:data:`OPEN_PRESHAPE`."""


def array_ndim(value: object) -> int:
    """Rank of an array-like, or -1 for ragged nesting (then validation reports the shape)."""
    if isinstance(value, np.ndarray):
        return value.ndim
    try:
        return int(np.ndim(cast(Any, value)))
    except ValueError:
        return -1


def _as_joints(values: object, *, width: int, name: str) -> tuple[Float64Array, bool]:
    """Validate ``(width,)`` or ``(N, width)``; returns the 2-D array and whether it was 1-D."""
    single = array_ndim(values) == 1
    shape: tuple[int | None, ...] = (width,) if single else (None, width)
    checked = as_finite_array(values, name=name, shape=shape)
    return (checked[None, :] if single else checked), single


def _restore(array: Float64Array, single: bool) -> Float64Array:
    """Drop the batch axis again for single-configuration inputs."""
    return array[0] if single else array


def expand_15_to_20(q15: object) -> Float64Array:
    """Copy each coupled value into both the medial and the distal joint.

    Arguments:
        q15: (15,) or (N, 15) float [rad] in :data:`JOINT_NAMES_15` order.

    Returns:
        (20,) or (N, 20) float [rad] in :data:`JOINT_NAMES_20` order.

    Raises:
        InvalidInput: Wrong shape or non-finite values (``q15``).
    """
    array, single = _as_joints(q15, width=15, name="q15")
    return _restore(array[:, _EXPAND_INDEX], single)


def reduce_20_to_15(q20: object) -> Float64Array:
    """Collapse medial and distal into one coupled value, ``max(<F>_2, <F>_3)``.

    Arguments:
        q20: (20,) or (N, 20) float [rad] in :data:`JOINT_NAMES_20` order.

    Returns:
        (15,) or (N, 15) float [rad] in :data:`JOINT_NAMES_15` order.

    Raises:
        InvalidInput: Wrong shape or non-finite values (``q20``).
    """
    array, single = _as_joints(q20, width=20, name="q20")
    per_finger = array.reshape(len(array), len(FINGERS), 4)
    coupled = np.maximum(per_finger[:, :, 2], per_finger[:, :, 3])
    reduced = np.stack([per_finger[:, :, 0], per_finger[:, :, 1], coupled], axis=-1)
    return _restore(reduced.reshape(len(array), 15), single)


def _raise_if_outside(
    q: Float64Array,
    *,
    names: tuple[str, ...],
    lower: Float64Array,
    upper: Float64Array,
    name: str,
    tol: float,
) -> None:
    """Raise :class:`JointLimitError` listing every joint of ``q`` (N, J) outside the limits."""
    violated = (q < lower - tol) | (q > upper + tol)
    columns = np.flatnonzero(np.any(violated, axis=0))
    if columns.size:
        bad = [
            f"{names[j]}={q[np.argmax(violated[:, j]), j]:.6g}"
            f" not in [{lower[j]:.6g}, {upper[j]:.6g}]"
            for j in columns
        ]
        raise JointLimitError(f"{name}: joint limits exceeded: {'; '.join(bad)}", field=name)


def check_joint_limits(q15: object, name: str = "joints", tol: float = 1e-9) -> Float64Array:
    """Validate 15 controlled joint values against the limits.

    Arguments:
        q15: (15,) or (N, 15) float [rad] in :data:`JOINT_NAMES_15` order.
        name: Argument name used in error messages.
        tol: Slack [rad] allowed beyond each limit (for round-off).

    Returns:
        The validated values, same shape as given.

    Raises:
        InvalidInput: Wrong shape or non-finite values.
        JointLimitError: A value is outside its limit; the message names each such joint.
    """
    array, single = _as_joints(q15, width=15, name=name)
    _raise_if_outside(
        array, names=JOINT_NAMES_15, lower=LOWER_15, upper=UPPER_15, name=name, tol=tol
    )
    return _restore(array, single)


def check_joint_limits_20(q20: object, name: str = "joints20", tol: float = 1e-9) -> Float64Array:
    """Like :func:`check_joint_limits` for all 20 joints (medial and distal independent)."""
    array, single = _as_joints(q20, width=20, name=name)
    _raise_if_outside(
        array, names=JOINT_NAMES_20, lower=LOWER_20, upper=UPPER_20, name=name, tol=tol
    )
    return _restore(array, single)


def reorder_joints(
    values: object, from_names: Sequence[str], to_names: Sequence[str], *, name: str = "values"
) -> Float64Array:
    """Map joint values between orders by joint name, never by position.

    Arguments:
        values: (J,) or (N, J) float, columns named by ``from_names``.
        from_names: The J names of ``values``' columns (unique).
        to_names: The wanted names; each must occur in ``from_names``.
        name: Argument name used in error messages.

    Returns:
        (K,) or (N, K) float with K = ``len(to_names)``.

    Raises:
        InvalidInput: Shape mismatch, duplicate names, or a wanted name that is missing.
    """
    source = list(from_names)
    if len(set(source)) != len(source):
        raise InvalidInput("from_names: duplicate joint names", field="from_names")
    missing = [n for n in to_names if n not in source]
    if missing:
        raise InvalidInput(f"to_names: not in from_names: {missing}", field="to_names")
    array, single = _as_joints(values, width=len(source), name=name)
    return _restore(array[:, [source.index(n) for n in to_names]], single)
