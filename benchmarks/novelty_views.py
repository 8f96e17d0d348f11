"""Collect the benchmark's partial views with what a novelty score can read from them.

Per view (one eval-sim trial scene: the same seeds, settling and camera as ``ffhflow eval-sim``),
the served lvm's BPS code (4096 distances [m]), its encoder feature (128), and the Prior Flow's
mean log p(z | x) over the request's 100 latents (the served object uncertainty, the same
noise seed as the benchmark's request). Train views come from the train split (objects the
benchmark never shows) with the same scene procedure; they are the reference a novelty score
may be fitted on.

Writes an ``.npz`` of plain arrays (no pickle) plus a JSON of the run's settings::

    .venv/bin/python -m benchmarks.novelty_views --out data/novelty_views.npz \
        --train-objects 300 --train-trials 3 --workers 2

Measured on the 2-core machine (2026-12-18): see docs/evaluation.md, "Object uncertainty".
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from service.evaluation.methods import load_pipeline
from service.evaluation.objects import EvalObject, resolve_objects
from service.evaluation.scene import scene_cloud, trial_seeds
from service.pipeline import sampling
from service.pipeline.encoding import cloud_feature, encode_cloud

_PIPELINES: dict[str, Any] = {}


def _pipeline(model: str) -> Any:
    if model not in _PIPELINES:
        _PIPELINES[model] = load_pipeline(Path(model))
    return _PIPELINES[model]


def view_row(obj: EvalObject, trial: int, model: str, seed: int, num_samples: int) -> dict | None:
    """One scene's BPS, feature and object log-likelihood (None when no camera saw it)."""
    seeds = trial_seeds(seed, obj.id, trial)
    points = scene_cloud(obj.urdf, seeds)
    if points is None:
        return None
    pipe = _pipeline(model)
    cloud = encode_cloud(points, pipe.encoder)
    feature = cloud_feature(pipe.graphs, cloud.bps)
    flows = sampling.sample_flows(
        pipe.graphs,
        feature,
        sampling.NoiseSource(seeds.method),
        num_samples,
        latent_dim=pipe.latent_dim,
        flow_dim=pipe.param.flow_dim,
    )
    log_pz = flows.latent_log_prob
    return {
        "object": obj.id,
        "set": obj.set,
        "family": obj.family,
        "trial": trial,
        "points": len(points),
        "bps": cloud.bps.reshape(-1).astype(np.float32),
        "feature": feature.reshape(-1).astype(np.float32),
        "prior_ll": float(np.mean(log_pz[np.isfinite(log_pz)])),
    }


def _object_rows(job: tuple[EvalObject, int, str, int, int]) -> list[dict]:
    obj, trials, model, seed, num_samples = job
    rows = [view_row(obj, t, model, seed, num_samples) for t in range(trials)]
    return [r for r in rows if r is not None]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="data/novelty_views.npz")
    parser.add_argument("--model", default="model_store/ffhflow-lvm/9")
    parser.add_argument("--objects-root", default="data/objects")
    parser.add_argument("--benchmark-limit", type=int, default=12, help="objects per set")
    parser.add_argument("--benchmark-trials", type=int, default=20)
    parser.add_argument("--train-objects", type=int, default=300)
    parser.add_argument("--train-trials", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--num-samples", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    jobs = []
    for spec in ("similar", "novel", "ycb"):
        for obj in resolve_objects(
            spec, objects_root=args.objects_root, limit=args.benchmark_limit
        ):
            jobs.append((obj, args.benchmark_trials, args.model, args.seed, args.num_samples))
    train = resolve_objects("train", objects_root=args.objects_root, limit=args.train_objects)
    jobs += [(o, args.train_trials, args.model, args.seed, args.num_samples) for o in train]

    start = time.perf_counter()
    rows: list[dict] = []
    with ProcessPoolExecutor(args.workers) as pool:
        for index, result in enumerate(pool.map(_object_rows, jobs, chunksize=1)):
            rows += result
            if index % 20 == 0:
                print(f"{index + 1}/{len(jobs)} objects, {time.perf_counter() - start:.0f} s")
    wall = time.perf_counter() - start
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out,
        object=np.array([r["object"] for r in rows]),
        set=np.array([r["set"] for r in rows]),
        family=np.array([r["family"] for r in rows]),
        trial=np.array([r["trial"] for r in rows]),
        points=np.array([r["points"] for r in rows]),
        bps=np.stack([r["bps"] for r in rows]),
        feature=np.stack([r["feature"] for r in rows]),
        prior_ll=np.array([r["prior_ll"] for r in rows]),
    )
    meta = {**vars(args), "views": len(rows), "wall_s": round(wall, 1)}
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"{len(rows)} views in {wall:.0f} s -> {out}")


if __name__ == "__main__":
    main()
