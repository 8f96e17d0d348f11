"""Typed, frozen results and inputs of the grasp service (REST and gRPC give the same objects).

Units: metres, radians. A palm pose is the pose of the hand's ``palm_link`` in ``frame_id``.
Quaternion order is always in the name: ``quaternion_xyzw`` (ROS order, what the server
sends, w >= 0) or ``quaternion_wxyz``. Matrices are 4x4 homogeneous, row-major. Scores are
all higher-is-better (``docs/api.md``).

Values are stored as tuples (so the objects are immutable and comparable); the array helpers
(``matrix``, ``matrices()``, ``joint_array()``, ...) return fresh numpy arrays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

JOB_DONE_STATES = frozenset({"succeeded", "failed"})


def _opt_float(value: Any) -> float | None:
    """A finite float, or None (null on REST, NaN on gRPC)."""
    if value is None:
        return None
    number = float(value)
    return number if np.isfinite(number) else None


def _floats(values: Any) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def _opt_floats(values: Any) -> tuple[float, ...] | None:
    return None if values is None else _floats(values)


def quaternion_xyzw_to_matrix(q_xyzw: Sequence[float]) -> FloatArray:
    """(3, 3) rotation of a unit quaternion given as (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q_xyzw)
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    if norm == 0.0:
        raise ValueError("quaternion_xyzw: zero quaternion")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quaternion_xyzw(rotation: npt.ArrayLike) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a (3, 3) rotation (or the rotation block of a 4x4), with w >= 0."""
    m = np.asarray(rotation, dtype=np.float64)[:3, :3]
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s)
    arr = np.asarray(q, dtype=np.float64)
    arr /= np.linalg.norm(arr)
    if arr[3] < 0:
        arr = -arr
    return (float(arr[0]), float(arr[1]), float(arr[2]), float(arr[3]))


# --- results -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelId:
    """The model version that answered."""

    name: str
    version: str


@dataclass(frozen=True)
class PalmPose:
    """Pose of ``palm_link`` in ``frame_id``.

    Attributes:
        position: (x, y, z) [m].
        quaternion_xyzw: (x, y, z, w), ROS order, w >= 0.
        frame_id: The frame of the pose.
    """

    position: tuple[float, ...]
    quaternion_xyzw: tuple[float, ...]
    frame_id: str

    @property
    def quaternion_wxyz(self) -> tuple[float, ...]:
        """(w, x, y, z), scalar first (e.g. for transforms3d / Eigen constructors)."""
        x, y, z, w = self.quaternion_xyzw
        return (w, x, y, z)

    @property
    def matrix(self) -> FloatArray:
        """(4, 4) float64 homogeneous transform ``T_frame_palm`` (row-major)."""
        transform = np.eye(4)
        transform[:3, :3] = quaternion_xyzw_to_matrix(self.quaternion_xyzw)
        transform[:3, 3] = self.position
        return transform

    @property
    def rotation(self) -> FloatArray:
        """(3, 3) float64 rotation block."""
        return quaternion_xyzw_to_matrix(self.quaternion_xyzw)

    @classmethod
    def from_matrix(cls, matrix: npt.ArrayLike, frame_id: str) -> PalmPose:
        """From a (4, 4) rigid transform."""
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"matrix: expected (4, 4), got {m.shape}")
        return cls(_floats(m[:3, 3]), matrix_to_quaternion_xyzw(m), frame_id)


@dataclass(frozen=True)
class GraspScores:
    """All higher-is-better; see ``docs/api.md``."""

    evaluator_success_prob: float | None
    """Evaluator p(success), [0, 1]; None when the model ships no evaluator."""
    grasp_log_likelihood: float | None
    """Grasp Flow log-density: higher = less view uncertainty; None without a likelihood
    (e.g. a cVAE model)."""
    view_certainty: float | None
    """Min-max of ``grasp_log_likelihood`` over this request's samples, [0, 1]; None without
    a likelihood."""
    score: float
    """epsilon * evaluator_success_prob + (1 - epsilon) * view_certainty, [0, 1]."""
    view_rank: float | None = None
    """The server's view ranker score: ``generate`` serves the collision-free (checked)
    grasps in decreasing ``view_rank``, ahead of the others; None for a grasp in collision,
    for a model without a view ranker (``ModelInfo.view_ranker``) or without a scene that
    uses the cloud."""


@dataclass(frozen=True)
class Contact:
    """A hand link touching a scene part (``cloud``, ``support_plane`` or a box name)."""

    link: str
    other: str


@dataclass(frozen=True)
class Collision:
    """Collision verdict of one grasp (python-fcl, on the server)."""

    in_collision: bool
    links: tuple[str, ...]
    contacts: tuple[Contact, ...]
    backoff_m: float = 0.0
    """[m] how far the server moved the palm back along its approach axis (palm_link +z)
    to free it (the model's ``ranking.backoff``); 0 = where the model put it. The pose you
    get is the moved one."""


@dataclass(frozen=True)
class ClosingCheck:
    """The server's closing check of one grasp: its fingers swept closed against the cloud
    you sent. ``generate`` returns preferred grasps ahead of the others; ``evaluate`` keeps
    your order."""

    checked: bool
    """False for a grasp in collision (not checked)."""
    fingers: tuple[str, ...]
    """The fingers whose closing touches the cloud."""
    grasp_centre_above_top_m: float | None
    """[m] the grasp centre's height above the highest observed point, along the support
    plane's normal (negative = below); None without a plane or when not checked."""
    preferred: bool
    """Passed the model's rule (so ``generate`` ranks it ahead of the grasps that did not)."""


@dataclass(frozen=True)
class Grasp:
    """One returned grasp, in rank order (``rank`` 1 = best: by ``scores.score``, grasps the
    closing check prefers first; with a view ranker the checked grasps first, by
    ``scores.view_rank``)."""

    id: str
    rank: int
    palm_pose: PalmPose
    joint_names: tuple[str, ...]
    joint_positions: tuple[float, ...]
    """[rad], 15 values in ``joint_names`` order (the pre-shape)."""
    scores: GraspScores
    collision: Collision | None = None
    """None when the request had no ``scene``."""
    joint_positions_20: tuple[float, ...] | None = None
    """[rad], 20 values in ``Hand.joint_names_20`` order, with ``expand_joints``."""
    closing: ClosingCheck | None = None
    """None when the model has no closing check or the scene leaves out the cloud."""

    @property
    def frame_id(self) -> str:
        return self.palm_pose.frame_id

    @property
    def position(self) -> tuple[float, ...]:
        return self.palm_pose.position

    @property
    def quaternion_xyzw(self) -> tuple[float, ...]:
        return self.palm_pose.quaternion_xyzw

    @property
    def quaternion_wxyz(self) -> tuple[float, ...]:
        return self.palm_pose.quaternion_wxyz

    @property
    def matrix(self) -> FloatArray:
        """(4, 4) float64 pose of ``palm_link`` in ``frame_id``."""
        return self.palm_pose.matrix

    def joint_array(self) -> FloatArray:
        """(15,) float64 joint positions [rad] in ``joint_names`` order."""
        return np.asarray(self.joint_positions, dtype=np.float64)

    def joints_by_name(self) -> dict[str, float]:
        """Joint name -> position [rad]."""
        return dict(zip(self.joint_names, self.joint_positions, strict=True))


@dataclass(frozen=True)
class HandInfo:
    """The hand the grasps are for."""

    name: str
    grasp_frame: str
    joint_names: tuple[str, ...]
    joint_names_20: tuple[str, ...] | None = None


@dataclass(frozen=True)
class ObjectUncertainty:
    """Object-level uncertainty: the Prior Flow's likelihood and, when the model has a shape
    bank (``ModelInfo.shape_bank``), the shape's distance to the training views."""

    prior_log_likelihood: float | None
    """Higher = a more familiar shape; None when the model has no likelihood (cVAE)."""
    ood_percentile: float | None
    """Where the object falls among in-distribution validation objects, 0..100; None when the
    model carries no calibration."""
    out_of_distribution: bool
    """Flagged novel: by the shape bank when the model has one, else by ``ood_percentile``
    (see ``ood_source``)."""
    shape_distance_m: float | None = None
    """[m] RMS difference between the cloud's BPS code and the nearest training view's
    (higher = more novel); None without a shape bank (or from servers that do not say)."""
    shape_percentile: float | None = None
    """Where ``shape_distance_m`` falls among familiar views, 0..100 (higher = more novel);
    None without a shape bank."""
    ood_source: str | None = None
    """What set ``out_of_distribution``: ``"shape_bank"``, ``"prior_flow"`` or ``"none"``;
    None from servers that do not say."""


@dataclass(frozen=True)
class GenerateResult:
    """The answer of ``generate``: ranked grasps for one object."""

    request_id: str
    model: ModelId
    frame_id: str
    hand: HandInfo
    epsilon: float
    object: ObjectUncertainty
    timings: Mapping[str, float]
    """Per-stage wall time [ms] (``total``, ``bps``, ``grasp_flow``, ...)."""
    grasps: tuple[Grasp, ...]
    validation_job_id: str | None = None

    def __len__(self) -> int:
        return len(self.grasps)

    def matrices(self) -> FloatArray:
        """(K, 4, 4) float64 palm poses in ``frame_id``."""
        return np.stack([g.matrix for g in self.grasps]) if self.grasps else np.zeros((0, 4, 4))

    def positions(self) -> FloatArray:
        """(K, 3) float64 palm positions [m]."""
        return np.asarray([g.position for g in self.grasps], dtype=np.float64).reshape(-1, 3)

    def quaternions_xyzw(self) -> FloatArray:
        """(K, 4) float64 quaternions (x, y, z, w)."""
        return np.asarray([g.quaternion_xyzw for g in self.grasps], np.float64).reshape(-1, 4)

    def quaternions_wxyz(self) -> FloatArray:
        """(K, 4) float64 quaternions (w, x, y, z)."""
        return np.asarray([g.quaternion_wxyz for g in self.grasps], np.float64).reshape(-1, 4)

    def joint_positions(self) -> FloatArray:
        """(K, 15) float64 joint positions [rad] in ``hand.joint_names`` order."""
        width = len(self.hand.joint_names)
        return np.asarray([g.joint_positions for g in self.grasps], np.float64).reshape(-1, width)

    def scores(self, name: str = "score") -> FloatArray:
        """(K,) float64 of one score field (``score``, ``view_certainty``, ...); NaN where
        the model has none."""
        values = [getattr(g.scores, name) for g in self.grasps]
        return np.asarray([np.nan if v is None else v for v in values], dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples as lists)."""
        return cast(dict[str, Any], _jsonable(dataclasses.asdict(self)))


@dataclass(frozen=True)
class EvaluatedGrasp:
    """Scores of the supplied grasp at ``index`` (request order)."""

    index: int
    evaluator_success_prob: float | None
    grasp_log_likelihood: float | None
    collision: Collision | None = None
    """None when the request had no ``scene``."""
    closing: ClosingCheck | None = None
    """None when the model has no closing check, the request had no ``scene`` or the scene
    leaves out the cloud (reported only: results stay in your order)."""


@dataclass(frozen=True)
class EvaluateResult:
    """The answer of ``evaluate`` (results in the request's order, not ranked)."""

    request_id: str
    model: ModelId
    frame_id: str
    object: ObjectUncertainty
    timings: Mapping[str, float]
    results: tuple[EvaluatedGrasp, ...]

    def to_dict(self) -> dict[str, Any]:
        return cast(dict[str, Any], _jsonable(dataclasses.asdict(self)))


@dataclass(frozen=True)
class TrialOutcome:
    """Outcome of one grasp's lift test."""

    index: int
    label: str
    """``success``, ``failure`` or ``collision``."""
    lift_height_m: float
    reason: str | None = None
    contact_links: tuple[str, ...] = ()


@dataclass(frozen=True)
class JobError:
    """Why a validation job failed."""

    code: str
    message: str
    field: str | None = None


@dataclass(frozen=True)
class ValidationJob:
    """A validation job's state (``results`` once ``succeeded``)."""

    job_id: str
    kind: str
    state: str
    """``queued``, ``running``, ``succeeded`` or ``failed``."""
    attempts: int
    results: tuple[TrialOutcome, ...]
    error: JobError | None = None
    submitted_at: float | None = None
    finished_at: float | None = None
    request_id: str | None = None

    @property
    def done(self) -> bool:
        return self.state in JOB_DONE_STATES

    def to_dict(self) -> dict[str, Any]:
        return cast(dict[str, Any], _jsonable(dataclasses.asdict(self)))


@dataclass(frozen=True)
class Limits:
    """Request limits the server enforces."""

    max_points: int
    max_samples: int
    default_num_samples: int
    default_top_k: int
    max_request_bytes: int
    max_grasps_evaluate: int


@dataclass(frozen=True)
class Calibration:
    """The Prior Flow's object log-likelihood at percentiles of in-distribution objects.

    The server publishes it only if ``/v1/models`` carries an ``uncertainty`` (or
    ``calibration``) block with ``percentiles`` and ``object_log_prob``; v1 servers do not yet.
    """

    percentiles: tuple[float, ...]
    object_log_likelihood: tuple[float, ...]
    placeholder: bool = False


@dataclass(frozen=True)
class ModelInfo:
    """One served model version (``/v1/models``)."""

    name: str
    version: str
    kind: str
    ready: bool
    hand: str
    grasp_frame: str
    joint_names: tuple[str, ...]
    joint_names_20: tuple[str, ...]
    epsilon: float
    max_samples: int
    input_frame: str
    scores: Mapping[str, str]
    limits: Limits | None
    error: str | None = None
    versions: tuple[str, ...] = ()
    calibration: Calibration | None = None
    view_ranker: bool = False
    """The version has a view ranker: ``generate`` orders the checked grasps by it and
    reports ``GraspScores.view_rank`` (False from servers that do not say)."""
    shape_bank: bool = False
    """The version has a shape bank: answers carry ``ObjectUncertainty.shape_distance_m``
    and ``shape_percentile``, and the bank sets ``out_of_distribution`` (False from servers
    that do not say)."""
    backoff_max_m: float = 0.0
    """[m] the version backs colliding samples off along their approach axis up to this far
    (``Collision.backoff_m`` says how far each moved); 0 = no back-off (or not said)."""

    def to_dict(self) -> dict[str, Any]:
        return cast(dict[str, Any], _jsonable(dataclasses.asdict(self)))


@dataclass(frozen=True)
class Health:
    """Liveness and strict readiness of the server."""

    live: bool
    ready: bool
    reason: str | None = None
    """Why not ready (REST only, when the server says)."""


# --- inputs --------------------------------------------------------------------------------


@dataclass(frozen=True)
class GraspInput:
    """A grasp to evaluate or validate: ``matrix``, or ``position`` + ``quaternion_xyzw``.

    Attributes:
        joint_positions: 15 values [rad], in ``joint_names`` order (default: the hand's 15).
    """

    joint_positions: tuple[float, ...]
    matrix: tuple[tuple[float, ...], ...] | None = None
    position: tuple[float, ...] | None = None
    quaternion_xyzw: tuple[float, ...] | None = None
    joint_names: tuple[str, ...] | None = None

    @classmethod
    def from_arrays(
        cls,
        poses: npt.ArrayLike,
        joints: npt.ArrayLike,
        joint_names: Sequence[str] | None = None,
    ) -> list[GraspInput]:
        """From (K, 4, 4) palm poses and (K, 15) joints [rad]."""
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        q = np.asarray(joints, dtype=np.float64).reshape(len(p), -1)
        names = None if joint_names is None else tuple(joint_names)
        return [
            cls(
                joint_positions=_floats(q[i]),
                matrix=tuple(_floats(row) for row in p[i]),
                joint_names=names,
            )
            for i in range(len(p))
        ]

    @classmethod
    def from_grasp(cls, grasp: Grasp) -> GraspInput:
        """A returned grasp, as input (position + quaternion, with its joint names)."""
        return cls(
            joint_positions=grasp.joint_positions,
            position=grasp.position,
            quaternion_xyzw=grasp.quaternion_xyzw,
            joint_names=grasp.joint_names,
        )


@dataclass(frozen=True)
class ObjectRef:
    """The object of a lift test: exactly one of ``registered_id``, ``urdf_text`` (+
    ``assets``) or ``mesh_bytes`` (+ ``mesh_format`` ``"obj"`` / ``"stl"``)."""

    registered_id: str | None = None
    urdf_text: str | None = None
    assets: Mapping[str, bytes] = field(default_factory=dict)
    mesh_bytes: bytes | None = None
    mesh_format: str | None = None
    require_watertight: bool = True


# --- parsing (the REST JSON shape; the gRPC client converts to it) -------------------------


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, bytes):
        return value.decode("latin-1")
    return value


def _collision(data: Mapping[str, Any] | None) -> Collision | None:
    if data is None:
        return None
    return Collision(
        in_collision=bool(data["in_collision"]),
        links=tuple(data.get("links", ())),
        contacts=tuple(Contact(c["link"], c["other"]) for c in data.get("contacts", ())),
        backoff_m=float(data.get("backoff_m", 0.0)),
    )


def _closing(data: Mapping[str, Any] | None) -> ClosingCheck | None:
    if data is None:
        return None
    return ClosingCheck(
        checked=bool(data["checked"]),
        fingers=tuple(data.get("fingers", ())),
        grasp_centre_above_top_m=_opt_float(data.get("grasp_centre_above_top_m")),
        preferred=bool(data["preferred"]),
    )


def _object(data: Mapping[str, Any]) -> ObjectUncertainty:
    return ObjectUncertainty(
        prior_log_likelihood=_opt_float(data.get("prior_log_likelihood")),
        ood_percentile=_opt_float(data.get("ood_percentile")),
        out_of_distribution=bool(data["out_of_distribution"]),
        shape_distance_m=_opt_float(data.get("shape_distance_m")),
        shape_percentile=_opt_float(data.get("shape_percentile")),
        ood_source=data.get("ood_source") or None,
    )


def _grasp(data: Mapping[str, Any], default_names: tuple[str, ...]) -> Grasp:
    pose = data["palm_pose"]
    scores = data["scores"]
    return Grasp(
        id=str(data["id"]),
        rank=int(data["rank"]),
        palm_pose=PalmPose(
            _floats(pose["position"]), _floats(pose["quaternion_xyzw"]), str(pose["frame_id"])
        ),
        joint_names=tuple(data.get("joint_names") or default_names),
        joint_positions=_floats(data["joint_positions"]),
        scores=GraspScores(
            evaluator_success_prob=_opt_float(scores.get("evaluator_success_prob")),
            grasp_log_likelihood=_opt_float(scores.get("grasp_log_likelihood")),
            view_certainty=_opt_float(scores.get("view_certainty")),
            score=float(scores["score"]),
            view_rank=_opt_float(scores.get("view_rank")),
        ),
        collision=_collision(data.get("collision")),
        joint_positions_20=_opt_floats(data.get("joint_positions_20")),
        closing=_closing(data.get("closing")),
    )


def parse_generate(data: Mapping[str, Any]) -> GenerateResult:
    """A :class:`GenerateResult` from the REST JSON body."""
    hand = data["hand"]
    names = tuple(hand["joint_names"])
    return GenerateResult(
        request_id=str(data["request_id"]),
        model=ModelId(str(data["model"]["name"]), str(data["model"]["version"])),
        frame_id=str(data["frame_id"]),
        hand=HandInfo(
            name=str(hand["name"]),
            grasp_frame=str(hand["grasp_frame"]),
            joint_names=names,
            joint_names_20=(
                None if hand.get("joint_names_20") is None else tuple(hand["joint_names_20"])
            ),
        ),
        epsilon=float(data["epsilon"]),
        object=_object(data["object"]),
        timings={str(k): float(v) for k, v in data["timings"].items()},
        grasps=tuple(_grasp(g, names) for g in data["grasps"]),
        validation_job_id=data.get("validation_job_id") or None,
    )


def parse_evaluate(data: Mapping[str, Any]) -> EvaluateResult:
    """An :class:`EvaluateResult` from the REST JSON body."""
    return EvaluateResult(
        request_id=str(data["request_id"]),
        model=ModelId(str(data["model"]["name"]), str(data["model"]["version"])),
        frame_id=str(data["frame_id"]),
        object=_object(data["object"]),
        timings={str(k): float(v) for k, v in data["timings"].items()},
        results=tuple(
            EvaluatedGrasp(
                index=int(r["index"]),
                evaluator_success_prob=_opt_float(r["scores"].get("evaluator_success_prob")),
                grasp_log_likelihood=_opt_float(r["scores"].get("grasp_log_likelihood")),
                collision=_collision(r.get("collision")),
                closing=_closing(r.get("closing")),
            )
            for r in data["results"]
        ),
    )


def parse_job(data: Mapping[str, Any], request_id: str | None = None) -> ValidationJob:
    """A :class:`ValidationJob` from the REST JSON body."""
    error = data.get("error")
    return ValidationJob(
        job_id=str(data["job_id"]),
        kind=str(data.get("kind", "validate")),
        state=str(data["state"]),
        attempts=int(data.get("attempts", 0)),
        results=tuple(
            TrialOutcome(
                index=int(r["index"]),
                label=str(r["label"]),
                lift_height_m=float(r["lift_height_m"]),
                reason=r.get("reason") or None,
                contact_links=tuple(r.get("contact_links", ())),
            )
            for r in data.get("results", ())
        ),
        error=None
        if not error
        else JobError(str(error["code"]), str(error["message"]), error.get("field") or None),
        submitted_at=data.get("submitted_at") or None,
        finished_at=data.get("finished_at") or None,
        request_id=request_id,
    )


def _calibration(data: Mapping[str, Any]) -> Calibration | None:
    block = data.get("calibration") or data.get("uncertainty")
    if not isinstance(block, Mapping):
        return None
    percentiles = block.get("percentiles") or ()
    values = block.get("object_log_prob") or block.get("object_log_likelihood") or ()
    if not percentiles or len(values) != len(percentiles):
        return None
    return Calibration(_floats(percentiles), _floats(values), bool(block.get("placeholder")))


def parse_model(data: Mapping[str, Any]) -> ModelInfo:
    """A :class:`ModelInfo` from one entry of ``/v1/models`` (or ``/v1/models/{name}``)."""
    limits = data.get("limits")
    return ModelInfo(
        name=str(data["name"]),
        version=str(data["version"]),
        kind=str(data.get("kind", "")),
        ready=bool(data.get("ready", False)),
        hand=str(data.get("hand", "")),
        grasp_frame=str(data.get("grasp_frame", "")),
        joint_names=tuple(data.get("joint_names", ())),
        joint_names_20=tuple(data.get("joint_names_20", ())),
        epsilon=float(data.get("epsilon", float("nan"))),
        max_samples=int(data.get("max_samples", 0)),
        input_frame=str(data.get("input_frame", "")),
        scores={str(k): str(v) for k, v in (data.get("scores") or {}).items()},
        limits=None
        if not limits
        else Limits(**{f.name: int(limits[f.name]) for f in dataclasses.fields(Limits)}),
        error=data.get("error") or None,
        versions=tuple(str(v) for v in data.get("versions", ())),
        calibration=_calibration(data),
        view_ranker=bool(data.get("view_ranker", False)),
        shape_bank=bool(data.get("shape_bank", False)),
        backoff_max_m=_backoff_max(data),
    )


def _backoff_max(data: Mapping[str, Any]) -> float:
    """REST sends ``backoff: {step_m, max_m} | null``, gRPC ``backoff_max_m`` (0: none)."""
    backoff = data.get("backoff")
    if isinstance(backoff, Mapping):
        return float(backoff.get("max_m", 0.0))
    return float(data.get("backoff_max_m", 0.0) or 0.0)
