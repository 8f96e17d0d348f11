"""Export trained models to ONNX graphs plus ``manifest.json`` for the model store.

Every graph is an export-only wrapper whose inputs include the standard-normal noise (no
random operations in any graph, engineering guide 8), with a dynamic batch axis. The LU mixing
is folded into plain W and W^-1 first (ONNX has no triangular solve), and the evaluator is
exported in its split form (BPS part once per cloud, ffhflow-method.md section 7).

Graphs written, by model kind:

============  =====================================================================
kind          graphs
============  =====================================================================
lvm           encoder, prior_sample, grasp_sample, grasp_log_prob (+ evaluator)
cnf           encoder, grasp_sample, grasp_log_prob (context = the feature) (+ evaluator)
cvae          cvae_sample (+ evaluator)
evaluator     evaluator
============  =====================================================================

Inputs named ``context`` or ``bps`` of the sampling/density/evaluator graphs take either one
row (broadcast over the batch: one cloud per request) or one row per sample. The manifest
lists names, shapes, dtypes, the opset, the grasp parameterisation, the BPS basis file, the
hand, the training provenance, the ranking and uncertainty constants (placeholders marked) and
a sha256 per file. docs/models.md describes the schema.
"""

from __future__ import annotations

import copy
import datetime as dt
import json
import shutil
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from service.geometry.bps import save_basis, sha256_file
from service.training import representation as rep
from service.training.config import config_to_dict
from service.training.flows import ConditionalGlow
from service.training.models import (
    CVAE,
    AnyModel,
    Checkpoint,
    Evaluator,
    FFHFlowCNF,
    FFHFlowLVM,
    bps_size,
    count_parameters,
    load_checkpoint,
)

MANIFEST_SCHEMA_VERSION = 1
OPSET = 17
HAND_ID = "dlr_hit_hand_ii"
BASIS_FILE = "bps_basis.npy"
MANIFEST_FILE = "manifest.json"
RANDOM_OPS = frozenset(
    {
        "RandomNormal",
        "RandomNormalLike",
        "RandomUniform",
        "RandomUniformLike",
        "Multinomial",
        "Bernoulli",
        "Dropout",
    }
)
"""ONNX operators that must not appear in an exported graph (Dropout: eval mode only)."""
PARITY_ATOL = 1e-4
PARITY_RTOL = 1e-5
"""onnxruntime vs torch: |a - b| <= atol + rtol |a|. The relative part only matters for
log-densities of magnitude > 10 (the float32 spacing at 600 is 6e-5)."""
EPSILON_PLACEHOLDER = 0.5
UNCERTAINTY_PERCENTILES = (1, 5, 10, 25, 50, 75, 90, 95, 99)
BATCH = "batch"
CONTEXT_BATCH = "context_batch"
"""Dimension name of inputs that take 1 row (broadcast) or ``batch`` rows."""


class EncoderGraph(nn.Module):
    """``bps`` (B, M) -> ``feature`` (B, F): the BPS feature extractor."""

    def __init__(self, extractor: nn.Module) -> None:
        super().__init__()
        self.extractor = copy.deepcopy(extractor).eval()

    def forward(self, bps: Tensor) -> Tensor:
        feature: Tensor = self.extractor(bps)
        return feature


class FlowSampleGraph(nn.Module):
    """``context`` (1 or B, C), ``noise`` (B, D) -> ``sample`` (B, D), ``log_prob`` (B,)."""

    def __init__(self, flow: ConditionalGlow) -> None:
        super().__init__()
        self.flow = flow.folded()

    def forward(self, context: Tensor, noise: Tensor) -> tuple[Tensor, Tensor]:
        return self.flow.sample_from_noise(noise, context.expand(noise.shape[0], -1))


class FlowLogProbGraph(nn.Module):
    """``context`` (1 or B, C), ``sample`` (B, D) -> ``log_prob`` (B,)."""

    def __init__(self, flow: ConditionalGlow) -> None:
        super().__init__()
        self.flow = flow.folded()

    def forward(self, context: Tensor, sample: Tensor) -> Tensor:
        return self.flow.log_prob(sample, context.expand(sample.shape[0], -1))


