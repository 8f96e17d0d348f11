"""Domain types of the grasp service: what the pipeline takes and returns.

Protocol-neutral: REST schemas (``service/protocol/schemas.py``) and gRPC converters map to
and from these, never the other way round. This module imports nothing from the transports
or the runtimes. Poses are in metres; every pose batch carries its ``frame_id``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

from service.geometry.grasps import GraspBatch
from service.typed import BoolArray, Float32Array, Float64Array

if TYPE_CHECKING:
    from service.pipeline.closing import ClosingCheck


@dataclass(frozen=True)
class ObstacleBoxSpec:
    """An axis-aligned-in-its-own-frame box obstacle.

    Attributes:
        name: Unique name, reported when a grasp hits it.
        half_extents: (3,) float [m].
        pose: (4, 4) float, the box centre's pose in the request frame.
    """

    name: str
    half_extents: Float64Array
    pose: Float64Array


@dataclass(frozen=True)
class SceneSpec:
    """What the returned grasps are checked against, in the request frame.

    Attributes:
        support_plane_point: (3,) float [m] a point on the table, or None for no plane.
        support_plane_normal: (3,) float, the table's upward normal (solid below).
        boxes: Obstacle boxes.
        use_cloud: Whether the object's own points count as an obstacle.
    """

    support_plane_point: Float64Array | None = None
    support_plane_normal: Float64Array | None = None
    boxes: tuple[ObstacleBoxSpec, ...] = ()
    use_cloud: bool = True


@dataclass(frozen=True)
class GenerateRequest:
    """Ask for ranked grasps on one segmented object.

    Attributes:
        points: (N, 3) float32 [m] in ``frame_id`` (a camera optical frame: x right, y down,
            z forward, the orientation the models were trained in).
        frame_id: Frame of ``points``.
        target_from_sensor: Optional (4, 4) rigid transform; poses are then returned in
            ``target_frame_id`` instead of ``frame_id``.
        target_frame_id: Name of the target frame (required with ``target_from_sensor``).
        num_samples: Grasps sampled (1..max), all scored; ``top_k`` of them returned.
        top_k: Grasps returned, best first.
        epsilon: Weight of the evaluator in the ranking score; None = the model's default.
        seed: Seed of the sampling noise; None = fresh randomness.
        scene: Collision scene; None = no collision check.
        model: Model name; None = the default model.
        version: Model version; None = the latest.
        expand_joints: Also return the 20-joint expansion.
        collision_free_only: Collision-check every ranked sample against ``scene`` (required)
            and return the best ``top_k`` of the collision-free ones, in rank order (fewer,
            possibly none, when fewer are free). Scores stay those over all samples.
    """

    points: Float32Array
    frame_id: str
    target_from_sensor: Float64Array | None = None
    target_frame_id: str | None = None
    num_samples: int = 100
    top_k: int = 20
    epsilon: float | None = None
    seed: int | None = None
    scene: SceneSpec | None = None
    model: str | None = None
    version: str | None = None
    expand_joints: bool = False
    collision_free_only: bool = False


@dataclass(frozen=True)
class ObjectUncertainty:
    """Object-level uncertainty: the Prior Flow's likelihood and the shape bank's distance.

    Attributes:
        prior_log_likelihood: Mean log p(z | x) over the sampled latents (higher = more
            familiar shape, per the paper); comparable only within one model version.
        ood_percentile: Where it falls among in-distribution validation objects [0, 100].
        out_of_distribution: True when the object is flagged novel: by the shape bank when
            the model has one (``ood_source == "shape_bank"``), else below the Prior Flow's
            OOD threshold percentile (``"prior_flow"``); never without either (``"none"``).
        shape_distance_m: RMS difference [m] between the cloud's BPS code and the nearest
            training view's (``service.pipeline.novelty``; higher = more novel); NaN
            without a shape bank.
        shape_percentile: Where that distance falls among familiar views [0, 100] (higher =
            more novel); NaN without a shape bank.
        ood_source: ``shape_bank``, ``prior_flow`` or ``none``: what set
            ``out_of_distribution``.
    """

    prior_log_likelihood: float
    ood_percentile: float
    out_of_distribution: bool
    shape_distance_m: float = math.nan
    shape_percentile: float = math.nan
    ood_source: str = "prior_flow"


@dataclass(frozen=True)
class GraspScores:
    """Per-grasp scores, all (K,) float, higher is better.

    Attributes:
        evaluator_success_prob: Evaluator's p(success) in [0, 1].
        grasp_log_likelihood: Grasp Flow log p(g | z) (view uncertainty: low = approaches
            the unseen side).
        view_certainty: Min-max normalised ``grasp_log_likelihood`` over the request's
            samples, in [0, 1].
        score: epsilon * evaluator_success_prob + (1 - epsilon) * view_certainty.
        view_rank: The view ranker's score (``service.pipeline.view_ranking``; the order of
            the collision-free grasps when the model has one); NaN for a grasp in collision;
            None when the model has no view ranker or the request none of its inputs (a
            scene with the cloud).
    """

    evaluator_success_prob: Float64Array
    grasp_log_likelihood: Float64Array
    view_certainty: Float64Array
    score: Float64Array
    view_rank: Float64Array | None = None


@dataclass(frozen=True)
class CollisionFlags:
    """Per-grasp collision verdicts.

    Attributes:
        in_collision: (K,) bool.
        contacts: Per grasp, the (hand link, scene part) pairs that touch.
        backoff_m: (K,) [m] how far each palm was moved back along its approach axis to
            free it (manifest ``ranking.backoff``, :mod:`service.pipeline.backoff`); 0 =
            served where the model put it; None = the model backs nothing off.
    """

    in_collision: BoolArray
    contacts: tuple[tuple[tuple[str, str], ...], ...]
    backoff_m: Float64Array | None = None

    def backoff_of(self, index: int) -> float:
        """[m] grasp ``index``'s back-off (0 when the model backs nothing off)."""
        return 0.0 if self.backoff_m is None else float(self.backoff_m[index])


