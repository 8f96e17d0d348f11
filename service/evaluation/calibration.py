"""``ffhflow calibrate``: the uncertainty percentiles of a served model (ffhflow-method.md §9).

The object uncertainty of a request is the mean Prior Flow log-likelihood log p(z | x) of its
samples (lvm; the cnf uses log p(g | x)); on its own the number means nothing, so the server
reports where it falls among **in-distribution validation views**: the held-out ``similar``
split of the training dataset, encoded and sampled through the very pipeline the server runs
(same BPS, same graphs, same seeds policy). The same pass records every sample's Grasp Flow
log-likelihood, the reference of the view uncertainty.

The curves (values at :data:`PERCENTILES`) go into the manifest's ``uncertainty`` block with
``placeholder: false``; an object below ``ood_threshold_percentile`` (default 5) is flagged
out of distribution.

::

    ffhflow calibrate --model-store model_store --model ffhflow-lvm --data data/dataset \\
        [--split similar] [--views 4] [--samples 100] [--seed 0] [--ood-percentile 5]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from service.errors import GraspServiceError, InvalidInput
from service.evaluation.manifest_edit import model_version_dir, rewrite_manifest
from service.runtime.manifest import DEFAULT_OOD_THRESHOLD_PERCENTILE
from service.typed import Float64Array
from service.types import GenerateRequest, GraspPipelineProtocol

PERCENTILES: tuple[float, ...] = (0, 1, 2, 5, 10, 25, 50, 75, 90, 95, 98, 99, 100)
"""Where the curves are sampled; the runtime interpolates linearly between them."""
FRAME_ID = "view_centroid"
"""The stored views' frame: centred on the cloud, camera axes (docs/data.md)."""


@dataclass(frozen=True)
class LogLikelihoods:
    """What one calibration pass saw.

    Attributes:
        object: (V,) mean log p(z | x) per view (finite ones only).
        view: (V * K,) every sample's log p(g | z) (finite ones only).
        views: Views encoded.
        objects: Objects they came from.
    """

    object: Float64Array
    view: Float64Array
    views: int
    objects: int


def collect(
    pipeline: GraspPipelineProtocol,
    dataset: str | Path,
    *,
    split: str = "similar",
    views_per_object: int = 4,
    num_samples: int = 100,
    seed: int = 0,
) -> LogLikelihoods:
    """Run ``pipeline.generate`` on the first ``views_per_object`` views of every object of
    ``split`` and collect the object and grasp log-likelihoods.

    Raises:
        InvalidInput: No dataset there, or no object of ``split`` in it.
    """
    from service.data.datagen import load_dataset, load_view

    info = load_dataset(dataset)
    objects = [o for o in info.objects if o.split == split]
    if not objects:
        raise InvalidInput(f"split: no {split!r} object in {dataset}", field="split")
    object_values: list[float] = []
    view_values: list[np.ndarray] = []
    count = 0
    for obj in objects:
        for view in range(min(views_per_object, obj.views)):
            points = load_view(dataset, obj.id, view).points
            request = GenerateRequest(
                points=points,
                frame_id=FRAME_ID,
                num_samples=num_samples,
                top_k=num_samples,
                seed=seed + count,
            )
            result = pipeline.generate(request)
            count += 1
            object_values.append(float(result.object.prior_log_likelihood))
            view_values.append(np.asarray(result.scores.grasp_log_likelihood, dtype=np.float64))
    objects_array = np.asarray(object_values)
    views_array = np.concatenate(view_values)
    return LogLikelihoods(
        object=objects_array[np.isfinite(objects_array)],
        view=views_array[np.isfinite(views_array)],
        views=count,
        objects=len(objects),
    )


def curve(values: Float64Array, percentiles: Sequence[float] = PERCENTILES) -> list[float]:
    """The values at ``percentiles`` (non-decreasing), rounded to 1e-4.

    Raises:
        InvalidInput: No finite value.
    """
    finite = np.asarray(values, dtype=np.float64)
    finite = finite[np.isfinite(finite)]
    if len(finite) == 0:
        raise InvalidInput("values: no finite log-likelihood to calibrate on", field="values")
    points = np.percentile(finite, list(percentiles))
    return [round(float(v), 4) for v in np.maximum.accumulate(points)]


