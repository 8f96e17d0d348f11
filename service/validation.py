"""Boundary checks for arrays: shape, dtype, finiteness. Every failure names the argument."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from service.errors import InvalidInput, InvalidPointCloud
from service.typed import Float64Array


def as_finite_array(
    value: object, *, name: str, shape: Sequence[int | None], dtype: type = np.float64
) -> Float64Array:
    """Convert ``value`` to a float array of ``shape`` (``None`` = any size) or raise.

    Arguments:
        value: Array-like input.
        name: Argument name used in the error message.
        shape: Expected shape; ``None`` entries match any length.
        dtype: Target floating dtype.

    Raises:
        InvalidInput: Wrong rank or shape, not numeric, or NaN/inf present.
    """
    try:
        array: Float64Array = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as error:
        raise InvalidInput(f"{name}: not a numeric array ({error})", field=name) from error
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=True)
    ):
        pretty = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise InvalidInput(f"{name}: expected shape {pretty}, got {array.shape}", field=name)
    if not np.all(np.isfinite(array)):
        raise InvalidInput(f"{name}: contains NaN or inf", field=name)
    return array


def as_points(value: object, *, name: str = "points", min_points: int = 1) -> Float64Array:
    """Validate an (N, 3) finite point array with at least ``min_points`` rows.

    Raises:
        InvalidPointCloud: Wrong shape, non-finite values or too few points.
    """
    try:
        points = as_finite_array(value, name=name, shape=(None, 3))
    except InvalidInput as error:
        raise InvalidPointCloud(error.message, field=name) from error
    if len(points) < min_points:
        raise InvalidPointCloud(
            f"{name}: needs at least {min_points} point(s), got {len(points)}", field=name
        )
    return points
