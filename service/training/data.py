"""Training data: a BPS cache of every view, and the example sets of the generators and the
evaluator.

* :func:`build_bps_cache` encodes every stored view once against the model's basis into a
  float32 ``.npy`` read back as a memory map, keyed by the basis' sha256, the dataset digest
  (sha256 of ``dataset.json``) and the voxel size, so the four models of one dataset share it.
* :class:`GraspDataset` (lvm, cnf, cvae): each view is listed once per positive of its object
  and paired with a random positive of that object (ffhflow-method.md section 5); grasps are
  expressed in the view's centroid frame and encoded with the model's parameterisation.
* :class:`EvaluatorDataset`: per view, the object's positives, as many random executed
  failures and 4/3 as many hard negatives (a random positive moved by exactly +-0.03 m per
  axis and +-0.6 rad per Euler angle), the 30 / 30 / 40 mix of section 7; collisions are
  never used.

Both sets are pure functions of ``(seed, epoch)``: epoch ``e`` is drawn from
``default_rng([seed, e])`` and the examples of training step ``k`` are positions
``[k B, (k + 1) B)`` of the concatenated epochs, so a resumed run sees exactly the batches of
an uninterrupted one without saving any data-loader state.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from service.data.datagen import (
    DATASET_FILE,
    LABELS,
    load_dataset,
    load_object_grasps,
    load_view,
)
from service.errors import InvalidInput
from service.geometry.bps import BpsEncoder
from service.geometry.rotations import matrix_to_euler_sxyz
from service.hand.joints import JOINT_NAMES_15
from service.pipeline.decoding import GraspParameterisation
from service.training import representation as rep
from service.training.config import HardNegativeConfig
from service.typed import Float32Array, Float64Array, IntArray

CACHE_FORMAT = "ffhflow-bps-cache/1"
TRAIN_SPLIT = "train"
VALIDATION_SPLIT = "similar"
SUCCESS = LABELS.index("success")
FAILURE = LABELS.index("failure")

POSITIVE, NEGATIVE, HARD_NEGATIVE = 0, 1, 2
"""Evaluator example groups (:attr:`EvaluatorBatch.group`)."""
NEGATIVES_PER_POSITIVE = 1.0
"""Executed failures per positive: 30 % / 30 % of the mix (section 7)."""
HARD_NEGATIVES_PER_POSITIVE = 4.0 / 3.0
"""Hard negatives per positive: 40 % / 30 % of the mix (section 7)."""

ProgressFn = Callable[[int, int], None]
"""``progress(done, total)`` in views."""


def default_cache_dir() -> Path:
    """``$FFHFLOW_CACHE_DIR``, else ``$XDG_CACHE_HOME/ffhflow/bps`` (``~/.cache/...``)."""
    explicit = os.environ.get("FFHFLOW_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ffhflow" / "bps"


def dataset_digest(root: str | os.PathLike[str]) -> str:
    """sha256 of ``<root>/dataset.json``: it lists every complete object and its settings."""
    return hashlib.sha256((Path(root) / DATASET_FILE).read_bytes()).hexdigest()


def basis_digest(basis: np.ndarray) -> str:
    """sha256 of the basis as the ``(M, 3)`` float32 C-order bytes the model stores."""
    return hashlib.sha256(np.ascontiguousarray(basis, dtype=np.float32).tobytes()).hexdigest()


def cache_key(*, basis_sha256: str, data_sha256: str, voxel_size: float | None) -> str:
    """The cache file stem: one per basis, dataset and voxel size."""
    text = json.dumps([CACHE_FORMAT, basis_sha256, data_sha256, voxel_size])
    return hashlib.sha256(text.encode()).hexdigest()[:24]


# ------------------------------------------------------------------------- BPS cache


@dataclass(frozen=True)
class BpsCache:
    """Every view of a dataset encoded once.

    Attributes:
        features: (V, M) float32 [m] BPS features, a read-only memory map.
        object_ids: (V,) the object of each row.
        splits: (V,) the split of each row's object.
        views: (V,) int, the view index within its object.
        T_centroid_object: (V, 4, 4) float64, object frame -> the view's centroid frame.
        path: The ``.npy`` file.
        key: :func:`cache_key` of the basis, dataset and voxel size.
        built: True when this call encoded the views (False: read from disk).
    """

    features: Float32Array
    object_ids: tuple[str, ...]
    splits: tuple[str, ...]
    views: IntArray
    T_centroid_object: Float64Array
    path: Path
    key: str
    built: bool

    def __len__(self) -> int:
        return len(self.object_ids)


def _encode_object(
    root: Path, object_id: str, views: int, encoder: BpsEncoder
) -> tuple[Float32Array, Float64Array]:
    """(K, M) features and (K, 4, 4) transforms of one object's K views."""
    features = np.zeros((views, encoder.size), dtype=np.float32)
    transforms = np.zeros((views, 4, 4))
    for view in range(views):
        stored = load_view(root, object_id, view)
        features[view] = encoder.encode(stored.points, name=f"{object_id} view {view}")
        transforms[view] = stored.T_centroid_object
    return features, transforms


