"""``ModelManifest``: the validated form of an exported ``manifest.json``.

The exporter (:mod:`service.training.export`, ``build_manifest``) writes the file; this module
reads it back without torch and checks what the runtime relies on: the schema version, the
graphs the model kind needs with their input and output specs, the grasp parameterisation,
the BPS basis file, the ranking weight, the uncertainty calibration and a sha256 per file.
Descriptive keys the runtime does not read are kept as plain data (``extra="allow"``) so that
additive exporter changes within one schema version do not break loading.

Uncertainty calibration (the ``uncertainty`` block, ffhflow-method.md section 9): when not a
placeholder, ``object_log_prob`` (and optionally ``view_log_prob``) hold the values of the
log-density at the listed ``percentiles`` over in-distribution validation views, in the same
order (non-decreasing). ``ood_threshold_percentile`` (default 5) sets the OOD flag.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from service.errors import InvalidInput
from service.pipeline.decoding import GraspParameterisation

SCHEMA_VERSION = 1
"""The manifest ``schema_version`` this runtime reads."""
MANIFEST_FILE = "manifest.json"
DEFAULT_OOD_THRESHOLD_PERCENTILE = 5.0
"""Below this percentile of in-distribution objects a cloud is flagged out of distribution
(our choice, ffhflow-method.md section 9: the threshold is not published)."""

BATCH = "batch"
CONTEXT_BATCH = "context_batch"
"""Dimension names: ``batch`` rows, or 1 or ``batch`` rows (broadcast) for ``context_batch``."""

ModelKind = Literal["lvm", "cnf", "cvae", "evaluator"]
_MODEL_TYPES: dict[str, ModelKind] = {
    "ffhflow-lvm": "lvm",
    "ffhflow-cnf": "cnf",
    "ffhnet-cvae": "cvae",
    "ffhnet-evaluator": "evaluator",
}
REQUIRED_GRAPHS: dict[ModelKind, tuple[str, ...]] = {
    "lvm": ("encoder", "prior_sample", "grasp_sample", "grasp_log_prob"),
    "cnf": ("encoder", "grasp_sample", "grasp_log_prob"),
    "cvae": ("cvae_sample",),
    "evaluator": ("evaluator",),
}
"""Graphs each model kind must ship (the evaluator is optional beside a generator)."""
_SHA256 = re.compile(r"^[0-9a-f]{64}$")
_FILE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")


class _Block(BaseModel):
    model_config = ConfigDict(extra="allow", frozen=True)


def _check_file_name(value: str) -> str:
    """A plain file name inside the version folder (no separators, no ``..``)."""
    if not _FILE_NAME.fullmatch(value) or ".." in value:
        raise ValueError(f"{value!r} is not a plain file name inside the model folder")
    return value


class TensorSpec(_Block):
    """One graph input or output: name, shape (ints or dimension names), dtype."""

    name: str
    shape: tuple[int | str, ...]
    dtype: Literal["float32"] = "float32"

    @field_validator("shape")
    @classmethod
    def _dims(cls, shape: tuple[int | str, ...]) -> tuple[int | str, ...]:
        for dim in shape:
            if isinstance(dim, int) and dim < 1:
                raise ValueError(f"dimension {dim} must be positive")
            if isinstance(dim, str) and dim not in (BATCH, CONTEXT_BATCH):
                raise ValueError(f"unknown dimension name {dim!r}")
        return shape


class GraphEntry(_Block):
    """One exported ONNX graph."""

    file: str
    description: str = ""
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]

    @field_validator("file")
    @classmethod
    def _plain_file(cls, value: str) -> str:
        return _check_file_name(value)

    def input(self, name: str) -> TensorSpec:
        """The input spec called ``name``."""
        for spec in self.inputs:
            if spec.name == name:
                return spec
        raise KeyError(name)

    def output(self, name: str) -> TensorSpec:
        """The output spec called ``name``."""
        for spec in self.outputs:
            if spec.name == name:
                return spec
        raise KeyError(name)

    def width(self, name: str) -> int:
        """The fixed last dimension of input or output ``name``."""
        names = {s.name: s for s in (*self.inputs, *self.outputs)}
        last = names[name].shape[-1]
        if not isinstance(last, int):
            raise ValueError(f"{name}: last dimension is not fixed")
        return last


class ModelEntry(_Block):
    """What was exported: ``type`` (e.g. ``ffhflow-lvm``), size label and config."""

    type: str
    size: str = ""
    config: dict[str, Any] = Field(default_factory=dict)
    parameters: int | None = None
    step: int | None = None

    @field_validator("type")
    @classmethod
    def _known(cls, value: str) -> str:
        if value not in _MODEL_TYPES:
            raise ValueError(f"unknown model type {value!r}, expected one of {list(_MODEL_TYPES)}")
        return value

    @property
    def kind(self) -> ModelKind:
        """``lvm``, ``cnf``, ``cvae`` or ``evaluator``."""
        return _MODEL_TYPES[self.type]


class BpsEntry(_Block):
    """The BPS basis file the model was trained with."""

    file: str
    sha256: str
    num_points: int = Field(ge=1)
    radius_m: float | None = None
    seed: int | None = None
    voxel_size: float | None = Field(None, gt=0.0)
    """[m] voxel reduction the model was trained with before encoding (None = exact)."""

    @field_validator("file")
    @classmethod
    def _plain_file(cls, value: str) -> str:
        return _check_file_name(value)


class HandEntry(_Block):
    """The hand: its id and the joint order of the model."""

    id: str
    joint_names: tuple[str, ...] | None = None


class ClosingEntry(_Block):
    """The closing check of the served order (:mod:`service.pipeline.closing`): among the
    collision-free grasps, those whose closing fingers touch the observed cloud with at
    least ``min_fingers`` fingers, and whose grasp centre is at most ``reach_margin_m``
    above the highest observed point (null: no reach test), come first."""

    min_fingers: int = Field(ge=0, le=5)
    reach_margin_m: float | None = Field(default=0.01, ge=-0.1, le=0.1)


class BackoffEntry(_Block):
    """The back-off of colliding samples (:mod:`service.pipeline.backoff`): each sample in
    collision is moved back along its approach axis in steps of ``step_m`` up to ``max_m``
    and served from its first collision-free placement (absent: colliding samples stay)."""

    step_m: float = Field(gt=0.0, le=0.05)
    max_m: float = Field(gt=0.0, le=0.1)

    @model_validator(mode="after")
    def _step_within_max(self) -> BackoffEntry:
        if self.step_m > self.max_m:
            raise ValueError(f"step_m {self.step_m} is larger than max_m {self.max_m}")
        return self


class ViewRankerEntry(_Block):
    """The learned order of a view's collision-free grasps (``service.pipeline.view_ranking``):
    the graph that scores them, the feature names in its input's column order, and how it
    was fitted (``service.training.view_ranker``)."""

    graph: str
    features: tuple[str, ...]
    hidden: int = Field(ge=0)
    l2: float = Field(ge=0.0)
    steps: int = Field(ge=1)
    lr: float = Field(gt=0.0)
    seed: int
    members: int = Field(default=1, ge=1)
    """Networks averaged (seeds ``seed`` to ``seed + members - 1``); 1 in older manifests."""
    training: dict[str, Any] = Field(default_factory=dict)


class RankingEntry(_Block):
    """score = epsilon * evaluator + (1 - epsilon) * minmax(log p(g | z)); with ``closing``
    the grasps that pass the closing check are served ahead of the others (absent from
    older manifests: the score order alone); with ``view_ranker`` (which needs ``closing``)
    the checked grasps are served in the view ranker's order instead; with ``backoff``
    colliding samples are first backed off until free, when a scene is given."""

    epsilon: float = Field(ge=0.0, le=1.0)
    placeholder: bool = False
    closing: ClosingEntry | None = None
    view_ranker: ViewRankerEntry | None = None
    backoff: BackoffEntry | None = None


class SamplingEntry(_Block):
    """Temperatures of the flows' base noise at generate time: each standard-normal noise row
    is multiplied by its temperature before the flow maps it (1.0 = the trained
    distribution; below 1 = samples nearer each flow's modes, fewer in its tails). The
    log-densities the flows return stay exact for the samples they produce. Absent from
    older manifests: 1.0 and 1.0."""

    prior_temperature: float = Field(default=1.0, gt=0.0, le=2.0)
    """Scale of the Prior Flow's noise (``prior_sample.noise``): the spread over latents; for
    the cVAE, of its N(0, I) latent (``cvae_sample.noise``)."""
    grasp_temperature: float = Field(default=1.0, gt=0.0, le=2.0)
    """Scale of the Grasp Flow's noise (``grasp_sample.noise``): the spread of the grasps
    decoded from one latent (lvm) or the whole spread (cnf); unused by the cVAE."""

    @property
    def is_default(self) -> bool:
        return self.prior_temperature == 1.0 and self.grasp_temperature == 1.0


def _check_percentiles(percentiles: tuple[float, ...]) -> None:
    """A calibration curve's percentiles increase strictly within [0, 100]."""
    if any(not 0.0 <= p <= 100.0 for p in percentiles) or any(
        b <= a for a, b in zip(percentiles, percentiles[1:], strict=False)
    ):
        raise ValueError("percentiles: must increase strictly within [0, 100]")


class ShapeBankEntry(_Block):
    """The shape bank (``service.pipeline.novelty``): its file, the familiar views' distances
    [m] at ``percentiles`` (non-decreasing), the percentile above which a shape is flagged
    novel, and how it was built (``service.training.shape_bank``)."""

    file: str
    dims: int = Field(ge=1)
    views: int = Field(ge=1)
    objects: int = Field(ge=2)
    percentiles: tuple[float, ...]
    distance_m: tuple[float, ...]
    ood_threshold_percentile: float = Field(95.0, ge=0.0, le=100.0)
    training: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _curve(self) -> ShapeBankEntry:
        _check_file_name(self.file)
        percentiles, values = self.percentiles, self.distance_m
        if not percentiles or len(values) != len(percentiles):
            raise ValueError("distance_m: needs one value per percentile, at least one")
        _check_percentiles(percentiles)
        if any(not v >= 0.0 for v in values) or any(
            b < a for a, b in zip(values, values[1:], strict=False)
        ):
            raise ValueError("distance_m: must be >= 0 and not decrease with the percentile")
        return self


class UncertaintyEntry(_Block):
    """Percentiles of the log-densities on in-distribution validation views (and optionally
    the shape bank, which sets the OOD flag when present)."""

    placeholder: bool = True
    percentiles: tuple[float, ...] = ()
    object_log_prob: tuple[float, ...] | None = None
    view_log_prob: tuple[float, ...] | None = None
    ood_threshold_percentile: float = Field(DEFAULT_OOD_THRESHOLD_PERCENTILE, ge=0.0, le=100.0)
    shape_bank: ShapeBankEntry | None = None

    @model_validator(mode="after")
    def _curves(self) -> UncertaintyEntry:
        percentiles = self.percentiles
        _check_percentiles(percentiles)
        for name in ("object_log_prob", "view_log_prob"):
            values = getattr(self, name)
            if values is None:
                continue
            if len(values) != len(percentiles):
                raise ValueError(f"{name}: needs one value per percentile ({len(percentiles)})")
            if any(b < a for a, b in zip(values, values[1:], strict=False)):
                raise ValueError(f"{name}: values must not decrease with the percentile")
        return self

    @property
    def object_calibrated(self) -> bool:
        """True when an object log-likelihood curve is present (and not a placeholder)."""
        return not self.placeholder and bool(self.object_log_prob) and len(self.percentiles) > 0


class ModelManifest(_Block):
    """The validated ``manifest.json`` of one model version (schema version 1)."""

    schema_version: int
    name: str
    version: str
    created_utc: str | None = None
    exporter: dict[str, Any] = Field(default_factory=dict)
    model: ModelEntry
    evaluator: ModelEntry | None = None
    graphs: dict[str, GraphEntry]
    noise: dict[str, Any] = Field(default_factory=dict)
    grasp_parameterisation: dict[str, Any] | None = None
    bps: BpsEntry
    hand: HandEntry
    training: dict[str, Any] | None = None
    ranking: RankingEntry
    sampling: SamplingEntry = SamplingEntry()
    uncertainty: UncertaintyEntry = UncertaintyEntry()
    files: dict[str, str]

    @field_validator("schema_version")
    @classmethod
    def _schema(cls, value: int) -> int:
        if value != SCHEMA_VERSION:
            raise ValueError(
                f"schema_version {value} is not supported (this runtime reads {SCHEMA_VERSION})"
            )
        return value

    @field_validator("files")
    @classmethod
    def _hashes(cls, files: dict[str, str]) -> dict[str, str]:
        for name, digest in files.items():
            _check_file_name(name)
            if not _SHA256.fullmatch(digest):
                raise ValueError(f"{name}: sha256 must be 64 lowercase hex digits")
        return files

    @model_validator(mode="after")
    def _consistent(self) -> ModelManifest:
        kind = self.model.kind
        missing = [g for g in REQUIRED_GRAPHS[kind] if g not in self.graphs]
        if missing:
            raise ValueError(f"graphs: a {self.model.type} model needs {missing}")
        for name, graph in self.graphs.items():
            if graph.file not in self.files:
                raise ValueError(f"graphs.{name}: {graph.file} has no sha256 in files")
        if self.bps.file not in self.files:
            raise ValueError(f"bps: {self.bps.file} has no sha256 in files")
        if self.files[self.bps.file] != self.bps.sha256:
            raise ValueError(f"bps: sha256 of {self.bps.file} differs from files")
        if kind in ("lvm", "cnf"):
            if self.grasp_parameterisation is None:
                raise ValueError(f"grasp_parameterisation: required for a {kind} model")
            param = self.parameterisation()
            for graph_name in ("grasp_sample", "grasp_log_prob"):
                if self.graphs[graph_name].width("grasp") != param.flow_dim:
                    raise ValueError(
                        f"graphs.{graph_name}.grasp: width differs from the parameterisation's "
                        f"flow_dim {param.flow_dim}"
                    )
            if self.graphs["encoder"].width("bps") != self.bps.num_points:
                raise ValueError("graphs.encoder.bps: width differs from bps.num_points")
            chain = [("grasp_log_prob.context", "grasp_sample.context")]
            if kind == "lvm":
                chain += [
                    ("prior_sample.context", "encoder.feature"),
                    ("grasp_sample.context", "prior_sample.latent"),
                ]
            else:
                chain += [("grasp_sample.context", "encoder.feature")]
            for a, b in chain:
                (ga, ta), (gb, tb) = a.split("."), b.split(".")
                if self.graphs[ga].width(ta) != self.graphs[gb].width(tb):
                    raise ValueError(f"graphs.{a}: width differs from graphs.{b}")
        bank = self.uncertainty.shape_bank
        if bank is not None and bank.file not in self.files:
            raise ValueError(f"uncertainty.shape_bank: {bank.file} has no sha256 in files")
        ranker = self.ranking.view_ranker
        if ranker is not None:
            if self.ranking.closing is None:
                raise ValueError(
                    "ranking.view_ranker: needs ranking.closing (it reads its verdict)"
                )
            if "evaluator" not in self.graphs:
                raise ValueError("ranking.view_ranker: needs an evaluator (it reads its logit)")
            if ranker.graph not in self.graphs:
                raise ValueError(f"ranking.view_ranker.graph: no graph {ranker.graph!r}")
            if self.graphs[ranker.graph].width("features") != len(ranker.features):
                raise ValueError(
                    "ranking.view_ranker.features: their number differs from the graph's width"
                )
        if "evaluator" in self.graphs:
            evaluator = self.graphs["evaluator"]
            if evaluator.width("bps") != self.bps.num_points:
                raise ValueError("graphs.evaluator.bps: width differs from bps.num_points")
            if evaluator.width("pose") not in (12, 27):
                raise ValueError(
                    "graphs.evaluator.pose: expected 12 values (R row-major, t) or 27 (then "
                    "the 15 joints)"
                )
        return self

    @property
    def kind(self) -> ModelKind:
        """``lvm``, ``cnf``, ``cvae`` or ``evaluator``."""
        return self.model.kind

    @property
    def has_evaluator(self) -> bool:
        """True when an evaluator graph ships beside the generator."""
        return "evaluator" in self.graphs

    def parameterisation(self) -> GraspParameterisation:
        """The grasp parameterisation of the flow vectors.

        Raises:
            InvalidInput: The model has none (cVAE, evaluator) or it is malformed.
        """
        if self.grasp_parameterisation is None:
            raise InvalidInput(
                "grasp_parameterisation: missing from the manifest", field="grasp_parameterisation"
            )
        try:
            return GraspParameterisation.from_dict(self.grasp_parameterisation)
        except (KeyError, TypeError, ValueError) as error:
            raise InvalidInput(
                f"grasp_parameterisation: {error}", field="grasp_parameterisation"
            ) from error

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The joint order of the decoded grasps."""
        if self.grasp_parameterisation is not None:
            return self.parameterisation().joint_names
        if self.hand.joint_names is not None:
            return self.hand.joint_names
        from service.hand.joints import JOINT_NAMES_15

        return JOINT_NAMES_15


def parse_manifest(data: object) -> ModelManifest:
    """Validate a decoded ``manifest.json``.

    Raises:
        InvalidInput: Not a mapping, an unsupported schema version or any schema violation;
            the message starts with ``manifest.json:`` and names the key at fault.
    """
    if not isinstance(data, dict):
        raise InvalidInput(f"{MANIFEST_FILE}: expected a JSON object", field=MANIFEST_FILE)
    try:
        return ModelManifest.model_validate(data)
    except ValidationError as error:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '(root)'}: {e['msg']}" for e in error.errors()
        )
        raise InvalidInput(f"{MANIFEST_FILE}: {problems}", field=MANIFEST_FILE) from error


def load_manifest(directory: str | Path) -> ModelManifest:
    """Read and validate ``directory/manifest.json``.

    Raises:
        InvalidInput: The file is missing, not JSON, or fails validation (message names it).
    """
    path = Path(directory) / MANIFEST_FILE
    if not path.is_file():
        raise InvalidInput(f"{MANIFEST_FILE}: missing in {path.parent}", field=MANIFEST_FILE)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InvalidInput(f"{MANIFEST_FILE}: unreadable ({error})", field=MANIFEST_FILE) from error
    return parse_manifest(data)
