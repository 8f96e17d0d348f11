"""Paired comparison of two methods on the same benchmark scenes (``ffhflow eval-sim compare``).

The report gives each method's success rate with its own interval; two models run on the
*same* 640 scenes are compared more sharply trial by trial. Per set this module counts the
discordant trials (one method lifts the object, the other does not) and gives the exact
two-sided McNemar p-value, and it measures how well each method's evaluator ranks the
candidates the simulator labelled.

Ranking quality is the AUROC of ``evaluator_prob`` between lifted and not-lifted candidates
among the **executable** ones (simulated, not flagged by the pipeline's collision check: the
ones a ranking chooses from). When both methods sample the very same candidates (one
generator, two evaluators: ``ffhflow export --generator-from``), the candidates are matched
and every label either run simulated counts for both, so the two AUROCs are on one set of
grasps: a paired comparison of the evaluators alone.

Pure Python + numpy on results files; no simulator.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from service.evaluation.report import Rate, _by, _sets, merge, success_rate
from service.evaluation.stats import auroc, mcnemar_exact
from service.evaluation.variants import DEFAULT

SUCCESS = "success"
NO_VIEW = "no_view"
ALL = "all"
CandidateKey = tuple[str, str, int, float | int, float | None]
"""(set, object, trial, grasp log-likelihood, prior log-likelihood), the two rounded; for a
method without flows (cVAE): (set, object, trial, candidate index, None)."""


@dataclass(frozen=True)
class PairedRates:
    """Trial-by-trial comparison of methods ``a`` and ``b`` on one group of trials."""

    group: str
    a: Rate
    b: Rate
    a_only: int
    """Trials ``a`` lifted and ``b`` did not."""
    b_only: int
    p_value: float
    """Exact two-sided McNemar test on the discordant trials (1.0 when there are none)."""


@dataclass(frozen=True)
class RankingQuality:
    """Evaluator AUROC on executable simulated candidates of one group of trials."""

    group: str
    candidates: tuple[int, int]
    """Executable simulated candidates of ``a`` and of ``b`` (equal when paired)."""
    lifted: tuple[int, int]
    """Of those, lifted in the simulator."""
    auroc: tuple[float, float]
    """``a``'s and ``b``'s evaluator AUROC (NaN without both classes)."""
    paired: bool
    """The candidates are the same for both methods (matched; labels pooled)."""
    simulated_twice: int = 0
    """Paired only: candidates that both methods' runs simulated."""
    relabelled: int = 0
    """Of those, the ones whose two simulations disagree (the AUROCs count ``a``'s label):
    the same grasp in the same scene, simulated on two machines whose floating point
    differs in the last bits, can get another label (about 2 %, docs/evaluation.md)."""


def _groups(records: Sequence[Mapping[str, Any]]) -> list[tuple[str, list[Mapping[str, Any]]]]:
    """Each set, then each manifest split that differs from the sets, then all trials."""
    sets = _sets(records)
    groups = [(name, _by(records, "set", name)) for name in sets]
    for split in dict.fromkeys(r["split"] for r in records):
        members = _by(records, "split", split)
        if split not in sets or len(members) != len(groups[sets.index(split)][1]):
            groups.append((f"{split} (split)", members))
    groups.append((ALL, list(records)))
    return groups


def _both_ran(records: Iterable[Mapping[str, Any]], a: str, b: str) -> list[Mapping[str, Any]]:
    """Trials of both methods; a trial without a view (``status`` ``no_view``, no method
    entries) failed for every method, as the report counts it."""
    return [
        r
        for r in records
        if r.get("status") == NO_VIEW or (a in r.get("methods", {}) and b in r.get("methods", {}))
    ]


def _lifted(entry: Mapping[str, Any] | None, variant: str) -> bool:
    variants = (entry or {}).get("variants")
    return bool(variants and variants[variant]["success"])


def paired_rates(
    records: Sequence[Mapping[str, Any]],
    a: str,
    b: str,
    group: str,
    variants: tuple[str, str] = (DEFAULT, DEFAULT),
) -> PairedRates:
    """McNemar counts of ``a`` against ``b`` over ``records`` (``variants``: which ranking of
    each, e.g. ``eps=0.9``; default the served one)."""
    a_only = b_only = 0
    for record in records:
        lifted_a = _lifted(record["methods"].get(a), variants[0])
        lifted_b = _lifted(record["methods"].get(b), variants[1])
        a_only += lifted_a and not lifted_b
        b_only += lifted_b and not lifted_a
    return PairedRates(
        group=group,
        a=success_rate(records, a, variants[0]),
        b=success_rate(records, b, variants[1]),
        a_only=a_only,
        b_only=b_only,
        p_value=mcnemar_exact(a_only, b_only),
    )