def calibration_block(
    seen: LogLikelihoods,
    *,
    split: str,
    dataset: str,
    ood_threshold_percentile: float = DEFAULT_OOD_THRESHOLD_PERCENTILE,
) -> dict[str, Any]:
    """The manifest's ``uncertainty`` block for what ``seen`` holds."""
    return {
        "placeholder": False,
        "percentiles": [float(p) for p in PERCENTILES],
        "object_log_prob": curve(seen.object),
        "view_log_prob": curve(seen.view),
        "ood_threshold_percentile": float(ood_threshold_percentile),
        "calibrated_on": {
            "by": "ffhflow calibrate",
            "utc": datetime.now(UTC).replace(microsecond=0).isoformat(),
            "dataset": dataset,
            "split": split,
            "views": seen.views,
            "objects": seen.objects,
            "samples_per_view": int(len(seen.view) / max(seen.views, 1)),
        },
    }


def write_calibration(directory: Path, block: dict[str, Any]) -> Path:
    """Replace the likelihood curves of the manifest's ``uncertainty`` block in ``directory``;
    a shape bank entry (``ffhflow shape-bank``) is kept: it is not a likelihood curve."""

    def edit(data: dict[str, Any]) -> None:
        bank = data.get("uncertainty", {}).get("shape_bank")
        data["uncertainty"] = block if bank is None else {**block, "shape_bank": bank}

    return rewrite_manifest(directory, edit)


# ----------------------------------------------------------------------------- command


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the calibration options on ``parser``."""
    parser.add_argument("--model-store", type=Path, default=Path("model_store"))
    parser.add_argument("--model", required=True, help="model name in the store")
    parser.add_argument("--version", default=None, help="default: the latest")
    parser.add_argument("--data", type=Path, required=True, help="dataset folder (datagen)")
    parser.add_argument("--split", default="similar", help="in-distribution split (similar)")
    parser.add_argument("--views", type=int, default=4, help="views per object (4)")
    parser.add_argument("--samples", type=int, default=100, help="samples per view (100)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--ood-percentile",
        type=float,
        default=DEFAULT_OOD_THRESHOLD_PERCENTILE,
        help="objects below this percentile are flagged out of distribution (5)",
    )
    parser.add_argument("--dry-run", action="store_true", help="print the block, write nothing")


def run(args: argparse.Namespace) -> int:
    """0 written; 2 bad input (named on stderr)."""
    import json

    from service.evaluation.methods import PipelineMethod, load_method

    try:
        if args.views < 1 or args.samples < 1:
            raise InvalidInput("views and samples: must be >= 1", field="views")
        if not 0.0 <= args.ood_percentile <= 100.0:
            raise InvalidInput("ood-percentile: must lie in [0, 100]", field="ood_percentile")
        directory = model_version_dir(args.model_store, args.model, args.version)
        method = load_method(args.model, args.model_store)
        if not isinstance(method, PipelineMethod):
            raise InvalidInput(f"model: {args.model!r} is not a served model", field="model")
        if not method.pipeline.has_likelihood:
            raise InvalidInput(
                f"model: {args.model!r} has no likelihood to calibrate (cVAE)", field="model"
            )
        started = time.monotonic()
        seen = collect(
            method.pipeline,
            args.data,
            split=args.split,
            views_per_object=args.views,
            num_samples=args.samples,
            seed=args.seed,
        )
        block = calibration_block(
            seen,
            split=args.split,
            dataset=str(args.data),
            ood_threshold_percentile=args.ood_percentile,
        )
    except (InvalidInput, GraspServiceError) as error:
        sys.stderr.write(f"ffhflow calibrate: {error}\n")
        return 2
    sys.stdout.write(json.dumps(block, indent=2) + "\n")
    elapsed = time.monotonic() - started
    if not args.dry_run:
        path = write_calibration(directory, block)
        sys.stderr.write(
            f"wrote the uncertainty block of {path} ({seen.views} views of {seen.objects} "
            f"objects, {elapsed:.0f} s)\n"
        )
    return 0