class EvaluatorGraph(nn.Module):
    """``bps`` (1 or B, M), ``pose`` (B, 12) -> ``probability`` (B,), split form."""

    def __init__(self, evaluator: Evaluator) -> None:
        super().__init__()
        self.split = evaluator.split()

    def forward(self, bps: Tensor, pose: Tensor) -> Tensor:
        return torch.sigmoid(self.split(bps, pose))


class CVAESampleGraph(nn.Module):
    """``bps`` (1 or B, M), ``noise`` (B, 5) -> ``rotation`` (B, 3, 3), ``translation``
    (B, 3) [m], ``joints`` (B, 15) [rad]."""

    def __init__(self, model: CVAE) -> None:
        super().__init__()
        self.decoder = copy.deepcopy(model.decoder).eval()

    def forward(self, bps: Tensor, noise: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        joints, rot6d, translation = self.decoder(noise, bps.expand(noise.shape[0], -1))
        return rep.rot6d_to_matrix(rot6d), translation, joints


@dataclass(frozen=True)
class TensorSpec:
    """Name, shape (ints or dimension names) and dtype of one graph input or output."""

    name: str
    shape: tuple[int | str, ...]
    dtype: str = "float32"

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "shape": list(self.shape), "dtype": self.dtype}


@dataclass(frozen=True)
class GraphSpec:
    """One exported graph: the wrapper module and its I/O description."""

    name: str
    module: nn.Module
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]
    description: str
    make_inputs: Callable[[int, int], tuple[Tensor, ...]] | None = None
    """Custom example inputs (batch, context rows), e.g. on-model grasps for a density."""

    @property
    def file(self) -> str:
        return f"{self.name}.onnx"

    def example_inputs(self, batch: int, *, context_rows: int = 1) -> tuple[Tensor, ...]:
        """Deterministic example tensors (``context_batch`` dims get ``context_rows``)."""
        if self.make_inputs is not None:
            return self.make_inputs(batch, context_rows)
        generator = torch.Generator().manual_seed(batch)
        tensors = []
        for spec in self.inputs:
            shape = [
                batch if d == BATCH else context_rows if d == CONTEXT_BATCH else int(d)
                for d in spec.shape
            ]
            tensor = torch.randn(shape, generator=generator)
            if spec.name == "bps":  # distances are positive, ~0.1 m
                tensor = 0.1 + 0.05 * tensor.abs()
            tensors.append(tensor)
        return tuple(tensors)


def _spec(name: str, *shape: int | str) -> TensorSpec:
    return TensorSpec(name, tuple(shape))


ContextMaker = Callable[[int, torch.Generator], Tensor]
"""(rows, generator) -> (rows, C) example contexts for a flow graph's parity check."""


def _normal_context(context_dim: int) -> ContextMaker:
    """N(0, I) contexts: what a latent z looks like (the Grasp Flow of the lvm)."""

    def make(rows: int, generator: torch.Generator) -> Tensor:
        return torch.randn(rows, context_dim, generator=generator)

    return make


def _feature_context(extractor: nn.Module, bps_size: int) -> ContextMaker:
    """Cloud features of BPS-like inputs (positive distances ~0.1 m): a trained flow's
    coupling scales can overflow float32 far off its features, where torch and onnxruntime
    then disagree on which sample becomes inf; real contexts keep the check meaningful."""

    def make(rows: int, generator: torch.Generator) -> Tensor:
        bps = 0.1 + 0.05 * torch.randn(rows, bps_size, generator=generator).abs()
        was_training = extractor.training
        extractor.eval()
        try:
            with torch.no_grad():
                feature: Tensor = extractor(bps)
        finally:
            extractor.train(was_training)
        return feature

    return make


