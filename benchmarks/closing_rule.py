"""Which closing check? Every rule of a grid scored offline on a ``--label-free`` run.

A run made with ``ffhflow eval-sim run ... --label-free`` has every collision-free candidate
simulated. This script rebuilds each of its scenes (same seeds, so the same cloud), draws the
method's candidates again through the served pipeline (deterministic for a seed), matches
them to the run's candidates (by their two log-likelihoods, as ``eval-sim compare`` does),
and runs :func:`service.pipeline.closing.check_closing` on the collision-free ones. Each rule
of the grid (fewest touching fingers × reach margin) then orders the candidates as the
pipeline would (those that pass first, the method's order within each group) and the
protocol's outcome is read off the run's labels: the first executable of the top 20.

Run (2026-12-18, ``docs/evaluation.md`` "The closing check"): the rule is chosen on fresh
scenes of *train* objects, then read on the benchmark's sets:

    ffhflow eval-sim run --method ffhflow-lvm@7 --objects train --limit 50 --trials 5 \\
        --label-free --out data/eval_train_lf                      # 11 min 40 s
    python -m benchmarks.closing_rule data/eval_train_lf/results.json \\
        results/eval_v7_oracle_t20.json.gz --method ffhflow-lvm@7   # about 3 min

It also prints, per set, how often a candidate lifts by the number of fingers that touch, and
how often each finger touches.
``--save FILE`` also writes every trial's labels, evaluator probabilities, touching-finger
counts, which fingers touch and the reach, for further analyses (``closing_ranker.py``).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.ranking_headroom import executed_success, print_rates
from service.evaluation.methods import load_method
from service.evaluation.objects import EvalObject, resolve_objects
from service.evaluation.report import _sets
from service.evaluation.runner import EvalSettings, load_results
from service.evaluation.scene import build_scene, trial_seeds
from service.geometry.grasps import GraspBatch
from service.hand import FINGERS
from service.pipeline.closing import ClosingRule, check_closing
from service.pipeline.collision import CollisionScene
from service.pipeline.pipeline import collision_scene

MIN_FINGERS = (3, 4, 5)
REACH_MARGINS_M: tuple[float | None, ...] = (None, 0.0, 0.005, 0.01, 0.02)


def _key(grasp_ll: float, prior_ll: float) -> tuple[float, float]:
    return round(float(grasp_ll), 3), round(float(prior_ll), 3)


Extra = Callable[[GraspBatch, CollisionScene], Mapping[str, Sequence[Any]]]
"""More per-candidate features of a trial's collision-free candidates (in the order given)."""


def _match(candidates: Any, stored: Mapping[str, Any]) -> list[Any]:
    """Each regenerated candidate's position in the run's list, or None. By the two
    log-likelihoods; for a method without them (the cVAE: null) by position, the regenerated
    order being the run's (deterministic for a seed), checked on the evaluator's probability."""
    stored_ll = [math.nan if g is None else g for g in stored["grasp_log_likelihood"]]
    if not np.all(np.isnan(np.asarray(stored_ll, dtype=float))):
        index = {
            _key(g, p): i
            for i, (g, p) in enumerate(
                zip(stored["grasp_log_likelihood"], stored["prior_log_likelihood"], strict=True)
            )
        }
        return [
            index.get(_key(g, p))
            for g, p in zip(candidates.grasp_log_prob, candidates.prior_log_prob, strict=True)
        ]
    probability = stored["evaluator_prob"]
    return [
        i if i < len(probability) and abs(float(q) - float(probability[i])) < 1e-4 else None
        for i, q in enumerate(candidates.evaluator_prob)
    ]


