"""Joint names, limits, the 15 <-> 20 coupling, pre-shapes and reordering by name."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from service.errors import InvalidInput, JointLimitError
from service.hand import (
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

ALPHABETICAL = ("Index", "Little", "Middle", "Ring", "Thumb")


def _within(lower: np.ndarray, upper: np.ndarray) -> st.SearchStrategy[np.ndarray]:
    """Batches (1..8, J) of joint values inside [lower, upper]."""
    unit = st.floats(0.0, 1.0, allow_nan=False)
    return st.integers(1, 8).flatmap(
        lambda n: arrays(np.float64, (n, len(lower)), elements=unit).map(
            lambda u: lower + u * (upper - lower)
        )
    )


def test_names_and_order() -> None:
    assert FINGERS == ("Thumb", "Index", "Middle", "Ring", "Little")
    assert JOINT_NAMES_15[:4] == ("Thumb_0", "Thumb_1", "Thumb_2", "Index_0")
    assert JOINT_NAMES_20[:5] == ("Thumb_0", "Thumb_1", "Thumb_2", "Thumb_3", "Index_0")
    assert len(set(JOINT_NAMES_15)) == 15 and len(set(JOINT_NAMES_20)) == 20
    assert set(JOINT_NAMES_15) <= set(JOINT_NAMES_20)


def test_limit_tables() -> None:
    limits = {0: (-0.261799, 0.261799), 1: (0.0, 1.48353), 2: (0.0, 1.13446), 3: (0.0, 1.13446)}
    for name, low, high in zip(JOINT_NAMES_20, LOWER_20, UPPER_20, strict=True):
        assert (low, high) == limits[int(name[-1])]
    for name, low, high in zip(JOINT_NAMES_15, LOWER_15, UPPER_15, strict=True):
        assert (low, high) == limits[int(name[-1])]


@given(_within(LOWER_15, UPPER_15))
def test_15_to_20_to_15_round_trip(q15: np.ndarray) -> None:
    q20 = expand_15_to_20(q15)
    assert q20.shape == (len(q15), 20)
    np.testing.assert_array_equal(reduce_20_to_15(q20), q15)
    check_joint_limits_20(q20)


@given(_within(LOWER_20, UPPER_20))
def test_reduce_takes_max_of_medial_and_distal(q20: np.ndarray) -> None:
    q15 = reduce_20_to_15(q20)
    by_name = dict(zip(JOINT_NAMES_20, q20.T, strict=True))
    for finger in FINGERS:
        reduced = q15[:, JOINT_NAMES_15.index(f"{finger}_2")]
        np.testing.assert_array_equal(
            reduced, np.maximum(by_name[f"{finger}_2"], by_name[f"{finger}_3"])
        )
        np.testing.assert_array_equal(
            q15[:, JOINT_NAMES_15.index(f"{finger}_1")], by_name[f"{finger}_1"]
        )


def test_expand_copies_coupled_value_by_name() -> None:
    q15 = np.arange(15, dtype=float) / 20.0
    q20 = expand_15_to_20(q15)
    assert q20.shape == (20,)
    for finger in FINGERS:
        coupled = q15[JOINT_NAMES_15.index(f"{finger}_2")]
        assert q20[JOINT_NAMES_20.index(f"{finger}_2")] == coupled
        assert q20[JOINT_NAMES_20.index(f"{finger}_3")] == coupled


def test_single_and_batch_shapes() -> None:
    assert reduce_20_to_15(np.zeros(20)).shape == (15,)
    assert expand_15_to_20(np.zeros((3, 15))).shape == (3, 20)
    assert check_joint_limits(OPEN_PRESHAPE).shape == (15,)


def test_limit_violation_names_joint_and_argument() -> None:
    q = OPEN_PRESHAPE.copy()
    q[JOINT_NAMES_15.index("Ring_1")] = 2.0
    q[JOINT_NAMES_15.index("Thumb_0")] = -0.5
    with pytest.raises(JointLimitError) as info:
        check_joint_limits(np.stack([OPEN_PRESHAPE, q]), name="preshape")
    assert "Ring_1" in info.value.message and "Thumb_0" in info.value.message
    assert "Index" not in info.value.message
    assert info.value.field == "preshape"


def test_limit_tolerance() -> None:
    q = UPPER_15 + 1e-10
    check_joint_limits(q)
    with pytest.raises(JointLimitError):
        check_joint_limits(UPPER_15 + 1e-6)


def test_20_joint_limits_name_distal() -> None:
    q20 = expand_15_to_20(OPEN_PRESHAPE)
    q20[JOINT_NAMES_20.index("Little_3")] = 1.2
    with pytest.raises(JointLimitError, match="Little_3"):
        check_joint_limits_20(q20)


@pytest.mark.parametrize("bad", [np.full(15, np.nan), np.zeros(14), np.zeros((2, 3, 15)), "x"])
def test_malformed_values_name_argument(bad: object) -> None:
    with pytest.raises(InvalidInput) as info:
        check_joint_limits(bad, name="q_pre")
    assert info.value.field == "q_pre"


def test_preshapes_within_limits_and_ordered() -> None:
    check_joint_limits(OPEN_PRESHAPE)
    check_joint_limits(HALF_CLOSED_PRESHAPE)
    flexion = CLOSING_DIRECTION > 0
    assert np.all(HALF_CLOSED_PRESHAPE[flexion] > OPEN_PRESHAPE[flexion])
    # abduction is not changed by closing, so both pre-shapes share it
    np.testing.assert_array_equal(HALF_CLOSED_PRESHAPE[~flexion], OPEN_PRESHAPE[~flexion])


def test_open_thumb_is_abducted_to_its_limit_and_clear_of_the_fingers() -> None:
    from service.hand.kinematics import forward_kinematics

    thumb = JOINT_NAMES_15.index("Thumb_0")
    assert OPEN_PRESHAPE[thumb] == pytest.approx(UPPER_15[thumb], abs=1e-6)
    links = forward_kinematics(np.eye(4), OPEN_PRESHAPE)
    tip = links.pose("Thumb_tip_link")[0, :3, 3]
    little = links.pose("Little_tip_link")[0, :3, 3]
    # ~14 cm across the palm between thumb and little fingertips (10.7 cm at abduction -0.1)
    assert tip[1] - little[1] > 0.13
    assert -0.035 < tip[2] < 0.0  # just below the palm plane, not 4-6 cm under it


def test_closing_direction() -> None:
    for name, direction in zip(JOINT_NAMES_15, CLOSING_DIRECTION, strict=True):
        assert direction == (0.0 if name.endswith("_0") else 1.0)


def test_reorder_by_name_round_trip() -> None:
    alphabetical = tuple(f"{f}_{i}" for f in ALPHABETICAL for i in range(3))
    values = np.random.default_rng(0).uniform(size=(4, 15))
    theirs = reorder_joints(values, JOINT_NAMES_15, alphabetical)
    assert theirs[0, alphabetical.index("Thumb_1")] == values[0, JOINT_NAMES_15.index("Thumb_1")]
    np.testing.assert_array_equal(reorder_joints(theirs, alphabetical, JOINT_NAMES_15), values)


def test_reorder_subset_and_errors() -> None:
    picked = reorder_joints(np.arange(15.0), JOINT_NAMES_15, ["Index_2", "Thumb_0"])
    np.testing.assert_array_equal(picked, [5.0, 0.0])
    with pytest.raises(InvalidInput, match="to_names"):
        reorder_joints(np.zeros(15), JOINT_NAMES_15, ["Index_3"])
    with pytest.raises(InvalidInput, match="from_names"):
        reorder_joints(np.zeros(2), ["a", "a"], ["a"])
    with pytest.raises(InvalidInput, match="values"):
        reorder_joints(np.zeros(14), JOINT_NAMES_15, JOINT_NAMES_15)
