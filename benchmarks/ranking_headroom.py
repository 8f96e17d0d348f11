"""How much better could the ranking be? Offline rankings of a ``--label-free`` benchmark run.

A run made with ``ffhflow eval-sim run ... --label-free`` has every collision-free candidate
simulated, so *any* ranking of those candidates can be scored without the simulator: its
outcome is the label of the first executable candidate among its top ``--top`` (the
protocol, ``service/evaluation/variants.py``). Per set this prints

- ``served``: the run's served ranking (as recorded);
- ``random``: the expected success of a uniformly random collision-free candidate that
  executes (the samples' own success rate);
- ``oracle``: a lifting collision-free candidate if any lifts (the ``oracle`` variant);
- ``density``: ranking by a kernel density of the collision-free samples themselves
  (grasp centre [m] and orientation [rad], Gaussian kernel widths ``σ_t``, ``σ_r``): the
  candidate with the most other samples around it, a stand-in for the mode of p(g | x)
  that a sharp p(g | z) per latent does not give;
- ``evaluator × density^α``: the two fused, α, σ_t and σ_r chosen on ``--tune-on`` only
  (default ``similar``), then applied unchanged to the other sets.

Everything the rankings use is available to the server (the samples' poses and evaluator
scores); the labels come from the run. Run (2026-12-17, ``docs/evaluation.md`` "How much
ranking could gain"):

    python benchmarks/ranking_headroom.py results/eval_v7_oracle_t20.json.gz \\
        --method ffhflow-lvm@7
"""

from __future__ import annotations

import argparse
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service.evaluation.report import _sets
from service.evaluation.runner import load_results
from service.evaluation.variants import DEFAULT, ORACLE
from service.typed import Float64Array

SIGMA_T_M = (0.005, 0.01, 0.02, 0.04)
SIGMA_R_RAD = (0.1, 0.2, 0.4, 0.8)
ALPHAS = (0.25, 0.5, 1.0, 2.0, 4.0)

Scorer = Callable[[Float64Array, Float64Array, Float64Array], Float64Array]
"""(centres (F, 3), quaternions (F, 4), evaluator (F,)) of the free candidates -> score (F,)."""


def free_candidates(entry: Mapping[str, Any]) -> tuple[list[int], list[str]]:
    """Indices (method order) and simulator labels of the collision-free candidates.

    Raises:
        ValueError: A collision-free candidate was not simulated (not a ``--label-free`` run).
    """
    flagged = entry["candidates"]["in_collision"]
    free = [i for i, f in enumerate(flagged) if not f]
    missing = [i for i in free if str(i) not in entry["sim"]]
    if missing:
        raise ValueError("not a --label-free run: collision-free candidates were not simulated")
    return free, [entry["sim"][str(i)]["label"] for i in free]


def kernel_density(
    centres: Float64Array, quaternions: Float64Array, sigma_t: float, sigma_r: float
) -> Float64Array:
    """(F,) sum over the free samples of exp(-(d_t²/σ_t² + d_r²/σ_r²) / 2), self included.

    d_t: distance of the grasp centres [m]; d_r: angle between the orientations [rad]
    (2 acos |<q_i, q_j>|, sign-invariant).
    """
    d_t = np.linalg.norm(centres[:, None, :] - centres[None, :, :], axis=-1)
    dots = np.clip(np.abs(quaternions @ quaternions.T), 0.0, 1.0)
    d_r = 2.0 * np.arccos(dots)
    kernel = np.exp(-0.5 * ((d_t / sigma_t) ** 2 + (d_r / sigma_r) ** 2))
    density: Float64Array = kernel.sum(axis=1)
    return density


def executed_success(labels: Sequence[str], order: Sequence[int], top: int) -> bool:
    """The protocol on labelled candidates: the first executable of the top ``top`` lifts."""
    for position in list(order)[:top]:
        if labels[position] != "collision":
            return labels[position] == "success"
    return False


def _trial_inputs(
    entry: Mapping[str, Any],
) -> tuple[list[str], Float64Array, Float64Array, Float64Array]:
    free, labels = free_candidates(entry)
    poses = np.array([entry["sim"][str(i)]["pose_object"] for i in free], dtype=np.float64)
    poses = poses.reshape(len(free), 7)
    evaluator = np.array([entry["candidates"]["evaluator_prob"][i] for i in free], dtype=np.float64)
    return labels, poses[:, :3], poses[:, 3:], evaluator