def _sample_spec(
    name: str,
    flow: ConditionalGlow,
    context: ContextMaker,
    specs: tuple[tuple[TensorSpec, ...], tuple[TensorSpec, ...]],
    description: str,
) -> GraphSpec:
    """A flow sampling graph checked on ``context`` and N(0, I) noise."""

    def make_inputs(batch: int, context_rows: int) -> tuple[Tensor, ...]:
        generator = torch.Generator().manual_seed(batch)
        return context(context_rows, generator), torch.randn(batch, flow.dim, generator=generator)

    return GraphSpec(name, FlowSampleGraph(flow), specs[0], specs[1], description, make_inputs)


def _density_spec(
    flow: ConditionalGlow, context_dim: int, description: str, context: ContextMaker | None = None
) -> GraphSpec:
    """The density graph, checked on the flow's own samples: random vectors are far off the
    data (the zero pad has a near-zero ActNorm std), where log-densities overflow."""
    module = FlowLogProbGraph(flow)
    make_context = context or _normal_context(context_dim)

    def make_inputs(batch: int, context_rows: int) -> tuple[Tensor, ...]:
        generator = torch.Generator().manual_seed(batch)
        context = make_context(context_rows, generator)
        noise = torch.randn(batch, flow.dim, generator=generator)
        with torch.no_grad():
            sample, _ = module.flow.sample_from_noise(noise, context.expand(batch, -1))
        return context, sample

    return GraphSpec(
        "grasp_log_prob",
        module,
        (_spec("context", CONTEXT_BATCH, context_dim), _spec("grasp", BATCH, flow.dim)),
        (_spec("log_prob", BATCH),),
        description,
        make_inputs,
    )


def graph_specs(model: AnyModel, evaluator: Evaluator | None = None) -> list[GraphSpec]:
    """The graphs the service runs for ``model`` (plus ``evaluator`` if given)."""
    specs: list[GraphSpec] = []
    if isinstance(model, FFHFlowLVM | FFHFlowCNF):
        m, f = model.config.extractor.bps_size, model.config.extractor.feature_dim
        specs.append(
            GraphSpec(
                "encoder",
                EncoderGraph(model.extractor),
                (_spec("bps", BATCH, m),),
                (_spec("feature", BATCH, f),),
                "BPS distances [m] -> cloud feature (once per request)",
            )
        )
    if isinstance(model, FFHFlowLVM):
        latent, d = model.config.latent_dim, model.param.flow_dim
        f = model.config.extractor.feature_dim
        features = _feature_context(model.extractor, model.config.extractor.bps_size)
        specs += [
            _sample_spec(
                "prior_sample",
                model.prior_flow,
                features,
                (
                    (_spec("context", CONTEXT_BATCH, f), _spec("noise", BATCH, latent)),
                    (_spec("latent", BATCH, latent), _spec("log_prob", BATCH)),
                ),
                "Prior Flow: feature + N(0, I) noise -> latent z and log p(z | x)",
            ),
            GraphSpec(
                "grasp_sample",
                FlowSampleGraph(model.grasp_flow),
                (_spec("context", CONTEXT_BATCH, latent), _spec("noise", BATCH, d)),
                (_spec("grasp", BATCH, d), _spec("log_prob", BATCH)),
                "Grasp Flow: latent + N(0, I) noise -> encoded grasp and log p(g | z)",
            ),
            _density_spec(
                model.grasp_flow,
                latent,
                "Grasp Flow density: log p(g | z) of given encoded grasps",
            ),
        ]
    elif isinstance(model, FFHFlowCNF):
        f, d = model.config.extractor.feature_dim, model.param.flow_dim
        features = _feature_context(model.extractor, model.config.extractor.bps_size)
        specs += [
            _sample_spec(
                "grasp_sample",
                model.flow,
                features,
                (
                    (_spec("context", CONTEXT_BATCH, f), _spec("noise", BATCH, d)),
                    (_spec("grasp", BATCH, d), _spec("log_prob", BATCH)),
                ),
                "cnf flow: feature + N(0, I) noise -> grasp vector and log p(g | x)",
            ),
            _density_spec(
                model.flow, f, "cnf density: log p(g | x) of given grasp vectors", features
            ),
        ]
    elif isinstance(model, CVAE):
        m, z = model.config.bps_size, model.config.latent_dim
        specs.append(
            GraphSpec(
                "cvae_sample",
                CVAESampleGraph(model),
                (_spec("bps", CONTEXT_BATCH, m), _spec("noise", BATCH, z)),
                (
                    _spec("rotation", BATCH, 3, 3),
                    _spec("translation", BATCH, 3),
                    _spec("joints", BATCH, 15),
                ),
                "cVAE decoder: BPS + N(0, I) latent -> palm pose and joints",
            )
        )
    if isinstance(model, Evaluator):
        evaluator = model
    if evaluator is not None:
        specs.append(
            GraphSpec(
                "evaluator",
                EvaluatorGraph(evaluator),
                (
                    _spec("bps", CONTEXT_BATCH, evaluator.config.bps_size),
                    _spec("pose", BATCH, evaluator.net.grasp_features),
                ),
                (_spec("probability", BATCH),),
                "Evaluator (split): BPS + palm pose (R row-major, t [m]) -> p(success)",
            )
        )
    return specs


