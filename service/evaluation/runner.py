"""``run_benchmark``: trials over objects and methods, in processes, resumable, deterministic.

For every object and trial (:mod:`.scene`), every method produces K candidates
(:mod:`.methods`) for the **same** settled pose and view; every ranking variant
(:mod:`.variants`) walks its order, drops the grasps the pipeline's collision check flags,
keeps the first ``top`` (20) and executes them in the lift test in order until one is not a
placement collision in the simulator; that grasp's outcome is the trial's outcome for the
variant. Outcomes are cached per candidate, so a grasp picked by several variants is
simulated once. ``label_random`` further candidates per trial and method, drawn at random
(in collision or not), are simulated as an unbiased sample for the collision / stability
analysis.

Records depend only on the seed, the settings, the methods (their manifests) and the
object, never on ``workers`` or the order of work: each trial draws its own seeds, builds its
own world, and every onnxruntime session runs with one thread. Each object's records are
written to ``OUT/objects/<set>/<id>.json`` with the run's digest as soon as it finishes; a
re-run skips objects whose file carries the same digest. ``OUT/results.json`` is written at
the end with every record, the settings, the methods and the machine.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import math
import multiprocessing
import os
import platform
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from service.data.datagen import ProgressEvent, ViewSettings
from service.errors import InvalidInput
from service.evaluation.methods import (
    DEFAULT_NUM_SAMPLES,
    HEURISTIC,
    Candidates,
    GraspMethod,
    load_method,
    manifest_digest,
    method_directory,
)
from service.evaluation.objects import EvalObject
from service.evaluation.scene import (
    TrialScene,
    Visibility,
    build_scene,
    grasp_centres,
    mean_pairwise,
    rotation_angles,
    trial_seeds,
)
from service.evaluation.variants import (
    EPSILON_GRID,
    NO_CANDIDATE_REASON,
    ORACLE,
    execution_record,
    oracle_execution,
    ranking_variants,
    shortlist,
)
from service.geometry.grasps import GraspBatch
from service.geometry.render import load_object_mesh
from service.sim.trial import TrialResult, TrialSettings
from service.typed import Float64Array

SCHEMA_VERSION = 1
RESULTS_FILE = "results.json"
OBJECTS_DIR = "objects"
MODE_DISTANCE_M = 0.03
MODE_ANGLE_RAD = 0.6
"""Two successful grasps belong to the same *mode* when their grasp centres are closer than
3 cm and their orientations differ by less than 0.6 rad (the evaluator's hard-negative
offsets, method doc §7: what counts as a different grasp)."""


class EvalSettings(BaseModel):
    """Everything that determines the records (immutable); stored in ``results.json``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    seed: int = Field(default=0, ge=0, lt=2**63)
    """Benchmark seed; each trial derives its own seeds from it, the object id and its index."""
    trials: int = Field(default=20, ge=1, le=1000)
    """Trials T per object (20 in the protocol)."""
    num_samples: int = Field(default=DEFAULT_NUM_SAMPLES, ge=1, le=1000)
    """Grasps K per method and trial (100 in the protocol)."""
    top: int = Field(default=20, ge=1)
    """Collision-free candidates tried in rank order until one is executable (20)."""
    label_random: int = Field(default=4, ge=0)
    """Random candidates per trial and method simulated for the collision / stability
    analysis (0 turns it off)."""
    label_free: bool = False
    """Simulate every candidate the pipeline's check lets through (about 3x the simulation of
    a default run for lvm/7), which adds the ``oracle`` variant: the best any ranking of
    the method's samples could do. Every other variant's outcome is unchanged."""
    epsilons: tuple[float, ...] = EPSILON_GRID
    """The ε sweep of the ablation."""
    trial: TrialSettings = Field(default_factory=TrialSettings)
    """The lift test."""
    views: ViewSettings = Field(default_factory=lambda: ViewSettings(count=1))
    """Camera, noise and point budget of the view (``count`` is ignored: one view)."""