def build_bps_cache(
    root: str | os.PathLike[str],
    basis: np.ndarray,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    voxel_size: float | None = None,
    workers: int = 1,
    progress: ProgressFn | None = None,
) -> BpsCache:
    """Encode every view of every complete object, or read the cache if it exists.

    The KD-tree queries release the GIL, so ``workers`` threads encode objects in parallel.
    The features are written through a temporary name; the index (``.index.npz``) is written
    last and marks the cache complete.

    Arguments:
        root: The dataset folder (``dataset.json``).
        basis: (M, 3) float32 basis [m]; the features are only valid with this basis.
        cache_dir: Where the cache files live (default :func:`default_cache_dir`).
        voxel_size: [m] optional voxel reduction before encoding (see :class:`BpsEncoder`);
            the served model must use the same.
        workers: Threads encoding objects.
        progress: Called after each object with (views done, views total).

    Raises:
        InvalidInput: No ``dataset.json``, or a view that cannot be encoded.
    """
    root = Path(root)
    info = load_dataset(root)
    directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    encoder = BpsEncoder(np.asarray(basis, dtype=np.float32), voxel_size=voxel_size)
    key = cache_key(
        basis_sha256=basis_digest(encoder.basis),
        data_sha256=dataset_digest(root),
        voxel_size=voxel_size,
    )
    path = directory / f"bps_{key}.npy"
    index_path = directory / f"bps_{key}.index.npz"
    if path.is_file() and index_path.is_file():
        return _open_cache(path, index_path, key, built=False)

    objects = info.objects
    total = sum(obj.views for obj in objects)
    directory.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    features = np.lib.format.open_memmap(
        temporary, mode="w+", dtype=np.float32, shape=(total, encoder.size)
    )
    transforms = np.zeros((total, 4, 4))
    starts = np.cumsum([0] + [obj.views for obj in objects])
    done = 0
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        jobs = [pool.submit(_encode_object, root, obj.id, obj.views, encoder) for obj in objects]
        for start, obj, job in zip(starts, objects, jobs, strict=False):
            block, block_transforms = job.result()
            features[start : start + obj.views] = block
            transforms[start : start + obj.views] = block_transforms
            done += obj.views
            if progress is not None:
                progress(done, total)
    features.flush()
    del features
    os.replace(temporary, path)
    index_temporary = index_path.with_name(f".{index_path.stem}.{os.getpid()}.tmp.npz")
    np.savez(
        index_temporary,
        format=np.array(CACHE_FORMAT),
        object_ids=np.array([obj.id for obj in objects for _ in range(obj.views)]),
        splits=np.array([obj.split for obj in objects for _ in range(obj.views)]),
        views=np.array([v for obj in objects for v in range(obj.views)], dtype=np.int64),
        T_centroid_object=transforms,
        voxel_size=np.array(np.nan if voxel_size is None else voxel_size),
    )
    os.replace(index_temporary, index_path)
    return _open_cache(path, index_path, key, built=True)


def _open_cache(path: Path, index_path: Path, key: str, *, built: bool) -> BpsCache:
    with np.load(index_path, allow_pickle=False) as index:
        if str(index["format"]) != CACHE_FORMAT:
            raise InvalidInput(f"{index_path}: not an {CACHE_FORMAT} index", field="cache_dir")
        object_ids = tuple(str(v) for v in index["object_ids"])
        splits = tuple(str(v) for v in index["splits"])
        views = index["views"].astype(np.int64)
        transforms = index["T_centroid_object"].astype(np.float64)
    features = np.load(path, mmap_mode="r", allow_pickle=False)
    if features.shape[0] != len(object_ids) or features.dtype != np.float32:
        raise InvalidInput(f"{path}: does not match its index", field="cache_dir")
    return BpsCache(features, object_ids, splits, views, transforms, path, key, built)


