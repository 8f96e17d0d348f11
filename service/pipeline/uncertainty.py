"""Object (and view) uncertainty: log-likelihoods placed against the model's calibration.

ffhflow-method.md section 9: the object uncertainty is the Prior Flow's log p(z | x), averaged
over the request's latents (higher = a more familiar shape); it is only comparable within one
model version, so the manifest stores its percentiles over in-distribution validation views,
and a request reports where it falls among them and an OOD flag below a threshold percentile
(our choice, default the 5th). A model with a shape bank (:mod:`service.pipeline.novelty`)
reports its distance too, and the bank sets the OOD flag instead (``ood_source``): in our
models the Prior Flow's likelihood ranks novel shapes as *more* familiar.

Without a calibration (the exporter's placeholder block) no percentile can be given: the
result then carries ``ood_percentile = NaN``, ``out_of_distribution = False`` and
``calibrated = False`` (:class:`ObjectUncertaintyEstimate`, an
:class:`~service.types.ObjectUncertainty`), so nobody mistakes it for a measurement.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from service.errors import GraspServiceError
from service.typed import Float64Array
from service.types import ObjectUncertainty

if TYPE_CHECKING:
    from service.pipeline.novelty import ShapeNovelty

DEFAULT_OOD_THRESHOLD_PERCENTILE = 5.0


@dataclass(frozen=True)
class Calibration:
    """A percentile curve: ``values[i]`` is the ``percentiles[i]``-th percentile.

    Attributes:
        percentiles: Strictly increasing, in [0, 100].
        values: Non-decreasing log-densities, one per percentile.
        ood_threshold_percentile: Below this percentile a cloud is out of distribution.
    """

    percentiles: tuple[float, ...]
    values: tuple[float, ...]
    ood_threshold_percentile: float = DEFAULT_OOD_THRESHOLD_PERCENTILE

    def __post_init__(self) -> None:
        if len(self.percentiles) == 0 or len(self.percentiles) != len(self.values):
            raise ValueError("calibration: one value per percentile, at least one")
        if any(b <= a for a, b in zip(self.percentiles, self.percentiles[1:], strict=False)):
            raise ValueError("calibration: percentiles must increase strictly")
        if any(b < a for a, b in zip(self.values, self.values[1:], strict=False)):
            raise ValueError("calibration: values must not decrease")

    def percentile(self, value: float) -> float:
        """Percentile [0, 100] of ``value``: linear between the stored points, 0 below the
        lowest and 100 above the highest (outside the validation range nothing finer is
        known).

        Examples:
            >>> Calibration((10.0, 50.0, 90.0), (-5.0, 0.0, 5.0)).percentile(2.5)
            70.0
            >>> Calibration((10.0, 50.0, 90.0), (-5.0, 0.0, 5.0)).percentile(-9.0)
            0.0
        """
        if not math.isfinite(value):
            return 0.0 if value < 0 else 100.0 if value > 0 else math.nan
        values, percentiles = np.asarray(self.values), np.asarray(self.percentiles)
        if value < values[0]:
            return 0.0
        if value > values[-1]:
            return 100.0
        # np.interp needs increasing x: a run of equal values keeps its highest percentile.
        last = len(values) - 1 - np.unique(values[::-1], return_index=True)[1]
        return float(np.interp(value, values[last], percentiles[last]))


@dataclass(frozen=True)
class ObjectUncertaintyEstimate(ObjectUncertainty):
    """:class:`~service.types.ObjectUncertainty` plus whether it was calibrated.

    Attributes:
        calibrated: False when the model ships no calibration: ``ood_percentile`` is then NaN
            and ``out_of_distribution`` False (placeholders, not measurements).
    """

    calibrated: bool = True


def object_log_likelihood(log_probs: Float64Array) -> float:
    """Mean of the (K,) log-densities (the finite ones; -inf when none is finite).

    Raises:
        GraspServiceError: Empty input (a pipeline fault).
    """
    array = np.asarray(log_probs, dtype=np.float64).reshape(-1)
    if len(array) == 0:
        raise GraspServiceError("object uncertainty: no log-density to average")
    finite = array[np.isfinite(array)]
    return float(finite.mean()) if len(finite) else -math.inf


def object_uncertainty(
    log_probs: Float64Array, calibration: Calibration | None
) -> ObjectUncertaintyEstimate:
    """Object uncertainty from the latents' log p(z | x) (lvm; the cnf passes its log p(g | x)).

    Arguments:
        log_probs: (K,) log-densities of the request's samples.
        calibration: The model's object curve, or None (placeholder result).
    """
    mean = object_log_likelihood(log_probs)
    if calibration is None:
        return ObjectUncertaintyEstimate(
            prior_log_likelihood=mean,
            ood_percentile=math.nan,
            out_of_distribution=False,
            ood_source="none",
            calibrated=False,
        )
    percentile = calibration.percentile(mean)
    return ObjectUncertaintyEstimate(
        prior_log_likelihood=mean,
        ood_percentile=percentile,
        out_of_distribution=bool(percentile < calibration.ood_threshold_percentile),
        calibrated=True,
    )


def view_percentiles(log_probs: Sequence[float], calibration: Calibration | None) -> Float64Array:
    """Per-grasp percentiles of log p(g | z) against the view curve (NaN without one)."""
    if calibration is None:
        return np.full(len(log_probs), math.nan)
    return np.array([calibration.percentile(float(v)) for v in log_probs])


def unavailable() -> ObjectUncertaintyEstimate:
    """The object uncertainty of a model without a likelihood (the cVAE): all NaN, never
    out of distribution, uncalibrated."""
    return ObjectUncertaintyEstimate(
        prior_log_likelihood=math.nan,
        ood_percentile=math.nan,
        out_of_distribution=False,
        ood_source="none",
        calibrated=False,
    )


def with_shape_novelty(
    estimate: ObjectUncertaintyEstimate, novelty: ShapeNovelty
) -> ObjectUncertaintyEstimate:
    """``estimate`` with the shape bank's distance and percentile, and its OOD flag in place
    of the Prior Flow's: the bank separates novel shapes, the Prior Flow's likelihood does
    not (:mod:`service.pipeline.novelty`)."""
    return replace(
        estimate,
        shape_distance_m=novelty.distance_m,
        shape_percentile=novelty.percentile,
        out_of_distribution=novelty.out_of_distribution,
        ood_source="shape_bank",
    )
