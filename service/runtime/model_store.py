"""``ModelStore``: the registry of served model versions (``ModelRegistryProtocol``).

Layout (serving-conventions.md section 7)::

    <root>/<model name>/<version>/manifest.json, *.onnx, bps_basis.npy

Versions are folders with a numeric name; non-numeric names and leading zeros (``01``) are
ignored, as in Triton. Version policy ``latest`` (the default) serves only the highest version
of each model; ``all`` serves every version. ``get(name, None)`` returns the latest served one.

:meth:`ModelStore.load` validates each manifest into a :class:`ModelManifest`, checks the
sha256 of **every** file it lists before any session is created (and loads the graphs from the
very bytes it hashed), creates the onnxruntime sessions, builds the
:class:`~service.pipeline.pipeline.GraspPipeline` and warms it up. A version that fails any
step stays listed, not ready, with ``ModelInfo.error`` naming the file at fault (for example
``encoder.onnx: sha256 mismatch``); the store is ready only when every served version loaded.
``load()`` itself never raises for a broken model: the server stays up and not ready.
"""

from __future__ import annotations

import hashlib
import logging
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from service.errors import GraspServiceError, InvalidInput, ModelNotFound, ModelNotReady
from service.geometry.bps import load_basis
from service.pipeline.novelty import ShapeBank
from service.pipeline.pipeline import (
    DEFAULT_MAX_POINTS,
    DEFAULT_MAX_SAMPLES,
    DEFAULT_MIN_POINTS,
    SUPPORTED_KINDS,
    GraspPipeline,
    PipelineSettings,
)
from service.pipeline.uncertainty import Calibration
from service.runtime.manifest import MANIFEST_FILE, ModelManifest, load_manifest
from service.runtime.onnx_runtime import OnnxGraphs
from service.types import GraspPipelineProtocol, ModelInfo, UncertaintyCalibration

log = logging.getLogger(__name__)

VersionPolicy = Literal["latest", "all"]
_VERSION = re.compile(r"^(0|[1-9][0-9]*)$")
GRASP_FRAME = "palm_link"
PREFERRED_DEFAULT = "ffhflow-lvm"
"""The default model when the settings name none and the store holds it."""


def sha256_bytes(content: bytes) -> str:
    """sha256 hex digest of ``content``."""
    return hashlib.sha256(content).hexdigest()


class ModelLoadError(GraspServiceError):
    """A model version failed to load; the message starts with the file at fault."""


@dataclass
class _Entry:
    """One discovered model version and its state."""

    name: str
    version: str
    directory: Path
    manifest: ModelManifest | None = None
    pipeline: GraspPipeline | None = None
    error: str | None = None
    load_seconds: float | None = None

    @property
    def ready(self) -> bool:
        return self.pipeline is not None and self.error is None


def numeric_versions(model_dir: Path) -> list[str]:
    """The version folders of ``model_dir``, numeric names only, ascending."""
    versions = [
        child.name
        for child in model_dir.iterdir()
        if child.is_dir() and _VERSION.fullmatch(child.name)
    ]
    return sorted(versions, key=int)


