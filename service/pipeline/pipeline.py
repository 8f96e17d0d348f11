"""``GraspPipeline``: one model version's framework-free generate / evaluate path.

Stages (engineering guide 1; each a small function in its own module, timed here):

1. **validate** the request (fields named in every error);
2. **bps**: centre the cloud on its centroid and BPS-encode it (:mod:`.encoding`);
3. **encoder**: BPS distances -> feature (once per request);
4. **prior_flow** / **grasp_flow**: seeded noise -> latents -> encoded grasps with log p(z | x)
   and log p(g | z) (:mod:`.sampling`); the cnf variant has no Prior Flow and conditions its
   flow on the feature;
5. **decode**: flow vectors -> palm poses and joints in the centroid frame
   (:mod:`.decoding`); joints are clipped to the hand's limits (a sample may stray slightly
   beyond them; the clipped pre-shape is what the hand can execute and what is checked for
   collisions); non-finite samples are dropped;
6. **evaluate**: the evaluator graph on every sample, the BPS row broadcast (once per
   request);
7. **rank**: min-max view certainty, fused score, stable top-k (:mod:`.ranking`), and the
   object uncertainty (:mod:`.uncertainty`);
8. **collision** (when a scene is given): the top-k in the request frame against the
   request's plane, boxes and (optionally) its own cloud (:mod:`.collision`); with
   ``collision_free_only`` every ranked sample is checked and the best ``top_k`` free ones
   are kept (the scores stay those over all samples: only the selection changes);
   **backoff** (when the manifest has ``ranking.backoff``): each checked grasp in collision
   is moved back along its approach axis to its first free placement, if any within
   ``max_m`` (:mod:`.backoff`; ``collision.backoff_m`` says how far), before anything below
   looks at it;
   **closing** (when the manifest has ``ranking.closing`` and the scene uses the cloud):
   the collision-free grasps whose fingers close onto the cloud with enough fingers, and
   that reach down far enough, move ahead of the others (:mod:`.closing`), the score order
   kept within each group; **view_rank** (when the manifest also has ``ranking.view_ranker``
   and the scene uses the cloud): every sample is collision-checked and closing-checked, the
   collision-free ones are served in the learned view ranker's order (:mod:`.view_ranking`),
   ahead of those in collision, and the first ``top_k`` are kept (with
   ``collision_free_only`` the first ``top_k`` free ones); the contacts are listed for the
   kept grasps only;
9. **transform**: centroid frame -> request frame -> optional target frame.

The cVAE baseline (FFHNet, ``kind == "cvae"``) runs the same stages with its decoder in place
of the flows (stage ``cvae``): it has no likelihood, so it is ranked by the evaluator alone
(epsilon 1) and its ``grasp_log_likelihood``, ``view_certainty`` and object uncertainty are
NaN ("not available"; REST sends null).

``evaluate()`` scores caller-supplied grasps (collision and closing checks as in stage 8, in
the request frame, but reported in the caller's order, never reordered). The Grasp Flow
density log p(g | z) needs a latent, which a supplied grasp does not come with: for
FFHFlow-lvm the pipeline draws ``evaluate_latents`` latents from the Prior Flow (fixed seed
``evaluate_seed``, so the answer is deterministic) and reports, per grasp, the **maximum**
over them of log p(g | z_j), i.e. the density under the most plausible of the sampled
latents, which is on the scale of what ``generate()`` reports for its own samples
(``evaluate_reduction = "logmeanexp"`` instead gives the Monte-Carlo estimate of the marginal
log p(g | x), which is systematically lower). For the cnf the density is log p(g | x)
directly.

The pipeline never imports torch or onnxruntime; it runs graphs through a
:class:`~service.pipeline.encoding.GraphRunner`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, TypeVar

import numpy as np

from service.errors import GraspServiceError, InvalidInput, PayloadTooLarge
from service.geometry.bps import BpsEncoder
from service.geometry.grasps import GraspBatch
from service.geometry.rotations import check_transform
from service.hand.joints import JOINT_NAMES_15, LOWER_15, UPPER_15, check_joint_limits
from service.pipeline import decoding, ranking, sampling, uncertainty
from service.pipeline.backoff import BackoffRule, back_off
from service.pipeline.closing import ClosingCheck, ClosingRule, check_closing, preferred_order
from service.pipeline.collision import (
    DEFAULT_CLOUD_RADIUS,
    CollisionScene,
    ObstacleBox,
    SupportPlane,
    check_hand_collisions,
)
from service.pipeline.encoding import EncodedCloud, GraphRunner, cloud_feature, encode_cloud
from service.pipeline.novelty import ShapeBank
from service.pipeline.view_ranking import (
    FEATURE_SETS,
    check_view_features,
    feature_set,
    ranked_order,
)
from service.typed import Float32Array, Float64Array, IntArray
from service.types import (
    CollisionFlags,
    EvaluateRequest,
    EvaluateResult,
    GenerateRequest,
    GenerateResult,
    GraspScores,
    SceneSpec,
)
from service.validation import as_finite_array, as_points

if TYPE_CHECKING:
    from service.runtime.manifest import ModelManifest

T = TypeVar("T")

SUPPORTED_KINDS = ("lvm", "cnf", "cvae")
DEFAULT_MAX_SAMPLES = 1000
DEFAULT_MAX_POINTS = 100_000
DEFAULT_MIN_POINTS = 10


@dataclass(frozen=True)
class PipelineSettings:
    """Limits and knobs of a pipeline (serving-conventions.md section 3 for the limits).

    Attributes:
        min_points: Fewest points a cloud may have.
        max_points: Most points a cloud may have (more -> 413).
        max_samples: Largest ``num_samples`` (and most grasps to evaluate).
        bps_voxel_size: [m] voxel reduction before BPS encoding; None = the manifest's
            ``bps.voxel_size`` (exact encoding when that is absent). A model is only valid
            with the encoding it was trained with: override for experiments only.
        cloud_radius: [m] inflation of each cloud point in the collision check.
        evaluate_latents: Prior Flow latents per ``evaluate()`` request (lvm).
        evaluate_reduction: How log p(g | z_j) over those latents becomes one number.
        evaluate_seed: Seed of those latents' noise (fixed: evaluate is deterministic).
        clip_joints: Clip sampled joints to the hand's limits.
    """

    min_points: int = DEFAULT_MIN_POINTS
    max_points: int = DEFAULT_MAX_POINTS
    max_samples: int = DEFAULT_MAX_SAMPLES
    bps_voxel_size: float | None = None
    cloud_radius: float = DEFAULT_CLOUD_RADIUS
    evaluate_latents: int = 8
    evaluate_reduction: Literal["max", "logmeanexp"] = "max"
    evaluate_seed: int = 0
    clip_joints: bool = True

    def __post_init__(self) -> None:
        if not 1 <= self.min_points <= self.max_points:
            raise InvalidInput("min_points: must be >= 1 and <= max_points", field="min_points")
        if self.max_samples < 1:
            raise InvalidInput("max_samples: must be >= 1", field="max_samples")
        if self.evaluate_latents < 1:
            raise InvalidInput("evaluate_latents: must be >= 1", field="evaluate_latents")
        if self.evaluate_reduction not in ("max", "logmeanexp"):
            raise InvalidInput(
                "evaluate_reduction: 'max' or 'logmeanexp'", field="evaluate_reduction"
            )


class _Timer:
    """Per-stage wall times [ms], accumulated by stage name."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - start) * 1e3

    def run(self, name: str, function: Callable[[], T]) -> T:
        with self.stage(name):
            return function()