# ----------------------------------------------------------------------- grasp tables


@dataclass(frozen=True)
class GraspTable:
    """The executed grasps (successes and failures) of some objects, in their object frames.

    Collisions are dropped at load: no model trains on them (sections 5 and 7).

    Attributes:
        T_object_palm: (G, 4, 4) float64 palm poses [m].
        joints: (G, 15) float64 [rad] in ``joint_names`` order.
        success: (G,) bool.
        positives: object id -> row indices of its successes.
        failures: object id -> row indices of its executed failures.
        joint_names: Column order of ``joints``.
    """

    T_object_palm: Float64Array
    joints: Float64Array
    success: np.ndarray
    positives: dict[str, IntArray]
    failures: dict[str, IntArray]
    joint_names: tuple[str, ...]


def check_extra_grasps(root: str | os.PathLike[str], extra: Sequence[Path]) -> None:
    """Refuse extra grasp datasets made from another object set than ``root``'s.

    Grasps are stored in the object frame, so another dataset's grasps of the same object id
    pair with ``root``'s views only when both come from the same ``manifest.json``.

    Raises:
        ValueError: A dataset without ``dataset.json`` or with another object set.
    """
    from service.data.datagen import DATASET_FILE, load_dataset

    expected = load_dataset(root).manifest.digest
    for path in extra:
        if not (Path(path) / DATASET_FILE).is_file():
            raise ValueError(f"--extra-grasps {path}: no dataset.json")
        found = load_dataset(path).manifest.digest
        if found != expected:
            raise ValueError(
                f"--extra-grasps {path}: made from another object set (manifest "
                f"{found[:12]}, {root} has {expected[:12]})"
            )


def _complete_ids(root: Path) -> set[str]:
    from service.data.datagen import load_dataset

    return {obj.id for obj in load_dataset(root).objects}


def load_grasp_table(
    root: str | os.PathLike[str],
    object_ids: Sequence[str],
    *,
    joint_names: Sequence[str] = JOINT_NAMES_15,
    extra: Sequence[Path] = (),
    min_robustness: float | None = None,
) -> GraspTable:
    """Read the ``grasps.npz`` of ``object_ids`` (each once), keeping executed grasps only.

    ``extra``: further datasets of the same object set (:func:`check_extra_grasps`) whose
    executed grasps of these objects are appended to ``root``'s (e.g. on-policy grasps
    sampled by a model, docs/data.md); objects they lack contribute nothing from them.

    ``min_robustness``: keep only ``root``'s successes whose robust fraction (the share of
    their perturbed copies that also lifted, ``ffhflow robustness``) is at least this; the
    others are dropped, not relabelled. ``extra``'s grasps are not filtered.

    Raises:
        InvalidInput: ``min_robustness`` is set and an object has no ``robustness.npz``.
    """
    from service.data.robustness import robust_positive_rows

    poses: list[Float64Array] = []
    joints: list[Float64Array] = []
    success: list[np.ndarray] = []
    positives: dict[str, IntArray] = {}
    failures: dict[str, IntArray] = {}
    extra_ids = [(Path(path), _complete_ids(Path(path))) for path in extra]
    count = 0
    for object_id in dict.fromkeys(object_ids):
        sources = [root, *(path for path, ids in extra_ids if object_id in ids)]
        start = count
        is_success_parts = []
        for index, source in enumerate(sources):
            grasps = load_object_grasps(source, object_id)
            label = np.asarray(grasps.label)
            executed = (label == SUCCESS) | (label == FAILURE)
            if min_robustness is not None and index == 0:  # root's own grasps only
                fragile = label == SUCCESS
                fragile[robust_positive_rows(root, object_id, min_robustness)] = False
                executed &= ~fragile
            keep = np.flatnonzero(executed)
            kept = grasps.grasps[keep]
            poses.append(kept.as_matrices())
            joints.append(kept.joints_in_order(joint_names))
            is_success_parts.append(label[keep] == SUCCESS)
            count += len(keep)
        is_success = np.concatenate(is_success_parts)
        success.append(is_success)
        positives[object_id] = start + np.flatnonzero(is_success)
        failures[object_id] = start + np.flatnonzero(~is_success)
    return GraspTable(
        T_object_palm=np.concatenate(poses) if poses else np.zeros((0, 4, 4)),
        joints=np.concatenate(joints) if joints else np.zeros((0, len(joint_names))),
        success=np.concatenate(success) if success else np.zeros(0, dtype=bool),
        positives=positives,
        failures=failures,
        joint_names=tuple(joint_names),
    )