def run_digest(settings: EvalSettings, methods: Mapping[str, Mapping[str, Any]]) -> str:
    """sha256 over the schema version, the settings and the methods' descriptions."""
    payload = {
        "schema_version": SCHEMA_VERSION,
        "settings": settings.model_dump(mode="json"),
        "methods": methods,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def describe_methods(names: Sequence[str], model_store: str | Path) -> dict[str, dict[str, Any]]:
    """Each method's description (kind, version, manifest digest, ε), without loading it.

    Raises:
        InvalidInput: A duplicate or unknown method, or an unreadable manifest.
    """
    from service.runtime.manifest import load_manifest

    if not names:
        raise InvalidInput("method: give at least one --method", field="method")
    if len(set(names)) != len(names):
        raise InvalidInput(f"method: listed twice in {list(names)}", field="method")
    described: dict[str, dict[str, Any]] = {}
    for name in names:
        if name == HEURISTIC:
            described[name] = {"kind": HEURISTIC}
            continue
        directory = method_directory(name, model_store)
        manifest = load_manifest(directory)
        described[name] = {
            "kind": manifest.kind,
            "version": directory.name,
            "manifest_sha256": manifest_digest(directory),
            "epsilon": float(manifest.ranking.epsilon) if manifest.has_evaluator else None,
            "epsilon_placeholder": bool(manifest.ranking.placeholder),
            "has_evaluator": manifest.has_evaluator,
            "size": manifest.model.size,
            "training_placeholder": bool((manifest.training or {}).get("placeholder", False)),
        }
        if not manifest.sampling.is_default:  # absent at 1.0, so older runs keep their digest
            described[name]["sampling"] = {
                "prior_temperature": manifest.sampling.prior_temperature,
                "grasp_temperature": manifest.sampling.grasp_temperature,
            }
    return described


# ----------------------------------------------------------------------------- JSON helpers


def _number(value: float, digits: int = 6) -> float | None:
    """A float for JSON: ``digits`` significant digits; None for NaN / inf."""
    if not math.isfinite(value):
        return None
    return float(f"{value:.{digits}g}")


def _numbers(values: Float64Array, digits: int = 6) -> list[float | None]:
    return [_number(float(v), digits) for v in np.asarray(values, dtype=np.float64)]


def _pose(grasps: GraspBatch, index: int) -> list[float | None]:
    """Grasp centre [m] and quaternion (x, y, z, w) of one grasp, in its frame."""
    centre = grasp_centres(grasps[[index]])[0]
    quaternion = grasps[[index]].quaternions(order="xyzw")[0]
    return _numbers(centre, 5) + _numbers(quaternion, 5)


def _outcome(result: TrialResult) -> dict[str, Any]:
    return {
        "label": result.label,
        "reason": result.failure_reason,
        "lift_m": _number(result.lift_height_m, 4),
    }


# ----------------------------------------------------------------------------- one trial


def _method_record(
    method: GraspMethod,
    index: int,
    candidates: Candidates,
    scene: TrialScene,
    visibility: Visibility,
    settings: EvalSettings,
    method_seed: int,
    successes: list[GraspBatch],
    shortlisted: list[GraspBatch],
) -> dict[str, Any]:
    grasps_object = scene.to_object(candidates.grasps)
    visible, alignment = visibility.of(scene.to_world(candidates.grasps))
    variants = ranking_variants(
        kind=method.kind,
        evaluator_prob=candidates.evaluator_prob,
        grasp_log_prob=candidates.grasp_log_prob,
        prior_log_prob=candidates.prior_log_prob,
        epsilon=candidates.epsilon,
        seed=method_seed + index,
        epsilons=settings.epsilons,
    )
    cache: dict[int, TrialResult] = {}
    sim_s = 0.0

    def simulate(candidate: int) -> TrialResult:
        nonlocal sim_s
        if candidate not in cache:
            start = time.perf_counter()
            cache[candidate] = scene.world.run(grasps_object[[candidate]])[0]
            sim_s += time.perf_counter() - start
        return cache[candidate]

    executions: dict[str, Any] = {}
    for variant in variants:
        listed = shortlist(variant.order, candidates.in_collision, settings.top)
        tried: list[int] = []
        executed: int | None = None
        reason: str | None
        for candidate in listed:
            tried.append(candidate)
            if simulate(candidate).label != "collision":
                executed = candidate
                break
        if not listed:
            outcome, reason = "no_candidate", NO_CANDIDATE_REASON
        elif executed is None:
            outcome, reason = "no_executable", f"top {len(listed)} all collide in the simulator"
        else:
            outcome, reason = cache[executed].label, cache[executed].failure_reason
        executions[variant.name] = execution_record(tried, executed, outcome, reason)
    free = np.flatnonzero(~candidates.in_collision)
    if settings.label_free:
        labels = {int(c): simulate(int(c)).label for c in free}
        executions[ORACLE] = oracle_execution(labels, free.tolist())
    count = len(candidates)
    extra: list[int] = []
    if settings.label_random > 0:
        rng = np.random.default_rng([method_seed, index, 1])
        pick = rng.choice(count, size=min(settings.label_random, count), replace=False)
        extra = sorted(int(i) for i in pick)
        for candidate in extra:
            simulate(candidate)
    for candidate, result in cache.items():
        if result.label == "success":
            successes.append(grasps_object[[candidate]])
    default = shortlist(np.arange(count), candidates.in_collision, settings.top)
    if default:
        shortlisted.append(grasps_object[default])
    spread_all = mean_pairwise(grasps_object)
    spread_free = mean_pairwise(grasps_object[free]) if len(free) else (math.nan, math.nan)
    return {
        "kind": method.kind,
        "epsilon": candidates.epsilon,
        "object_log_likelihood": _number(candidates.object_log_likelihood),
        "shape_distance_m": _number(candidates.shape_distance_m, 7),
        "out_of_distribution": candidates.out_of_distribution,
        "ood_source": candidates.ood_source,
        "candidates": {
            "evaluator_prob": _numbers(candidates.evaluator_prob),
            "grasp_log_likelihood": _numbers(candidates.grasp_log_prob),
            "prior_log_likelihood": _numbers(candidates.prior_log_prob),
            "view_certainty": _numbers(candidates.view_certainty),
            "score": _numbers(candidates.score),
            "in_collision": [bool(v) for v in candidates.in_collision],
            "visible_fraction": _numbers(visible, 4),
            "approach_alignment": _numbers(alignment, 4),
            **(
                {}
                if candidates.backoff_m is None
                else {"backoff_m": _numbers(candidates.backoff_m, 4)}
            ),
        },
        "variants": executions,
        "labelled_random": extra,
        "sim": {
            str(candidate): {**_outcome(result), "pose_object": _pose(grasps_object, candidate)}
            for candidate, result in sorted(cache.items())
        },
        "diversity": {
            "translation_m": _number(spread_all[0], 4),
            "rotation_rad": _number(spread_all[1], 4),
            "collision_free_translation_m": _number(spread_free[0], 4),
            "collision_free_rotation_rad": _number(spread_free[1], 4),
            "collision_free": len(free),
        },
        "timing": {
            "ranked_ms": round(candidates.ranked_ms, 3),
            "collision_ms": round(candidates.collision_ms, 3),
            "closing_ms": round(candidates.closing_ms, 3),
            "sim_s": round(sim_s, 4),
            "simulated": len(cache),
        },
    }


def _trial_record(
    obj: EvalObject,
    trial: int,
    methods: Sequence[GraspMethod],
    settings: EvalSettings,
    mesh: Any,
    successes: dict[str, list[GraspBatch]],
    shortlisted: dict[str, list[GraspBatch]],
) -> dict[str, Any]:
    seeds = trial_seeds(settings.seed, obj.id, trial)
    record: dict[str, Any] = {
        "object": obj.id,
        "set": obj.set,
        "split": obj.split,
        "family": obj.family,
        "trial": trial,
        "seed": settings.seed,
        "sampling_seed": seeds.method,
    }
    start = time.perf_counter()
    try:
        scene = build_scene(
            obj.urdf, seeds, trial_settings=settings.trial, view_settings=settings.views
        )
    except InvalidInput as error:
        if error.field != "views":
            raise
        record.update(status="no_view", error=error.message, methods={})
        return record
    try:
        camera = scene.T_world_camera[:3, 3] - scene.view.T_world_object[:3, 3]
        record.update(
            status="ok",
            yaw=_number(scene.yaw),
            camera_attempts=scene.camera_attempts,
            camera_distance_m=_number(float(np.linalg.norm(camera)), 4),
            camera_elevation_rad=_number(float(math.asin(camera[2] / np.linalg.norm(camera))), 4),
            points=len(scene.points_camera),
        )
        visibility = Visibility(mesh, scene, seed=seeds.noise)
        spec = scene.scene_spec()
        record["methods"] = {}
        for index, method in enumerate(methods):
            candidates = method.generate(
                scene.points_camera, spec, seed=seeds.method, num_samples=settings.num_samples
            )
            record["methods"][method.name] = _method_record(
                method,
                index,
                candidates,
                scene,
                visibility,
                settings,
                seeds.method,
                successes[method.name],
                shortlisted[method.name],
            )
    finally:
        scene.close()
    record["timing"] = {"trial_s": round(time.perf_counter() - start, 3)}
    return record


def _modes(successes: Sequence[GraspBatch]) -> list[GraspBatch]:
    """Leader clustering of successful grasps (object frame) into modes, in given order."""
    leaders: list[GraspBatch] = []
    for grasp in successes:
        if not any(_close(grasp, leader).any() for leader in leaders):
            leaders.append(grasp)
    return leaders


def _close(grasps: GraspBatch, leader: GraspBatch) -> np.ndarray:
    """(K,) True where a grasp of ``grasps`` lies in ``leader``'s mode."""
    distance = np.linalg.norm(grasp_centres(grasps) - grasp_centres(leader)[0], axis=1)
    angle = rotation_angles(grasps.rotations, leader.rotations)[:, 0]
    result: np.ndarray = (distance < MODE_DISTANCE_M) & (angle < MODE_ANGLE_RAD)
    return result


def coverage(
    successes: Mapping[str, Sequence[GraspBatch]], shortlisted: Mapping[str, Sequence[GraspBatch]]
) -> dict[str, Any]:
    """Modes of one object's successful grasps and how many each method's shortlists reach.

    The modes are the successes of **all** methods (every simulated candidate that lifted the
    object, over all trials, in the object frame), clustered by :func:`_modes`; a method
    covers a mode when any of its default shortlists (the collision-free top ``top``) holds a
    grasp in it.
    """
    pooled = [g for name in sorted(successes) for g in successes[name]]
    modes = _modes(pooled)
    covered = {}
    for name, batches in sorted(shortlisted.items()):
        hits = 0
        for leader in modes:
            if any(_close(batch, leader).any() for batch in batches):
                hits += 1
        covered[name] = hits
    return {"modes": len(modes), "covered": covered}


# ----------------------------------------------------------------------------- one object

_METHODS: dict[tuple[tuple[str, ...], str], list[GraspMethod]] = {}


def _methods(names: Sequence[str], model_store: str) -> list[GraspMethod]:
    """The process's loaded methods (loaded once per process)."""
    key = (tuple(names), model_store)
    if key not in _METHODS:
        _METHODS[key] = [load_method(name, model_store) for name in names]
    return _METHODS[key]


@dataclass(frozen=True)
class ObjectJob:
    """One object's work, sent to a worker process."""

    obj: EvalObject
    methods: tuple[str, ...]
    model_store: str
    settings: EvalSettings
    digest: str
    out_file: Path


def evaluate_object(job: ObjectJob) -> dict[str, Any]:
    """Run every trial of one object and write its file; returns the file's content."""
    started = time.perf_counter()
    methods = _methods(job.methods, job.model_store)
    mesh = load_object_mesh(job.obj.urdf)
    successes: dict[str, list[GraspBatch]] = {m.name: [] for m in methods}
    shortlisted: dict[str, list[GraspBatch]] = {m.name: [] for m in methods}
    records = [
        _trial_record(job.obj, trial, methods, job.settings, mesh, successes, shortlisted)
        for trial in range(job.settings.trials)
    ]
    content = {
        "schema_version": SCHEMA_VERSION,
        "digest": job.digest,
        "object": {
            "id": job.obj.id,
            "set": job.obj.set,
            "split": job.obj.split,
            "family": job.obj.family,
            "urdf": str(job.obj.urdf),
        },
        "coverage": coverage(successes, shortlisted),
        "records": records,
        "timing": {"object_s": round(time.perf_counter() - started, 3)},
    }
    _write_json(job.out_file, content)
    return content


def _safely(job: ObjectJob) -> tuple[str, dict[str, Any] | None, str | None]:
    try:
        return job.obj.id, evaluate_object(job), None
    except Exception as error:  # one bad object must not stop the run
        return job.obj.id, None, f"{type(error).__name__}: {error}"


def _write_json(path: Path, content: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps(content, indent=1, sort_keys=True, allow_nan=False) + "\n")
    os.replace(temporary, path)


def _read_done(path: Path, digest: str) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        content: dict[str, Any] = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return content if content.get("digest") == digest else None


def _run_jobs(
    jobs: Sequence[ObjectJob], workers: int
) -> Iterator[tuple[str, dict[str, Any] | None, str | None]]:
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            yield _safely(job)
        return
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context) as pool:
        futures = {pool.submit(_safely, job): job for job in jobs}
        try:
            for future in as_completed(futures):
                try:
                    yield future.result()
                except BrokenProcessPool as error:
                    yield futures[future].obj.id, None, f"BrokenProcessPool: {error}"
        finally:
            for future in futures:
                future.cancel()


