"""REST wire models (pydantic) of the domain API ``/v1`` and the OIP endpoints ``/v2``.

A leaf: imports nothing from ``service`` (engineering guide, guideline 3); the REST routes
convert these to and from ``service.types``. Large float arrays (``points``) are declared
with their JSON schema but not validated element by element here: the data plane checks
them vectorised with numpy (serving conventions section 3).

Units: metres, radians; quaternions are ``(x, y, z, w)``; 4x4 matrices are row-major.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema

Vector3 = Annotated[list[float], Field(min_length=3, max_length=3)]
"""Three numbers, e.g. a position [m] or a direction."""
Quaternion = Annotated[list[float], Field(min_length=4, max_length=4)]
"""``(x, y, z, w)``, unit norm (normalised when within 10 %)."""
Matrix4 = Annotated[
    list[Annotated[list[float], Field(min_length=4, max_length=4)]],
    Field(min_length=4, max_length=4),
]
"""A 4x4 row-major rigid transform (proper rotation block, bottom row 0 0 0 1)."""

Points = Annotated[
    Any,
    WithJsonSchema(
        {
            "type": "array",
            "items": {
                "type": "array",
                "items": {"type": "number"},
                "minItems": 3,
                "maxItems": 3,
            },
            "description": "N x 3 points [m] in frame_id (N >= 1, finite).",
        }
    ),
]
"""An N x 3 cloud; checked by the data plane (shape, finiteness, limits), not here."""


class _Wire(BaseModel):
    model_config = ConfigDict(extra="forbid")


# --- shared pieces -------------------------------------------------------------------------


class ModelRef(_Wire):
    """A model name and, optionally, a version (default: the latest)."""

    name: str | None = Field(default=None, description="Model name; null = the default model.")
    version: str | None = Field(default=None, description="Numeric version; null = latest.")


class SupportPlane(_Wire):
    """A table: solid below the plane through ``point`` with upward ``normal``."""

    point: Vector3 = Field(description="A point on the plane [m], request frame.")
    normal: Vector3 = Field(description="Upward normal (normalised by the server).")


class ObstacleBox(_Wire):
    """A box obstacle, centred at ``pose`` (request frame)."""

    name: str = Field(description="Unique name, reported in collision contacts.")
    half_extents: Vector3 = Field(description="Half side lengths [m], all > 0.")
    pose: Matrix4 | None = Field(default=None, description="Centre pose; null = identity.")


class Scene(_Wire):
    """What returned grasps are collision-checked against (request frame)."""

    support_plane: SupportPlane | None = None
    boxes: list[ObstacleBox] = Field(default_factory=list)
    use_cloud: bool = Field(default=True, description="Test against the object's own points.")


class ObjectRefIn(_Wire):
    """The object to simulate: exactly one of ``registered_id``, ``urdf_text`` (+ ``assets``)
    or ``mesh_bytes`` (+ ``mesh_format``). Bytes are base64."""

    registered_id: str | None = None
    urdf_text: str | None = None
    assets: dict[str, str] = Field(default_factory=dict, description="file name -> base64")
    mesh_bytes: str | None = Field(default=None, description="base64 of an OBJ or STL mesh [m]")
    mesh_format: Literal["obj", "stl"] | None = None
    require_watertight: bool = True


class ValidationOptions(_Wire):
    """Ask generate to queue a PyBullet lift test of its best grasps."""

    object: ObjectRefIn
    object_from_frame: Matrix4 | None = Field(
        default=None,
        description="Pose of the response frame in the object frame; null only when the "
        "response frame is 'object'.",
    )
    top_k: int | None = Field(default=None, description="Grasps to test; null = all returned.")
    job_id: str | None = Field(default=None, description="Client-chosen id (idempotent).")
    object_pose: Matrix4 | None = None
    settings: dict[str, Any] = Field(default_factory=dict, description="Trial settings.")
    timeout_s: float | None = None


# --- generate ---------------------------------------------------------------------------


class GenerateGraspsRequest(_Wire):
    """``POST /v1/grasps/generate`` as JSON (binary bodies take these as query parameters)."""

    request_id: str | None = Field(default=None, description="Echoed; else x-request-id.")
    points: Points
    frame_id: str = Field(description="Frame of the points, e.g. the camera optical frame.")
    T_target_from_sensor: Matrix4 | None = Field(
        default=None, description="Rigid transform; poses are then returned in target_frame_id."
    )
    target_frame_id: str | None = None
    num_samples: int | None = Field(default=None, description="Grasps sampled (default 100).")
    top_k: int | None = Field(default=None, description="Grasps returned (default 20).")
    epsilon: float | None = Field(default=None, description="Evaluator weight in [0, 1].")
    seed: int | None = Field(default=None, description="Sampling seed; null = random.")
    scene: Scene | None = None
    model: ModelRef | None = None
    expand_joints: bool = Field(default=False, description="Also return the 20 joints.")
    include_matrix: bool = Field(default=False, description="Also return 4x4 palm poses.")
    downsample: bool = Field(default=False, description="Voxel-downsample above max_points.")
    collision_free_only: bool = Field(
        default=False,
        description="Collision-check every ranked sample against scene (required) and return "
        "the best top_k collision-free ones (fewer, possibly none, when fewer are free).",
    )
    validation: ValidationOptions | None = None


class GenerateQuery(_Wire):
    """Query parameters of a binary ``POST /v1/grasps/generate`` (same meaning as the JSON
    fields; ``scene`` and ``validation`` as JSON text)."""

    request_id: str | None = None
    frame_id: str | None = None
    T_target_from_sensor: str | None = Field(
        default=None, description="16 comma-separated numbers, row-major."
    )
    target_frame_id: str | None = None
    num_samples: int | None = None
    top_k: int | None = None
    epsilon: float | None = None
    seed: int | None = None
    model: str | None = None
    model_version: str | None = None
    expand_joints: bool | None = None
    include_matrix: bool | None = None
    downsample: bool | None = None
    collision_free_only: bool | None = None
    scene: str | None = Field(default=None, description="A Scene object as JSON text.")
    validation: str | None = Field(default=None, description="ValidationOptions as JSON.")


class ModelId(BaseModel):
    """The model version that served a request."""

    name: str
    version: str


class Hand(BaseModel):
    """The hand the grasps are for."""

    name: str = Field(description="e.g. dlr-hit-ii")
    grasp_frame: str = Field(description="The frame palm_pose positions, e.g. palm_link.")
    joint_names: list[str] = Field(description="Order of joint_positions (15).")
    joint_names_20: list[str] | None = Field(
        default=None, description="Order of joint_positions_20, when expanded."
    )


class ObjectUncertaintyOut(BaseModel):
    """Object-level uncertainty: the Prior Flow's likelihood and, when the model has a shape
    bank, the shape's distance to the training views (which then sets the OOD flag)."""

    prior_log_likelihood: float | None = Field(
        description="Higher = more familiar shape; null when the model has no likelihood (cVAE)."
    )
    ood_percentile: float | None = Field(
        description="Among in-distribution validation objects, 0..100; null when the model "
        "carries no calibration."
    )
    out_of_distribution: bool = Field(
        description="Flagged novel: by the shape bank when the model has one, else below the "
        "Prior Flow's OOD threshold percentile; false without either (see ood_source)."
    )
    shape_distance_m: float | None = Field(
        description="[m] RMS difference between the cloud's BPS code and the nearest training "
        "view's (higher = more novel); null when the model has no shape bank."
    )
    shape_percentile: float | None = Field(
        description="Where shape_distance_m falls among familiar views, 0..100 (higher = more "
        "novel); null when the model has no shape bank."
    )
    ood_source: str = Field(
        description="What set out_of_distribution: 'shape_bank', 'prior_flow' (the calibrated "
        "ood_percentile) or 'none' (neither: always false).",
        examples=["shape_bank", "prior_flow", "none"],
    )


