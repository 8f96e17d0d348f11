"""Experiment: does sliding each sampled grasp along its approach axis help? (Measured: no.)

Hypothesis (docs/evaluation.md, "Gaps" #2): the flows place the palm 0.5-2.5 cm from the
surface with position errors of the same size, so most samples either start inside the cloud
(83 % of the lvm's samples are flagged by the collision check) or stop short of the object,
and the closing fingers then catch it only at their tips (``lost_contact`` during the lift) or
miss it (``no_contact_after_close``). If the mode of a sample (where, from which side, which
pre-shape) is right and only its depth is wrong, correcting the depth should raise success.

Refinement, per grasp (in the grasps' frame, metres): the palm translates along its approach
direction ``R @ APPROACH_AXIS`` (palm ``-z``, into the surface) by offsets on a grid
``-retreat .. +advance`` of step ``step``; every offset is checked in one batched collision
query against the benchmark's observed scene (the cloud and the table plane). Then

- ``nearest_free``: the free offset with the smallest ``|offset|`` (0 when the sample is
  already free, ties to the retreat);
- ``approach``: from the nearest free offset not in front of the sample (retreating out of a
  collision if needed), advance step by step while the next offset is still free: the hand
  approaches until the next step would touch (it never jumps across a colliding stretch).

A grasp with no free offset keeps its pose and stays flagged. Orientation and joints never
change, nor do the scores and the ranking (the evaluator scored the sampled pose): this tests
the geometry alone. Each method loaded by ``ffhflow eval-sim run`` is wrapped so that its
candidates are refined before the runner shortlists and simulates them; the heuristic is left
alone.

Run (the baseline is the committed run of the same scenes, seed 0)::

    python benchmarks/refine_ablation.py --mode approach --method ffhflow-lvm@4 \
        --objects similar --limit 12 --out /tmp/refine_approach \
        --baseline results/eval_v4_t20.json.gz

Result (2026-12-17, lvm/4, 12 similar objects x 20 trials, the scenes of ``eval_v4``; one
worker per mode, two modes side by side on the 2-core machine, about 7 min each; docs/
evaluation.md "Approach refinement"): baseline 32.1 %; ``approach`` 27.9 % (27 won / 37 lost,
McNemar p = 0.26); ``nearest_free`` 25.4 % (18 / 34, p = 0.037). ``approach`` halves
``no_contact_after_close`` (31 -> 14) but ``lost_contact`` rises (128 -> 158): the depth is not
what fails these grasps.
"""

from __future__ import annotations

import argparse
import dataclasses
import gzip
import json
import os
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from service.errors import InvalidInput
from service.evaluation import runner
from service.evaluation.methods import Candidates, GraspMethod
from service.evaluation.stats import mcnemar_exact
from service.geometry.grasps import GraspBatch
from service.hand.joints import JOINT_NAMES_15
from service.hand.kinematics import APPROACH_AXIS
from service.pipeline.collision import CollisionScene, check_hand_collisions
from service.pipeline.pipeline import collision_scene
from service.typed import BoolArray, Float32Array, Float64Array, IntArray
from service.types import SceneSpec

RefineMode = Literal["nearest_free", "approach"]
REFINE_MODES: tuple[str, ...] = ("nearest_free", "approach")


@dataclass(frozen=True)
class RefineSettings:
    """The offset grid and the rule that picks one offset per grasp.

    Attributes:
        mode: ``"nearest_free"`` or ``"approach"`` (module docstring).
        retreat_m: [m] farthest move back, away from the surface (>= 0).
        advance_m: [m] farthest move forward, into the surface (>= 0).
        step_m: [m] grid step (> 0).
    """

    mode: RefineMode = "approach"
    retreat_m: float = 0.03
    advance_m: float = 0.02
    step_m: float = 0.005

    def __post_init__(self) -> None:
        if self.mode not in REFINE_MODES:
            raise InvalidInput(f"refine: mode must be one of {list(REFINE_MODES)}", field="refine")
        if self.retreat_m < 0 or self.advance_m < 0 or self.step_m <= 0:
            raise InvalidInput(
                "refine: retreat_m and advance_m must be >= 0 and step_m > 0", field="refine"
            )

    def offsets(self) -> Float64Array:
        """(J,) [m] the grid, ascending, containing 0 (negative = retreat)."""
        back = int(np.floor(self.retreat_m / self.step_m + 1e-9))
        ahead = int(np.floor(self.advance_m / self.step_m + 1e-9))
        grid: Float64Array = np.arange(-back, ahead + 1, dtype=np.float64) * self.step_m
        return grid


