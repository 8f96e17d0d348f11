"""The grasp methods a benchmark compares, each behind one ``generate`` call.

Every method turns one partial view (points in the camera optical frame) into K candidate
grasps **in the camera frame, in the method's own ranked order**, with their scores and the
collision flags of the serving pipeline's check (the table plane and the cloud):

- :class:`PipelineMethod` (FFHFlow-lvm, FFHFlow-cnf, FFHNet cVAE): the model loaded from the
  model store by :class:`~service.runtime.model_store.ModelStore` (checksums, onnxruntime sessions,
  warm-up) and called through :meth:`GraspPipeline.generate
  <service.pipeline.pipeline.GraspPipeline.generate>`, exactly as the server calls it, with
  ``top_k = num_samples`` so that every sample comes back ranked and collision-checked. The
  per-sample Prior Flow log-density, which the served result aggregates into the object
  uncertainty, is recomputed afterwards with the same stage functions and the same seed
  (outside the timed call) and matched to the ranked grasps; a mismatch raises.
  The FFHNet cVAE goes the same way (the pipeline serves it with its decoder in place of the
  flows and ranks it by the evaluator alone; it has no likelihood, so its log-densities are
  NaN).
- :class:`HeuristicMethod`: the data generator's heuristic sampler
  (:func:`~service.data.heuristic.sample_heuristic_grasps`, default settings, no collision
  rejection: the common collision check filters every method alike) on the observed cloud
  with PCA normals estimated from it (:func:`~service.geometry.clouds.estimate_normals`,
  oriented to the camera). It has no score: its order is the sampling order, which is random,
  i.e. the paper's unranked heuristic baseline.

``ranked_ms`` is the wall time to produce the K ranked grasps (everything but the collision
check, the closing check included); ``collision_ms`` is the check.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from service.data.heuristic import sample_heuristic_grasps
from service.errors import GraspServiceError, InvalidInput
from service.geometry.clouds import estimate_normals
from service.geometry.grasps import GraspBatch
from service.pipeline import decoding, sampling
from service.pipeline.encoding import cloud_feature, encode_cloud
from service.pipeline.pipeline import (
    SUPPORTED_KINDS,
    GraspPipeline,
    check_collisions,
    collision_scene,
)
from service.runtime.manifest import load_manifest
from service.runtime.model_store import ModelStore, numeric_versions
from service.typed import BoolArray, Float32Array, Float64Array
from service.types import GenerateRequest, SceneSpec

HEURISTIC = "heuristic"
DEFAULT_NUM_SAMPLES = 100
CAMERA_FRAME = "camera"


@dataclass(frozen=True)
class Candidates:
    """K grasps of one method on one view, best first (the method's own order).

    Attributes:
        grasps: K grasps in the camera frame.
        evaluator_prob: (K,) p(success) of the evaluator (NaN without one).
        grasp_log_prob: (K,) Grasp Flow log p(g | z) (lvm) or log p(g | x) (cnf); NaN else.
        prior_log_prob: (K,) Prior Flow log p(z | x) of each grasp's latent (lvm); NaN else.
        view_certainty: (K,) min-max of ``grasp_log_prob`` over the K (NaN without one).
        score: (K,) the score the method ranked by (NaN for the heuristic).
        in_collision: (K,) the pipeline's collision flags (table plane + cloud).
        object_log_likelihood: The served object uncertainty (mean log p(z | x)); NaN when
            the method has none.
        shape_distance_m: The served shape novelty (``service.pipeline.novelty``) [m]; NaN
            without a shape bank.
        out_of_distribution: The served OOD flag (None for the heuristic).
        ood_source: What set it (``shape_bank``, ``prior_flow``, ``none``; None for the
            heuristic).
        epsilon: The ranking weight used (None without an evaluator fusion).
        ranked_ms: Wall time [ms] to produce the K ranked grasps.
        collision_ms: Wall time [ms] of the collision check.
        closing_ms: Wall time [ms] of the closing check (part of ``ranked_ms``: it orders
            the grasps; 0 for a model without one).
        backoff_m: (K,) [m] how far the pipeline backed each grasp off to free it (manifest
            ``ranking.backoff``); None for a method that backs nothing off.
    """

    grasps: GraspBatch
    evaluator_prob: Float64Array = field(repr=False)
    grasp_log_prob: Float64Array = field(repr=False)
    prior_log_prob: Float64Array = field(repr=False)
    view_certainty: Float64Array = field(repr=False)
    score: Float64Array = field(repr=False)
    in_collision: BoolArray = field(repr=False)
    object_log_likelihood: float
    epsilon: float | None
    ranked_ms: float
    collision_ms: float
    closing_ms: float = 0.0
    shape_distance_m: float = math.nan
    out_of_distribution: bool | None = None
    ood_source: str | None = None
    backoff_m: Float64Array | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.grasps)


class GraspMethod(Protocol):
    """One benchmarked method."""

    name: str
    kind: str
    """``heuristic``, ``lvm``, ``cnf`` or ``cvae``."""

    def generate(
        self, points: Float32Array, scene: SceneSpec, *, seed: int, num_samples: int
    ) -> Candidates:
        """K ranked, collision-flagged candidates for a camera-frame cloud."""
        ...


def _nan(count: int) -> Float64Array:
    return np.full(count, math.nan)


def manifest_digest(directory: Path) -> str:
    return hashlib.sha256((directory / "manifest.json").read_bytes()).hexdigest()


class HeuristicMethod:
    """The heuristic sampler on the observed cloud (see the module docstring)."""

    name = HEURISTIC
    kind = HEURISTIC

    def generate(
        self, points: Float32Array, scene: SceneSpec, *, seed: int, num_samples: int
    ) -> Candidates:
        start = time.perf_counter()
        cloud = np.asarray(points, dtype=np.float64)
        normals = estimate_normals(cloud)
        grasps = sample_heuristic_grasps(
            cloud, normals, num_samples, seed=seed, frame_id=CAMERA_FRAME
        )
        ranked_ms = (time.perf_counter() - start) * 1e3
        start = time.perf_counter()
        flags = check_collisions(grasps, collision_scene(scene, cloud)).in_collision
        collision_ms = (time.perf_counter() - start) * 1e3
        k = len(grasps)
        return Candidates(
            grasps=grasps,
            evaluator_prob=_nan(k),
            grasp_log_prob=_nan(k),
            prior_log_prob=_nan(k),
            view_certainty=_nan(k),
            score=_nan(k),
            in_collision=np.asarray(flags, dtype=bool),
            object_log_likelihood=math.nan,
            epsilon=None,
            ranked_ms=ranked_ms,
            collision_ms=collision_ms,
        )


class PipelineMethod:
    """An FFHFlow model (lvm or cnf) served by :class:`GraspPipeline`.

    Arguments:
        name: The model's name in the store.
        pipeline: Its loaded pipeline.
        directory: Its version folder (for the manifest digest).
        epsilon: Ranking weight; None = the manifest's.
    """

    def __init__(
        self,
        name: str,
        pipeline: GraspPipeline,
        directory: Path,
        *,
        epsilon: float | None = None,
    ) -> None:
        self.name = name
        self.pipeline = pipeline
        self.kind: str = pipeline.kind
        self.directory = directory
        self.epsilon = epsilon

    def generate(
        self, points: Float32Array, scene: SceneSpec, *, seed: int, num_samples: int
    ) -> Candidates:
        request = GenerateRequest(
            points=points,
            frame_id=CAMERA_FRAME,
            num_samples=num_samples,
            top_k=num_samples,
            epsilon=self.epsilon,
            seed=seed,
            scene=scene,
        )
        start = time.perf_counter()
        result = self.pipeline.generate(request)
        wall_ms = (time.perf_counter() - start) * 1e3
        collision_ms = float(result.timings_ms.get("collision", 0.0))
        assert result.collision is not None
        backoff = result.collision.backoff_m
        prior = self._prior_log_probs(
            points,
            result.grasps,
            result.scores.grasp_log_likelihood,
            seed,
            num_samples,
            backoff_m=backoff,
        )
        return Candidates(
            grasps=result.grasps,
            evaluator_prob=np.asarray(result.scores.evaluator_success_prob, dtype=np.float64),
            grasp_log_prob=np.asarray(result.scores.grasp_log_likelihood, dtype=np.float64),
            prior_log_prob=prior,
            view_certainty=np.asarray(result.scores.view_certainty, dtype=np.float64),
            score=np.asarray(result.scores.score, dtype=np.float64),
            in_collision=np.asarray(result.collision.in_collision, dtype=bool),
            object_log_likelihood=float(result.object.prior_log_likelihood),
            epsilon=float(result.epsilon) if self.pipeline.has_evaluator else None,
            ranked_ms=wall_ms - collision_ms,
            collision_ms=collision_ms,
            closing_ms=float(result.timings_ms.get("closing", 0.0)),
            shape_distance_m=float(result.object.shape_distance_m),
            out_of_distribution=bool(result.object.out_of_distribution),
            ood_source=str(result.object.ood_source),
            backoff_m=None if backoff is None else np.asarray(backoff, dtype=np.float64),
        )

    def _prior_log_probs(
        self,
        points: Float32Array,
        ranked: GraspBatch,
        ranked_log_pg: Float64Array,
        seed: int,
        num_samples: int,
        *,
        backoff_m: Float64Array | None = None,
    ) -> Float64Array:
        """(K,) log p(z | x) of each ranked grasp's latent (NaN for the cnf).

        Re-runs encoder and flows with the request's seed (the pipeline is deterministic for
        a seed) and matches every ranked grasp to its sample by its Grasp Flow log-density,
        checked against the decoded position (before the back-off ``backoff_m`` moved it
        along its palm +z, when the model backs off).

        Raises:
            GraspServiceError: A ranked grasp matches no recomputed sample.
        """
        pipe = self.pipeline
        if pipe.latent_dim is None:
            return _nan(len(ranked))
        cloud = encode_cloud(np.asarray(points, dtype=np.float64), pipe.encoder)
        feature = cloud_feature(pipe.graphs, cloud.bps)
        flows = sampling.sample_flows(
            pipe.graphs,
            feature,
            sampling.NoiseSource(seed),
            num_samples,
            latent_dim=pipe.latent_dim,
            flow_dim=pipe.param.flow_dim,
            prior_temperature=pipe.sampling.prior_temperature,
            grasp_temperature=pipe.sampling.grasp_temperature,
        )
        flows = flows.take(flows.finite())
        assert flows.latent_log_prob is not None
        decoded = decoding.decode_grasps(flows.grasps.astype(np.float64), pipe.param)
        positions = decoded.translations + cloud.centroid
        lookup: dict[float, list[int]] = {}
        for index, value in enumerate(flows.grasp_log_prob.tolist()):
            lookup.setdefault(value, []).append(index)
        unmoved = ranked.translations
        if backoff_m is not None:
            unmoved = unmoved - np.asarray(backoff_m)[:, None] * ranked.rotations[:, :, 2]
        prior = np.zeros(len(ranked))
        for rank, value in enumerate(np.asarray(ranked_log_pg, dtype=np.float64).tolist()):
            matches = [
                i
                for i in lookup.get(value, [])
                if np.allclose(positions[i], unmoved[rank], atol=1e-6)
            ]
            if not matches:
                raise GraspServiceError(
                    f"{self.name}: ranked grasp {rank} matches no recomputed sample "
                    "(is the pipeline still deterministic for a seed?)"
                )
            lookup[value].remove(matches[0])
            prior[rank] = flows.latent_log_prob[matches[0]]
        return prior


def latest_version(model_dir: Path) -> Path:
    versions = numeric_versions(model_dir) if model_dir.is_dir() else []
    if not versions:
        raise InvalidInput(
            f"method: no model {model_dir.name!r} (no numeric version under {model_dir})",
            field="method",
        )
    return model_dir / versions[-1]


def split_method(name: str) -> tuple[str, str | None]:
    """``"ffhflow-lvm@3"`` -> ``("ffhflow-lvm", "3")``; ``"ffhflow-lvm"`` -> (name, None)."""
    model, sep, version = name.partition("@")
    if sep and not (model and version):
        raise InvalidInput(f"method: {name!r} is not NAME or NAME@VERSION", field="method")
    return model, version if sep else None


def method_directory(name: str, model_store: str | Path) -> Path:
    """The version folder of method ``name``: ``NAME`` is the latest version in the store,
    ``NAME@VERSION`` that version (so two versions of one model can run side by side).

    Raises:
        InvalidInput: No such model or version (``field="method"``).
    """
    model, version = split_method(name)
    model_dir = Path(model_store) / model
    if version is None:
        return latest_version(model_dir)
    directory = model_dir / version
    if not (directory / "manifest.json").is_file():
        raise InvalidInput(
            f"method: no version {version!r} of {model!r} (no {directory}/manifest.json)",
            field="method",
        )
    return directory


def load_method(name: str, model_store: str | Path, *, epsilon: float | None = None) -> GraspMethod:
    """The method called ``name``: ``heuristic`` or a model in ``model_store``
    (:func:`method_directory`: the latest version, or ``NAME@VERSION``).

    Raises:
        InvalidInput: Unknown model, or one that fails to load (the store's error message).
    """
    if name == HEURISTIC:
        return HeuristicMethod()
    directory = method_directory(name, model_store)
    manifest = load_manifest(directory)
    if manifest.kind not in SUPPORTED_KINDS:
        raise InvalidInput(
            f"method {name!r}: a {manifest.model.type} model is not served by the pipeline "
            f"(it serves {list(SUPPORTED_KINDS)})",
            field="method",
        )
    return PipelineMethod(name, load_pipeline(directory), directory, epsilon=epsilon)


def load_pipeline(directory: Path) -> GraspPipeline:
    """The pipeline of one model version folder ``<store>/<name>/<version>``, loaded by the
    model store (checksums, single-threaded onnxruntime sessions, warm-up).

    Raises:
        InvalidInput: The store's error message when it fails to load (``field="method"``).
    """
    directory = Path(directory)
    name = directory.parent.name
    store = _OneModelStore(directory.parent.parent, name, directory.name)
    store.load()
    try:
        _, pipeline = store.get(name, directory.name)
    except GraspServiceError as error:
        raise InvalidInput(f"method {name!r}: {error.message}", field="method") from error
    if not isinstance(pipeline, GraspPipeline):  # pragma: no cover - the store builds these
        raise InvalidInput(f"method {name!r}: not a GraspPipeline", field="method")
    return pipeline


class _OneModelStore(ModelStore):
    """The model store restricted to one version of one model (nothing else is loaded; an
    older version too, which the serving ``latest`` policy would not load)."""

    def __init__(self, root: str | Path, name: str, version: str) -> None:
        super().__init__(root, intra_op_threads=1, inter_op_threads=1, version_policy="all")
        self._only = (name, version)

    def discover(self) -> list[tuple[str, str, Path]]:
        return [entry for entry in super().discover() if entry[:2] == self._only]