@dataclass(frozen=True)
class _Generate:
    """A validated generate request."""

    points: Float64Array
    num_samples: int
    top_k: int
    epsilon: float
    seed: int | None
    target: Float64Array | None
    request_frame: str
    response_frame: str
    scene: SceneSpec | None
    collision_free_only: bool


@dataclass(frozen=True)
class _Samples:
    """A request's decoded samples (centroid frame) and their log-densities.

    Attributes:
        grasps: K grasps, joints clipped to the limits when the settings say so.
        grasp_log_prob: (K,) log p(g | z) (lvm) or log p(g | x) (cnf); NaN for the cVAE.
        object_log_prob: (K,) what the object uncertainty averages: log p(z | x) (lvm),
            log p(g | x) (cnf), NaN (cVAE).
    """

    grasps: GraspBatch
    grasp_log_prob: Float64Array
    object_log_prob: Float64Array


def _count(value: object, field: str, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InvalidInput(f"{field}: must be an integer, got {value!r}", field=field)
    if not low <= int(value) <= high:
        raise InvalidInput(f"{field}: must lie in [{low}, {high}], got {value}", field=field)
    return int(value)


def _collision_free_only(value: object, scene: SceneSpec | None) -> bool:
    field = "collision_free_only"
    if not isinstance(value, bool | np.bool_):
        raise InvalidInput(f"{field}: must be true or false, got {value!r}", field=field)
    if value and scene is None:
        raise InvalidInput(
            f"{field}: needs a scene to check the grasps against (give scene, or drop {field})",
            field=field,
        )
    return bool(value)


def _frame(value: object, field: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise InvalidInput(f"{field}: must be a non-empty frame name", field=field)
    return value


def collision_scene(
    spec: SceneSpec, cloud: Float64Array, *, cloud_radius: float = DEFAULT_CLOUD_RADIUS
) -> CollisionScene:
    """A :class:`CollisionScene` from a request's :class:`SceneSpec` (all in the request frame).

    Arguments:
        spec: The request's scene.
        cloud: (N, 3) [m] the request's points (used when ``spec.use_cloud``).
        cloud_radius: [m] inflation of each point.

    Raises:
        InvalidInput: A malformed scene; the field is prefixed ``scene.``.
    """
    if not isinstance(spec, SceneSpec):
        raise InvalidInput("scene: must be a SceneSpec or None", field="scene")
    try:
        plane = None
        has_point = spec.support_plane_point is not None
        has_normal = spec.support_plane_normal is not None
        if has_point != has_normal:
            raise InvalidInput(
                "support_plane_point and support_plane_normal go together",
                field="support_plane_normal" if has_point else "support_plane_point",
            )
        if has_point:
            point = as_finite_array(
                spec.support_plane_point, name="support_plane_point", shape=(3,)
            )
            normal = as_finite_array(
                spec.support_plane_normal, name="support_plane_normal", shape=(3,)
            )
            norm = float(np.linalg.norm(normal))
            if norm < 1e-9:
                raise InvalidInput(
                    "support_plane_normal: must be non-zero", field="support_plane_normal"
                )
            plane = SupportPlane(normal=normal, offset=float(normal @ point))
        boxes = []
        for i, box in enumerate(spec.boxes):
            try:
                boxes.append(ObstacleBox(box.name, box.half_extents, box.pose))
            except InvalidInput as error:
                raise InvalidInput(error.message, field=f"boxes[{i}]") from error
            except AttributeError as error:
                raise InvalidInput("not an ObstacleBoxSpec", field=f"boxes[{i}]") from error
        return CollisionScene(
            cloud=cloud if spec.use_cloud else None,
            cloud_radius=cloud_radius,
            plane=plane,
            boxes=tuple(boxes),
        )
    except InvalidInput as error:
        field = f"scene.{error.field}" if error.field else "scene"
        raise InvalidInput(f"scene: {error.message}", field=field) from error


def check_collisions(
    grasps: GraspBatch, scene: CollisionScene, *, report_links: bool = True
) -> CollisionFlags:
    """Collision flags of ``grasps`` (in the scene's frame) with per-grasp contacts (empty
    for every grasp when ``report_links`` is False: the verdicts only)."""
    result = check_hand_collisions(
        grasps.as_matrices(),
        grasps.joints_in_order(JOINT_NAMES_15),
        scene,
        report_links=report_links,
    )
    return CollisionFlags(in_collision=result.in_collision.copy(), contacts=result.contacts)


def first_free(flags: CollisionFlags, k: int) -> IntArray:
    """Positions of the first ``k`` collision-free entries of ``flags``, in order (fewer when
    fewer are free; possibly none)."""
    free: IntArray = np.flatnonzero(~flags.in_collision)[:k]
    return free


def take_flags(flags: CollisionFlags, positions: IntArray) -> CollisionFlags:
    """The flags (contacts, back-offs) of the entries at ``positions``, in that order."""
    return CollisionFlags(
        in_collision=flags.in_collision[positions],
        contacts=tuple(flags.contacts[int(i)] for i in positions),
        backoff_m=None if flags.backoff_m is None else flags.backoff_m[positions],
    )


def clip_joints(grasps: GraspBatch) -> GraspBatch:
    """The batch with each joint clipped to the hand's limits."""
    order = [JOINT_NAMES_15.index(name) for name in grasps.joint_names]
    clipped = np.clip(grasps.joints, LOWER_15[order], UPPER_15[order])
    return GraspBatch(
        grasps.rotations, grasps.translations, clipped, grasps.frame_id, grasps.joint_names
    )


def _translation(offset: Float64Array) -> Float64Array:
    transform = np.eye(4)
    transform[:3, 3] = offset
    return transform


def _logmeanexp(values: Float64Array, axis: int) -> Float64Array:
    peak = np.max(values, axis=axis, keepdims=True)
    safe = np.where(np.isfinite(peak), peak, 0.0)
    result: Float64Array = np.log(np.mean(np.exp(values - safe), axis=axis)) + np.squeeze(
        safe, axis=axis
    )
    return result


class GraspPipeline:
    """The generate / evaluate pipeline of one FFHFlow (lvm or cnf) model version.

    Arguments:
        manifest: The version's validated manifest.
        graphs: Its graphs (an ``OnnxGraphs`` or any :class:`GraphRunner`).
        basis: (M, 3) float32 BPS basis [m] (the manifest's file, checksum verified).
        name: Model name reported in results (default the manifest's).
        version: Model version reported in results (default the manifest's).
        settings: Limits and knobs.
        shape_bank: The version's shape bank (manifest ``uncertainty.shape_bank``), or None.

    Raises:
        InvalidInput: A model kind this pipeline does not serve, a basis that does not match
            the manifest, or a shape bank built for another BPS size.
    """

    def __init__(
        self,
        manifest: ModelManifest,
        graphs: GraphRunner,
        *,
        basis: Float32Array,
        name: str | None = None,
        version: str | None = None,
        settings: PipelineSettings | None = None,
        shape_bank: ShapeBank | None = None,
    ) -> None:
        if manifest.kind not in SUPPORTED_KINDS:
            raise InvalidInput(
                f"model: kind {manifest.kind!r} is not served (only {list(SUPPORTED_KINDS)})",
                field="model",
            )
        self.manifest = manifest
        self.graphs = graphs
        self.settings = settings or PipelineSettings()
        self.name = name or manifest.name
        self.version = version or manifest.version
        self.kind = manifest.kind
        # The cVAE decodes poses directly (no flow vectors); its grasps still live in the
        # centroid frame with the hand's joint order, which the default parameterisation names.
        self.param = (
            decoding.GraspParameterisation() if self.kind == "cvae" else manifest.parameterisation()
        )
        voxel = self.settings.bps_voxel_size
        self.encoder = BpsEncoder(basis, voxel_size=voxel or manifest.bps.voxel_size)
        if self.encoder.size != manifest.bps.num_points:
            raise InvalidInput(
                f"bps_basis: {self.encoder.size} points, the manifest says "
                f"{manifest.bps.num_points}",
                field="bps_basis",
            )
        self.latent_dim: int | None = (
            manifest.graphs["prior_sample"].width("latent") if self.kind == "lvm" else None
        )
        self.cvae_latent_dim: int | None = (
            manifest.graphs["cvae_sample"].width("noise") if self.kind == "cvae" else None
        )
        self.has_evaluator = manifest.has_evaluator
        self.evaluator_reads_joints = (
            self.has_evaluator
            and manifest.graphs["evaluator"].width("pose") == decoding.POSE_AND_JOINTS
        )
        self.has_likelihood = self.kind != "cvae"
        # Generate-time noise temperatures (the cVAE's latent takes prior_temperature).
        self.sampling = manifest.sampling
        self.default_epsilon = self._usable_epsilon(float(manifest.ranking.epsilon))
        closing = manifest.ranking.closing
        self.closing_rule: ClosingRule | None = (
            None
            if closing is None
            else ClosingRule(closing.min_fingers, reach_margin_m=closing.reach_margin_m)
        )
        backoff = manifest.ranking.backoff
        self.backoff_rule: BackoffRule | None = (
            None if backoff is None else BackoffRule(backoff.step_m, backoff.max_m)
        )
        self.view_ranker = manifest.ranking.view_ranker
        self.feature_set = 1
        if self.view_ranker is not None:
            known = feature_set(self.view_ranker.features)
            if known is None:
                raise InvalidInput(
                    "ranking.view_ranker.features: the ranker was fitted on features this "
                    "server does not compute (known feature sets: "
                    + ", ".join(f"{v} ({len(n)} features)" for v, n in FEATURE_SETS.items())
                    + ", service.pipeline.view_ranking)",
                    field="ranking.view_ranker.features",
                )
            self.feature_set = known
        if shape_bank is not None and shape_bank.num_points != self.encoder.size:
            raise InvalidInput(
                f"shape_bank: built for {shape_bank.num_points} basis points, the model has "
                f"{self.encoder.size}",
                field="shape_bank",
            )
        self.shape_bank = shape_bank
        block = manifest.uncertainty
        self.object_calibration: uncertainty.Calibration | None = None
        self.view_calibration: uncertainty.Calibration | None = None
        if not block.placeholder and block.percentiles:
            if block.object_log_prob:
                self.object_calibration = uncertainty.Calibration(
                    block.percentiles, block.object_log_prob, block.ood_threshold_percentile
                )
            if block.view_log_prob:
                self.view_calibration = uncertainty.Calibration(
                    block.percentiles, block.view_log_prob, block.ood_threshold_percentile
                )

    # ------------------------------------------------------------------ validation

    def _points(self, value: object) -> Float64Array:
        shape = np.shape(value) if isinstance(value, np.ndarray | list | tuple) else None
        if shape and len(shape) >= 1 and shape[0] > self.settings.max_points:
            raise PayloadTooLarge(
                f"points: {shape[0]} points, at most {self.settings.max_points} allowed "
                "(downsample the cloud)",
                field="points",
            )
        return as_points(value, name="points", min_points=self.settings.min_points)

    def _validate_generate(self, request: GenerateRequest) -> _Generate:
        if not isinstance(request, GenerateRequest):
            raise InvalidInput("request: expected a GenerateRequest", field="request")
        request_frame = frame = _frame(request.frame_id, "frame_id")
        points = self._points(request.points)
        num_samples = _count(request.num_samples, "num_samples", 1, self.settings.max_samples)
        top_k = _count(request.top_k, "top_k", 1, num_samples)
        epsilon = (
            self.default_epsilon
            if request.epsilon is None
            else ranking.check_epsilon(request.epsilon)
        )
        if request.seed is not None:
            _count(request.seed, "seed", 0, 2**64 - 1)
        target = None
        if request.target_from_sensor is not None:
            target = check_transform(request.target_from_sensor, name="target_from_sensor")
            frame = _frame(request.target_frame_id, "target_frame_id")
        elif request.target_frame_id is not None:
            raise InvalidInput(
                "target_frame_id: given without target_from_sensor", field="target_frame_id"
            )
        if request.scene is not None and not isinstance(request.scene, SceneSpec):
            raise InvalidInput("scene: must be a SceneSpec or None", field="scene")
        free_only = _collision_free_only(request.collision_free_only, request.scene)
        return _Generate(
            points=points,
            num_samples=num_samples,
            top_k=top_k,
            epsilon=epsilon,
            seed=None if request.seed is None else int(request.seed),
            target=target,
            request_frame=request_frame,
            response_frame=frame,
            scene=request.scene,
            collision_free_only=free_only,
        )

    # ------------------------------------------------------------------ stages

    def _encode(self, points: Float64Array, timer: _Timer) -> tuple[EncodedCloud, Float32Array]:
        """BPS-encode; the feature is empty for the cVAE, whose decoder reads the BPS itself."""
        cloud = timer.run("bps", lambda: encode_cloud(points, self.encoder))
        if self.kind == "cvae":
            return cloud, np.zeros((1, 0), dtype=np.float32)
        feature = timer.run("encoder", lambda: cloud_feature(self.graphs, cloud.bps))
        return cloud, feature

    def _sample(
        self, valid: _Generate, cloud: EncodedCloud, feature: Float32Array, timer: _Timer
    ) -> _Samples:
        """K decoded centroid-frame grasps with their log-densities (NaN for the cVAE)."""
        noise = sampling.NoiseSource(valid.seed)
        if self.cvae_latent_dim is not None:
            latent_dim = self.cvae_latent_dim
            with timer.stage("cvae"):
                latent = sampling.tempered(
                    noise.prior(valid.num_samples, latent_dim), self.sampling.prior_temperature
                )
                grasps = sampling.sample_cvae(self.graphs, cloud.bps, latent)
            with timer.stage("decode"):
                decoded = decoding.decode_cvae(*grasps, frame_id=self.param.frame_id)
                if len(decoded) == 0:
                    raise GraspServiceError(f"{self.name}: the model produced no finite sample")
                if self.settings.clip_joints:
                    decoded = clip_joints(decoded)
                unavailable = np.full(len(decoded), math.nan)
                return _Samples(decoded, unavailable, unavailable)
        flows = sampling.sample_flows(
            self.graphs,
            feature,
            noise,
            valid.num_samples,
            latent_dim=self.latent_dim,
            flow_dim=self.param.flow_dim,
            timings=timer.ms,
            prior_temperature=self.sampling.prior_temperature,
            grasp_temperature=self.sampling.grasp_temperature,
        )
        with timer.stage("decode"):
            finite = flows.finite()
            if not finite.all():
                flows = flows.take(finite)
            if len(flows) == 0:
                raise GraspServiceError(f"{self.name}: the model produced no finite sample")
            decoded = decoding.decode_grasps(flows.grasps.astype(np.float64), self.param)
            if self.settings.clip_joints:
                decoded = clip_joints(decoded)
        object_log_probs = (
            flows.latent_log_prob if flows.latent_log_prob is not None else flows.grasp_log_prob
        )
        return _Samples(decoded, flows.grasp_log_prob, object_log_probs)

    def _usable_epsilon(self, requested: float) -> float:
        """The ranking weight this model can honour: 0 without an evaluator, 1 without a
        likelihood (the cVAE: nothing else to rank by), else ``requested``."""
        if not self.has_evaluator:
            return 0.0
        return requested if self.has_likelihood else 1.0

    def _object(
        self, log_probs: Float64Array | None, bps: Float32Array, timer: _Timer
    ) -> uncertainty.ObjectUncertaintyEstimate:
        """The Prior Flow's object uncertainty (unavailable for the cVAE) and, with a shape
        bank, the shape's novelty, which then sets the OOD flag."""
        estimate = (
            uncertainty.object_uncertainty(log_probs, self.object_calibration)
            if self.has_likelihood and log_probs is not None
            else uncertainty.unavailable()
        )
        bank = self.shape_bank
        if bank is None:
            return estimate
        novelty = timer.run("novelty", lambda: bank.novelty(bps))
        return uncertainty.with_shape_novelty(estimate, novelty)

    def _evaluator(self, bps: Float32Array, grasps: GraspBatch) -> Float64Array:
        """(K,) p(success) of centroid-frame grasps (NaN when the model has no evaluator)."""
        if not self.has_evaluator:
            return np.full(len(grasps), math.nan)
        pose = decoding.evaluator_pose(grasps, with_joints=self.evaluator_reads_joints)
        out = self.graphs.run("evaluator", {"bps": bps, "pose": pose})["probability"]
        return out.astype(np.float64).reshape(-1)

    # ------------------------------------------------------------------ generate

    def generate(self, request: GenerateRequest) -> GenerateResult:
        """Sample, score, rank and (optionally) collision-check grasps for one object.

        Non-finite samples (possible far in the tails of a flow) are dropped before ranking,
        so fewer than ``top_k`` grasps come back only when fewer than ``top_k`` samples were
        finite or, with ``collision_free_only``, collision-free (zero is an answer, not an
        error). A model without an evaluator ranks by view certainty alone (``epsilon`` 0,
        evaluator probabilities NaN). ``expand_joints`` is the transport's job
        (:func:`service.hand.expand_15_to_20` on the returned joints).

        Raises:
            InvalidInput: A bad request field (named in ``field``).
            PayloadTooLarge: More than ``max_points`` points.
            GraspServiceError: The model produced no finite sample.
        """
        timer = _Timer()
        valid = self._validate_generate(request)
        cloud, feature = self._encode(valid.points, timer)
        samples = self._sample(valid, cloud, feature, timer)
        grasps = samples.grasps
        probability = timer.run("evaluate", lambda: self._evaluator(cloud.bps, grasps))
        ranks_views = self._ranks_views(valid)
        with timer.stage("rank"):
            epsilon = self._usable_epsilon(valid.epsilon)
            # The best free grasps may lie anywhere in the ranking: filtering needs all of it,
            # and so does the view ranker, which orders every collision-free sample.
            ranked = ranking.rank(
                np.nan_to_num(probability, nan=0.0),
                np.nan_to_num(samples.grasp_log_prob, nan=0.0),
                epsilon=epsilon,
                k=len(grasps) if valid.collision_free_only or ranks_views else valid.top_k,
            )
            if not self.has_likelihood:
                ranked = ranking.without_likelihood(ranked)
            obj = self._object(samples.object_log_prob, cloud.bps, timer)
            order = ranked.order
            best = grasps[order].transformed(cloud.T_request_centroid, frame_id=valid.request_frame)
        collision = closing = view_rank = None
        if valid.scene is not None:
            with timer.stage("collision"):
                scene = collision_scene(
                    valid.scene, valid.points, cloud_radius=self.settings.cloud_radius
                )
                if ranks_views:  # verdicts of every sample; contacts once the top_k are known
                    collision = check_collisions(best, scene, report_links=False)
                    best, collision = self._back_off(scene, best, collision)
                else:
                    order, best, collision = self._collide(valid, scene, order, best)
            if self.closing_rule is not None and scene.cloud is not None:
                with timer.stage("closing"):
                    order, best, collision, closing = self._closing(scene, order, best, collision)
            if ranks_views:
                assert closing is not None
                with timer.stage("view_rank"):
                    order, best, collision, closing, view_rank = self._view_rank(
                        scene, order, best, collision, closing, probability, ranked
                    )
                    keep = (
                        first_free(collision, valid.top_k)
                        if valid.collision_free_only
                        else np.arange(min(valid.top_k, len(best)))
                    )
                    order, best, closing, view_rank = (
                        order[keep], best[keep], closing.take(keep), view_rank[keep]
                    )  # fmt: skip
                with timer.stage("collision"):
                    kept = take_flags(collision, keep)
                    if not valid.collision_free_only:  # free: no contact to report
                        checked = check_collisions(best, scene)
                        kept = CollisionFlags(
                            checked.in_collision, checked.contacts, kept.backoff_m
                        )
                    collision = kept
        with timer.stage("transform"):
            target = np.eye(4) if valid.target is None else valid.target
            out = best.transformed(target, frame_id=valid.response_frame)
        scores = GraspScores(
            evaluator_success_prob=probability[order],
            grasp_log_likelihood=ranked.grasp_log_prob[order],
            view_certainty=ranked.view_certainty[order],
            score=ranked.score[order],
            view_rank=view_rank,
        )
        return GenerateResult(
            model=self.name,
            version=self.version,
            epsilon=epsilon,
            grasps=out,
            scores=scores,
            collision=collision,
            object=obj,
            closing=closing,
            timings_ms=timer.ms,
        )

    def _ranks_views(self, valid: _Generate) -> bool:
        """The view ranker orders this request: the model has one (and with it a closing
        check) and the request's scene uses its cloud."""
        return (
            self.view_ranker is not None
            and self.closing_rule is not None
            and valid.scene is not None
            and valid.scene.use_cloud
        )

    def _collide(
        self, valid: _Generate, scene: CollisionScene, order: IntArray, best: GraspBatch
    ) -> tuple[IntArray, GraspBatch, CollisionFlags]:
        """Collision flags of the ranked request-frame grasps ``best`` (sample indices
        ``order``); with ``collision_free_only`` the first ``top_k`` free grasps only, with
        their indices and flags."""
        if not valid.collision_free_only:
            best, collision = self._back_off(scene, best, check_collisions(best, scene))
            return order, best, collision
        # Only free grasps come back, so no contact is ever reported: the boolean check
        # (several times cheaper than listing every touching link of every sample) suffices.
        collision = check_collisions(best, scene, report_links=False)
        best, collision = self._back_off(scene, best, collision)
        keep = first_free(collision, valid.top_k)
        return order[keep], best[keep], take_flags(collision, keep)

    def _back_off(
        self, scene: CollisionScene, best: GraspBatch, flags: CollisionFlags
    ) -> tuple[GraspBatch, CollisionFlags]:
        """With ``ranking.backoff``: each colliding grasp moved back along its approach axis
        to its first free placement (:mod:`.backoff`); the freed ones lose their contacts.
        Without it, ``best`` and ``flags`` unchanged."""
        if self.backoff_rule is None:
            return best, flags
        if not flags.in_collision.any():
            return best, CollisionFlags(flags.in_collision, flags.contacts, np.zeros(len(best)))
        moved = back_off(
            best.as_matrices(),
            best.joints_in_order(JOINT_NAMES_15),
            flags.in_collision,
            scene,
            self.backoff_rule,
        )
        grasps = GraspBatch(
            moved.palm_poses[:, :3, :3],
            moved.palm_poses[:, :3, 3],
            best.joints,
            best.frame_id,
            best.joint_names,
        )
        contacts = tuple(
            () if freed else links
            for freed, links in zip(moved.backoff_m > 0, flags.contacts, strict=True)
        )
        return grasps, CollisionFlags(moved.in_collision, contacts, moved.backoff_m)

    def _closing(
        self, scene: CollisionScene, order: IntArray, best: GraspBatch, flags: CollisionFlags
    ) -> tuple[IntArray, GraspBatch, CollisionFlags, ClosingCheck]:
        """The closing check of the checked grasps, and everything reordered so that those
        that pass come first (score order within each group)."""
        assert self.closing_rule is not None
        check = check_closing(
            best.as_matrices(),
            best.joints_in_order(JOINT_NAMES_15),
            flags.in_collision,
            scene,
            self.closing_rule,
        )
        preferred = preferred_order(check)
        return (
            order[preferred],
            best[preferred],
            take_flags(flags, preferred),
            check.take(preferred),
        )

    def _view_rank(
        self,
        scene: CollisionScene,
        order: IntArray,
        best: GraspBatch,
        flags: CollisionFlags,
        check: ClosingCheck,
        probability: Float64Array,
        ranked: ranking.Ranking,
    ) -> tuple[IntArray, GraspBatch, CollisionFlags, ClosingCheck, Float64Array]:
        """Everything reordered so that the checked grasps come in the view ranker's order,
        ahead of the others, and each grasp's ranker score (NaN where not checked)."""
        assert self.view_ranker is not None
        score = np.full(len(best), math.nan)
        if check.checked.any():
            features = check_view_features(
                check,
                best.as_matrices(),
                best.joints_in_order(JOINT_NAMES_15),
                scene,
                probability[order],
                ranked.grasp_log_prob[order],  # NaN (the cVAE) counts as 0 there
                version=self.feature_set,
                backoff_m=flags.backoff_m,
            )
            out = self.graphs.run(self.view_ranker.graph, {"features": features})["score"]
            score[check.checked] = out.astype(np.float64)
        new = ranked_order(check.checked, score[check.checked])
        return order[new], best[new], take_flags(flags, new), check.take(new), score[new]

    # ------------------------------------------------------------------ evaluate

    def evaluate(self, request: EvaluateRequest) -> EvaluateResult:
        """Score supplied grasps (evaluator, Grasp Flow density, collisions and, when the
        model has ``ranking.closing`` and the scene uses the cloud, the closing check), in
        their order: the closing check is reported per grasp, never used to reorder.

        Raises:
            InvalidInput: A bad request field (named in ``field``).
            JointLimitError: A grasp's joints are outside the hand's limits.
            PayloadTooLarge: More than ``max_points`` points.
        """
        timer = _Timer()
        if not isinstance(request, EvaluateRequest):
            raise InvalidInput("request: expected an EvaluateRequest", field="request")
        if not isinstance(request.grasps, GraspBatch):
            raise InvalidInput("grasps: expected a GraspBatch", field="grasps")
        _count(len(request.grasps), "grasps", 1, self.settings.max_samples)
        points = self._points(request.points)
        check_joint_limits(request.grasps.joints_in_order(JOINT_NAMES_15), name="grasps.joints")
        if request.scene is not None and not isinstance(request.scene, SceneSpec):
            raise InvalidInput("scene: must be a SceneSpec or None", field="scene")
        cloud, feature = self._encode(points, timer)
        centred = request.grasps.transformed(
            _translation(-cloud.centroid), frame_id=self.param.frame_id
        )
        object_log_probs: Float64Array | None = None
        if not self.has_likelihood:
            log_pg: Float64Array = np.full(len(centred), math.nan)
        else:
            log_pg, object_log_probs = self._densities(centred, feature, timer)
        obj = self._object(object_log_probs, cloud.bps, timer)
        probability = timer.run("evaluate", lambda: self._evaluator(cloud.bps, centred))
        collision = closing = None
        if request.scene is not None:
            scene_spec = request.scene
            with timer.stage("collision"):
                scene = collision_scene(scene_spec, points, cloud_radius=self.settings.cloud_radius)
                collision = check_collisions(request.grasps, scene)
            if self.closing_rule is not None and scene.cloud is not None:
                # Reported per grasp only: evaluate keeps the caller's order.
                with timer.stage("closing"):
                    closing = check_closing(
                        request.grasps.as_matrices(),
                        request.grasps.joints_in_order(JOINT_NAMES_15),
                        collision.in_collision,
                        scene,
                        self.closing_rule,
                    )
        return EvaluateResult(
            model=self.name,
            version=self.version,
            evaluator_success_prob=probability,
            grasp_log_likelihood=log_pg,
            collision=collision,
            object=obj,
            closing=closing,
            timings_ms=timer.ms,
        )

    def _densities(
        self, centred: GraspBatch, feature: Float32Array, timer: _Timer
    ) -> tuple[Float64Array, Float64Array]:
        """Grasp Flow log-density of each centroid-frame grasp, and the log-densities the
        object uncertainty averages (the Prior Flow's, or the cnf's own samples')."""
        encoded = decoding.encode_grasps(centred, self.param)
        noise = sampling.NoiseSource(self.settings.evaluate_seed)
        num, k = self.settings.evaluate_latents, len(centred)
        if self.latent_dim is not None:
            latent_noise = noise.prior(num, self.latent_dim)
            prior = timer.run(
                "prior_flow", lambda: sampling.sample_latents(self.graphs, feature, latent_noise)
            )
            with timer.stage("grasp_flow"):
                context = np.tile(prior.latents, (k, 1))
                rows = np.repeat(encoded, num, axis=0)
                table = sampling.grasp_log_prob(self.graphs, context, rows).reshape(k, num)
                log_pg = (
                    table.max(axis=1)
                    if self.settings.evaluate_reduction == "max"
                    else _logmeanexp(table, axis=1)
                )
            object_log_probs = prior.log_prob
        else:
            with timer.stage("grasp_flow"):
                log_pg = sampling.grasp_log_prob(self.graphs, feature, encoded)
                _, object_log_probs = sampling.sample_grasps(
                    self.graphs, feature, noise.grasp(num, self.param.flow_dim)
                )
        return log_pg, object_log_probs

    # ------------------------------------------------------------------ warm-up

    def warm_up(self, *, num_samples: int = 100) -> None:
        """Run generate (with a plane-and-cloud scene) and evaluate once on a synthetic cloud
        so that every graph, the KD-tree code and the hand's collision shapes are exercised
        before the model reports ready.

        Raises:
            Whatever a request would raise: a model that fails here is not ready.
        """
        rng = np.random.default_rng(0)
        directions = rng.standard_normal((2000, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        points = (0.04 * directions + np.array([0.0, 0.0, 0.5])).astype(np.float32)
        num = min(num_samples, self.settings.max_samples)
        scene = SceneSpec(
            support_plane_point=np.array([0.0, 0.045, 0.5]),
            support_plane_normal=np.array([0.0, -1.0, 0.0]),
        )
        result = self.generate(
            GenerateRequest(
                points=points,
                frame_id="warm_up",
                num_samples=num,
                top_k=min(5, num),
                seed=0,
                scene=scene,
            )
        )
        self.evaluate(EvaluateRequest(points=points, grasps=result.grasps, scene=scene))