# ----------------------------------------------------------------------- example sets


@dataclass(frozen=True)
class CentroidGrasps:
    """Grasps of a batch in their views' centroid frames (numpy, float64)."""

    rotations: Float64Array
    """(B, 3, 3)."""
    translations: Float64Array
    """(B, 3) [m]."""
    joints: Float64Array
    """(B, 15) [rad]."""


@dataclass(frozen=True)
class EpochIndex:
    """One epoch's examples, shuffled: cache row, grasp-table row, group, hard-negative signs.

    ``signs`` is (N, 6) in {-1, 0, +1}: zero except for hard negatives (Euler, then
    translation); ``group`` is :data:`POSITIVE` for generator examples.
    """

    view_rows: IntArray
    grasp_rows: IntArray
    group: IntArray
    signs: IntArray

    def __len__(self) -> int:
        return len(self.view_rows)

    def take(self, index: IntArray) -> EpochIndex:
        return EpochIndex(
            self.view_rows[index], self.grasp_rows[index], self.group[index], self.signs[index]
        )

    @staticmethod
    def concatenate(parts: Sequence[EpochIndex]) -> EpochIndex:
        return EpochIndex(
            np.concatenate([p.view_rows for p in parts]),
            np.concatenate([p.grasp_rows for p in parts]),
            np.concatenate([p.group for p in parts]),
            np.concatenate([p.signs for p in parts]),
        )


class _ExampleSet:
    """Shared machinery: the split's views, epoch caching, step -> examples."""

    def __init__(self, cache: BpsCache, table: GraspTable, *, split: str, seed: int) -> None:
        self.cache = cache
        self.table = table
        self.split = split
        self.seed = seed
        rows = [i for i, s in enumerate(cache.splits) if s == split]
        self.view_rows = np.asarray(rows, dtype=np.int64)
        self.object_ids = tuple(cache.object_ids[i] for i in rows)
        missing = {o for o in self.object_ids if o not in table.positives}
        if missing:
            raise InvalidInput(
                f"table: no grasps loaded for {len(missing)} objects of split {split!r}, "
                f"e.g. {sorted(missing)[0]!r}",
                field="table",
            )
        self._epochs: dict[int, EpochIndex] = {}
        self._length = len(self.epoch(0))

    def __len__(self) -> int:
        """Examples per epoch."""
        return self._length

    def _draw(self, rng: np.random.Generator) -> EpochIndex:
        raise NotImplementedError

    def epoch(self, epoch: int) -> EpochIndex:
        """The shuffled examples of ``epoch`` (deterministic in ``(seed, epoch)``)."""
        if epoch not in self._epochs:
            if len(self._epochs) >= 2:  # batches span at most a few consecutive epochs
                self._epochs.pop(min(self._epochs))
            rng = np.random.default_rng([self.seed, epoch])
            drawn = self._draw(rng)
            self._epochs[epoch] = drawn.take(rng.permutation(len(drawn)))
        return self._epochs[epoch]

    def positions(self, start: int, count: int) -> EpochIndex:
        """Examples at positions ``[start, start + count)`` of the concatenated epochs."""
        if self._length == 0:
            raise InvalidInput(f"split {self.split!r} has no examples", field="split")
        parts = []
        position, end = start, start + count
        while position < end:
            epoch, offset = divmod(position, self._length)
            size = min(end - position, self._length - offset)
            parts.append(self.epoch(epoch).take(np.arange(offset, offset + size)))
            position += size
        return EpochIndex.concatenate(parts)

    def step_index(self, step: int, batch_size: int) -> EpochIndex:
        """The examples of training step ``step`` (0-based)."""
        return self.positions(step * batch_size, batch_size)

    def fixed_batches(self, batch_size: int, max_examples: int) -> Iterator[EpochIndex]:
        """The first ``min(len, max_examples)`` examples of epoch 0, in batches (validation)."""
        total = min(self._length, max_examples)
        for start in range(0, total, batch_size):
            yield self.positions(start, min(batch_size, total - start))

    def centroid_grasps(self, index: EpochIndex) -> CentroidGrasps:
        """Each example's grasp in its view's centroid frame."""
        poses = np.einsum(
            "bij,bjk->bik",
            self.cache.T_centroid_object[index.view_rows],
            self.table.T_object_palm[index.grasp_rows],
        )
        return CentroidGrasps(
            poses[:, :3, :3], poses[:, :3, 3], self.table.joints[index.grasp_rows]
        )

    def bps(self, index: EpochIndex) -> Tensor:
        """(B, M) float32 features of the examples' views."""
        rows = index.view_rows
        order = np.argsort(rows, kind="stable")  # sorted reads are kinder to the memory map
        features = np.zeros((len(rows), self.cache.features.shape[1]), dtype=np.float32)
        features[order] = self.cache.features[rows[order]]
        return torch.from_numpy(features)


