"""Benchmark: what ``collision_free_only`` costs and what it returns, on the bundled default model.

Serves the default model of ``model_store/`` through ``GraspPipeline.generate`` (100 samples,
top 20, the table and the cloud as the scene) on the benchmark's own scenes (``eval-sim``:
each YCB object of ``tests/testdata/ycb`` settled at a random yaw on the table and seen by one
rendered camera, camera optical frame), alternating requests with and without
``collision_free_only`` (same seeds), and prints p50 / p99 of the collision stage and of the
whole call [ms] plus how many of the returned grasps are collision-free, as a Markdown table
with the machine it ran on.

    python benchmarks/bench_collision_free.py [--scenes 4] [--repeats 10]
"""

from __future__ import annotations

import argparse
import os
import platform
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from service.evaluation.runner import EvalSettings
from service.evaluation.scene import TrialScene, build_scene, trial_seeds
from service.runtime.model_store import ModelStore
from service.types import GenerateRequest

YCB = Path(__file__).resolve().parents[1] / "tests" / "testdata" / "ycb"


def ycb_scenes(per_object: int) -> list[TrialScene]:
    """``per_object`` benchmark scenes (``eval-sim``'s, seed 0) of every YCB test object."""
    settings = EvalSettings()
    return [
        build_scene(
            YCB / name / "model.urdf",
            trial_seeds(0, name, index),
            trial_settings=settings.trial,
            view_settings=settings.views,
        )
        for name in sorted(p.name for p in YCB.iterdir() if p.is_dir())
        for index in range(per_object)
    ]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4, help="scenes per YCB object")
    parser.add_argument("--repeats", type=int, default=10, help="requests per scene and mode")
    parser.add_argument("--model-store", default="model_store")
    args = parser.parse_args(argv)

    store = ModelStore(args.model_store)
    store.load()
    info, pipeline = store.get(None, None)
    scenes = ycb_scenes(args.scenes)
    rows: dict[bool, dict[str, list[float]]] = {
        mode: {"collision": [], "total": [], "free": [], "returned": []} for mode in (False, True)
    }
    for number, trial in enumerate(scenes):
        spec = trial.scene_spec()
        for i in range(args.repeats + (2 if number == 0 else 0)):
            for mode in (False, True):
                request = GenerateRequest(
                    points=trial.points_camera, frame_id="camera", num_samples=100, top_k=20,
                    seed=i, scene=spec, collision_free_only=mode,
                )  # fmt: skip
                result = pipeline.generate(request)
                if number == 0 and i < 2:
                    continue  # warm-up
                flags = result.collision
                assert flags is not None
                rows[mode]["collision"].append(result.timings_ms["collision"])
                rows[mode]["total"].append(sum(result.timings_ms.values()))
                rows[mode]["free"].append(float(np.count_nonzero(~flags.in_collision)))
                rows[mode]["returned"].append(float(len(flags.in_collision)))
    print(
        f"{info.name}/{info.version}, {len(scenes)} scenes (median "
        f"{int(np.median([len(t.points_camera) for t in scenes]))} points), "
        f"{len(rows[True]['total'])} requests per mode; "
        f"{platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}\n"
    )
    print("| collision_free_only | collision p50 / p99 [ms] | total p50 / p99 [ms] | "
          "returned (mean) | collision-free among them (mean) |")  # fmt: skip
    print("|---|---|---|---|---|")
    for mode, values in rows.items():
        c, t = np.asarray(values["collision"]), np.asarray(values["total"])
        print(
            f"| {str(mode).lower()} | {np.percentile(c, 50):.1f} / {np.percentile(c, 99):.1f} "
            f"| {np.percentile(t, 50):.1f} / {np.percentile(t, 99):.1f} "
            f"| {np.mean(values['returned']):.1f} | {np.mean(values['free']):.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