def export_graph(spec: GraphSpec, path: Path, *, opset: int = OPSET) -> None:
    """Trace ``spec.module`` to one self-contained ONNX file (TorchScript exporter).

    ``dynamo=False`` writes a single file (no ``.onnx.data`` side file) and needs no
    onnxscript (environment-notes.md, "Flows and ONNX").
    """
    spec.module.eval()
    dynamic_axes: dict[str, dict[int, str]] = {}
    for tensor in spec.inputs + spec.outputs:
        axes = {i: str(d) for i, d in enumerate(tensor.shape) if isinstance(d, str)}
        if axes:
            dynamic_axes[tensor.name] = axes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            spec.module,
            spec.example_inputs(3),
            str(path),
            input_names=[t.name for t in spec.inputs],
            output_names=[t.name for t in spec.outputs],
            dynamic_axes=dynamic_axes,
            opset_version=opset,
            dynamo=False,
            do_constant_folding=True,
        )


def graph_operators(path: Path) -> set[str]:
    """The operator types used in an ONNX file."""
    import onnx

    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    return {node.op_type for node in model.graph.node}


def check_graph(spec: GraphSpec, path: Path, *, batches: Sequence[int] = (2, 7)) -> float:
    """Check an exported graph: no random ops; onnxruntime matches torch at two batch sizes.

    Returns:
        The largest :func:`parity_error` seen (at most 1).

    Raises:
        RuntimeError: A random operator is present or outputs differ by more than
            :data:`PARITY_ATOL` + :data:`PARITY_RTOL` |value|.
    """
    import onnxruntime as ort  # type: ignore[import-untyped]

    random_ops = graph_operators(path) & RANDOM_OPS
    if random_ops:
        raise RuntimeError(f"{path.name}: random operators {sorted(random_ops)} in the graph")
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    worst = 0.0
    for batch in batches:
        for rows in sorted({1, batch}):
            inputs = spec.example_inputs(batch, context_rows=rows)
            with torch.no_grad():
                expected = spec.module(*inputs)
            expected_list = [expected] if isinstance(expected, Tensor) else list(expected)
            feeds = {t.name: x.numpy() for t, x in zip(spec.inputs, inputs, strict=True)}
            got = session.run([t.name for t in spec.outputs], feeds)
            for want, have in zip(expected_list, got, strict=True):
                worst = max(worst, parity_error(want.numpy(), have))
    if worst > 1.0:
        raise RuntimeError(
            f"{path.name}: onnxruntime differs from torch by {worst:.3g} x the tolerance"
        )
    return worst