def _f32(array: np.ndarray) -> Tensor:
    return torch.from_numpy(np.ascontiguousarray(array, dtype=np.float32))


@dataclass(frozen=True)
class GeneratorBatch:
    """A generator batch (float32 tensors, centroid frame of each example's view).

    Attributes:
        bps: (B, M) [m].
        rotations: (B, 3, 3).
        translations: (B, 3) [m].
        euler: (B, 3) sxyz angles [rad].
        joints: (B, 15) [rad] in the parameterisation's joint order.
        vector: (B, 22) flow vector (:func:`representation.vector_from_pose`), or None when
            the dataset has no parameterisation (cVAE).
    """

    bps: Tensor
    rotations: Tensor
    translations: Tensor
    euler: Tensor
    joints: Tensor
    vector: Tensor | None

    def __len__(self) -> int:
        return int(self.bps.shape[0])


class GraspDataset(_ExampleSet):
    """Generator examples: each view once per positive of its object, with a random positive.

    Arguments:
        cache: The BPS cache of the dataset.
        table: Grasps of (at least) the split's objects.
        split: ``train`` or ``similar``.
        param: The model's parameterisation (lvm, cnf): batches carry ``vector``; None (cVAE).
        seed: Seeds the pairing and shuffling of each epoch.
    """

    def __init__(
        self,
        cache: BpsCache,
        table: GraspTable,
        *,
        split: str,
        param: GraspParameterisation | None = None,
        seed: int = 0,
    ) -> None:
        self.param = param
        if param is not None and tuple(param.joint_names) != table.joint_names:
            raise InvalidInput(
                "table: joint order differs from the parameterisation's", field="table"
            )
        super().__init__(cache, table, split=split, seed=seed)

    def _draw(self, rng: np.random.Generator) -> EpochIndex:
        counts = np.array([len(self.table.positives[o]) for o in self.object_ids], np.int64)
        views = np.repeat(self.view_rows, counts)
        grasps = np.zeros(len(views), dtype=np.int64)
        start = 0
        for object_id, count in zip(self.object_ids, counts, strict=True):
            pool = self.table.positives[object_id]
            grasps[start : start + count] = pool[rng.integers(0, count, size=count)]
            start += count
        zeros = np.zeros(len(views), dtype=np.int64)
        return EpochIndex(views, grasps, zeros, np.zeros((len(views), 6), dtype=np.int8))

    def batch(self, index: EpochIndex) -> GeneratorBatch:
        """Tensors of the examples ``index``."""
        grasps = self.centroid_grasps(index)
        euler = _f32(matrix_to_euler_sxyz(grasps.rotations))
        translations = _f32(grasps.translations)
        joints = _f32(grasps.joints)
        vector = (
            None
            if self.param is None
            else rep.vector_from_pose(euler, translations, joints, self.param)
        )
        return GeneratorBatch(
            self.bps(index), _f32(grasps.rotations), translations, euler, joints, vector
        )


