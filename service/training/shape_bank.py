"""``ffhflow shape-bank``: build a model version's shape bank (``service.pipeline.novelty``).

1. **Views**: per train object, ``--views-per-object`` scenes rendered exactly as an
   ``ffhflow eval-sim`` trial (:func:`service.evaluation.scene.build_scene`: settled at a
   random yaw, one random camera, depth noise; seeds from ``--seed``, the object and the
   view index), each BPS-encoded with the model's own basis and voxel size. Only the
   ``--split`` objects (default ``train``) are read: never a benchmark set.
2. **Fit**: the codes' mean and first ``--dims`` principal directions; the bank stores the
   projected codes.
3. **Calibration**: each view's distance to the nearest view of *another* object (leave one
   object out), at :data:`~service.evaluation.calibration.PERCENTILES`; above
   ``--ood-percentile`` (default 95) a request's shape is flagged novel.
4. **Version**: ``--to`` is ``--from`` byte for byte plus ``shape_bank.npz`` and
   ``uncertainty.shape_bank`` in the manifest
   (:func:`service.evaluation.manifest_edit.derive_version`). The file is written with fixed
   zip timestamps, so a rerun writes the same bytes.

::

    ffhflow shape-bank --from model_store/ffhflow-lvm/9 --to model_store/ffhflow-lvm/10 \\
        [--objects-root data/objects] [--views-per-object 10] [--dims 64] [--seed 0] \\
        [--workers 2] [--ood-percentile 95] [--views-file data/shape_views.npz]

``--views-file`` keeps the rendered codes (and reuses them when it exists and matches the
basis, the objects and the settings): another version with the same basis gets the same
bank without rendering again. 3,000 views (300 objects x 10) took 84 s to render, 1 min
41 s in all, on the 2-core machine.
"""

from __future__ import annotations

import argparse
import datetime as dt
import hashlib
import io
import json
import sys
import tempfile
import time
import zipfile
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from service.errors import InvalidInput
from service.pipeline.novelty import squared_distances
from service.typed import Float32Array, Float64Array

BANK_FILE = "shape_bank.npz"
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
"""Every entry's timestamp in the written file (deterministic bytes)."""


@dataclass(frozen=True)
class BankViews:
    """Rendered BPS codes of training views.

    Attributes:
        bps: (V, M) float32 BPS distances [m].
        objects: (V,) the object id of each view.
    """

    bps: Float32Array
    objects: np.ndarray


@dataclass(frozen=True)
class FittedBank:
    """A fitted bank and its leave-one-object-out distances.

    Attributes:
        mean: (M,) float32 mean code [m].
        components: (M, D) float32 orthonormal principal directions.
        codes: (V, D) float32 projected views.
        loo_distance_m: (V,) each view's RMS distance [m] to the nearest other object's view.
        variance_kept: Share of the codes' variance the D directions keep.
    """

    mean: Float32Array
    components: Float32Array
    codes: Float32Array
    loo_distance_m: Float64Array
    variance_kept: float


# ---------------------------------------------------------------------- views


def _object_views(job: tuple[Path, str, int, int, bytes, float]) -> list[Float32Array]:
    from service.evaluation.scene import scene_cloud, trial_seeds
    from service.geometry.bps import BpsEncoder
    from service.pipeline.encoding import encode_cloud

    urdf, object_id, views, seed, basis_bytes, voxel = job
    basis = np.load(io.BytesIO(basis_bytes), allow_pickle=False).astype(np.float32)
    encoder = BpsEncoder(basis, voxel_size=voxel)
    codes = []
    for view in range(views):
        points = scene_cloud(urdf, trial_seeds(seed, object_id, view))
        if points is None:
            continue  # no camera saw it: a request would have no cloud either
        codes.append(encode_cloud(points, encoder).bps.reshape(-1).astype(np.float32))
    return codes


