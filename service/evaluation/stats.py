"""Small statistics for the benchmark report: Wilson intervals, AUROC, rank correlation.

Pure numpy; no plotting, no simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from service.errors import InvalidInput
from service.typed import Float64Array

Z_95 = 1.959963984540054
"""The two-sided 95 % standard-normal quantile."""


def wilson_interval(successes: int, trials: int, *, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default).

    Better behaved than the normal approximation at small ``trials`` and at rates near 0 or 1
    (it never leaves [0, 1]); (0, 1) when there is no trial.

    Examples:
        >>> [round(v, 4) for v in wilson_interval(8, 10)]
        [0.4902, 0.9433]
        >>> wilson_interval(0, 0)
        (0.0, 1.0)

    Raises:
        InvalidInput: Negative counts or ``successes > trials``.
    """
    if trials < 0 or successes < 0 or successes > trials:
        raise InvalidInput(
            f"successes/trials: need 0 <= successes <= trials, got {successes}/{trials}",
            field="trials",
        )
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denominator = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1.0 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def auroc(
    positive: Sequence[float] | Float64Array, negative: Sequence[float] | Float64Array
) -> float:
    """Area under the ROC curve of telling ``positive`` from ``negative`` scores.

    The probability that a random positive scores higher than a random negative, ties
    counting one half (the Mann-Whitney U statistic over n_pos * n_neg). NaN when either
    group is empty; non-finite scores are dropped.

    Examples:
        >>> auroc([3.0, 4.0], [1.0, 2.0])
        1.0
        >>> auroc([1.0, 3.0], [2.0, 2.0])
        0.5
    """
    pos = np.asarray(positive, dtype=np.float64)
    neg = np.asarray(negative, dtype=np.float64)
    pos, neg = pos[np.isfinite(pos)], neg[np.isfinite(neg)]
    if len(pos) == 0 or len(neg) == 0:
        return math.nan
    values = np.concatenate([pos, neg])
    ranks = _average_ranks(values)
    u = ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2.0
    return float(u / (len(pos) * len(neg)))


def _average_ranks(values: Float64Array) -> Float64Array:
    """1-based ranks with ties given their average rank."""
    order = np.argsort(values, kind="stable")
    ranks = np.zeros(len(values))
    sorted_values = values[order]
    start = 0
    while start < len(values):
        end = start
        while end + 1 < len(values) and sorted_values[end + 1] == sorted_values[start]:
            end += 1
        ranks[order[start : end + 1]] = (start + end) / 2.0 + 1.0
        start = end + 1
    return ranks


def spearman(x: Sequence[float] | Float64Array, y: Sequence[float] | Float64Array) -> float:
    """Spearman rank correlation of paired values (pairs with a non-finite value dropped).

    NaN with fewer than 3 pairs or a constant variable.

    Examples:
        >>> spearman([1.0, 2.0, 3.0, 4.0], [10.0, 20.0, 25.0, 40.0])
        1.0
    """
    a, b = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    if len(a) < 3:
        return math.nan
    ra, rb = _average_ranks(a), _average_ranks(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    denominator = math.sqrt(float(ra @ ra) * float(rb @ rb))
    return float(ra @ rb / denominator) if denominator > 0 else math.nan


def mcnemar_exact(a_only: int, b_only: int) -> float:
    """Exact two-sided McNemar p-value of paired binary outcomes.

    ``a_only``/``b_only``: the discordant pairs (only the first / only the second succeeded).
    Under the null each discordant pair goes either way with probability 1/2, so the p-value
    is twice the binomial tail of the smaller count, capped at 1 (1.0 with no discordant
    pair).

    Examples:
        >>> mcnemar_exact(0, 0)
        1.0
        >>> round(mcnemar_exact(1, 9), 4)
        0.0215

    Raises:
        InvalidInput: A negative count.
    """
    if a_only < 0 or b_only < 0:
        raise InvalidInput(
            f"a_only/b_only: counts must be >= 0, got {a_only}/{b_only}", field="a_only"
        )
    n, k = a_only + b_only, min(a_only, b_only)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)