def _candidates(
    record: Mapping[str, Any], method: str
) -> dict[CandidateKey, tuple[float, bool, str | None]]:
    """Key -> (evaluator probability, flagged in collision, sim label or None) of the trial."""
    entry = record["methods"].get(method) or {}
    c = entry.get("candidates")
    if not c:
        return {}
    sim = entry.get("sim", {})
    trial = (record["set"], record["object"], int(record["trial"]))
    out: dict[CandidateKey, tuple[float, bool, str | None]] = {}
    for index, (prob, flagged, grasp_ll, prior_ll) in enumerate(
        zip(
            c["evaluator_prob"],
            c["in_collision"],
            c["grasp_log_likelihood"],
            c["prior_log_likelihood"],
            strict=True,
        )
    ):
        if prob is None:
            continue
        key: CandidateKey = (
            (*trial, index, None)
            if grasp_ll is None or prior_ll is None
            else (*trial, round(grasp_ll, 3), round(prior_ll, 3))
        )
        label = sim.get(str(index), {}).get("label")
        out[key] = (float(prob), bool(flagged), label)
    return out


def _labelled(
    candidates: Mapping[CandidateKey, tuple[float, bool, str | None]],
    labels: Mapping[CandidateKey, str | None],
) -> tuple[list[float], list[float]]:
    """(lifted, not lifted) evaluator probabilities of the executable labelled candidates."""
    lifted: list[float] = []
    dropped: list[float] = []
    for key, (prob, flagged, _) in candidates.items():
        label = labels.get(key)
        if flagged or label is None:
            continue
        (lifted if label == SUCCESS else dropped).append(prob)
    return lifted, dropped


def ranking_quality(
    records: Sequence[Mapping[str, Any]], a: str, b: str, group: str
) -> RankingQuality:
    """AUROC of each method's evaluator on the executable simulated candidates.

    Paired when every trial's candidate keys are the same for both methods (one generator):
    a label simulated in either run then counts for both. Otherwise each method is measured
    on its own labelled candidates."""
    per_trial = [(_candidates(r, a), _candidates(r, b)) for r in records]
    # trials without candidates on both sides (no view) do not decide pairing
    paired = any(ca for ca, _ in per_trial) and all(ca.keys() == cb.keys() for ca, cb in per_trial)
    scores: list[tuple[list[float], list[float]]] = [([], []), ([], [])]
    twice = relabelled = 0
    for ca, cb in per_trial:
        own = [{k: v[2] for k, v in ca.items()}, {k: v[2] for k, v in cb.items()}]
        if paired:
            both = [k for k in own[0] if own[0][k] is not None and own[1][k] is not None]
            twice += len(both)
            relabelled += sum(own[0][k] != own[1][k] for k in both)
            pooled = {k: own[0][k] or own[1][k] for k in own[0]}
            own = [pooled, pooled]
        for side, candidates in enumerate((ca, cb)):
            lifted, dropped = _labelled(candidates, own[side])
            scores[side][0].extend(lifted)
            scores[side][1].extend(dropped)
    return RankingQuality(
        group=group,
        candidates=(len(scores[0][0]) + len(scores[0][1]), len(scores[1][0]) + len(scores[1][1])),
        lifted=(len(scores[0][0]), len(scores[1][0])),
        auroc=(auroc(*scores[0]), auroc(*scores[1])),
        paired=paired,
        simulated_twice=twice,
        relabelled=relabelled,
    )


def compare(
    results: Sequence[Mapping[str, Any]],
    a: str,
    b: str,
    variants: tuple[str, str] = (DEFAULT, DEFAULT),
    *,
    across_physics: bool = False,
) -> tuple[list[PairedRates], list[RankingQuality]]:
    """Both comparisons per group over the trials where both methods ran (results merged as
    the report merges them: same scenes only). ``variants``: as :func:`paired_rates`; the
    AUROCs do not depend on them. ``across_physics``: as :func:`~.report.merge`.

    Raises:
        ValueError: No trial where both methods ran, or a variant neither ran.
        InvalidInput: The runs' lift tests differ and not ``across_physics``.
    """
    records = _both_ran(merge(results, across_physics=across_physics)["records"], a, b)
    if not records:
        raise ValueError(f"no trial in these results ran both {a!r} and {b!r}")
    for method, variant in zip((a, b), variants, strict=True):
        if not any(
            variant in (r["methods"].get(method, {}).get("variants") or {}) for r in records
        ):
            raise ValueError(f"{method!r} has no ranking variant {variant!r} in these results")
    groups = _groups(records)
    return (
        [paired_rates(members, a, b, name, variants) for name, members in groups],
        [ranking_quality(members, a, b, name) for name, members in groups],
    )