def render_views(
    objects: Sequence[Any],
    *,
    views_per_object: int,
    seed: int,
    basis_file: Path,
    voxel_size: float,
    workers: int = 1,
) -> BankViews:
    """BPS codes of ``views_per_object`` eval-sim scenes of each object (module docstring)."""
    basis_bytes = Path(basis_file).read_bytes()
    jobs = [(o.urdf, o.id, views_per_object, seed, basis_bytes, voxel_size) for o in objects]
    codes: list[Float32Array] = []
    ids: list[str] = []
    with ProcessPoolExecutor(max(1, workers)) as pool:
        for obj, rows in zip(objects, pool.map(_object_views, jobs, chunksize=1), strict=True):
            codes += rows
            ids += [obj.id] * len(rows)
    if len(set(ids)) < 2:
        raise InvalidInput("objects: a shape bank needs views of two objects", field="objects")
    return BankViews(bps=np.stack(codes), objects=np.array(ids))


# ---------------------------------------------------------------------- fit


def nearest_other_object(codes: Float32Array, objects: np.ndarray, num_points: int) -> Float64Array:
    """(V,) RMS distance [m] of each projected code to the nearest code of another object."""
    x = codes.astype(np.float64)
    squared = squared_distances(x, x)
    squared[objects[:, None] == objects[None, :]] = np.inf
    return np.asarray(np.sqrt(squared.min(axis=1) / num_points))


def fit_bank(views: BankViews, *, dims: int) -> FittedBank:
    """Mean, principal directions, projected codes and leave-one-object-out distances.

    Raises:
        InvalidInput: ``dims`` outside [1, min(V, M)].
    """
    bps = views.bps.astype(np.float64)
    count, width = bps.shape
    if not 1 <= dims <= min(count, width):
        raise InvalidInput(f"dims: must lie in [1, {min(count, width)}], got {dims}", field="dims")
    mean = bps.mean(axis=0)
    _, singular, directions = np.linalg.svd(bps - mean, full_matrices=False)
    # A deterministic sign per direction (SVD's is arbitrary): largest entry positive.
    signs = np.sign(directions[np.arange(len(directions)), np.abs(directions).argmax(axis=1)])
    components = (directions[:dims] * signs[:dims, None]).T
    codes = ((bps - mean) @ components).astype(np.float32)
    variance = singular**2
    return FittedBank(
        mean=mean.astype(np.float32),
        components=components.astype(np.float32),
        codes=codes,
        loo_distance_m=nearest_other_object(codes, views.objects, width),
        variance_kept=float(variance[:dims].sum() / variance.sum()),
    )


def bank_bytes(bank: FittedBank) -> bytes:
    """The ``shape_bank.npz`` file: ``mean``, ``components``, ``codes`` as ``.npy`` entries,
    fixed timestamps, no compression (deterministic; readable by ``np.load``)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
        for name in ("mean", "components", "codes"):
            entry = io.BytesIO()
            np.lib.format.write_array(entry, np.ascontiguousarray(getattr(bank, name)))
            archive.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=ZIP_DATE), entry.getvalue())
    return buffer.getvalue()


def curve(distances: Float64Array, percentiles: Sequence[float]) -> list[float]:
    """The familiar views' distances [m] at ``percentiles`` (rounded to 1e-7 m)."""
    values = np.percentile(np.asarray(distances, dtype=np.float64), list(percentiles))
    return [round(float(v), 7) for v in np.maximum.accumulate(values)]


# ---------------------------------------------------------------------- version


def add_shape_bank(
    bank: FittedBank,
    source_dir: Path,
    out_dir: Path,
    *,
    percentiles: Sequence[float],
    ood_threshold_percentile: float,
    objects: int,
    training: dict[str, Any],
) -> dict[str, Any]:
    """A new version ``out_dir``: ``source_dir`` plus the bank (module docstring, step 4)."""
    from service.evaluation.manifest_edit import derive_version

    content = bank_bytes(bank)
    with tempfile.TemporaryDirectory() as scratch:
        path = Path(scratch) / BANK_FILE
        path.write_bytes(content)

        def edit(data: dict[str, Any]) -> None:
            data["created_utc"] = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
            data["derived_from"]["added"] = [BANK_FILE]
            data["files"][BANK_FILE] = hashlib.sha256(content).hexdigest()
            data.setdefault("uncertainty", {})["shape_bank"] = {
                "file": BANK_FILE,
                "dims": int(bank.components.shape[1]),
                "views": int(len(bank.codes)),
                "objects": objects,
                "percentiles": list(percentiles),
                "distance_m": curve(bank.loo_distance_m, percentiles),
                "ood_threshold_percentile": ood_threshold_percentile,
                "training": training,
            }

        derive_version(
            source_dir, out_dir, edit, changed="uncertainty.shape_bank", added={BANK_FILE: path}
        )
    manifest: dict[str, Any] = json.loads((out_dir / "manifest.json").read_text())
    return manifest


