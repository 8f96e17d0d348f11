"""Ranking stage: view certainty, the fused score and a stable top-k.

ffhflow-method.md section 8 (P Eq. 5): ``score = epsilon * evaluator + (1 - epsilon) *
norm(log p(g | z))`` with ``norm`` the min-max over the request's samples (section 14, #1).
Ties keep the sampling order (a stable sort), so a seeded request ranks identically every
time.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from service.errors import InvalidInput
from service.typed import Float64Array, IntArray

DEGENERATE_CERTAINTY = 0.5
"""View certainty of every sample when all log-densities are equal (e.g. one sample): the
batch holds no information to order them by, so all get the neutral middle."""


def min_max(values: object, *, name: str = "values") -> Float64Array:
    """Min-max normalise (K,) finite values to [0, 1] (all :data:`DEGENERATE_CERTAINTY` when
    they are all equal).

    Examples:
        >>> min_max([1.0, 3.0, 2.0]).tolist()
        [0.0, 1.0, 0.5]
        >>> min_max([4.0, 4.0]).tolist()
        [0.5, 0.5]

    Raises:
        InvalidInput: Not a finite 1-d array, or empty.
    """
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1 or len(array) == 0 or not np.all(np.isfinite(array)):
        raise InvalidInput(f"{name}: expected a non-empty finite (K,) array", field=name)
    low, high = float(array.min()), float(array.max())
    if not high > low:
        return np.full(len(array), DEGENERATE_CERTAINTY)
    normalised: Float64Array = np.clip((array - low) / (high - low), 0.0, 1.0)
    return normalised


def fused_score(
    evaluator_prob: Float64Array, view_certainty: Float64Array, epsilon: float
) -> Float64Array:
    """``epsilon * evaluator_prob + (1 - epsilon) * view_certainty`` (both (K,) in [0, 1]).

    Examples:
        >>> fused_score(np.array([1.0, 0.0]), np.array([0.0, 1.0]), 0.25).tolist()
        [0.25, 0.75]

    Raises:
        InvalidInput: ``epsilon`` outside [0, 1] or mismatched lengths.
    """
    check_epsilon(epsilon)
    if evaluator_prob.shape != view_certainty.shape:
        raise InvalidInput("evaluator and view scores differ in length", field="scores")
    score: Float64Array = epsilon * evaluator_prob + (1.0 - epsilon) * view_certainty
    return score


def check_epsilon(epsilon: object, *, name: str = "epsilon") -> float:
    """``epsilon`` as a float in [0, 1].

    Raises:
        InvalidInput: Not a finite number in [0, 1].
    """
    if isinstance(epsilon, bool) or not isinstance(epsilon, int | float | np.floating):
        raise InvalidInput(f"{name}: must be a number in [0, 1], got {epsilon!r}", field=name)
    value = float(epsilon)
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise InvalidInput(f"{name}: must lie in [0, 1], got {value}", field=name)
    return value


def top_k(score: Float64Array, k: int) -> IntArray:
    """Indices of the ``k`` best scores, best first; ties keep the lower index first.

    Examples:
        >>> top_k(np.array([0.2, 0.9, 0.9, 0.1]), 3).tolist()
        [1, 2, 0]
    """
    if k < 1:
        raise InvalidInput(f"top_k: must be >= 1, got {k}", field="top_k")
    order: IntArray = np.argsort(-score, kind="stable")[:k]
    return order


@dataclass(frozen=True)
class Ranking:
    """Scores of all K samples and the chosen order.

    Attributes:
        order: (k,) indices into the samples, best first.
        evaluator_prob: (K,) evaluator p(success).
        grasp_log_prob: (K,) log p(g | z).
        view_certainty: (K,) min-max of ``grasp_log_prob``.
        score: (K,) the fused score.
        epsilon: The weight used.
    """

    order: IntArray
    evaluator_prob: Float64Array = field(repr=False)
    grasp_log_prob: Float64Array = field(repr=False)
    view_certainty: Float64Array = field(repr=False)
    score: Float64Array = field(repr=False)
    epsilon: float


def rank(
    evaluator_prob: Float64Array, grasp_log_prob: Float64Array, *, epsilon: float, k: int
) -> Ranking:
    """Fuse evaluator and view certainty and keep the ``k`` best (``k`` clipped to K)."""
    certainty = min_max(grasp_log_prob, name="grasp_log_prob")
    score = fused_score(evaluator_prob, certainty, epsilon)
    return Ranking(
        order=top_k(score, min(k, len(score))),
        evaluator_prob=evaluator_prob,
        grasp_log_prob=grasp_log_prob,
        view_certainty=certainty,
        score=score,
        epsilon=float(epsilon),
    )


def without_likelihood(ranking: Ranking) -> Ranking:
    """``ranking`` of a model with no likelihood (the cVAE): its log-densities and view
    certainties become NaN ("not available") and the order stays the evaluator's."""
    unavailable = np.full(len(ranking.score), np.nan)
    return replace(ranking, grasp_log_prob=unavailable, view_certainty=unavailable)