class PalmPose(BaseModel):
    """Pose of ``palm_link`` in ``frame_id``."""

    position: list[float] = Field(description="[m]")
    quaternion_xyzw: list[float] = Field(description="x, y, z, w (ROS order), w >= 0")
    matrix: list[list[float]] | None = Field(default=None, description="4x4 row-major.")
    frame_id: str


class Scores(BaseModel):
    """All higher-is-better."""

    evaluator_success_prob: float | None = Field(
        description="Evaluator p(success), [0, 1]; null when the model ships no evaluator."
    )
    grasp_log_likelihood: float | None = Field(
        description="Grasp Flow log-density; null when the model has no likelihood (cVAE)."
    )
    view_certainty: float | None = Field(
        description="Min-max of the log-likelihood, [0, 1]; null when there is none (cVAE)."
    )
    score: float = Field(description="eps * success_prob + (1 - eps) * view_certainty.")
    view_rank: float | None = Field(
        description="The view ranker's score (manifest ranking.view_ranker): the checked "
        "(collision-free) grasps are served in decreasing view_rank, ahead of the others; "
        "null for a grasp in collision, for a model without a view ranker and when the "
        "request has no scene using the cloud.",
    )


class Contact(BaseModel):
    """A hand link touching a scene part."""

    link: str
    other: str = Field(description="'cloud', 'support_plane' or a box name.")