@dataclass(frozen=True)
class GenerateResult:
    """Ranked grasps for one object.

    Attributes:
        model: Model name.
        version: Model version.
        epsilon: The epsilon used for ``scores.score``.
        grasps: K grasps, best first, in the response frame (``grasps.frame_id``); with
            ``collision_free_only`` only collision-free ones (K may be 0).
        scores: Their scores.
        collision: Their collision flags, or None when no scene was given.
        object: The object's uncertainty.
        closing: Their closing check (:class:`service.pipeline.closing.ClosingCheck`), or
            None when the model has no ``ranking.closing`` or the scene leaves out the cloud.
            With it the grasps that pass come first, so ``scores.score`` falls within each
            group, not across them.
        timings_ms: Per-stage wall time [ms], e.g. bps, prior_flow, grasp_flow, decode,
            evaluate, rank, collision, closing.
    """

    model: str
    version: str
    epsilon: float
    grasps: GraspBatch
    scores: GraspScores
    collision: CollisionFlags | None
    object: ObjectUncertainty
    closing: ClosingCheck | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class EvaluateRequest:
    """Score grasps the caller supplies for one object's cloud.

    Attributes:
        points: (N, 3) float32 [m] in ``grasps.frame_id``.
        grasps: The grasps to score (same frame as ``points``).
        scene: Collision scene; None = no collision check.
        model: Model name (None = default); version likewise.
    """

    points: Float32Array
    grasps: GraspBatch
    scene: SceneSpec | None = None
    model: str | None = None
    version: str | None = None


