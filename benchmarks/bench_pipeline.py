"""Benchmark: the grasp pipeline, 100 grasps on a 20,000-point cloud, onnxruntime vs eager torch.

Runs ``GraspPipeline.generate`` (100 samples, top 20, a table plane and the cloud as the
collision scene) on one exported FFHFlow-lvm + evaluator twice in the same process: once on
the onnxruntime sessions the server uses, once on the exporter's own wrapper modules run in
eager torch (same folded flows, same split evaluator) behind the same ``GraphRunner``
interface, so every numpy stage is shared and only the network stages differ. Prints p50 and
p99 per stage [ms] as a Markdown table with the machine it ran on.

Without ``--checkpoint`` it builds an **untrained** CPU-size model (``configs/models/
lvm_cpu.json`` + ``configs/models/evaluator.json``, ActNorm initialised by one forward pass on
random tensors): the timing of a network does not depend on its weights. Needs the train
extra (torch, onnx) for the export and the torch column.

    python benchmarks/bench_pipeline.py [--threads 2] [--repeats 100] [--points 20000]
        [--checkpoint LVM.pt --evaluator-checkpoint EVAL.pt] [--bps-voxel-size 0.005]
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy
import torch  # noqa: TID251 (benchmark of the eager-torch baseline, never served)
import trimesh

from service.geometry.bps import make_basis
from service.pipeline.pipeline import GraspPipeline, PipelineSettings
from service.runtime.model_store import ModelStore
from service.runtime.onnx_runtime import onnxruntime_version
from service.training import config as cfg
from service.training import export as ex
from service.training import models as mdl
from service.training import representation as rep
from service.types import GenerateRequest, SceneSpec

ROOT = Path(__file__).resolve().parents[1]
YCB = ROOT / "tests" / "testdata" / "ycb"
STAGES = (
    "bps",
    "encoder",
    "prior_flow",
    "grasp_flow",
    "decode",
    "evaluate",
    "rank",
    "collision",
    "transform",
    "total",
)
VIEW_DIRECTION = np.array([0.0, -1.0, 0.3])


def partial_cloud(name: str, num_points: int, seed: int = 0) -> np.ndarray:
    """(num_points, 3) float32 points on the camera-facing half of a YCB mesh resting on a
    table (z = 0 is the table top; the request frame is this world frame)."""
    mesh = trimesh.load(YCB / name / "visual.obj", force="mesh")
    mesh.apply_translation([0.0, 0.0, -mesh.bounds[0, 2]])
    points, faces = trimesh.sample.sample_surface(mesh, 4 * num_points, seed=seed)
    visible = mesh.face_normals[faces] @ VIEW_DIRECTION > 0
    cloud = points[visible][:num_points]
    if len(cloud) < num_points:
        raise SystemExit(f"{name}: only {len(cloud)} visible points")
    return cloud.astype(np.float32)


def untrained_checkpoints() -> tuple[mdl.Checkpoint, mdl.Checkpoint]:
    """CPU-size lvm and evaluator with random weights, ActNorm initialised."""
    torch.manual_seed(0)
    lvm_config = cfg.load_config(ROOT / "configs" / "models" / "lvm_cpu.json")
    eval_config = cfg.load_config(ROOT / "configs" / "models" / "evaluator.json")
    lvm = mdl.build_model(lvm_config)
    evaluator = mdl.build_model(eval_config)
    assert isinstance(lvm, mdl.FFHFlowLVM) and isinstance(evaluator, mdl.Evaluator)
    g = torch.Generator().manual_seed(0)
    n, m = 64, lvm_config.extractor.bps_size  # type: ignore[union-attr]
    bps = 0.02 + 0.1 * torch.rand(n, m, generator=g)
    euler = (torch.rand(n, 3, generator=g) - 0.5) * torch.tensor([6.0, 3.0, 6.0])
    translations = (torch.rand(n, 3, generator=g) - 0.5) * 0.2
    joints = 0.1 + 0.5 * torch.rand(n, 15, generator=g)
    lvm.train()
    with torch.no_grad():  # one forward pass initialises the data-dependent ActNorm layers
        lvm.losses(bps, rep.vector_from_pose(euler, translations, joints, lvm.param), step=0)
    lvm.eval()
    evaluator.eval()
    basis = make_basis(m)
    meta = {"data_id": "untrained-benchmark", "data_commit": None, "code_commit": None}
    return mdl.Checkpoint(lvm, basis, 0, meta), mdl.Checkpoint(evaluator, basis, 0, meta)


class TorchGraphs:
    """The exporter's wrapper modules in eager torch, behind the pipeline's GraphRunner."""

    def __init__(self, model: mdl.FFHFlowLVM, evaluator: mdl.Evaluator) -> None:
        specs = ex.graph_specs(model, evaluator)
        self.modules = {spec.name: spec.module.eval() for spec in specs}
        self.inputs = {spec.name: [t.name for t in spec.inputs] for spec in specs}
        self.outputs = {spec.name: [t.name for t in spec.outputs] for spec in specs}

    def __contains__(self, name: object) -> bool:
        return name in self.modules

    def run(self, name: str, feeds: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        args = [torch.from_numpy(np.ascontiguousarray(feeds[k])) for k in self.inputs[name]]
        with torch.inference_mode():
            out = self.modules[name](*args)
        values = [out] if isinstance(out, torch.Tensor) else list(out)
        return {k: v.numpy() for k, v in zip(self.outputs[name], values, strict=True)}


def time_pipelines(
    pipelines: Sequence[GraspPipeline], cloud: np.ndarray, repeats: int, warmup: int
) -> tuple[list[dict[str, np.ndarray]], list[Any]]:
    """Per-stage times [ms] of each pipeline, taking turns request by request (so that load
    from other jobs on a shared machine hits all columns alike; but then torch's busy-waiting
    OpenMP threads also slow the onnxruntime requests that follow them)."""
    scene = SceneSpec(
        support_plane_point=np.zeros(3), support_plane_normal=np.array([0.0, 0.0, 1.0])
    )
    rows: list[dict[str, list[float]]] = [{stage: [] for stage in STAGES} for _ in pipelines]
    results: list[Any] = [None] * len(pipelines)
    for i in range(warmup + repeats):
        request = GenerateRequest(
            points=cloud, frame_id="world", num_samples=100, top_k=20, seed=i, scene=scene
        )
        for j, pipeline in enumerate(pipelines):
            start = time.perf_counter()
            results[j] = pipeline.generate(request)
            total = (time.perf_counter() - start) * 1e3
            if i < warmup:
                continue
            for stage in STAGES:
                value = total if stage == "total" else results[j].timings_ms.get(stage, 0.0)
                rows[j][stage].append(value)
    return [{k: np.asarray(v) for k, v in r.items()} for r in rows], results


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=20_000)
    parser.add_argument("--object", default="YcbMustardBottle")
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2, help="intra-op threads, both runtimes")
    parser.add_argument("--checkpoint", type=Path, default=None, help="trained lvm checkpoint")
    parser.add_argument("--evaluator-checkpoint", type=Path, default=None)
    parser.add_argument("--bps-voxel-size", type=float, default=None, help="[m]; default exact")
    parser.add_argument("--out", type=Path, default=None, help="keep the export here")
    parser.add_argument(
        "--interleave",
        action="store_true",
        help="alternate onnxruntime and torch requests (default: all onnxruntime runs first)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.checkpoint is not None:
        lvm_ckpt = mdl.load_checkpoint(args.checkpoint)
        if args.evaluator_checkpoint is None:
            raise SystemExit("--evaluator-checkpoint is required with --checkpoint")
        eval_ckpt = mdl.load_checkpoint(args.evaluator_checkpoint)
        origin = f"trained checkpoint {args.checkpoint.name}"
    else:
        lvm_ckpt, eval_ckpt = untrained_checkpoints()
        origin = "untrained CPU-size model (configs/models/lvm_cpu.json + evaluator.json)"
    model, evaluator = lvm_ckpt.model, eval_ckpt.model
    assert isinstance(model, mdl.FFHFlowLVM) and isinstance(evaluator, mdl.Evaluator)

    with tempfile.TemporaryDirectory() as scratch:
        root = args.out or Path(scratch)
        start = time.perf_counter()
        ex.export_model(
            lvm_ckpt,
            root / "ffhflow-lvm" / "1",
            evaluator_checkpoint=eval_ckpt,
            overwrite=True,
            verify=False,
        )
        export_s = time.perf_counter() - start
        settings = PipelineSettings(bps_voxel_size=args.bps_voxel_size)
        store = ModelStore(
            root, intra_op_threads=args.threads, inter_op_threads=1, settings=settings
        )
        store.load()
        if not store.ready:
            raise SystemExit(f"model store not ready: {store.models()} {store.errors}")
        onnx_pipeline = store.get(None, None)[1]
        assert isinstance(onnx_pipeline, GraspPipeline)
        torch_pipeline = GraspPipeline(
            onnx_pipeline.manifest,
            TorchGraphs(model, evaluator),
            basis=onnx_pipeline.encoder.basis,
            settings=onnx_pipeline.settings,
        )
        cloud = partial_cloud(args.object, args.points)
        if args.interleave:
            (onnx_times, torch_times), (onnx_result, torch_result) = time_pipelines(
                (onnx_pipeline, torch_pipeline), cloud, args.repeats, args.warmup
            )
        else:  # onnxruntime first: torch's OpenMP pool would otherwise still be spinning
            (onnx_times,), (onnx_result,) = time_pipelines(
                (onnx_pipeline,), cloud, args.repeats, args.warmup
            )
            (torch_times,), (torch_result,) = time_pipelines(
                (torch_pipeline,), cloud, args.repeats, args.warmup
            )

    parity = float(np.abs(onnx_result.scores.score - torch_result.scores.score).max())
    cores = sorted(os.sched_getaffinity(0))
    load = os.getloadavg()
    print(
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
        f"(affinity {cores}), Python {platform.python_version()}, numpy {np.__version__}, "
        f"scipy {scipy.__version__}, onnxruntime {onnxruntime_version()}, torch "
        f"{torch.__version__}; {dt.date.today().isoformat()}, load average "
        f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}."
    )
    print(
        f"Model: {origin}; lvm {mdl.count_parameters(model) / 1e6:.2f} M parameters, "
        f"evaluator {mdl.count_parameters(evaluator) / 1e6:.2f} M; exported in {export_s:.1f} s."
    )
    order = "interleaved" if args.interleave else "all onnxruntime runs first"
    bps = "exact" if args.bps_voxel_size is None else f"voxel {args.bps_voxel_size * 1e3:g} mm"
    print(
        f"Request: {args.object}, {len(cloud)} points, 100 samples, top 20, plane + cloud "
        f"collision scene; BPS {bps}; "
        f"{args.threads} intra-op thread(s) in both runtimes; {args.repeats} runs each "
        f"({order}) after {args.warmup} warm-up runs. Largest |score| difference "
        f"onnxruntime vs torch on the last request: {parity:.2g}."
    )
    print()
    print(
        "| stage | onnxruntime p50 ms | onnxruntime p99 ms "
        "| eager torch p50 ms | eager torch p99 ms |"
    )
    print("|---|---|---|---|---|")
    for stage in STAGES:
        a, b = onnx_times[stage], torch_times[stage]
        name = f"**{stage}**" if stage == "total" else stage
        print(
            f"| {name} | {np.percentile(a, 50):.2f} | {np.percentile(a, 99):.2f} | "
            f"{np.percentile(b, 50):.2f} | {np.percentile(b, 99):.2f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
