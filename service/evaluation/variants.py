"""The ranking ablation (paper Table 1b): orders of one method's candidates under each strategy.

All variants re-order the same K candidates (no re-sampling); the benchmark then executes the
grasp each variant would pick. Names:

| variant | order |
|---|---|
| ``default`` | the method's own order (the served ranking: ε of the manifest for FFHFlow) |
| ``no_ranking`` | a seeded random permutation: no evaluator, no likelihood |
| ``evaluator`` | the evaluator alone (ε = 1) |
| ``evaluator+prior`` | ε·evaluator + (1 − ε)·minmax(log p(z∣x)), ε of the manifest (lvm only) |
| ``evaluator+grasp`` | ε·evaluator + (1 − ε)·minmax(log p(g∣z)), manifest ε (= ``default``) |
| ``eps=0.0`` … ``eps=1.0`` | the same fusion swept over ε (``eps=0.0``: Grasp Flow alone) |
| ``oracle`` | with ``label_free`` only: a lifting collision-free candidate if any lifts |

``oracle`` is not an order: with every collision-free candidate simulated it is the best any
ranking of these samples could do (:func:`oracle_execution`).

Sorting is stable, so ties keep the method's order. The heuristic has only ``default`` (its
sampling order is already random); the cVAE has no likelihood, so only ``default``
(= ``evaluator``), ``no_ranking`` and ``evaluator``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from service.pipeline.ranking import fused_score, min_max, top_k
from service.typed import BoolArray, Float64Array, IntArray

DEFAULT = "default"
NO_RANKING = "no_ranking"
EVALUATOR = "evaluator"
EVALUATOR_PRIOR = "evaluator+prior"
EVALUATOR_GRASP = "evaluator+grasp"
ORACLE = "oracle"
EPSILON_GRID: tuple[float, ...] = tuple(round(0.1 * i, 1) for i in range(11))
"""ε values of the sweep: 0, 0.1, ..., 1."""


def epsilon_variant(epsilon: float) -> str:
    """The variant name of ε in the sweep, e.g. ``eps=0.3``."""
    return f"eps={epsilon:.1f}"


@dataclass(frozen=True)
class Variant:
    """One ranking strategy's order of the candidates.

    Attributes:
        name: Variant name (table above).
        order: (K,) candidate indices, best first.
    """

    name: str
    order: IntArray = field(repr=False)


def _finite(values: Float64Array) -> bool:
    return len(values) > 0 and bool(np.all(np.isfinite(values)))


def ranking_variants(
    *,
    kind: str,
    evaluator_prob: Float64Array,
    grasp_log_prob: Float64Array,
    prior_log_prob: Float64Array,
    epsilon: float | None,
    seed: int,
    epsilons: Sequence[float] = EPSILON_GRID,
) -> list[Variant]:
    """Every applicable variant for one method's K candidates (already in its own order).

    Arguments:
        kind: ``heuristic``, ``lvm``, ``cnf`` or ``cvae``.
        evaluator_prob: (K,) evaluator p(success) (NaN without an evaluator).
        grasp_log_prob: (K,) Grasp Flow log-density (NaN without one).
        prior_log_prob: (K,) Prior Flow log-density (NaN without one).
        epsilon: The method's ranking weight (None: 0.5 for the fused variants).
        seed: Seed of ``no_ranking``'s permutation.
        epsilons: The sweep.
    """
    count = len(evaluator_prob)
    variants = [Variant(DEFAULT, np.arange(count))]
    if kind == "heuristic":
        return variants
    permutation = np.random.default_rng(seed).permutation(count)
    variants.append(Variant(NO_RANKING, permutation.astype(np.int64)))
    has_evaluator = _finite(evaluator_prob)
    has_grasp = _finite(grasp_log_prob)
    has_prior = _finite(prior_log_prob)
    weight = 0.5 if epsilon is None else float(epsilon)
    if has_evaluator:
        variants.append(Variant(EVALUATOR, top_k(evaluator_prob, count)))
    if has_evaluator and has_prior:
        score = fused_score(evaluator_prob, min_max(prior_log_prob), weight)
        variants.append(Variant(EVALUATOR_PRIOR, top_k(score, count)))
    if has_grasp:
        certainty = min_max(grasp_log_prob)
        if has_evaluator:
            score = fused_score(evaluator_prob, certainty, weight)
            variants.append(Variant(EVALUATOR_GRASP, top_k(score, count)))
        evaluator = evaluator_prob if has_evaluator else np.zeros(count)
        for value in epsilons if has_evaluator else (0.0,):
            score = fused_score(evaluator, certainty, float(value))
            variants.append(Variant(epsilon_variant(float(value)), top_k(score, count)))
    return variants


def shortlist(order: IntArray, in_collision: BoolArray, top: int) -> list[int]:
    """The first ``top`` candidates of ``order`` that the collision check let through."""
    return [int(i) for i in order if not in_collision[i]][:top]


NO_CANDIDATE_REASON = "all candidates in collision (pipeline check)"


def execution_record(
    tried: Sequence[int], executed: int | None, outcome: str, reason: str | None
) -> dict[str, object]:
    """One variant's record in ``results.json``: the candidates tried in order, the one
    executed (None: none was), the outcome and its reason."""
    return {
        "tried": list(tried),
        "executed": executed,
        "outcome": outcome,
        "reason": reason,
        "success": outcome == "success",
    }


def oracle_execution(labels: Mapping[int, str], free: Sequence[int]) -> dict[str, object]:
    """The ``oracle`` variant's record: what a perfect ranking of the candidates would execute.

    Arguments:
        labels: Simulator label (``success`` / ``failure`` / ``collision``) of every
            candidate in ``free`` (and maybe others).
        free: Indices of the candidates the pipeline's check let through, in the method's
            order.

    Returns:
        A record shaped like the other variants' (``tried``, ``executed``, ``outcome``,
        ``reason``, ``success``): the first lifting candidate if any lifts, else the first
        executable one (a failure), else none.

    Raises:
        KeyError: A candidate of ``free`` without a label.
    """
    tried = [int(c) for c in free]
    lifted = [c for c in tried if labels[c] == "success"]
    executable = [c for c in tried if labels[c] != "collision"]
    outcome: str
    executed: int | None
    reason: str | None
    if not tried:
        outcome, executed, reason = "no_candidate", None, NO_CANDIDATE_REASON
    elif lifted:
        outcome, executed, reason = "success", lifted[0], None
    elif executable:
        outcome, executed, reason = "failure", executable[0], "no collision-free candidate lifts"
    else:
        outcome, executed, reason = "no_executable", None, "all collide in the simulator"
    return execution_record(tried, executed, outcome, reason)