class Collision(BaseModel):
    """Collision verdict of one grasp (python-fcl)."""

    in_collision: bool
    links: list[str] = Field(description="Hand links in collision.")
    contacts: list[Contact]
    backoff_m: float = Field(
        default=0.0,
        description="[m] how far the palm was moved back along its approach axis "
        "(palm_link +z) to free it (the model's ranking.backoff; docs/api.md, 'Back-off'); "
        "0 = where the model put it. palm_pose is the moved pose.",
    )


class ClosingOut(BaseModel):
    """The closing check of one grasp: its fingers swept closed against the request's cloud
    (service.pipeline.closing). In a generate response grasps with ``preferred`` come first;
    evaluate keeps the caller's order."""

    checked: bool = Field(description="False for a grasp in collision (not checked).")
    fingers: list[str] = Field(description="Fingers whose closing touches the cloud.")
    grasp_centre_above_top_m: float | None = Field(
        description="[m] the grasp centre's height above the highest observed point, along "
        "the support plane's normal (negative = below); null without a plane or unchecked."
    )
    preferred: bool = Field(description="Passed the model's rule (ranking.closing).")


class GraspOut(BaseModel):
    """One grasp, in rank order."""

    id: str = Field(description="Unique within the response.")
    rank: int = Field(
        description="1 = best: by scores.score, closing-check-preferred grasps first; with a "
        "view ranker the checked grasps first, by scores.view_rank."
    )
    palm_pose: PalmPose
    joint_names: list[str]
    joint_positions: list[float] = Field(description="[rad], 15, in joint_names order.")
    joint_positions_20: list[float] | None = Field(
        default=None, description="[rad], 20, in hand.joint_names_20 order (on request)."
    )
    scores: Scores
    collision: Collision | None = Field(default=None, description="null without a scene.")
    closing: ClosingOut | None = Field(
        default=None,
        description="null when the model has no closing check or the scene leaves out the "
        "cloud; with it, preferred grasps rank first (score order within each group).",
    )


class GenerateGraspsResponse(BaseModel):
    """Ranked grasps for one object."""

    request_id: str
    model: ModelId
    frame_id: str = Field(description="Frame of every palm_pose.")
    hand: Hand
    epsilon: float
    object: ObjectUncertaintyOut
    timings: dict[str, float] = Field(description="Per-stage wall time [ms].")
    grasps: list[GraspOut]
    validation_job_id: str | None = Field(
        default=None, description="Set when validation was requested: GET /v1/validations/{id}."
    )


# --- evaluate ---------------------------------------------------------------------------


class PoseIn(_Wire):
    """A palm pose: ``matrix``, or ``position`` with ``quaternion_xyzw``."""

    position: Vector3 | None = None
    quaternion_xyzw: Quaternion | None = None
    matrix: Matrix4 | None = None