def parity_error(want: np.ndarray, have: np.ndarray) -> float:
    """Largest ``|want - have| / (atol + rtol |want|)``; at most 1 means within tolerance."""
    bound = PARITY_ATOL + PARITY_RTOL * np.abs(want)
    return float((np.abs(want - have) / bound).max(initial=0.0))


def model_type(model: AnyModel) -> str:
    """``ffhflow-lvm``, ``ffhflow-cnf``, ``ffhnet-cvae`` or ``ffhnet-evaluator``."""
    return {
        FFHFlowLVM: "ffhflow-lvm",
        FFHFlowCNF: "ffhflow-cnf",
        CVAE: "ffhnet-cvae",
        Evaluator: "ffhnet-evaluator",
    }[type(model)]


def _model_entry(model: AnyModel, checkpoint: Checkpoint) -> dict[str, Any]:
    return {
        "type": model_type(model),
        "size": model.config.size,
        "config": config_to_dict(model.config),
        "parameters": count_parameters(model),
        "parameters_by_module": {
            name: count_parameters(child) for name, child in model.named_children()
        },
        "step": checkpoint.step,
    }


def _provenance(metadata: dict[str, Any]) -> dict[str, Any]:
    keys = ("data_id", "data_commit", "code_commit")
    entry: dict[str, Any] = {key: metadata.get(key) for key in keys}
    entry["placeholder"] = any(entry[key] is None for key in keys)
    return entry


def evaluator_pose_layout(joints: bool) -> str:
    """The manifest's description of the evaluator's ``pose`` input."""
    layout = "rotation row-major (9) then translation [m] (3), object-centroid frame"
    return layout + (", then the 15 joints [rad] in hand.joint_names order" if joints else "")


def build_manifest(
    *,
    checkpoint: Checkpoint,
    evaluator: Checkpoint | None,
    specs: Sequence[GraphSpec],
    out_dir: Path,
    opset: int,
    epsilon: float | None,
    calibration: dict[str, Any] | None,
) -> dict[str, Any]:
    """The manifest dict (``files`` holds the sha256 of every file already in ``out_dir``)."""
    model = checkpoint.model
    meta = checkpoint.metadata
    param = getattr(model, "param", None)
    joint_names = list(param.joint_names) if param is not None else None
    manifest: dict[str, Any] = {
        "schema_version": MANIFEST_SCHEMA_VERSION,
        "name": out_dir.parent.name,
        "version": out_dir.name,
        "created_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "exporter": {"torch": torch.__version__, "opset": opset, "dynamo": False},
        "model": _model_entry(model, checkpoint),
        "evaluator": None if evaluator is None else _model_entry(evaluator.model, evaluator),
        "graphs": {
            spec.name: {
                "file": spec.file,
                "description": spec.description,
                "inputs": [t.to_dict() for t in spec.inputs],
                "outputs": [t.to_dict() for t in spec.outputs],
            }
            for spec in specs
        },
        "noise": {
            "distribution": "standard_normal",
            "dtype": "float32",
            "inputs": [
                f"{s.name}.noise" for s in specs if any(t.name == "noise" for t in s.inputs)
            ],
            "note": "one independent row per sample (ffhflow-method.md section 14, #3)",
        },
        "grasp_parameterisation": None if param is None else param.to_dict(),
        "evaluator_input": {
            "pose": evaluator_pose_layout(
                evaluator is not None
                and isinstance(evaluator.model, Evaluator)
                and evaluator.model.config.joints
            ),
            "bps": "the same BPS feature the encoder reads",
        },
        "bps": {
            "file": BASIS_FILE,
            "sha256": sha256_file(out_dir / BASIS_FILE),
            "num_points": int(checkpoint.basis.shape[0]),
            "radius_m": meta.get("bps_radius"),
            "seed": meta.get("bps_seed"),
            "voxel_size": meta.get("bps_voxel_size"),
            "centring": "cloud mean subtracted before encoding",
            "dtype": "float32",
        },
        "hand": {"id": HAND_ID, "joint_names": joint_names},
        "training": _provenance(meta),
        "evaluator_training": None if evaluator is None else _provenance(evaluator.metadata),
        "ranking": {
            "epsilon": EPSILON_PLACEHOLDER if epsilon is None else float(epsilon),
            "placeholder": epsilon is None,
            "normalisation": "min-max of log p(g | z) over the sampled batch",
            "formula": "score = epsilon * evaluator + (1 - epsilon) * norm(log p(g | z))",
        },
        "uncertainty": calibration
        or {
            "placeholder": True,
            "percentiles": list(UNCERTAINTY_PERCENTILES),
            "object_log_prob": None,
            "view_log_prob": None,
            "note": "fill from in-distribution validation views after training",
        },
    }
    manifest["files"] = _file_hashes(out_dir)
    return manifest


