"""Robust labels: re-execute each successful grasp of a dataset under small perturbations.

Why (docs/evaluation.md, "Gaps" #1): a success in our simulator holds only within millimetres
(46 successful heuristic grasps moved by 5 mm still lift 57 % of the time, by 1 cm 39 %), so a
generator that learns every success alike learns many knife-edge grasps it cannot reproduce
precisely. The robust fraction of a success -- how many of its perturbed copies still lift
-- tells the centre of a success region from its edge; training can keep only the robust
ones (``ffhflow train ... --min-robustness R``).

Per object of a generated dataset (``ffhflow datagen``), every success of its ``grasps.npz``
is executed ``checks`` more times, each copy moved by exactly ``shift_m`` in a random
direction (object frame) *and* turned by exactly ``angle_rad`` about a random axis through its
grasp point (:data:`service.data.heuristic.GRASP_OFFSET_M` in the palm plane, where a power
grasp holds the object), in the same trial world as the data generation (the dataset's trial
settings, the same spawn pose). The result goes beside ``grasps.npz`` as ``robustness.npz``:

- ``grasp_index`` (P,) int64: the rows of ``grasps.npz`` that are successes;
- ``lifted`` (P, checks) bool: which perturbed copies lifted;
- ``settings_digest`` (): the digest of the :class:`RobustnessSettings` and the dataset's
  ``config_digest`` it was computed for.

Seeded per object (the settings' seed and the object id), so a rerun reproduces every file;
an object whose file has the current digest is skipped (resumable, like ``datagen``). The
dataset itself is untouched: its digest and every model trained on it stay valid.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import time
import zlib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial.transform import Rotation

from service.data.datagen import (
    LABELS,
    load_dataset,
    load_object_grasps,
    load_objects,
    object_folder,
    plan_tasks,
    requested_pose,
    write_npz,
)
from service.data.heuristic import GRASP_OFFSET_M
from service.errors import InvalidInput
from service.geometry.grasps import GraspBatch
from service.typed import BoolArray, Float64Array, IntArray

ROBUSTNESS_FILE = "robustness.npz"


class RobustnessSettings(BaseModel):
    """How each success is perturbed (module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    checks: int = Field(default=4, ge=1, le=64)
    """Perturbed copies per success."""
    shift_m: float = Field(default=0.005, ge=0.0, le=0.05)
    """[m] exact translation of each copy, random direction."""
    angle_rad: float = Field(default=0.05, ge=0.0, le=0.5)
    """[rad] exact rotation of each copy about its grasp point, random axis."""
    seed: int = Field(default=0, ge=0)

    def digest(self, dataset_config_digest: str) -> str:
        """sha256 of these settings and the dataset configuration they apply to."""
        payload = {"settings": self.model_dump(mode="json"), "dataset": dataset_config_digest}
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _unit_vectors(rng: np.random.Generator, count: int) -> Float64Array:
    vectors: Float64Array = rng.normal(size=(count, 3))
    unit: Float64Array = vectors / np.linalg.norm(vectors, axis=1, keepdims=True)
    return unit


def shifted(grasps: GraspBatch, distance_m: float, rng: np.random.Generator) -> GraspBatch:
    """Each grasp translated by exactly ``distance_m`` [m] in its own random direction."""
    offsets = _unit_vectors(rng, len(grasps)) * distance_m
    return GraspBatch(
        grasps.rotations,
        grasps.translations + offsets,
        grasps.joints,
        grasps.frame_id,
        grasps.joint_names,
    )


def rotated(grasps: GraspBatch, angle_rad: float, rng: np.random.Generator) -> GraspBatch:
    """Each grasp turned by exactly ``angle_rad`` about its own random axis through its grasp
    point (palm frame ``(GRASP_OFFSET_M, 0)``, which stays where it was)."""
    turn = Rotation.from_rotvec(_unit_vectors(rng, len(grasps)) * angle_rad).as_matrix()
    pivot_palm = np.array([GRASP_OFFSET_M[0], GRASP_OFFSET_M[1], 0.0])
    pivot = grasps.translations + grasps.rotations @ pivot_palm
    rotations = turn @ grasps.rotations
    return GraspBatch(
        rotations,
        pivot - rotations @ pivot_palm,
        grasps.joints,
        grasps.frame_id,
        grasps.joint_names,
    )


def perturbed_copies(
    grasps: GraspBatch, settings: RobustnessSettings, rng: np.random.Generator
) -> GraspBatch:
    """(P * checks) copies, grasp-major: rows ``i * checks .. (i + 1) * checks - 1`` are
    grasp ``i``'s, each turned then shifted (module docstring)."""
    repeated = grasps[np.repeat(np.arange(len(grasps)), settings.checks)]
    return shifted(rotated(repeated, settings.angle_rad, rng), settings.shift_m, rng)


def object_rng(settings: RobustnessSettings, object_id: str) -> np.random.Generator:
    """The object's own stream: independent of the order objects are processed in."""
    return np.random.default_rng([settings.seed, zlib.crc32(object_id.encode())])


@dataclass(frozen=True)
class ObjectRobustness:
    """One object's result (``robustness.npz``).

    Attributes:
        object_id: The object.
        grasp_index: (P,) rows of ``grasps.npz`` that are successes.
        lifted: (P, checks) bool, which perturbed copies lifted.
        settings_digest: :meth:`RobustnessSettings.digest` of the run.
        seconds: Wall time of this object (0 when read from disk).
    """

    object_id: str
    grasp_index: IntArray
    lifted: BoolArray
    settings_digest: str
    seconds: float = 0.0

    @property
    def fraction(self) -> Float64Array:
        """(P,) share of each success's copies that lifted."""
        share: Float64Array = self.lifted.mean(axis=1)
        return share


def read_robustness(root: str | os.PathLike[str], object_id: str) -> ObjectRobustness | None:
    """The object's ``robustness.npz``, or None when it has none."""
    path = object_folder(root, object_id) / ROBUSTNESS_FILE
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as data:
        return ObjectRobustness(
            object_id=object_id,
            grasp_index=data["grasp_index"].astype(np.int64),
            lifted=data["lifted"].astype(bool),
            settings_digest=str(data["settings_digest"]),
        )


@dataclass(frozen=True)
class _Job:
    dataset_root: Path
    urdf: Path
    object_id: str
    settings: RobustnessSettings
    digest: str
    trial: dict[str, object]


def _measure(job: _Job) -> ObjectRobustness:
    """Simulate one object's perturbed successes and write its ``robustness.npz``."""
    from service.sim.trial import TrialSettings, TrialWorld

    start = time.perf_counter()
    stored = load_object_grasps(job.dataset_root, job.object_id)
    index = np.flatnonzero(np.asarray(stored.label) == LABELS.index("success")).astype(np.int64)
    checks = job.settings.checks
    lifted = np.zeros((len(index), checks), dtype=bool)
    if len(index):
        copies = perturbed_copies(
            stored.grasps[index], job.settings, object_rng(job.settings, job.object_id)
        )
        with TrialWorld(  # labels for training: throughput over isolation (isolate_grasps)
            job.urdf, TrialSettings(**job.trial), object_pose=requested_pose(), isolate_grasps=False
        ) as world:
            results = world.run(copies)
        lifted = np.array([r.label == "success" for r in results]).reshape(len(index), checks)
    write_npz(
        object_folder(job.dataset_root, job.object_id) / ROBUSTNESS_FILE,
        {"grasp_index": index, "lifted": lifted, "settings_digest": np.array(job.digest)},
    )
    return ObjectRobustness(
        job.object_id, index, lifted, job.digest, seconds=time.perf_counter() - start
    )


def _jobs(
    dataset_root: Path,
    objects_root: Path,
    settings: RobustnessSettings,
    splits: Sequence[str],
    limit: int | None,
) -> tuple[list[_Job], list[ObjectRobustness]]:
    """The objects still to do, and those already done with the current digest."""
    info = load_dataset(dataset_root)
    manifest, ref = load_objects(objects_root)
    if ref.digest != info.manifest.digest:
        raise InvalidInput(
            f"objects: {objects_root} is not the object set {dataset_root} was made from",
            field="objects",
        )
    digest = settings.digest(info.config_digest)
    trial = info.settings.trial.model_dump(mode="json")
    complete = {obj.id for obj in info.objects}
    # datagen's selection (each split's first ``limit`` objects), its complete objects only
    tasks = plan_tasks(objects_root, dataset_root, manifest, splits, limit)
    todo, done = [], []
    for task in tasks:
        object_id = task.spec.id
        if object_id not in complete:
            continue
        found = read_robustness(dataset_root, object_id)
        if found is not None and found.settings_digest == digest:
            done.append(found)
            continue
        todo.append(_Job(dataset_root, task.urdf, object_id, settings, digest, trial))
    return todo, done


def _run(jobs: Sequence[_Job], workers: int) -> Iterator[ObjectRobustness]:
    if workers <= 1:
        yield from map(_measure, jobs)
        return
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = [pool.submit(_measure, job) for job in jobs]
        for future in as_completed(futures):
            yield future.result()


@dataclass(frozen=True)
class RobustnessSummary:
    """Counts over the selected objects.

    Attributes:
        objects: Objects with a result.
        successes: Successes re-executed.
        robust_share: {threshold: share of successes whose robust fraction >= threshold}.
        computed: Objects computed in this run (the rest were already done).
        seconds: Wall time of this run.
    """

    objects: int
    successes: int
    robust_share: dict[float, float]
    computed: int
    seconds: float


def summarize(
    results: Sequence[ObjectRobustness], computed: int, seconds: float
) -> RobustnessSummary:
    fractions = np.concatenate([r.fraction for r in results]) if results else np.zeros(0)
    share = {
        threshold: float(np.mean(fractions >= threshold)) if len(fractions) else 0.0
        for threshold in (0.25, 0.5, 0.75, 1.0)
    }
    return RobustnessSummary(len(results), len(fractions), share, computed, seconds)


def run_robustness(
    dataset_root: str | os.PathLike[str],
    objects_root: str | os.PathLike[str],
    settings: RobustnessSettings,
    *,
    splits: Sequence[str] = ("train",),
    limit: int | None = None,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> RobustnessSummary:
    """Compute (or reuse) ``robustness.npz`` for the complete objects among each split's first
    ``limit`` (``ffhflow datagen``'s selection).

    Raises:
        InvalidInput: No dataset, another object set, or bad settings.
    """
    start = time.perf_counter()
    dataset_root, objects_root = Path(dataset_root), Path(objects_root)
    todo, done = _jobs(dataset_root, objects_root, settings, splits, limit)
    results = list(done)
    for count, result in enumerate(_run(todo, workers), start=1):
        results.append(result)
        if progress is not None:
            progress(count, len(todo))
    return summarize(results, len(todo), time.perf_counter() - start)


def robust_positive_rows(
    root: str | os.PathLike[str], object_id: str, min_fraction: float
) -> IntArray:
    """Rows of the object's ``grasps.npz`` that are successes with a robust fraction of at
    least ``min_fraction``.

    Raises:
        InvalidInput: The object has no ``robustness.npz`` (run ``ffhflow robustness``).
    """
    found = read_robustness(root, object_id)
    if found is None:
        raise InvalidInput(
            f"min_robustness: object {object_id!r} has no {ROBUSTNESS_FILE} in {root} "
            "(run `ffhflow robustness` on the dataset first)",
            field="min_robustness",
        )
    rows: IntArray = found.grasp_index[found.fraction >= min_fraction]
    return rows


__all__ = [
    "ROBUSTNESS_FILE",
    "ObjectRobustness",
    "RobustnessSettings",
    "RobustnessSummary",
    "perturbed_copies",
    "read_robustness",
    "robust_positive_rows",
    "rotated",
    "run_robustness",
    "shifted",
]