class ModelStore:
    """Every model version under ``root``, with readiness.

    Arguments:
        root: The model store folder.
        intra_op_threads: onnxruntime intra-op threads per session.
        inter_op_threads: onnxruntime inter-op threads per session.
        allow_spinning: Busy-waiting onnxruntime pool threads (off: see
            :func:`~service.runtime.onnx_runtime.session_options`).
        default_model: Name served when a request names none; None = the only model, or the
            alphabetically first when there are several.
        max_samples: Largest ``num_samples`` per request.
        max_points: Most points per cloud.
        min_points: Fewest points per cloud.
        version_policy: ``latest`` (serve the highest version of each model) or ``all``.
        warm_up: Run the pipeline once per version before reporting it ready.
        settings: Further pipeline settings (the limits above override its fields).

    ``load()`` must be called (once, e.g. from the server's startup) before ``get()``.
    """

    def __init__(
        self,
        root: str | Path,
        *,
        intra_op_threads: int = 1,
        inter_op_threads: int = 1,
        allow_spinning: bool = False,
        default_model: str | None = None,
        max_samples: int = DEFAULT_MAX_SAMPLES,
        max_points: int = DEFAULT_MAX_POINTS,
        min_points: int = DEFAULT_MIN_POINTS,
        version_policy: VersionPolicy = "latest",
        warm_up: bool = True,
        settings: PipelineSettings | None = None,
    ) -> None:
        if version_policy not in ("latest", "all"):
            raise InvalidInput("version_policy: 'latest' or 'all'", field="version_policy")
        self.root = Path(root)
        self.intra_op_threads = intra_op_threads
        self.inter_op_threads = inter_op_threads
        self.allow_spinning = allow_spinning
        self.default_model = default_model
        self.version_policy: VersionPolicy = version_policy
        self.warm_up = warm_up
        base = settings or PipelineSettings()
        self.settings = PipelineSettings(
            min_points=min_points,
            max_points=max_points,
            max_samples=max_samples,
            bps_voxel_size=base.bps_voxel_size,
            cloud_radius=base.cloud_radius,
            evaluate_latents=base.evaluate_latents,
            evaluate_reduction=base.evaluate_reduction,
            evaluate_seed=base.evaluate_seed,
            clip_joints=base.clip_joints,
        )
        self._entries: dict[tuple[str, str], _Entry] = {}
        self._errors: list[str] = []
        self._loaded = False
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ discovery

    def discover(self) -> list[tuple[str, str, Path]]:
        """(name, version, folder) of every version the policy serves, sorted."""
        if not self.root.is_dir():
            return []
        found: list[tuple[str, str, Path]] = []
        for model_dir in sorted(p for p in self.root.iterdir() if p.is_dir()):
            if model_dir.name.startswith("."):
                continue
            versions = numeric_versions(model_dir)
            if self.version_policy == "latest":
                versions = versions[-1:]
            found += [(model_dir.name, v, model_dir / v) for v in versions]
        return found

    # ------------------------------------------------------------------ loading

    def load(self) -> None:
        """Discover, verify, load and warm up every served version (never raises for a
        broken model: it is recorded, not ready, with the error naming the file)."""
        entries: dict[tuple[str, str], _Entry] = {}
        errors: list[str] = []
        if not self.root.is_dir():
            errors.append(f"model store {self.root}: not a folder")
        for name, version, directory in self.discover():
            entry = _Entry(name=name, version=version, directory=directory)
            start = time.perf_counter()
            try:
                self._load_entry(entry)
            except GraspServiceError as error:
                entry.error = error.message
            except Exception as error:  # a broken model must not take the server down
                entry.error = f"{type(error).__name__}: {error}"
            entry.load_seconds = time.perf_counter() - start
            if entry.error is not None:
                entry.pipeline = None
                log.error("model %s/%s not ready: %s", name, version, entry.error)
            else:
                log.info("model %s/%s ready in %.2f s", name, version, entry.load_seconds)
            entries[(name, version)] = entry
        if self.root.is_dir() and not entries:
            errors.append(f"model store {self.root}: no <model>/<numeric version>/ folder")
        names = {name for name, _ in entries}
        if self.default_model is not None and self.default_model not in names:
            errors.append(f"default_model {self.default_model!r}: not in the model store")
        with self._lock:
            self._entries = entries
            self._errors = errors
            self._loaded = True

    def _load_entry(self, entry: _Entry) -> None:
        manifest = load_manifest(entry.directory)
        entry.manifest = manifest
        if manifest.name != entry.name or manifest.version != entry.version:
            log.warning(
                "%s: manifest names %s/%s; serving it as %s/%s (the folders)",
                entry.directory,
                manifest.name,
                manifest.version,
                entry.name,
                entry.version,
            )
        if manifest.kind not in SUPPORTED_KINDS:
            raise ModelLoadError(
                f"{MANIFEST_FILE}: model type {manifest.model.type!r} is not served "
                f"(only FFHFlow {list(SUPPORTED_KINDS)})"
            )
        contents = verify_files(entry.directory, manifest)
        basis = load_basis(entry.directory / manifest.bps.file, expected_sha256=manifest.bps.sha256)
        if basis.shape != (manifest.bps.num_points, 3):
            raise ModelLoadError(
                f"{manifest.bps.file}: shape {basis.shape}, the manifest says "
                f"({manifest.bps.num_points}, 3)"
            )
        graphs = OnnxGraphs(
            entry.directory,
            manifest,
            intra_op_threads=self.intra_op_threads,
            inter_op_threads=self.inter_op_threads,
            graph_bytes=contents,
            allow_spinning=self.allow_spinning,
        )
        pipeline = GraspPipeline(
            manifest,
            graphs,
            basis=np.asarray(basis, dtype=np.float32),
            name=entry.name,
            version=entry.version,
            settings=self.settings,
            shape_bank=_shape_bank(manifest, contents),
        )
        if self.warm_up:
            try:
                pipeline.warm_up()
            except GraspServiceError as error:
                raise ModelLoadError(f"warm-up failed: {error.message}") from error
        entry.pipeline = pipeline

    # ------------------------------------------------------------------ registry

    @property
    def ready(self) -> bool:
        """True once every served version is loaded and warmed up (and there is one)."""
        with self._lock:
            return (
                self._loaded
                and not self._errors
                and bool(self._entries)
                and all(e.ready for e in self._entries.values())
            )

    @property
    def errors(self) -> list[str]:
        """Store-level problems (no root, no model, unknown default); per-model errors are in
        :meth:`models`."""
        with self._lock:
            return list(self._errors)

    def models(self) -> list[ModelInfo]:
        """Every served version, ready or not, sorted by name then version."""
        with self._lock:
            entries = list(self._entries.values())
        return [self._info(e) for e in sorted(entries, key=lambda e: (e.name, int(e.version)))]

    def _info(self, entry: _Entry) -> ModelInfo:
        manifest = entry.manifest
        if manifest is None:
            return ModelInfo(
                name=entry.name,
                version=entry.version,
                kind="unknown",
                ready=False,
                hand="unknown",
                grasp_frame=GRASP_FRAME,
                joint_names=(),
                epsilon=float("nan"),
                max_samples=self.settings.max_samples,
                error=entry.error,
            )
        try:
            joint_names = manifest.joint_names
        except InvalidInput:
            joint_names = ()
        closing = manifest.ranking.closing
        backoff = manifest.ranking.backoff
        return ModelInfo(
            name=entry.name,
            version=entry.version,
            kind=manifest.model.type,
            ready=entry.ready,
            hand=manifest.hand.id,
            grasp_frame=GRASP_FRAME,
            joint_names=tuple(joint_names),
            epsilon=entry.pipeline.default_epsilon
            if entry.pipeline is not None
            else manifest.ranking.epsilon,
            max_samples=self.settings.max_samples,
            error=entry.error,
            calibration=_calibration(manifest),
            prior_temperature=manifest.sampling.prior_temperature,
            grasp_temperature=manifest.sampling.grasp_temperature,
            closing_min_fingers=None if closing is None else closing.min_fingers,
            closing_reach_margin_m=None if closing is None else closing.reach_margin_m,
            view_ranker=manifest.ranking.view_ranker is not None,
            shape_bank=manifest.uncertainty.shape_bank is not None,
            backoff_max_m=0.0 if backoff is None else backoff.max_m,
            backoff_step_m=0.0 if backoff is None else backoff.step_m,
        )

    def default_name(self) -> str | None:
        """The model served when a request names none: the setting, else FFHFlow-lvm when the
        store holds it (the product; the baselines ship beside it), else the first name."""
        if self.default_model is not None:
            return self.default_model
        with self._lock:
            names = sorted({name for name, _ in self._entries})
        if PREFERRED_DEFAULT in names:
            return PREFERRED_DEFAULT
        return names[0] if names else None

    def get(self, name: str | None, version: str | None) -> tuple[ModelInfo, GraspPipelineProtocol]:
        """The pipeline of ``name`` (None = default) at ``version`` (None = latest served).

        Raises:
            ModelNotFound: Unknown name or version (404), or a version the policy does not
                serve.
            ModelNotReady: Known but not loaded: failed checks or warm-up, or ``load()`` not
                run yet (503).
        """
        with self._lock:
            loaded = self._loaded
            entries = dict(self._entries)
        if not loaded:
            raise ModelNotReady("model store: not loaded yet", field="model")
        wanted = name if name is not None else self.default_name()
        if wanted is None:
            raise ModelNotFound("model: the model store holds no model", field="model")
        versions = sorted((v for n, v in entries if n == wanted), key=int)
        if not versions:
            raise ModelNotFound(f"model: no model named {wanted!r}", field="model")
        if version is None:
            chosen = versions[-1]
        else:
            if not isinstance(version, str) or not _VERSION.fullmatch(version):
                raise ModelNotFound(
                    f"version: {version!r} is not a numeric version of {wanted!r}",
                    field="version",
                )
            if version not in versions:
                raise ModelNotFound(
                    f"version: {wanted!r} has no served version {version!r} (served: {versions})",
                    field="version",
                )
            chosen = version
        entry = entries[(wanted, chosen)]
        info = self._info(entry)
        if entry.pipeline is None or not entry.ready:
            raise ModelNotReady(
                f"model {wanted!r} version {chosen!r} is not ready: {entry.error or 'loading'}",
                field="model",
            )
        return info, entry.pipeline