def _matching_evaluator(
    evaluator_checkpoint: str | Path | Checkpoint, basis: np.ndarray, voxel_size: float | None
) -> Checkpoint:
    """The evaluator checkpoint, refused unless it is one and learnt on the generator's BPS
    features (the same basis and voxel size: one encoding per request feeds both)."""
    evaluator = (
        evaluator_checkpoint
        if isinstance(evaluator_checkpoint, Checkpoint)
        else load_checkpoint(evaluator_checkpoint)
    )
    if not isinstance(evaluator.model, Evaluator):
        raise ValueError("evaluator_checkpoint: not an evaluator checkpoint")
    _check_same_bps(
        evaluator, basis, voxel_size, field="evaluator_checkpoint", other="the generator"
    )
    return evaluator


def _check_same_bps(
    checkpoint: Checkpoint, basis: np.ndarray, voxel_size: float | None, *, field: str, other: str
) -> None:
    """Refuse ``checkpoint`` unless it was learnt on ``basis`` with ``voxel_size``, the BPS
    features of ``other`` (one encoding per request feeds generator and evaluator)."""
    if not np.array_equal(checkpoint.basis, basis):
        raise ValueError(f"{field}: trained on a different BPS basis than {other}")
    trained_with = checkpoint.metadata.get("bps_voxel_size")
    if trained_with != voxel_size:
        raise ValueError(
            f"{field}: trained with BPS voxel size {trained_with}, {other} with {voxel_size}"
        )


def export_model(
    checkpoint: str | Path | Checkpoint,
    out_dir: str | Path,
    *,
    evaluator_checkpoint: str | Path | Checkpoint | None = None,
    epsilon: float | None = None,
    calibration: dict[str, Any] | None = None,
    opset: int = OPSET,
    overwrite: bool = False,
    verify: bool = True,
) -> dict[str, Any]:
    """Write ONNX graphs, ``bps_basis.npy`` and ``manifest.json`` into ``out_dir``.

    Arguments:
        checkpoint: A :func:`~service.training.models.save_checkpoint` file (or loaded).
        out_dir: ``model_store/<name>/<version>``; name and version are read from the path.
        evaluator_checkpoint: Optional evaluator exported beside a generator; it must have
            been trained on the same BPS basis.
        epsilon: Ranking weight; ``None`` writes a marked placeholder.
        calibration: Uncertainty percentiles block; ``None`` writes a marked placeholder.
        opset: ONNX opset.
        overwrite: Replace an existing ``out_dir``.
        verify: Check each graph with onnxruntime at two batch sizes (needs onnxruntime).

    Returns:
        The manifest written.

    Raises:
        FileExistsError: ``out_dir`` exists and ``overwrite`` is false.
        ValueError: The evaluator's basis differs from the generator's.
        RuntimeError: A graph fails verification.
    """
    ckpt = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
    evaluator: Checkpoint | None = None
    evaluator_model: Evaluator | None = None
    if evaluator_checkpoint is not None:
        evaluator = _matching_evaluator(
            evaluator_checkpoint, ckpt.basis, ckpt.metadata.get("bps_voxel_size")
        )
        assert isinstance(evaluator.model, Evaluator)
        evaluator_model = evaluator.model
    if ckpt.basis.shape != (bps_size(ckpt.model.config), 3):
        raise ValueError("checkpoint: basis does not match the model's bps_size")
    out = Path(out_dir)
    if out.exists():
        if not overwrite:
            raise FileExistsError(f"{out} exists (pass overwrite=True / --force)")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    ckpt.model.eval()
    specs = graph_specs(ckpt.model, evaluator_model)
    save_basis(ckpt.basis, out / BASIS_FILE)
    for spec in specs:
        export_graph(spec, out / spec.file, opset=opset)
        if verify:
            check_graph(spec, out / spec.file)
    manifest = build_manifest(
        checkpoint=ckpt,
        evaluator=evaluator,
        specs=specs,
        out_dir=out,
        opset=opset,
        epsilon=epsilon,
        calibration=calibration,
    )
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def _checked_source(source: Path, out: Path) -> dict[str, Any]:
    """The manifest of ``source``, a model version that a new one ``out`` is derived from,
    once every file it lists matches its sha256 (so what is copied is what was verified)."""
    if out.resolve() == source.resolve():
        raise ValueError("out_dir: must differ from the source version")
    manifest: dict[str, Any] = json.loads((source / MANIFEST_FILE).read_text())
    for name, digest in manifest["files"].items():
        if sha256_file(source / name) != digest:
            raise ValueError(f"source_dir: {source / name} does not match its manifest sha256")
    return manifest