@dataclass(frozen=True)
class RefinedGrasps:
    """The refined batch and what refinement did to each grasp.

    Attributes:
        grasps: (K) the grasps, each moved along its own approach axis (same frame).
        offset_m: (K,) [m] applied offset along the approach (positive = towards the
            surface); 0 where the grasp stayed.
        in_collision: (K,) True where no offset of the grid was free (the grasp is unchanged).
    """

    grasps: GraspBatch
    offset_m: Float64Array = field(repr=False)
    in_collision: BoolArray = field(repr=False)


def _nearest_free(free: BoolArray, offsets: Float64Array) -> IntArray:
    """(K,) per row the column of the free offset with the smallest |offset|, ties to the
    more negative one; -1 where none is free."""
    # Sort key: |offset| first, then the retreat before the advance of the same size.
    key = np.abs(offsets) * 2.0 + (offsets > 0)
    cost = np.where(free, key[None, :], np.inf)
    best: IntArray = np.argmin(cost, axis=1)
    best[~free.any(axis=1)] = -1
    return best


def _approach(free: BoolArray, offsets: Float64Array) -> IntArray:
    """(K,) per row: start at the nearest free offset at or behind 0, then advance while the
    next column is free; -1 where no offset at or behind 0 is free."""
    zero = int(np.flatnonzero(offsets == 0.0)[0])
    behind = free.copy()
    behind[:, zero + 1 :] = False
    start = _nearest_free(behind, offsets)
    chosen = start.copy()
    for row in np.flatnonzero(start >= 0):
        column = int(start[row])
        while column + 1 < free.shape[1] and free[row, column + 1]:
            column += 1
        chosen[row] = column
    return chosen


def refine_along_approach(
    grasps: GraspBatch, scene: CollisionScene, settings: RefineSettings | None = None
) -> RefinedGrasps:
    """Move each grasp along its approach axis to the offset ``settings.mode`` picks.

    Arguments:
        grasps: (K) grasps in the scene's frame.
        scene: The observed obstacles (cloud, support plane, boxes), same frame.
        settings: Grid and rule; default :class:`RefineSettings`.

    Raises:
        InvalidInput: Bad settings, or grasps the collision check rejects (joint limits).
    """
    settings = settings or RefineSettings()
    offsets = settings.offsets()
    count, steps = len(grasps), len(offsets)
    if count == 0:
        return RefinedGrasps(grasps, np.zeros(0), np.zeros(0, dtype=bool))
    direction = grasps.rotations @ APPROACH_AXIS  # (K, 3) into the surface
    shifted = grasps.translations[:, None, :] + offsets[None, :, None] * direction[:, None, :]
    poses = np.repeat(grasps.as_matrices()[:, None], steps, axis=1)
    poses[:, :, :3, 3] = shifted
    joints = np.repeat(grasps.joints_in_order(JOINT_NAMES_15)[:, None], steps, axis=1)
    result = check_hand_collisions(
        poses.reshape(count * steps, 4, 4),
        joints.reshape(count * steps, 15),
        scene,
        report_links=False,
    )
    free = ~np.asarray(result.in_collision, dtype=bool).reshape(count, steps)
    column = (
        _nearest_free(free, offsets)
        if settings.mode == "nearest_free"
        else _approach(free, offsets)
    )
    stuck = column < 0
    applied = np.where(stuck, 0.0, offsets[np.maximum(column, 0)])
    moved = GraspBatch(
        grasps.rotations,
        grasps.translations + applied[:, None] * direction,
        grasps.joints,
        grasps.frame_id,
        grasps.joint_names,
    )
    return RefinedGrasps(moved, applied, stuck)


# ---------------------------------------------------------------------------- the benchmark

_MODE_VARIABLE = "FFHFLOW_REFINE_MODE"
"""How the mode reaches the runner's worker processes (spawned: they re-import this module)."""


