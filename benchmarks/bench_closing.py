"""Benchmark: what the closing check, the view ranker, the shape bank and the back-off cost,
lvm/7 (none) against lvm/8 (the check), lvm/9 (the check and the ranker), lvm/10 (all three),
lvm/11 (the ranker on feature set 2), lvm/12 (five networks averaged) and lvm/13 (the
back-off) in one run.

The versions of the bundled store (the same generator graphs; lvm/8 adds ``ranking.closing``,
lvm/9 also ``ranking.view_ranker`` and its graph, lvm/10 also ``uncertainty.shape_bank``,
lvm/11 a ranker that also computes the hand's clearance and the grasp region's grid, lvm/12
an averaged ranker, lvm/13 ``ranking.backoff``, whose steps count in ``collision``) serve
``GraspPipeline.generate`` (100 samples, the table and the cloud as the scene) on the
benchmark's own scenes (``eval-sim``'s: each YCB object of ``tests/testdata/ycb`` settled at
a random yaw on the table, one rendered camera), alternating versions request by request with
the same seeds, at the server's default ``top_k`` 20 and with ``collision_free_only``. Prints
p50 / p99 of the collision, closing and view-ranking stages and of the whole call [ms], and
how many of the returned grasps the check prefers, as a Markdown table with the machine it
ran on.

    python -m benchmarks.bench_closing [--scenes 2] [--repeats 5] [--versions 7 8 9 10 11 12 13]
"""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Sequence

import numpy as np

from benchmarks.bench_collision_free import ycb_scenes
from service.evaluation.runner import cpu_model
from service.runtime.model_store import ModelStore
from service.types import GenerateRequest

VERSIONS = ("7", "8", "9", "10", "11", "12", "13")
MODES = (False, True)


def _p(values: list[float]) -> str:
    if not values:
        return "–"
    return f"{np.percentile(values, 50):.1f} / {np.percentile(values, 99):.1f}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=2, help="scenes per YCB object")
    parser.add_argument("--repeats", type=int, default=5, help="requests per scene and row")
    parser.add_argument("--model-store", default="model_store")
    parser.add_argument("--versions", nargs="+", default=list(VERSIONS))
    args = parser.parse_args(argv)
    versions = tuple(args.versions)

    store = ModelStore(args.model_store, version_policy="all")
    store.load()
    pipelines = {v: store.get("ffhflow-lvm", v)[1] for v in versions}
    scenes = ycb_scenes(args.scenes)
    rows = {
        (v, m): {
            "collision": [],
            "closing": [],
            "view_rank": [],
            "novelty": [],
            "total": [],
            "preferred": [],
        }  # fmt: skip
        for v in versions
        for m in MODES
    }
    for number, trial in enumerate(scenes):
        spec = trial.scene_spec()
        for i in range(args.repeats + (2 if number == 0 else 0)):
            for mode in MODES:
                for version, pipeline in pipelines.items():
                    request = GenerateRequest(
                        points=trial.points_camera, frame_id="camera", num_samples=100,
                        top_k=20, seed=i, scene=spec, collision_free_only=mode,
                    )  # fmt: skip
                    result = pipeline.generate(request)
                    if number == 0 and i < 2:
                        continue  # warm-up
                    row = rows[version, mode]
                    row["collision"].append(result.timings_ms["collision"])
                    if result.closing is not None:
                        row["closing"].append(result.timings_ms["closing"])
                        row["preferred"].append(float(result.closing.passes.sum()))
                    for stage in ("view_rank", "novelty"):
                        if stage in result.timings_ms:
                            row[stage].append(result.timings_ms[stage])
                    row["total"].append(sum(result.timings_ms.values()))
    for trial in scenes:
        trial.close()
    print(
        f"ffhflow-lvm/{', /'.join(versions)}, {len(scenes)} scenes (median "
        f"{int(np.median([len(t.points_camera) for t in scenes]))} points), "
        f"{len(rows[versions[0], False]['total'])} requests per row; "
        f"{cpu_model() or platform.machine()}, "
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}\n"
    )
    print(
        "| version | collision_free_only | collision p50 / p99 [ms] | closing p50 / p99 [ms] "
        "| view_rank p50 / p99 [ms] | novelty p50 / p99 [ms] | total p50 / p99 [ms] "
        "| preferred among the 20 (mean) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for (version, mode), row in rows.items():
        preferred = f"{np.mean(row['preferred']):.1f}" if row["preferred"] else "–"
        print(
            f"| {version} | {str(mode).lower()} | {_p(row['collision'])} | {_p(row['closing'])} "
            f"| {_p(row['view_rank'])} | {_p(row['novelty'])} | {_p(row['total'])} "
            f"| {preferred} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