class GraspIn(_Wire):
    """A grasp to evaluate or validate."""

    palm_pose: PoseIn
    joint_positions: list[float] = Field(description="[rad], 15 values.")
    joint_names: list[str] | None = Field(
        default=None, description="Order of joint_positions; null = the hand's 15 joints."
    )


class EvaluateGraspsRequest(_Wire):
    """``POST /v1/grasps/evaluate``: score grasps you supply."""

    request_id: str | None = None
    points: Points
    frame_id: str = Field(description="Frame of the points and of the grasps.")
    grasps: list[GraspIn]
    scene: Scene | None = None
    model: ModelRef | None = None


class EvaluatedScores(BaseModel):
    """Scores of a supplied grasp."""

    evaluator_success_prob: float | None = Field(
        description="Evaluator p(success); null when the model ships no evaluator."
    )
    grasp_log_likelihood: float | None = Field(
        description="Grasp Flow log-density; null when the model has no likelihood (cVAE)."
    )


class EvaluatedGrasp(BaseModel):
    """Scores of the grasp at ``index`` of the request."""

    index: int
    scores: EvaluatedScores
    collision: Collision | None = None
    closing: ClosingOut | None = Field(
        default=None,
        description="null when the model has no closing check, there is no scene or the "
        "scene leaves out the cloud; reported only: results keep the caller's order.",
    )


class EvaluateGraspsResponse(BaseModel):
    """Scores in the caller's order (not ranked)."""

    request_id: str
    model: ModelId
    frame_id: str
    object: ObjectUncertaintyOut
    timings: dict[str, float]
    results: list[EvaluatedGrasp]


# --- validations -----------------------------------------------------------------------


class ValidationRequest(_Wire):
    """``POST /v1/validations``: lift-test grasps in PyBullet."""

    job_id: str | None = Field(default=None, description="Client-chosen id (idempotent).")
    object: ObjectRefIn
    frame_id: str = Field(default="object", description="Frame of the grasps.")
    object_from_frame: Matrix4 | None = Field(
        default=None, description="Pose of frame_id in the object frame (unless 'object')."
    )
    grasps: list[GraspIn]
    object_pose: Matrix4 | None = None
    settings: dict[str, Any] = Field(default_factory=dict)
    timeout_s: float | None = None


class TrialOutcomeOut(BaseModel):
    """Outcome of one grasp's lift test."""

    index: int
    label: Literal["success", "failure", "collision"]
    lift_height_m: float
    reason: str | None = None
    contact_links: list[str] = Field(default_factory=list)


class JobErrorOut(BaseModel):
    """Why a job failed."""

    code: str
    message: str
    field: str | None = None


class ValidationJob(BaseModel):
    """A validation job's state (results once succeeded)."""

    job_id: str
    kind: str
    state: Literal["queued", "running", "succeeded", "failed"]
    attempts: int
    results: list[TrialOutcomeOut]
    error: JobErrorOut | None = None
    submitted_at: float | None = None
    finished_at: float | None = None


# --- models ----------------------------------------------------------------------------


class Limits(BaseModel):
    """Request limits in force."""

    max_points: int
    max_samples: int
    default_num_samples: int
    default_top_k: int
    max_request_bytes: int
    max_grasps_evaluate: int


class CalibrationOut(BaseModel):
    """The in-distribution curves behind ``object.ood_percentile`` (``ffhflow calibrate``)."""

    placeholder: bool = Field(description="True: no measured curve; percentiles are null.")
    percentiles: list[float] = Field(description="Increasing, 0..100.")
    object_log_prob: list[float] = Field(
        description="Prior Flow log-likelihood at each percentile (validation views)."
    )
    view_log_prob: list[float] = Field(
        description="Grasp Flow log-likelihood at each percentile (their samples)."
    )
    ood_threshold_percentile: float = Field(
        description="Objects below this percentile are flagged out of distribution (when the "
        "model has no shape bank)."
    )
    shape_percentiles: list[float] = Field(
        default_factory=list,
        description="Increasing, 0..100: the shape bank's curve; empty without a shape bank.",
    )
    shape_distance_m: list[float] = Field(
        default_factory=list,
        description="[m] familiar views' shape distances at each shape percentile (higher = "
        "more novel); empty without a shape bank.",
    )
    shape_ood_threshold_percentile: float | None = Field(
        default=None,
        description="Shapes above this percentile are flagged out of distribution; null "
        "without a shape bank.",
    )