def trial_checks(
    obj: EvalObject,
    records: Sequence[Mapping[str, Any]],
    method: str,
    settings: EvalSettings,
    extra: Extra | None = None,
    model_store: Path = Path("model_store"),
) -> list[dict[str, Any]]:
    """Per trial of one object: the run's labels, in the method's order, of the collision-free
    candidates the regenerated ones matched, with their closing check (no rule applied),
    ``extra``'s features under their own names and, for a model that backs off, each one's
    back-off (``backoff_m``)."""
    generator = load_method(method, model_store)
    out = []
    for record in records:
        entry = record["methods"][method]
        stored = entry["candidates"]
        seeds = trial_seeds(settings.seed, obj.id, int(record["trial"]))
        scene = build_scene(
            obj.urdf, seeds, trial_settings=settings.trial, view_settings=settings.views
        )
        try:
            spec = scene.scene_spec()
            candidates = generator.generate(
                scene.points_camera, spec, seed=seeds.method, num_samples=settings.num_samples
            )
            collision = collision_scene(spec, scene.points_camera.astype(np.float64))
        finally:
            scene.close()
        matched = _match(candidates, stored)
        pairs = [
            (i, j)
            for i, j in enumerate(matched)
            if j is not None and not stored["in_collision"][j] and str(j) in entry["sim"]
        ]
        usable = np.array([i for i, _ in pairs], dtype=int)
        rank = [j for _, j in pairs]  # each candidate's position in the run's (method) order
        grasps = candidates.grasps[usable]
        check = check_closing(
            grasps.as_matrices(),
            grasps.joints,
            np.zeros(len(usable), dtype=bool),
            collision,
            ClosingRule(0, reach_margin_m=None),
        )
        order = np.argsort(rank, kind="stable")  # the method's own order
        more = {} if extra is None else extra(grasps, collision)
        if candidates.backoff_m is not None:
            more = {**more, "backoff_m": candidates.backoff_m[usable].tolist()}
        out.append(
            {
                **{name: [values[i] for i in order] for name, values in more.items()},
                "set": record["set"],
                "labels": [entry["sim"][str(rank[i])]["label"] for i in order],
                "fingers": check.touching.sum(axis=1)[order].tolist(),
                "above_top_m": check.above_top_m[order].tolist(),
                "touching": check.touching[order].tolist(),
                "evaluator": candidates.evaluator_prob[usable][order].tolist(),
                "grasp_ll": candidates.grasp_log_prob[usable][order].tolist(),
                "unmatched": sum(j is None for j in matched),
            }
        )
    return out


def _object_job(
    job: tuple[EvalObject, list[Mapping[str, Any]], str, EvalSettings, Extra | None, Path],
) -> Any:
    return trial_checks(*job)


def _object(recorded: Mapping[str, Any], objects_root: Path) -> EvalObject:
    """The run's object; found again by set and id when the run's path is gone (a run made
    in another checkout)."""
    urdf = Path(recorded["urdf"])
    if not urdf.is_file():
        found = resolve_objects(recorded["set"], objects_root=objects_root)
        urdf = next(o.urdf for o in found if o.id == recorded["id"])
    return EvalObject(
        id=recorded["id"],
        set=recorded["set"],
        split=recorded["split"],
        family=recorded["family"],
        urdf=urdf,
    )


def collect(
    results: Path,
    method: str,
    workers: int,
    objects_root: Path,
    extra: Extra | None = None,
    model_store: Path = Path("model_store"),
) -> tuple[list[dict[str, Any]], list[str]]:
    """Every ``ok`` trial of the run, checked, and the run's sets in report order
    (``extra``: a module-level function, it goes to the worker processes)."""
    run = load_results(results)
    fields = EvalSettings.model_fields
    settings = EvalSettings(**{k: v for k, v in run["settings"].items() if k in fields})
    by_object: dict[str, list[Mapping[str, Any]]] = {}
    for record in run["records"]:
        if record.get("status") == "ok" and method in record.get("methods", {}):
            by_object.setdefault(record["object"], []).append(record)
    objects = [_object(o, objects_root) for o in run["objects"]]
    jobs = [
        (o, by_object[o.id], method, settings, extra, model_store)
        for o in objects
        if o.id in by_object
    ]
    with Pool(workers) as pool:
        trials = [t for chunk in pool.imap(_object_job, jobs) for t in chunk]
    # a trial without a view counts as a failure, as in the report
    missing = [r["set"] for r in run["records"] if r.get("status") != "ok"]
    trials += [{"set": s, "labels": [], "fingers": [], "above_top_m": []} for s in missing]
    return trials, _sets(run["records"])