def _file_hashes(out: Path) -> dict[str, str]:
    return {
        path.name: sha256_file(path)
        for path in sorted(out.iterdir())
        if path.is_file() and path.name != MANIFEST_FILE
    }


def replace_evaluator(
    evaluator_checkpoint: str | Path | Checkpoint,
    source_dir: str | Path,
    out_dir: str | Path,
    *,
    epsilon: float | None = None,
    opset: int = OPSET,
    overwrite: bool = False,
    verify: bool = True,
) -> dict[str, Any]:
    """A new model version: the generator graphs of ``source_dir`` unchanged, a new evaluator.

    For an evaluator retrained on new data (e.g. on-policy grasps) beside a generator whose
    training checkpoint need not be at hand: the generator's files are copied byte for byte
    (their sha256 checked against the source manifest first), the evaluator graph is
    exported (and verified) from ``evaluator_checkpoint``, and the manifest is the source's
    with the evaluator's entries, the file hashes and ``derived_from`` replaced. The
    uncertainty calibration (the flows') is kept; the ranking weight is ``epsilon`` or a
    marked placeholder, since the one tuned for the old evaluator need not fit the new.

    Raises:
        FileExistsError: ``out_dir`` exists and ``overwrite`` is false.
        ValueError: Not an evaluator checkpoint; a source file fails its checksum; another
            BPS basis or voxel size than the source's generator; ``out_dir`` is the source.
        RuntimeError: The evaluator graph fails verification.
    """
    source, out = Path(source_dir), Path(out_dir)
    manifest = _checked_source(source, out)
    basis = np.load(source / BASIS_FILE, allow_pickle=False)
    evaluator = _matching_evaluator(evaluator_checkpoint, basis, manifest["bps"].get("voxel_size"))
    assert isinstance(evaluator.model, Evaluator)
    if out.exists():
        if not overwrite:
            raise FileExistsError(f"{out} exists (pass overwrite=True / --force)")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (spec,) = graph_specs(evaluator.model)
    for name in manifest["files"]:
        if name != spec.file:
            shutil.copyfile(source / name, out / name)
    export_graph(spec, out / spec.file, opset=opset)
    if verify:
        check_graph(spec, out / spec.file)
    source_sha = sha256_file(source / MANIFEST_FILE)
    manifest.update(
        name=out.parent.name,
        version=out.name,
        created_utc=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        evaluator=_model_entry(evaluator.model, evaluator),
        evaluator_training=_provenance(evaluator.metadata),
        derived_from={
            "version": f"{source.parent.name}/{source.name}",
            "manifest_sha256": source_sha,
            "replaced": ["evaluator"],
        },
    )
    manifest["exporter"]["evaluator"] = {"torch": torch.__version__, "opset": opset}
    manifest["graphs"][spec.name] = {
        "file": spec.file,
        "description": spec.description,
        "inputs": [t.to_dict() for t in spec.inputs],
        "outputs": [t.to_dict() for t in spec.outputs],
    }
    manifest["evaluator_input"]["pose"] = evaluator_pose_layout(evaluator.model.config.joints)
    manifest["ranking"].update(
        epsilon=EPSILON_PLACEHOLDER if epsilon is None else float(epsilon),
        placeholder=epsilon is None,
    )
    manifest["files"] = _file_hashes(out)
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def replace_generator(
    checkpoint: str | Path | Checkpoint,
    source_dir: str | Path,
    out_dir: str | Path,
    *,
    epsilon: float | None = None,
    calibration: dict[str, Any] | None = None,
    opset: int = OPSET,
    overwrite: bool = False,
    verify: bool = True,
) -> dict[str, Any]:
    """A new model version: ``checkpoint``'s generator graphs, ``source_dir``'s evaluator.

    The mirror of :func:`replace_evaluator`, for a generator retrained (e.g. on other labels)
    beside an evaluator whose checkpoint need not be at hand: the generator is exported (and
    verified) as by :func:`export_model`, the source's evaluator graph is copied byte for
    byte (its sha256 checked against the source manifest first) with its manifest entries,
    and ``derived_from`` names the source. The uncertainty calibration describes the flows,
    so it is ``calibration`` or a marked placeholder (run ``ffhflow calibrate``); likewise
    ``epsilon``. The source's ``sampling`` block is not carried over: it was chosen for the
    old generator.

    Raises:
        FileExistsError: ``out_dir`` exists and ``overwrite`` is false.
        ValueError: The source has no evaluator or a file fails its checksum; the checkpoint
            is of another model type, BPS basis or voxel size than the source; ``out_dir``
            is the source.
        RuntimeError: A generator graph fails verification.
    """
    source, out = Path(source_dir), Path(out_dir)
    old = _checked_source(source, out)
    if old.get("evaluator") is None or "evaluator" not in old["graphs"]:
        raise ValueError(f"source_dir: {source} has no evaluator to keep")
    ckpt = checkpoint if isinstance(checkpoint, Checkpoint) else load_checkpoint(checkpoint)
    if model_type(ckpt.model) != old["model"]["type"]:
        raise ValueError(
            f"checkpoint: a {model_type(ckpt.model)} model, the source is {old['model']['type']}"
        )
    basis = np.load(source / BASIS_FILE, allow_pickle=False)
    voxel_size = old["bps"].get("voxel_size")
    _check_same_bps(ckpt, basis, voxel_size, field="checkpoint", other="the source's evaluator")
    manifest = export_model(
        ckpt,
        out,
        epsilon=epsilon,
        calibration=calibration,
        opset=opset,
        overwrite=overwrite,
        verify=verify,
    )
    graph = old["graphs"]["evaluator"]
    shutil.copyfile(source / graph["file"], out / graph["file"])
    manifest["graphs"]["evaluator"] = graph
    for key in ("evaluator", "evaluator_training", "evaluator_input"):
        manifest[key] = old[key]
    manifest["exporter"]["evaluator"] = old["exporter"].get(
        "evaluator", {"torch": old["exporter"]["torch"], "opset": old["exporter"]["opset"]}
    )
    manifest["derived_from"] = {
        "version": f"{source.parent.name}/{source.name}",
        "manifest_sha256": sha256_file(source / MANIFEST_FILE),
        "replaced": sorted(name for name in manifest["graphs"] if name != "evaluator"),
    }
    manifest["files"] = _file_hashes(out)
    (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest
