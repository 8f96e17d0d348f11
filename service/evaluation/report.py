"""Tables and figures from benchmark results (``results.json``): ``ffhflow eval-sim report``.

Everything here is recomputed from the records, so a report can merge several runs (e.g. a
``similar`` and a ``novel`` run) and be regenerated without simulating. ``docs/evaluation.md``
explains each number. Figures need matplotlib (the ``dev`` extra); without it the Markdown
is still written and the figures are listed as skipped.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from service.errors import InvalidInput
from service.evaluation.stats import auroc, spearman, wilson_interval
from service.evaluation.variants import (
    DEFAULT,
    EVALUATOR,
    EVALUATOR_GRASP,
    EVALUATOR_PRIOR,
    NO_RANKING,
    ORACLE,
    epsilon_variant,
)

REPORT_FILE = "report.md"
THRESHOLD_PERCENTILES = tuple(range(0, 100, 10))
VISIBILITY_BINS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0001)
SIMILAR, NOVEL = "similar", "novel"


@dataclass(frozen=True)
class Rate:
    """Successes out of trials, with the Wilson 95 % interval."""

    successes: int
    trials: int

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else math.nan

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.trials)

    def cell(self) -> str:
        """``85.0 % [62.1, 94.8] (17/20)``; ``–`` without trials."""
        if not self.trials:
            return "–"
        low, high = self.interval
        return (
            f"{100 * self.rate:.1f} % [{100 * low:.1f}, {100 * high:.1f}] "
            f"({self.successes}/{self.trials})"
        )


SCENE_KEYS = ("seed", "yaw", "sampling_seed", "points", "camera_distance_m", "camera_elevation_rad")
"""What identifies a trial's scene: equal in two runs = the very same placement and view."""