def collect_runs(
    results: Sequence[Path],
    method: str,
    workers: int,
    objects_root: Path,
    extra: Extra | None = None,
    model_store: Path = Path("model_store"),
) -> tuple[dict[str, list[dict[str, Any]]], list[str]]:
    """:func:`collect` over several runs: every trial by set, and the sets in report order."""
    by_set: dict[str, list[dict[str, Any]]] = {}
    sets: list[str] = []
    for path in results:
        trials, run_sets = collect(path, method, workers, objects_root, extra, model_store)
        for trial in trials:
            by_set.setdefault(trial["set"], []).append(trial)
        sets += [s for s in run_sets if s not in sets]
    return by_set, sets


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of a script that reads label-free runs: the runs, the method, the
    workers and the objects' folder."""
    parser.add_argument("results", type=Path, nargs="*", help="label-free runs of --method")
    parser.add_argument("--method", default="ffhflow-lvm@7")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--objects-root", type=Path, default=Path("data/objects"))
    parser.add_argument(
        "--model-store", type=Path, default=Path("model_store"), help="where --method is"
    )


def passes(trial: Mapping[str, Any], rule: ClosingRule) -> np.ndarray:
    """(F,) bool: the trial's candidates that pass ``rule`` (the reach test skipped where the
    height is unknown, as in :func:`service.pipeline.closing.check_closing`)."""
    return rule.passes(trial["fingers"], trial["above_top_m"])


def served(trials: Sequence[Mapping[str, Any]], score: Any, top: int = 20) -> float:
    """Success [%] when each trial's candidates are ordered by ``score(trial)``, highest
    first, ties in the method's order (a trial without a candidate is a failure)."""
    wins = 0
    for trial in trials:
        if trial["labels"]:
            order = np.argsort(-np.asarray(score(trial), dtype=float), kind="stable")
            wins += executed_success(trial["labels"], order.tolist(), top)
    return 100.0 * wins / len(trials) if trials else math.nan


def served_rate(trials: Sequence[Mapping[str, Any]], rule: ClosingRule | None, top: int) -> float:
    """Success [%] when ``rule``'s passing candidates go first (None: the method's order)."""
    if rule is None:
        return served(trials, lambda t: np.zeros(len(t["labels"])), top)
    return served(trials, lambda t: passes(t, rule), top)


def by_fingers(trials: Sequence[Mapping[str, Any]]) -> str:
    """How often the labelled collision-free candidates lift, by how many fingers touch."""
    counts = np.zeros((6, 2), dtype=int)  # fingers -> (candidates, lifted)
    for trial in trials:
        for fingers, label in zip(trial["fingers"], trial["labels"], strict=True):
            counts[fingers] += (1, label == "success")
    return ", ".join(
        f"{f}: {100 * lifted / n:.1f} % of {n}" for f, (n, lifted) in enumerate(counts) if n
    )


def touch_rates(trials: Sequence[Mapping[str, Any]]) -> str:
    """How often each finger's sweep touches the cloud, over the labelled candidates."""
    touching = [row for trial in trials for row in trial.get("touching", [])]
    if not touching:
        return "no candidates"
    rates = np.mean(np.asarray(touching, dtype=float), axis=0)
    return ", ".join(f"{name} {100 * r:.0f} %" for name, r in zip(FINGERS, rates, strict=True))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(parser)
    parser.add_argument("--top", type=int, default=20)
    parser.add_argument(
        "--save", type=Path, default=None, help="also write every trial's check here (JSON)"
    )
    args = parser.parse_args(argv)
    by_set, sets = collect_runs(
        args.results, args.method, args.workers, args.objects_root, model_store=args.model_store
    )
    if args.save is not None:
        args.save.write_text(json.dumps({"sets": sets, "trials": by_set}))
    unmatched = sum(t.get("unmatched", 0) for ts in by_set.values() for t in ts)
    rules: list[tuple[str, ClosingRule | None]] = [("none (the method's order)", None)]
    for fingers, margin in itertools.product(MIN_FINGERS, REACH_MARGINS_M):
        reach = "no reach test" if margin is None else f"reach margin {margin * 100:g} cm"
        rules.append((f"≥ {fingers} fingers, {reach}", ClosingRule(fingers, margin)))
    print(f"`{args.method}`; {unmatched} regenerated candidates matched none of the run's\n")
    for s in sets:
        print(f"{s}: candidates lifting, by touching fingers: {by_fingers(by_set[s])}")
        print(f"{s}: each finger touches in: {touch_rates(by_set[s])}")
    print()
    rows = [
        (name, lambda trials, rule=rule: served_rate(trials, rule, args.top))
        for name, rule in rules
    ]
    print_rates("closing rule", rows, sets, by_set)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