class SamplingOut(BaseModel):
    """Generate-time noise temperatures of a model (1.0 = its trained distribution)."""

    prior_temperature: float = Field(
        default=1.0, description="Scale of the Prior Flow's noise (the cVAE's latent)."
    )
    grasp_temperature: float = Field(
        default=1.0, description="Scale of the Grasp Flow's noise; below 1: nearer its modes."
    )


class ClosingRuleOut(BaseModel):
    """The model's closing check (manifest ``ranking.closing``; docs/api.md "Closing check")."""

    min_fingers: int = Field(description="Fewest fingers whose closing touches the cloud.")
    reach_margin_m: float | None = Field(
        description="[m] how far the grasp centre may lie above the observed top; null: no "
        "reach test."
    )


class BackoffOut(BaseModel):
    """The model's back-off of colliding samples (manifest ``ranking.backoff``)."""

    step_m: float = Field(description="[m] distance added per try.")
    max_m: float = Field(description="[m] largest back-off tried.")


class ModelOut(BaseModel):
    """One served model version."""

    name: str
    version: str
    kind: str
    ready: bool
    hand: str
    grasp_frame: str
    joint_names: list[str]
    joint_names_20: list[str]
    epsilon: float = Field(description="Default evaluator weight of scores.score.")
    max_samples: int
    input_frame: str = Field(description="The frame convention the model was trained in.")
    scores: dict[str, str] = Field(description="Definitions of the score fields.")
    limits: Limits
    error: str | None = None
    calibration: CalibrationOut | None = None
    sampling: SamplingOut = SamplingOut()
    closing: ClosingRuleOut | None = Field(
        default=None, description="The closing check of the served order; null: none."
    )
    view_ranker: bool = Field(
        default=False,
        description="Has a view ranker (ranking.view_ranker): generate serves the checked "
        "grasps in its order and reports scores.view_rank.",
    )
    shape_bank: bool = Field(
        default=False,
        description="Has a shape bank (uncertainty.shape_bank): generate and evaluate report "
        "object.shape_distance_m and shape_percentile, and the bank sets "
        "object.out_of_distribution.",
    )
    backoff: BackoffOut | None = Field(
        default=None,
        description="The back-off of colliding samples (ranking.backoff; docs/api.md "
        "'Back-off'); null: none.",
    )


class ModelList(BaseModel):
    """Every served model version."""

    models: list[ModelOut]


class ModelDetail(ModelOut):
    """A model version plus every version of the same model."""

    versions: list[str]


# --- errors -------------------------------------------------------------------------------


class ErrorBody(BaseModel):
    """Machine-readable error."""

    code: str = Field(description="e.g. invalid_point_cloud, model_not_found, overloaded")
    message: str
    field: str | None = Field(default=None, description="The request field at fault.")


class ErrorResponse(BaseModel):
    """Every error of ``/v1`` (and ``/metrics``)."""

    error: ErrorBody
    request_id: str


# --- OIP (/v2) -----------------------------------------------------------------------------


class V2Error(BaseModel):
    """OIP error body on ``/v2`` paths."""

    error: str


class V2Live(BaseModel):
    live: bool


class V2Ready(BaseModel):
    ready: bool


class V2ModelReady(BaseModel):
    name: str
    ready: bool


class V2ServerMetadata(BaseModel):
    name: str
    version: str
    extensions: list[str]


class V2Tensor(BaseModel):
    name: str
    datatype: str
    shape: list[int] = Field(description="-1 = variable size.")


class V2ModelMetadata(BaseModel):
    name: str
    versions: list[str]
    platform: str
    inputs: list[V2Tensor]
    outputs: list[V2Tensor]