def verify_files(directory: Path, manifest: ModelManifest) -> dict[str, bytes]:
    """Read every file the manifest lists and check its sha256.

    Returns:
        File name -> content (so that sessions load exactly the bytes that were checked).

    Raises:
        ModelLoadError: A file is missing, unreadable or differs from its checksum; the
            message starts with the file name.
    """
    contents: dict[str, bytes] = {}
    for file, expected in sorted(manifest.files.items()):
        path = directory / file
        if not path.is_file():
            raise ModelLoadError(f"{file}: missing (listed in {MANIFEST_FILE})", field=file)
        try:
            content = path.read_bytes()
        except OSError as error:
            raise ModelLoadError(f"{file}: unreadable ({error})", field=file) from error
        actual = sha256_bytes(content)
        if actual != expected:
            raise ModelLoadError(
                f"{file}: sha256 mismatch (manifest {expected[:12]}..., file {actual[:12]}...): "
                "corrupt or incomplete",
                field=file,
            )
        contents[file] = content
    return contents


def _shape_bank(manifest: ModelManifest, contents: dict[str, bytes]) -> ShapeBank | None:
    """The version's shape bank, read from its verified bytes (None when it has none)."""
    entry = manifest.uncertainty.shape_bank
    if entry is None:
        return None
    curve = Calibration(entry.percentiles, entry.distance_m)
    return ShapeBank.from_bytes(
        contents[entry.file], curve, ood_threshold_percentile=entry.ood_threshold_percentile
    )


def _calibration(manifest: ModelManifest) -> UncertaintyCalibration:
    """What ``/v1/models`` publishes of the manifest's uncertainty block."""
    block = manifest.uncertainty
    bank = block.shape_bank
    return UncertaintyCalibration(
        placeholder=block.placeholder,
        percentiles=tuple(block.percentiles),
        object_log_prob=tuple(block.object_log_prob or ()),
        view_log_prob=tuple(block.view_log_prob or ()),
        ood_threshold_percentile=block.ood_threshold_percentile,
        shape_percentiles=() if bank is None else tuple(bank.percentiles),
        shape_distance_m=() if bank is None else tuple(bank.distance_m),
        shape_ood_threshold_percentile=None if bank is None else bank.ood_threshold_percentile,
    )