# ----------------------------------------------------------------------------- the run


@dataclass(frozen=True)
class RunReport:
    """What :func:`run_benchmark` did.

    Attributes:
        results: The content of ``results.json``.
        evaluated: Objects run now; ``skipped``: already done; ``failed``: id -> error.
        seconds: Wall time [s].
    """

    results: dict[str, Any]
    evaluated: tuple[str, ...]
    skipped: tuple[str, ...]
    failed: Mapping[str, str]
    seconds: float


def object_file(out_dir: Path, obj: EvalObject) -> Path:
    """``OUT/objects/<set>/<id>.json``."""
    return out_dir / OBJECTS_DIR / obj.set / f"{obj.id}.json"


def cpu_model() -> str | None:
    """The CPU's model name (Linux ``/proc/cpuinfo``; None elsewhere). Recorded because
    simulated labels can differ between CPUs (about 2 %, docs/evaluation.md)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        return None
    return None


def machine() -> dict[str, Any]:
    """The machine the timings were taken on."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "load_average": [round(v, 2) for v in os.getloadavg()]
        if hasattr(os, "getloadavg")
        else None,
    }


def run_benchmark(
    objects: Sequence[EvalObject],
    methods: Sequence[str],
    *,
    model_store: str | Path,
    out_dir: str | Path,
    settings: EvalSettings,
    workers: int = 1,
    progress: Callable[[ProgressEvent], None] | None = None,
) -> RunReport:
    """Benchmark ``methods`` on ``objects``; writes ``OUT/objects/...`` and ``OUT/results.json``.

    Raises:
        InvalidInput: Bad methods, objects listed twice, or a bad ``workers``.
    """
    started = time.perf_counter()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InvalidInput(f"workers: must be a positive integer, got {workers!r}", field="workers")
    keys = [(o.set, o.id) for o in objects]
    if len(set(keys)) != len(keys):
        raise InvalidInput("objects: an object is listed twice", field="objects")
    described = describe_methods(methods, model_store)
    digest = run_digest(settings, described)
    out = Path(out_dir)
    jobs = [
        ObjectJob(o, tuple(methods), str(model_store), settings, digest, object_file(out, o))
        for o in objects
    ]
    done: dict[tuple[str, str], dict[str, Any]] = {}
    for job in jobs:
        content = _read_done(job.out_file, digest)
        if content is not None:
            done[(job.obj.set, job.obj.id)] = content
    skipped = tuple(key[1] for key in done)
    todo = [job for job in jobs if (job.obj.set, job.obj.id) not in done]
    evaluated: list[str] = []
    failed: dict[str, str] = {}
    trials = 0
    by_id = {job.obj.id: job for job in todo}
    for object_id, content, error in _run_jobs(todo, workers):
        if content is not None:
            job = by_id[object_id]
            done[(job.obj.set, job.obj.id)] = content
            evaluated.append(object_id)
            trials += len(content["records"])
        else:
            failed[object_id] = error or "unknown error"
        if progress is not None:
            progress(
                ProgressEvent(
                    done=len(evaluated) + len(failed),
                    total=len(todo),
                    skipped=len(skipped),
                    failed=len(failed),
                    trials=trials,
                    elapsed_s=time.perf_counter() - started,
                    object_id=object_id,
                )
            )
    ordered = [done[key] for key in keys if key in done]
    results = {
        "schema_version": SCHEMA_VERSION,
        "digest": digest,
        "settings": settings.model_dump(mode="json"),
        "methods": described,
        "method_order": list(methods),
        "machine": machine(),
        "workers": workers,
        "objects": [
            {**content["object"], "coverage": content["coverage"], "timing": content["timing"]}
            for content in ordered
        ],
        "failed": failed,
        "records": [record for content in ordered for record in content["records"]],
        "wall_s": round(time.perf_counter() - started, 2),
    }
    _write_json(out / RESULTS_FILE, results)
    return RunReport(
        results=results,
        evaluated=tuple(evaluated),
        skipped=skipped,
        failed=failed,
        seconds=time.perf_counter() - started,
    )


def load_results(path: str | Path) -> dict[str, Any]:
    """Read a ``results.json`` (or the ``results.json`` in a folder); a ``.gz`` file is read
    through gzip (the committed results are compressed).

    Raises:
        InvalidInput: Missing, unreadable or of another schema version.
    """
    file = Path(path)
    if file.is_dir():
        file = file / RESULTS_FILE
    if not file.is_file():
        raise InvalidInput(f"results: no {RESULTS_FILE} at {path}", field="results")
    try:
        raw = gzip.decompress(file.read_bytes()) if file.suffix == ".gz" else file.read_bytes()
        content: dict[str, Any] = json.loads(raw)
    except (OSError, json.JSONDecodeError) as error:
        raise InvalidInput(f"results: {file} unreadable ({error})", field="results") from error
    if content.get("schema_version") != SCHEMA_VERSION:
        raise InvalidInput(
            f"results: {file} has schema_version {content.get('schema_version')!r}, this code "
            f"reads {SCHEMA_VERSION}",
            field="results",
        )
    return content