@dataclass(frozen=True)
class EvaluateResult:
    """Scores for supplied grasps (in the caller's order, not ranked).

    Attributes:
        model: Model name.
        version: Model version.
        evaluator_success_prob: (K,) float, the evaluator's p(success) in [0, 1] (NaN when
            the model ships no evaluator).
        grasp_log_likelihood: (K,) float, the Grasp Flow log-density (NaN for the cVAE).
        collision: Their collision flags, or None when no scene was given.
        object: The object's uncertainty.
        closing: Their closing check (:class:`service.pipeline.closing.ClosingCheck`), or
            None when the model has no ``ranking.closing``, no scene was given or the scene
            leaves out the cloud. Reported per grasp in the caller's order: unlike
            generate, evaluate never moves the grasps that pass ahead.
        timings_ms: Per-stage wall time [ms], e.g. bps, prior_flow, grasp_flow, evaluate,
            collision, closing.
    """

    model: str
    version: str
    evaluator_success_prob: Float64Array
    grasp_log_likelihood: Float64Array
    collision: CollisionFlags | None
    object: ObjectUncertainty
    closing: ClosingCheck | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ModelInfo:
    """What a client needs to know about one served model version."""

    name: str
    version: str
    kind: str
    ready: bool
    hand: str
    grasp_frame: str
    joint_names: tuple[str, ...]
    epsilon: float
    max_samples: int
    error: str | None = None
    calibration: UncertaintyCalibration | None = None
    prior_temperature: float = 1.0
    """Scale of the Prior Flow's (cVAE: the latent's) noise at generate time (manifest
    ``sampling``)."""
    grasp_temperature: float = 1.0
    """Scale of the Grasp Flow's noise at generate time."""
    closing_min_fingers: int | None = None
    """The closing check's fewest touching fingers (manifest ``ranking.closing``); None: the
    model has no closing check."""
    closing_reach_margin_m: float | None = None
    """[m] its reach margin; None: no reach test (or no closing check)."""
    view_ranker: bool = False
    """Whether the version has a view ranker (manifest ``ranking.view_ranker``): it serves
    the collision-free grasps in the ranker's order and reports each one's score
    (``GraspScores.view_rank``)."""
    shape_bank: bool = False
    """Whether the version has a shape bank (manifest ``uncertainty.shape_bank``): it reports
    ``ObjectUncertainty.shape_distance_m`` and sets the OOD flag from it."""
    backoff_max_m: float = 0.0
    """[m] the largest back-off of colliding samples (manifest ``ranking.backoff``); 0 =
    the version backs nothing off."""
    backoff_step_m: float = 0.0
    """[m] the back-off's step (0 without a back-off)."""


@dataclass(frozen=True)
class UncertaintyCalibration:
    """The in-distribution curves a model's uncertainties are read against (manifest
    ``uncertainty`` block; ``ffhflow calibrate``).

    Attributes:
        placeholder: True when the exporter wrote no measured curve.
        percentiles: (P,) increasing, in [0, 100].
        object_log_prob: (P,) Prior Flow log-likelihood at those percentiles, or empty.
        view_log_prob: (P,) Grasp Flow log-likelihood at those percentiles, or empty.
        ood_threshold_percentile: Objects below it are flagged out of distribution.
        shape_percentiles: (S,) increasing percentiles of the shape bank's curve, or empty.
        shape_distance_m: (S,) familiar views' shape distances [m] at them, or empty.
        shape_ood_threshold_percentile: Shapes above it are flagged novel (None without a
            shape bank).
    """

    placeholder: bool
    percentiles: tuple[float, ...]
    object_log_prob: tuple[float, ...]
    view_log_prob: tuple[float, ...]
    ood_threshold_percentile: float
    shape_percentiles: tuple[float, ...] = ()
    shape_distance_m: tuple[float, ...] = ()
    shape_ood_threshold_percentile: float | None = None


class GraspPipelineProtocol(Protocol):
    """The framework-free pipeline of one model version (synchronous, CPU-bound).

    Raises ``service.errors`` exceptions (``InvalidInput`` and subclasses, naming the field)
    for bad requests.
    """

    def generate(self, request: GenerateRequest) -> GenerateResult: ...

    def evaluate(self, request: EvaluateRequest) -> EvaluateResult: ...


class ModelRegistryProtocol(Protocol):
    """Every model version the server loaded, with readiness (``service/runtime``).

    ``load()`` verifies checksums, creates the sessions and warms up; a model that fails stays
    listed, not ready, with ``ModelInfo.error`` naming the file at fault.
    """

    def load(self) -> None: ...

    @property
    def ready(self) -> bool:
        """True once every model is loaded and warmed up."""
        ...

    def models(self) -> list[ModelInfo]: ...

    def get(self, name: str | None, version: str | None) -> tuple[ModelInfo, GraspPipelineProtocol]:
        """The pipeline of ``name`` (None = default) at ``version`` (None = latest).

        Raises:
            ModelNotFound: unknown name or version (404).
            ModelNotReady: known but not loaded (503).
        """
        ...