@dataclass(frozen=True)
class EvaluatorBatch:
    """An evaluator batch (float32 tensors, centroid frame of each example's view).

    Attributes:
        bps: (B, M) [m].
        pose: (B, 12) rotation row-major and translation [m] (the evaluator input).
        joints: (B, 15) [rad] (the original evaluator ignores them; section 14 #6).
        labels: (B,) 1 for positives, 0 for executed failures and hard negatives.
        group: (B,) int64: :data:`POSITIVE`, :data:`NEGATIVE` or :data:`HARD_NEGATIVE`.
    """

    bps: Tensor
    pose: Tensor
    joints: Tensor
    labels: Tensor
    group: Tensor

    def __len__(self) -> int:
        return int(self.bps.shape[0])

    def pose_with_joints(self) -> Tensor:
        """(B, 27): pose then joints, for an evaluator that reads the joints."""
        return torch.cat([self.pose, self.joints], dim=1)


class EvaluatorDataset(_ExampleSet):
    """Evaluator examples, per view of an object with P positives (section 7): the P
    positives, round(P) random executed failures (none if it has none) and round(4P / 3)
    hard negatives. Views of objects without positives contribute nothing, as in FFHNet.

    Arguments:
        cache, table, split, seed: As :class:`GraspDataset`.
        hard_negatives: The perturbation (default 0.03 m, 0.6 rad).
    """

    def __init__(
        self,
        cache: BpsCache,
        table: GraspTable,
        *,
        split: str,
        hard_negatives: HardNegativeConfig | None = None,
        seed: int = 0,
    ) -> None:
        self.hard = hard_negatives or HardNegativeConfig()
        super().__init__(cache, table, split=split, seed=seed)

    def _draw(self, rng: np.random.Generator) -> EpochIndex:
        views: list[IntArray] = []
        grasps: list[IntArray] = []
        groups: list[IntArray] = []
        for row, object_id in zip(self.view_rows, self.object_ids, strict=True):
            positives = self.table.positives[object_id]
            failures = self.table.failures[object_id]
            p = len(positives)
            if p == 0:
                continue
            n_neg = round(NEGATIVES_PER_POSITIVE * p) if len(failures) else 0
            n_hard = round(HARD_NEGATIVES_PER_POSITIVE * p)
            chosen = [
                positives,
                rng.choice(failures, size=n_neg, replace=n_neg > len(failures)),
                positives[rng.integers(0, p, size=n_hard)],
            ]
            for name, rows in zip((POSITIVE, NEGATIVE, HARD_NEGATIVE), chosen, strict=True):
                views.append(np.full(len(rows), row, dtype=np.int64))
                grasps.append(np.asarray(rows, dtype=np.int64))
                groups.append(np.full(len(rows), name, dtype=np.int64))
        if not views:
            empty = np.zeros(0, dtype=np.int64)
            return EpochIndex(empty, empty, empty, np.zeros((0, 6), dtype=np.int8))
        group = np.concatenate(groups)
        signs = (2 * rng.integers(0, 2, size=(len(group), 6)) - 1).astype(np.int8)
        signs[group != HARD_NEGATIVE] = 0
        return EpochIndex(np.concatenate(views), np.concatenate(grasps), group, signs)

    def batch(self, index: EpochIndex) -> EvaluatorBatch:
        """Tensors of the examples ``index``; hard negatives are perturbed here."""
        grasps = self.centroid_grasps(index)
        rotations = grasps.rotations.copy()
        translations = grasps.translations + self.hard.translation * index.signs[:, 3:]
        hard = np.flatnonzero(index.group == HARD_NEGATIVE)
        if len(hard):
            # Same move as models.hard_negatives, with the epoch's signs.
            euler = (
                matrix_to_euler_sxyz(rotations[hard]) + self.hard.rotation * index.signs[hard, :3]
            )
            rotations[hard] = rep.euler_sxyz_to_matrix(torch.from_numpy(euler)).numpy()
        pose = np.concatenate([rotations.reshape(-1, 9), translations], axis=1)
        return EvaluatorBatch(
            bps=self.bps(index),
            pose=_f32(pose),
            joints=_f32(grasps.joints),
            labels=_f32(index.group == POSITIVE),
            group=torch.from_numpy(index.group.copy()),
        )