# ---------------------------------------------------------------------- command


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options on ``parser``."""
    parser.add_argument("--from", dest="source", required=True, type=Path, help="model version")
    parser.add_argument("--to", dest="target", required=True, type=Path, help="new version")
    parser.add_argument("--objects-root", type=Path, default=Path("data/objects"))
    parser.add_argument("--split", default="train", help="the objects the bank holds")
    parser.add_argument("--views-per-object", type=int, default=10)
    parser.add_argument("--dims", type=int, default=64, help="principal directions kept")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--ood-percentile", type=float, default=95.0)
    parser.add_argument("--views-file", type=Path, help="keep / reuse the rendered codes")


def _views_key(args: argparse.Namespace, basis_sha256: str, objects_sha256: str) -> str:
    return json.dumps(
        {
            "basis_sha256": basis_sha256,
            "objects_manifest_sha256": objects_sha256,
            "split": args.split,
            "views_per_object": args.views_per_object,
            "seed": args.seed,
        },
        sort_keys=True,
    )


def _views(args: argparse.Namespace, objects: Sequence[Any], manifest: Any, key: str) -> BankViews:
    file = args.views_file
    if file is not None and file.is_file():
        with np.load(file, allow_pickle=False) as saved:
            if str(saved["key"]) == key:
                sys.stdout.write(f"reusing the views in {file}\n")
                return BankViews(bps=saved["bps"], objects=saved["objects"])
        sys.stdout.write(f"{file} was rendered with other settings: rendering again\n")
    views = render_views(
        objects,
        views_per_object=args.views_per_object,
        seed=args.seed,
        basis_file=args.source / manifest.bps.file,
        voxel_size=manifest.bps.voxel_size,
        workers=args.workers,
    )
    if file is not None:
        file.parent.mkdir(parents=True, exist_ok=True)
        np.savez(file, bps=views.bps, objects=views.objects, key=np.array(key))
    return views


def run(args: argparse.Namespace) -> int:
    from service.evaluation.calibration import PERCENTILES
    from service.evaluation.objects import resolve_objects
    from service.geometry.bps import sha256_file
    from service.runtime.manifest import load_manifest

    if not 0.0 <= args.ood_percentile <= 100.0:
        raise InvalidInput("ood-percentile: must lie in [0, 100]", field="ood_percentile")
    if args.views_per_object < 1:
        raise InvalidInput("views-per-object: must be at least 1", field="views_per_object")
    if Path(args.target).exists():
        raise InvalidInput(f"to: {args.target} exists (versions are immutable)", field="to")
    manifest = load_manifest(args.source)
    objects = resolve_objects(args.split, objects_root=args.objects_root)
    objects_sha256 = sha256_file(Path(args.objects_root) / "manifest.json")
    key = _views_key(args, manifest.bps.sha256, objects_sha256)
    start = time.perf_counter()
    views = _views(args, objects, manifest, key)
    rendered_s = time.perf_counter() - start
    bank = fit_bank(views, dims=args.dims)
    training = {
        **json.loads(key),
        "objects_root": str(args.objects_root),
        "views": int(len(views.bps)),
        "variance_kept": round(bank.variance_kept, 5),
        "metric": "RMS over the basis points of the nearest projected code's difference [m]",
        "calibration": "each view against the nearest view of another object",
        "views_s": round(rendered_s, 1),
        "command": "ffhflow shape-bank " + " ".join(sys.argv[2:]),
    }
    add_shape_bank(
        bank,
        args.source,
        args.target,
        percentiles=PERCENTILES,
        ood_threshold_percentile=args.ood_percentile,
        objects=len(set(views.objects.tolist())),
        training=training,
    )
    sys.stdout.write(json.dumps(training, indent=1) + f"\nwrote {args.target}\n")
    return 0