class RefinedMethod:
    """A benchmarked method whose candidates are refined before the runner sees them."""

    def __init__(self, inner: GraspMethod, settings: RefineSettings) -> None:
        self.inner = inner
        self.name = inner.name
        self.kind = inner.kind
        self.settings = settings

    def generate(
        self, points: Float32Array, scene: SceneSpec, *, seed: int, num_samples: int
    ) -> Candidates:
        candidates = self.inner.generate(points, scene, seed=seed, num_samples=num_samples)
        start = time.perf_counter()
        observed = collision_scene(scene, np.asarray(points, dtype=np.float64))
        refined = refine_along_approach(candidates.grasps, observed, self.settings)
        spent_ms = (time.perf_counter() - start) * 1e3
        return dataclasses.replace(
            candidates,
            grasps=refined.grasps,
            in_collision=refined.in_collision,
            collision_ms=candidates.collision_ms + spent_ms,
        )


_load_method = runner.load_method  # type: ignore[attr-defined]


def _load_refined(name: str, model_store: str | Path, **kwargs: Any) -> GraspMethod:
    method = _load_method(name, model_store, **kwargs)
    mode = os.environ.get(_MODE_VARIABLE)
    if mode is None or method.kind == "heuristic":
        return method
    return RefinedMethod(method, RefineSettings(mode=mode))  # type: ignore[arg-type]


# Module level on purpose: the runner's spawned workers import this module as __mp_main__.
runner.load_method = _load_refined  # type: ignore[attr-defined]


def _served(path: Path, method: str) -> dict[tuple[str, int], tuple[bool, str]]:
    """(object, trial) -> (served ranking succeeded, outcome or failure reason)."""
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as stream:
        records = json.load(stream)["records"]
    out = {}
    for record in records:
        entry = record["methods"].get(method)
        if not entry:  # no view: a failure for every method, as the report counts it
            out[(record["object"], record["trial"])] = (False, "no_view")
            continue
        served = entry["variants"]["default"]
        out[(record["object"], record["trial"])] = (
            bool(served["success"]),
            served["reason"] or served["outcome"],
        )
    return out


def compare(refined_path: Path, baseline_path: Path, method: str) -> str:
    """Markdown lines: both success rates on the shared trials, discordant pairs, McNemar p
    and the outcome mix."""
    new, old = _served(refined_path, method), _served(baseline_path, method)
    keys = sorted(set(new) & set(old))
    if not keys:
        return "no shared trials"
    won = sum(new[k][0] and not old[k][0] for k in keys)
    lost = sum(old[k][0] and not new[k][0] for k in keys)
    rate_new = sum(new[k][0] for k in keys) / len(keys)
    rate_old = sum(old[k][0] for k in keys) / len(keys)
    return "\n".join(
        [
            f"{len(keys)} shared trials: refined {100 * rate_new:.1f} %, baseline "
            f"{100 * rate_old:.1f} %; {won} won / {lost} lost, McNemar p = "
            f"{mcnemar_exact(won, lost):.4f}",
            f"- refined outcomes: {Counter(new[k][1] for k in keys).most_common()}",
            f"- baseline outcomes: {Counter(old[k][1] for k in keys).most_common()}",
        ]
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=REFINE_MODES, required=True)
    parser.add_argument("--method", default="ffhflow-lvm@4")
    parser.add_argument("--objects", action="append", default=None)
    parser.add_argument("--objects-root", default="data/objects")
    parser.add_argument("--limit", type=int, default=12)
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--baseline", type=Path, default=Path("results/eval_v4_t20.json.gz"))
    args = parser.parse_args(argv)
    os.environ[_MODE_VARIABLE] = args.mode
    from service.cli import main as ffhflow

    command = ["eval-sim", "run", "--method", args.method, "--objects-root", args.objects_root]
    for objects in args.objects or ["similar"]:
        command += ["--objects", objects]
    command += ["--limit", str(args.limit), "--trials", str(args.trials)]
    command += ["--workers", str(args.workers), "--seed", str(args.seed)]
    command += ["--out", str(args.out), "--quiet"]
    status = ffhflow(command)
    if status == 0 and args.baseline.is_file():
        print(compare(args.out / "results.json", args.baseline, args.method))
    return status


if __name__ == "__main__":
    sys.exit(main())