def rate(entries: Sequence[Mapping[str, Any]], scorer: Scorer, top: int) -> float:
    """Success [%] over the trials of ranking the free candidates by ``scorer`` (stable)."""
    wins = 0
    for entry in entries:
        if not entry:
            continue
        labels, centres, quaternions, evaluator = _trial_inputs(entry)
        if not labels:
            continue
        score = scorer(centres, quaternions, evaluator)
        order = np.argsort(-score, kind="stable")
        wins += executed_success(labels, order.tolist(), top)
    return 100.0 * wins / len(entries) if entries else math.nan


def random_rate(entries: Sequence[Mapping[str, Any]]) -> float:
    """Expected success [%] of a random executable free candidate (0 without one)."""
    total = 0.0
    for entry in entries:
        if not entry:
            continue
        _, labels = free_candidates(entry)
        executable = [label for label in labels if label != "collision"]
        if executable:
            total += sum(label == "success" for label in executable) / len(executable)
    return 100.0 * total / len(entries) if entries else math.nan


def recorded_rate(entries: Sequence[Mapping[str, Any]], variant: str) -> float:
    lifted = sum(bool(e and e["variants"][variant]["success"]) for e in entries)
    return 100.0 * lifted / len(entries)


def fused(sigma_t: float, sigma_r: float, alpha: float) -> Scorer:
    def score(c: Float64Array, q: Float64Array, e: Float64Array) -> Float64Array:
        result: Float64Array = np.log(np.maximum(e, 1e-9)) + alpha * np.log(
            kernel_density(c, q, sigma_t, sigma_r)
        )
        return result

    return score


def density_only(sigma_t: float, sigma_r: float) -> Scorer:
    return lambda c, q, e: kernel_density(c, q, sigma_t, sigma_r)


def print_rates(
    label: str,
    rows: Sequence[tuple[str, Callable[[Sequence[Any]], float]]],
    sets: Sequence[str],
    by_set: Mapping[str, Sequence[Any]],
) -> None:
    """A Markdown table: one row per (name, success [%] of a set's trials), one column a set."""
    print(f"| {label} | " + " | ".join(f"{s} (n {len(by_set[s])})" for s in sets) + " |")
    print("|---|" + "---|" * len(sets))
    for name, measure in rows:
        print(f"| {name} | " + " | ".join(f"{measure(by_set[s]):.1f} %" for s in sets) + " |")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--method", required=True)
    parser.add_argument("--tune-on", default="similar")
    parser.add_argument("--top", type=int, default=20)
    args = parser.parse_args(argv)
    records = load_results(args.results)["records"]
    by_set: dict[str, list[Mapping[str, Any]]] = {}
    for record in records:
        if record.get("status") != "ok" or args.method in record.get("methods", {}):
            # a trial without a view stays in as a failure ({}), as the report counts it
            by_set.setdefault(record["set"], []).append(
                record.get("methods", {}).get(args.method, {})
            )
    sets = [s for s in _sets(records) if s in by_set]
    if args.tune_on not in by_set:
        parser.error(f"--tune-on: no trials of set {args.tune_on!r}")
    tune = by_set[args.tune_on]
    grid = list(itertools.product(SIGMA_T_M, SIGMA_R_RAD))
    best_density = max(grid, key=lambda g: rate(tune, density_only(*g), args.top))
    best_fused = max(
        itertools.product(SIGMA_T_M, SIGMA_R_RAD, ALPHAS),
        key=lambda g: rate(tune, fused(*g), args.top),
    )
    rows: list[tuple[str, Callable[[Sequence[Mapping[str, Any]]], float]]] = [
        ("served", lambda e: recorded_rate(e, DEFAULT)),
        ("random collision-free sample", random_rate),
        ("oracle", lambda e: recorded_rate(e, ORACLE)),
        (
            f"density (σ_t {best_density[0]} m, σ_r {best_density[1]} rad)",
            lambda e: rate(e, density_only(*best_density), args.top),
        ),
        (
            f"evaluator × density^α (σ_t {best_fused[0]} m, σ_r {best_fused[1]} rad, "
            f"α {best_fused[2]})",
            lambda e: rate(e, fused(*best_fused), args.top),
        ),
    ]
    print(f"`{args.method}`, {args.results}; σ and α chosen on {args.tune_on!r} only\n")
    print_rates("ranking", rows, sets, by_set)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