def _same_scene(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    return all(a.get(key) == b.get(key) for key in SCENE_KEYS)


def merge(results: Sequence[Mapping[str, Any]], *, across_physics: bool = False) -> dict[str, Any]:
    """One result set from several ``results.json``.

    A trial (set, object, trial number) that several files hold is kept once, from the
    first file that has it; when a later file ran *other methods on the same scene* (equal
    :data:`SCENE_KEYS`: same seeds, placement and view, as runs with equal settings give),
    those methods join the trial, so a new model run alone compares with an earlier run's
    methods on identical scenes. Methods of a differing scene are dropped with it.

    Runs whose lift test differs (``settings.trial``: friction, lift time, solver, ...) are
    refused unless ``across_physics``: their success rates are not one table's. Only
    ``eval-sim compare --across-runs`` passes it, to compare one method across physics.

    Raises:
        InvalidInput: The runs' ``settings.trial`` differ (and not ``across_physics``).
    """
    if not across_physics:
        _check_same_physics(results)
    records: list[dict[str, Any]] = []
    seen: dict[tuple[str, str, int], dict[str, Any]] = {}
    methods: dict[str, Any] = {}
    order: list[str] = []
    objects: list[dict[str, Any]] = []
    machines, settings = [], []
    for result in results:
        for name in result.get("method_order", list(result["methods"])):
            if name not in order:
                order.append(name)
        for name, described in result["methods"].items():
            methods.setdefault(name, described)
        new_objects = set()
        for record in result["records"]:
            key = (record["set"], record["object"], int(record["trial"]))
            if key in seen:
                first = seen[key]
                if _same_scene(first, record):
                    for name, entry in record.get("methods", {}).items():
                        first["methods"].setdefault(name, entry)
                continue
            kept = {**record, "methods": dict(record.get("methods", {}))}  # inputs untouched
            seen[key] = kept
            new_objects.add((record["set"], record["object"]))
            records.append(kept)
        objects += [o for o in result["objects"] if (o["set"], o["id"]) in new_objects]
        machines.append(result.get("machine", {}))
        settings.append(result.get("settings", {}))
    return {
        "methods": methods,
        "method_order": order,
        "records": records,
        "objects": objects,
        "machines": machines,
        "settings": settings,
    }


def physics_differences(results: Sequence[Mapping[str, Any]]) -> list[str]:
    """Names of the ``settings.trial`` fields that differ between the runs (sorted)."""
    trials = [dict(r.get("settings", {}).get("trial") or {}) for r in results]
    keys = sorted({key for trial in trials for key in trial})
    return [key for key in keys if len({repr(t.get(key)) for t in trials}) > 1]


def _check_same_physics(results: Sequence[Mapping[str, Any]]) -> None:
    differing = physics_differences(results)
    if differing:
        raise InvalidInput(
            f"results: the runs simulated different lift tests (settings.trial differs in "
            f"{', '.join(differing)}); report them separately, or compare one method across "
            "them with `ffhflow eval-sim compare A B --method M --across-runs`",
            field="results",
        )


def _trials(records: Iterable[Mapping[str, Any]], method: str) -> Iterable[Mapping[str, Any]]:
    """The method's per-trial entries (trials without a view count as failures: None)."""
    for record in records:
        yield record.get("methods", {}).get(method, {})


def success_rate(records: Iterable[Mapping[str, Any]], method: str, variant: str = DEFAULT) -> Rate:
    """Successes of ``method`` under ``variant`` over the records (no-view trials fail)."""
    successes = trials = 0
    for entry in _trials(records, method):
        variants = entry.get("variants") if entry else None
        if variants is not None and variant not in variants:
            continue  # the variant does not apply to this method
        trials += 1
        if variants is not None and variants[variant]["success"]:
            successes += 1
    return Rate(successes, trials)


def _variants_of(records: Sequence[Mapping[str, Any]], method: str) -> list[str]:
    names: list[str] = []
    for entry in _trials(records, method):
        for name in (entry or {}).get("variants", {}):
            if name not in names:
                names.append(name)
    return names


def _sets(records: Sequence[Mapping[str, Any]]) -> list[str]:
    names: list[str] = []
    for record in records:
        if record["set"] not in names:
            names.append(record["set"])
    return names


def _by(records: Sequence[Mapping[str, Any]], key: str, value: str) -> list[Mapping[str, Any]]:
    return [r for r in records if r[key] == value]


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _fmt(value: float, digits: int = 1) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


# ----------------------------------------------------------------------------- sections


def success_tables(data: Mapping[str, Any]) -> str:
    """Success per method and set, and per object."""
    records, methods = data["records"], data["method_order"]
    sets = _sets(records)
    rows = []
    for method in methods:
        row = [f"`{method}`"] + [success_rate(_by(records, "set", s), method).cell() for s in sets]
        rows.append(row + [success_rate(records, method).cell()])
    text = ["### Success rate per set (served ranking)", ""]
    text.append(_table(["method", *sets, "all"], rows))
    splits = [s for s in (SIMILAR, NOVEL) if any(r["split"] == s for r in records)]
    if splits and splits != sets:
        rows = [
            [f"`{m}`"] + [success_rate(_by(records, "split", s), m).cell() for s in splits]
            for m in methods
        ]
        text += ["", "By split (manifest `split`; YCB objects of the novel split count as novel):"]
        text += ["", _table(["method", *splits], rows)]
    text += ["", "### Success rate per object", ""]
    rows = []
    keys = []
    for record in records:
        key = (record["set"], record["object"])
        if key not in keys:
            keys.append(key)
    for set_name, object_id in keys:
        subset = [r for r in records if r["set"] == set_name and r["object"] == object_id]
        rows.append([f"{object_id}", set_name] + [success_rate(subset, m).cell() for m in methods])
    text.append(_table(["object", "set", *methods], rows))
    return "\n".join(text)


def timing_table(data: Mapping[str, Any]) -> str:
    """Median ms to produce the K ranked grasps, the collision check and the sim per trial."""
    rows = []
    for method in data["method_order"]:
        ranked, collision, sim, simulated = [], [], [], []
        for entry in _trials(data["records"], method):
            timing = (entry or {}).get("timing")
            if timing:
                ranked.append(timing["ranked_ms"])
                collision.append(timing["collision_ms"])
                sim.append(timing["sim_s"])
                simulated.append(timing["simulated"])
        if not ranked:
            rows.append([f"`{method}`", "–", "–", "–", "–", "–", "0"])
            continue
        rows.append(
            [
                f"`{method}`",
                _fmt(float(np.median(ranked))),
                _fmt(float(np.percentile(ranked, 90))),
                _fmt(float(np.median(collision))),
                _fmt(float(np.mean(sim)), 2),
                _fmt(float(np.mean(simulated)), 1),
                str(len(ranked)),
            ]
        )
    header = [
        "method",
        "median ms / 100 ranked grasps",
        "p90 ms",
        "median collision-check ms",
        "mean sim s / trial",
        "mean grasps simulated / trial",
        "trials",
    ]
    machines = data.get("machines") or [{}]
    machine = machines[0]
    note = (
        f"Machine: {machine.get('cpu_model') or machine.get('processor', '?')}, "
        f"{machine.get('cpu_count', '?')} CPUs, "
        f"load average at the end {machine.get('load_average')}; one onnxruntime thread per "
        "worker process."
    )
    return "\n".join(["### Run time", "", _table(header, rows), "", note])


ABLATION_ROWS = (
    (NO_RANKING, "no ranking (random order)"),
    (epsilon_variant(0.0), "Grasp Flow only (ε = 0)"),
    (EVALUATOR, "evaluator only (ε = 1)"),
    (EVALUATOR_PRIOR, "evaluator + Prior Flow"),
    (EVALUATOR_GRASP, "evaluator + Grasp Flow"),
    (DEFAULT, "served ranking (manifest ε)"),
    (ORACLE, "oracle: any collision-free sample lifts (`--label-free`)"),
)


def ablation_tables(data: Mapping[str, Any]) -> str:
    """Table 1b per model method and set, then the ε sweep."""
    records = data["records"]
    sets = _sets(records)
    text = []
    for method in data["method_order"]:
        variants = _variants_of(records, method)
        if len(variants) <= 1:
            continue
        rows = []
        for name, label in ABLATION_ROWS:
            if name in variants:
                rows.append(
                    [label]
                    + [success_rate(_by(records, "set", s), method, name).cell() for s in sets]
                )
        sweep = [v for v in variants if v.startswith("eps=")]
        for name in sweep:
            rows.append(
                [f"ε = {name[4:]}"]
                + [success_rate(_by(records, "set", s), method, name).cell() for s in sets]
            )
        text += [f"### Ranking ablation: `{method}`", "", _table(["ranking", *sets], rows), ""]
    return "\n".join(text).rstrip()


def _per_trial(
    records: Sequence[Mapping[str, Any]], method: str, field: str
) -> list[tuple[str, float]]:
    """(split, value) of a per-trial value of ``method``."""
    out = []
    for record in records:
        entry = record.get("methods", {}).get(method)
        if entry and entry.get(field) is not None:
            out.append((record["split"], float(entry[field])))
    return out


def _mean_candidate(entry: Mapping[str, Any], field: str) -> float:
    values = [v for v in entry["candidates"][field] if v is not None]
    return float(np.mean(values)) if values else math.nan


def _flag_rate(records: Sequence[Mapping[str, Any]], method: str, split: str) -> float:
    """Share [%] of ``split`` trials whose served OOD flag was set (NaN when none recorded)."""
    flags = [
        bool(r["methods"][method]["out_of_distribution"])
        for r in records
        if r["split"] == split
        and r.get("methods", {}).get(method, {}).get("out_of_distribution") is not None
    ]
    return 100.0 * float(np.mean(flags)) if flags else math.nan


def object_uncertainty(data: Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """AUROC of novel vs similar from the Prior Flow, the shape bank (where the method has
    one) and, for comparison, the evaluator; and how often the served OOD flag was set."""
    records = data["records"]
    rows, series = [], {}
    for method in data["method_order"]:
        is_lvm = data["methods"].get(method, {}).get("kind") == "lvm"
        values = _per_trial(records, method, "object_log_likelihood") if is_lvm else []
        shapes = _per_trial(records, method, "shape_distance_m")
        if not values and not shapes:
            continue
        similar = [v for s, v in values if s == SIMILAR]
        novel = [v for s, v in values if s == NOVEL]
        evaluator = {
            s: [
                _mean_candidate(r["methods"][method], "evaluator_prob")
                for r in records
                if r["split"] == s and r.get("methods", {}).get(method)
            ]
            for s in (SIMILAR, NOVEL)
        }
        # novel is the positive class: lower likelihood / lower evaluator score / a larger
        # shape distance = more novel
        prior_auc = auroc([-v for v in novel], [-v for v in similar]) if values else math.nan
        evaluator_auc = auroc([-v for v in evaluator[NOVEL]], [-v for v in evaluator[SIMILAR]])
        shape_similar = [v for s, v in shapes if s == SIMILAR]
        shape_novel = [v for s, v in shapes if s == NOVEL]
        shape_auc = auroc(shape_novel, shape_similar) if shapes else math.nan
        rows.append(
            [
                f"`{method}`",
                str(len(evaluator[SIMILAR])),
                str(len(evaluator[NOVEL])),
                _fmt(float(np.mean(similar)) if similar else math.nan, 2),
                _fmt(float(np.mean(novel)) if novel else math.nan, 2),
                _fmt(prior_auc, 3),
                _fmt(shape_auc, 3),
                _fmt(evaluator_auc, 3),
                _fmt(_flag_rate(records, method, SIMILAR), 1),
                _fmt(_flag_rate(records, method, NOVEL), 1),
            ]
        )
        series[method] = {"similar": similar, "novel": novel, "auroc": prior_auc}
        if shapes:
            series[method].update(
                shape_similar=shape_similar, shape_novel=shape_novel, shape_auroc=shape_auc
            )
    if not rows:
        return "### Object uncertainty\n\nNo trials with an object uncertainty.", series
    header = [
        "method",
        "similar trials",
        "novel trials",
        "mean log p(z∣x) similar",
        "mean log p(z∣x) novel",
        "AUROC Prior Flow",
        "AUROC shape bank",
        "AUROC evaluator (mean p)",
        "OOD flag similar %",
        "OOD flag novel %",
    ]
    text = "### Object uncertainty (novel vs similar)\n\n" + _table(header, rows)
    return text, series


def _candidates(
    records: Sequence[Mapping[str, Any]], method: str
) -> Iterable[tuple[Mapping[str, Any], Mapping[str, Any]]]:
    for record in records:
        entry = record.get("methods", {}).get(method)
        if entry:
            yield record, entry


def view_uncertainty(data: Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """Grasp Flow log-likelihood against visibility: Spearman and binned means."""
    rows, series = [], {}
    for method in data["method_order"]:
        loglik, visible, aligned = [], [], []
        for _, entry in _candidates(data["records"], method):
            c = entry["candidates"]
            for lp, vf, al in zip(
                c["grasp_log_likelihood"],
                c["visible_fraction"],
                c["approach_alignment"],
                strict=True,
            ):
                if lp is not None:
                    loglik.append(lp)
                    visible.append(math.nan if vf is None else vf)
                    aligned.append(math.nan if al is None else al)
        if not loglik:
            continue
        lp_a, vf_a, al_a = np.array(loglik), np.array(visible), np.array(aligned)
        bins = []
        for low, high in zip(VISIBILITY_BINS[:-1], VISIBILITY_BINS[1:], strict=True):
            inside = (vf_a >= low) & (vf_a < high)
            bins.append(_fmt(float(lp_a[inside].mean()), 1) if inside.any() else "–")
        rows.append(
            [
                f"`{method}`",
                str(len(lp_a)),
                _fmt(spearman(lp_a, vf_a), 3),
                _fmt(spearman(lp_a, al_a), 3),
                *bins,
            ]
        )
        series[method] = {"log_prob": lp_a, "visible": vf_a, "alignment": al_a}
    if not rows:
        return "### View uncertainty\n\nNo method with a Grasp Flow.", series
    labels = [
        f"mean log p(g∣z), visible {a:.1f}–{min(b, 1.0):.1f}"
        for a, b in zip(VISIBILITY_BINS[:-1], VISIBILITY_BINS[1:], strict=True)
    ]
    header = ["method", "grasps", "Spearman vs visible_fraction", "Spearman vs alignment", *labels]
    return "### View uncertainty\n\n" + _table(header, rows), series


SCORES = (
    ("evaluator_prob", "evaluator p"),
    ("prior_log_likelihood", "log p(z∣x)"),
    ("grasp_log_likelihood", "log p(g∣z)"),
)


def threshold_curves(data: Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """Collided / unstable counts among the randomly labelled candidates above a threshold.

    For each score, thresholds at the 0th, 10th, ..., 90th percentile of that score over the
    labelled candidates of the method; above each: how many collided in the simulator
    (placement), how many were executed and not lifted (unstable), and the share flagged by
    the pipeline's collision check among *all* candidates above it.
    """
    text, series = [], {}
    for method in data["method_order"]:
        labelled: dict[str, list[float]] = defaultdict(list)
        labels: list[str] = []
        flagged: dict[str, list[tuple[float, bool]]] = defaultdict(list)
        for _, entry in _candidates(data["records"], method):
            c = entry["candidates"]
            for index in entry.get("labelled_random", []):
                labels.append(entry["sim"][str(index)]["label"])
                for field, _ in SCORES:
                    value = c[field][index]
                    labelled[field].append(math.nan if value is None else value)
            for field, _ in SCORES:
                for value, hit in zip(c[field], c["in_collision"], strict=True):
                    if value is not None:
                        flagged[field].append((value, hit))
        if not labels:
            continue
        label_array = np.array(labels)
        rows = []
        method_series = {}
        for field, name in SCORES:
            scores = np.array(labelled[field])
            if not np.isfinite(scores).any():
                continue
            finite = np.isfinite(scores)
            thresholds = np.percentile(scores[finite], THRESHOLD_PERCENTILES)
            all_values = np.array([v for v, _ in flagged[field]])
            all_hits = np.array([h for _, h in flagged[field]])
            curve = []
            for p, threshold in zip(THRESHOLD_PERCENTILES, thresholds, strict=True):
                above = finite & (scores >= threshold)
                collided = int(np.sum(label_array[above] == "collision"))
                unstable = int(np.sum(label_array[above] == "failure"))
                lifted = int(np.sum(label_array[above] == "success"))
                share = all_hits[all_values >= threshold].mean() if len(all_values) else math.nan
                curve.append((p, float(threshold), int(above.sum()), collided, unstable, lifted))
                rows.append(
                    [
                        name,
                        f"p{p}",
                        _fmt(float(threshold), 3),
                        str(int(above.sum())),
                        str(collided),
                        str(unstable),
                        str(lifted),
                        _fmt(100 * float(share), 1),
                    ]
                )
            method_series[name] = curve
        if not method_series:
            continue
        header = [
            "score",
            "threshold",
            "value",
            "labelled above",
            "collided (sim)",
            "unstable (sim)",
            "lifted",
            "% flagged by pipeline check (all candidates)",
        ]
        text += [f"### Collisions and instability vs threshold: `{method}`", ""]
        text += [_table(header, rows), ""]
        series[method] = method_series
    if not text:
        return "### Collisions and instability vs threshold\n\nNo labelled candidates.", series
    return "\n".join(text).rstrip(), series


def diversity_table(data: Mapping[str, Any]) -> str:
    """Mean pairwise distances per method and coverage of successful modes."""
    rows = []
    for method in data["method_order"]:
        values: dict[str, list[float]] = defaultdict(list)
        for _, entry in _candidates(data["records"], method):
            for key, value in entry["diversity"].items():
                if value is not None:
                    values[key].append(float(value))
        modes = covered = 0
        # modes are the union of one run's successes: a method merged in from another run
        # (:func:`merge`) was not part of them, so it gets no coverage figure
        in_modes = all(method in obj["coverage"]["covered"] for obj in data["objects"])
        for obj in data["objects"]:
            modes += obj["coverage"]["modes"]
            covered += obj["coverage"]["covered"].get(method, 0)
        coverage_cell = (
            f"{covered}/{modes}" + (f" ({100 * covered / modes:.0f} %)" if modes else "")
            if in_modes
            else "– (merged from another run)"
        )
        rows.append(
            [
                f"`{method}`",
                _fmt(100 * float(np.mean(values["translation_m"])), 1)
                if values["translation_m"]
                else "–",
                _fmt(float(np.mean(values["rotation_rad"])), 2) if values["rotation_rad"] else "–",
                _fmt(100 * float(np.mean(values["collision_free_translation_m"])), 1)
                if values["collision_free_translation_m"]
                else "–",
                _fmt(float(np.mean(values["collision_free"])), 1)
                if values["collision_free"]
                else "–",
                coverage_cell,
            ]
        )
    header = [
        "method",
        "mean pairwise distance, all 100 [cm]",
        "mean pairwise angle, all [rad]",
        "mean pairwise distance, collision-free [cm]",
        "collision-free grasps / trial",
        "successful modes covered",
    ]
    return "### Diversity\n\n" + _table(header, rows)


# ----------------------------------------------------------------------------- figures


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def write_figures(
    data: Mapping[str, Any],
    out_dir: Path,
    objects_series: Mapping[str, Any],
    view_series: Mapping[str, Any],
    threshold_series: Mapping[str, Any],
) -> list[str]:
    """The PNGs; returns their file names (empty without matplotlib)."""
    plt = _pyplot()
    if plt is None:
        return []
    files = []
    out_dir.mkdir(parents=True, exist_ok=True)
    for method, series in objects_series.items():
        panels = []
        if series["similar"] or series["novel"]:
            panels.append(
                (
                    series["similar"],
                    series["novel"],
                    1.0,
                    "Prior Flow log p(z∣x) (mean over 100 latents)",
                    series["auroc"],
                )
            )
        if "shape_similar" in series:
            panels.append(
                (
                    series["shape_similar"],
                    series["shape_novel"],
                    1e3,
                    "shape distance to the nearest train view [mm]",
                    series["shape_auroc"],
                )
            )
        if not panels:
            continue  # no similar or novel trial: nothing to tell apart
        figure, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.2), squeeze=False)
        for axis, (similar, novel, scale, label, auc) in zip(axes[0], panels, strict=True):
            similar, novel = [scale * v for v in similar], [scale * v for v in novel]
            values = similar + novel
            bins = np.linspace(min(values), max(values), 25) if values else 10
            axis.hist(similar, bins=bins, alpha=0.6, label="similar")
            axis.hist(novel, bins=bins, alpha=0.6, label="novel")
            axis.set_xlabel(label)
            axis.set_ylabel("trials")
            axis.set_title(f"AUROC {_fmt(auc, 3)}")
            axis.legend()
        figure.suptitle(f"{method}: object uncertainty")
        figure.tight_layout()
        name = f"object_uncertainty_{method}.png"
        figure.savefig(out_dir / name, dpi=120)
        plt.close(figure)
        files.append(name)
    for method, series in view_series.items():
        figure, axis = plt.subplots(figsize=(5, 3.2))
        axis.scatter(series["visible"], series["log_prob"], s=3, alpha=0.3)
        axis.set_xlabel("visible fraction of the approach region")
        axis.set_ylabel("Grasp Flow log p(g∣z)")
        axis.set_title(f"{method}: view uncertainty")
        figure.tight_layout()
        name = f"view_uncertainty_{method}.png"
        figure.savefig(out_dir / name, dpi=120)
        plt.close(figure)
        files.append(name)
    for method, curves in threshold_series.items():
        figure, axes = plt.subplots(1, len(curves), figsize=(4 * len(curves), 3.2), squeeze=False)
        for axis, (score, curve) in zip(axes[0], curves.items(), strict=True):
            percentiles = [c[0] for c in curve]
            axis.plot(percentiles, [c[3] for c in curve], marker="o", label="collided")
            axis.plot(percentiles, [c[4] for c in curve], marker="o", label="unstable")
            axis.set_xlabel(f"threshold percentile of {score}")
            axis.set_ylabel("labelled grasps above")
            axis.legend()
        figure.suptitle(f"{method}: collisions and instability vs threshold")
        figure.tight_layout()
        name = f"thresholds_{method}.png"
        figure.savefig(out_dir / name, dpi=120)
        plt.close(figure)
        files.append(name)
    records = data["records"]
    for method in data["method_order"]:
        sweep = [v for v in _variants_of(records, method) if v.startswith("eps=")]
        if len(sweep) < 2:
            continue
        figure, axis = plt.subplots(figsize=(5, 3.2))
        eps = [float(v[4:]) for v in sweep]
        for set_name in _sets(records):
            rates = [success_rate(_by(records, "set", set_name), method, v).rate for v in sweep]
            axis.plot(eps, [100 * r for r in rates], marker="o", label=set_name)
        axis.set_xlabel("ε (weight of the evaluator)")
        axis.set_ylabel("success %")
        axis.set_title(f"{method}: ε sweep")
        axis.legend()
        figure.tight_layout()
        name = f"epsilon_sweep_{method}.png"
        figure.savefig(out_dir / name, dpi=120)
        plt.close(figure)
        files.append(name)
    return files


def build_report(results: Sequence[Mapping[str, Any]], out_dir: str | Path) -> str:
    """Write ``report.md`` and the PNGs into ``out_dir``; returns the Markdown."""
    out = Path(out_dir)
    data = merge(results)
    objects_text, objects_series = object_uncertainty(data)
    view_text, view_series = view_uncertainty(data)
    threshold_text, threshold_series = threshold_curves(data)
    figures = write_figures(data, out, objects_series, view_series, threshold_series)
    methods = []
    for name in data["method_order"]:
        described = data["methods"].get(name, {})
        flags = []
        if described.get("epsilon_placeholder"):
            flags.append("ε placeholder")
        if described.get("training_placeholder"):
            flags.append("preview / placeholder training")
        detail = ", ".join(
            f"{key} {described[key]}"
            for key in ("kind", "version", "size", "epsilon")
            if described.get(key) is not None
        )
        methods.append(f"- `{name}`: {detail}" + (f" ({'; '.join(flags)})" if flags else ""))
    settings = (data.get("settings") or [{}])[0]
    count = len({(r["set"], r["object"]) for r in data["records"]})
    header = [
        "# Simulation benchmark report",
        "",
        f"{len(data['records'])} trials on {count} objects; "
        f"{settings.get('trials', '?')} trials per object, "
        f"{settings.get('num_samples', '?')} grasps per method, top {settings.get('top', '?')}, "
        f"seed {settings.get('seed', '?')}. Success rates with Wilson 95 % intervals.",
        "",
        "Methods:",
        "",
        *methods,
    ]
    sections = [
        "\n".join(header),
        success_tables(data),
        timing_table(data),
        ablation_tables(data),
        objects_text,
        view_text,
        threshold_text,
        diversity_table(data),
    ]
    if figures:
        sections.append("### Figures\n\n" + "\n".join(f"![{f}]({f})" for f in figures))
    else:
        sections.append("### Figures\n\nSkipped: matplotlib is not installed (the dev extra).")
    text = "\n\n".join(s for s in sections if s) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / REPORT_FILE).write_text(text)
    return text