def across_runs(
    first: Mapping[str, Any], second: Mapping[str, Any], a: str, b: str
) -> tuple[list[dict[str, Any]], str]:
    """Method ``a`` of the ``first`` run and ``b`` of the ``second`` as two methods of one
    result set, for :func:`compare` (with ``across_physics=True``).

    For one method in two runs of the same scenes (``a == b``: another lift test, another
    patch of the method), ``b`` of the second run is renamed ``"<b> (run 2)"``; only the
    two methods are kept. Returns the two results and the second method's name.

    Raises:
        ValueError: A method the run does not hold.
    """
    for run, name, which in ((first, a, "first"), (second, b, "second")):
        if name not in run.get("methods", {}):
            raise ValueError(f"the {which} results have no method {name!r}")
    label = f"{b} (run 2)" if a == b else b
    return [_only(first, a, a), _only(second, b, label)], label


def _only(results: Mapping[str, Any], method: str, label: str) -> dict[str, Any]:
    """A shallow copy of ``results`` holding only ``method``, renamed ``label``."""
    records = []
    for record in results["records"]:
        entries = record.get("methods", {})
        kept = {label: entries[method]} if method in entries else {}
        records.append({**record, "methods": kept})
    return {
        **results,
        "methods": {label: results["methods"][method]},
        "method_order": [label],
        "records": records,
    }


def _pct(rate: Rate) -> str:
    return f"{100 * rate.successes / rate.trials:.1f} %" if rate.trials else "–"


def _num(value: float) -> str:
    return "–" if not math.isfinite(value) else f"{value:.3f}"


def compare_markdown(
    results: Sequence[Mapping[str, Any]],
    a: str,
    b: str,
    variants: tuple[str, str] = (DEFAULT, DEFAULT),
    *,
    across_physics: bool = False,
) -> str:
    """The two tables of :func:`compare` as Markdown."""
    rates, quality = compare(results, a, b, variants, across_physics=across_physics)
    ranking = ", ".join(
        f"`{m}` {'served' if v == DEFAULT else v}" for m, v in zip((a, b), variants, strict=True)
    )
    lines = [
        f"### `{a}` against `{b}`, trial by trial (ranking: {ranking})",
        "",
        f"| trials | n | `{a}` | `{b}` | only `{a}` lifted | only `{b}` lifted | McNemar p |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rates:
        lines.append(
            f"| {row.group} | {row.a.trials} | {_pct(row.a)} | {_pct(row.b)} | {row.a_only} | "
            f"{row.b_only} | {row.p_value:.3g} |"
        )
    paired = all(q.paired for q in quality)
    lines += [
        "",
        "### Evaluator AUROC on executable simulated candidates"
        + (" (paired: the same candidates)" if paired else " (each method's own candidates)"),
        "",
    ]
    if paired:
        lines += [f"| trials | candidates | lifted | `{a}` | `{b}` |", "|---|---|---|---|---|"]
        lines += [
            f"| {q.group} | {q.candidates[0]} | {q.lifted[0]} | {_num(q.auroc[0])} | "
            f"{_num(q.auroc[1])} |"
            for q in quality
        ]
        overall = quality[-1]  # the last group is all trials
        if overall.simulated_twice:
            share = 100 * overall.relabelled / overall.simulated_twice
            lines += [
                "",
                f"Simulated by both: {overall.simulated_twice} candidates; the two labels differ "
                f"for {overall.relabelled} ({share:.1f} %), counted as `{a}`'s in both AUROCs.",
            ]
    else:
        lines += [
            f"| trials | `{a}` lifted / candidates | `{a}` AUROC | `{b}` lifted / candidates "
            f"| `{b}` AUROC |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {q.group} | {q.lifted[0]} / {q.candidates[0]} | {_num(q.auroc[0])} | "
            f"{q.lifted[1]} / {q.candidates[1]} | {_num(q.auroc[1])} |"
            for q in quality
        ]
    return "\n".join(lines) + "\n"
