from google.protobuf import struct_pb2 as _struct_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ModelRef(_message.Message):
    __slots__ = ("name", "version")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ...) -> None: ...

class SupportPlane(_message.Message):
    __slots__ = ("point", "normal")
    POINT_FIELD_NUMBER: _ClassVar[int]
    NORMAL_FIELD_NUMBER: _ClassVar[int]
    point: _containers.RepeatedScalarFieldContainer[float]
    normal: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, point: _Optional[_Iterable[float]] = ..., normal: _Optional[_Iterable[float]] = ...) -> None: ...

class ObstacleBox(_message.Message):
    __slots__ = ("name", "half_extents", "pose")
    NAME_FIELD_NUMBER: _ClassVar[int]
    HALF_EXTENTS_FIELD_NUMBER: _ClassVar[int]
    POSE_FIELD_NUMBER: _ClassVar[int]
    name: str
    half_extents: _containers.RepeatedScalarFieldContainer[float]
    pose: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, name: _Optional[str] = ..., half_extents: _Optional[_Iterable[float]] = ..., pose: _Optional[_Iterable[float]] = ...) -> None: ...

class Scene(_message.Message):
    __slots__ = ("support_plane", "boxes", "use_cloud")
    SUPPORT_PLANE_FIELD_NUMBER: _ClassVar[int]
    BOXES_FIELD_NUMBER: _ClassVar[int]
    USE_CLOUD_FIELD_NUMBER: _ClassVar[int]
    support_plane: SupportPlane
    boxes: _containers.RepeatedCompositeFieldContainer[ObstacleBox]
    use_cloud: bool
    def __init__(self, support_plane: _Optional[_Union[SupportPlane, _Mapping]] = ..., boxes: _Optional[_Iterable[_Union[ObstacleBox, _Mapping]]] = ..., use_cloud: _Optional[bool] = ...) -> None: ...

class ObjectRef(_message.Message):
    __slots__ = ("registered_id", "urdf_text", "assets", "mesh_bytes", "mesh_format", "require_watertight")
    class AssetsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: bytes
        def __init__(self, key: _Optional[str] = ..., value: _Optional[bytes] = ...) -> None: ...
    REGISTERED_ID_FIELD_NUMBER: _ClassVar[int]
    URDF_TEXT_FIELD_NUMBER: _ClassVar[int]
    ASSETS_FIELD_NUMBER: _ClassVar[int]
    MESH_BYTES_FIELD_NUMBER: _ClassVar[int]
    MESH_FORMAT_FIELD_NUMBER: _ClassVar[int]
    REQUIRE_WATERTIGHT_FIELD_NUMBER: _ClassVar[int]
    registered_id: str
    urdf_text: str
    assets: _containers.ScalarMap[str, bytes]
    mesh_bytes: bytes
    mesh_format: str
    require_watertight: bool
    def __init__(self, registered_id: _Optional[str] = ..., urdf_text: _Optional[str] = ..., assets: _Optional[_Mapping[str, bytes]] = ..., mesh_bytes: _Optional[bytes] = ..., mesh_format: _Optional[str] = ..., require_watertight: _Optional[bool] = ...) -> None: ...

class ValidationOptions(_message.Message):
    __slots__ = ("object", "object_from_frame", "top_k", "job_id", "object_pose", "timeout_s", "settings")
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    OBJECT_FROM_FRAME_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    OBJECT_POSE_FIELD_NUMBER: _ClassVar[int]
    TIMEOUT_S_FIELD_NUMBER: _ClassVar[int]
    SETTINGS_FIELD_NUMBER: _ClassVar[int]
    object: ObjectRef
    object_from_frame: _containers.RepeatedScalarFieldContainer[float]
    top_k: int
    job_id: str
    object_pose: _containers.RepeatedScalarFieldContainer[float]
    timeout_s: float
    settings: _struct_pb2.Struct
    def __init__(self, object: _Optional[_Union[ObjectRef, _Mapping]] = ..., object_from_frame: _Optional[_Iterable[float]] = ..., top_k: _Optional[int] = ..., job_id: _Optional[str] = ..., object_pose: _Optional[_Iterable[float]] = ..., timeout_s: _Optional[float] = ..., settings: _Optional[_Union[_struct_pb2.Struct, _Mapping]] = ...) -> None: ...

class GenerateRequest(_message.Message):
    __slots__ = ("request_id", "points", "frame_id", "target_from_sensor", "target_frame_id", "num_samples", "top_k", "epsilon", "seed", "scene", "model", "expand_joints", "include_matrix", "downsample", "validation", "collision_free_only")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    TARGET_FROM_SENSOR_FIELD_NUMBER: _ClassVar[int]
    TARGET_FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    NUM_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    EPSILON_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    SCENE_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    EXPAND_JOINTS_FIELD_NUMBER: _ClassVar[int]
    INCLUDE_MATRIX_FIELD_NUMBER: _ClassVar[int]
    DOWNSAMPLE_FIELD_NUMBER: _ClassVar[int]
    VALIDATION_FIELD_NUMBER: _ClassVar[int]
    COLLISION_FREE_ONLY_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    points: bytes
    frame_id: str
    target_from_sensor: _containers.RepeatedScalarFieldContainer[float]
    target_frame_id: str
    num_samples: int
    top_k: int
    epsilon: float
    seed: int
    scene: Scene
    model: ModelRef
    expand_joints: bool
    include_matrix: bool
    downsample: bool
    validation: ValidationOptions
    collision_free_only: bool
    def __init__(self, request_id: _Optional[str] = ..., points: _Optional[bytes] = ..., frame_id: _Optional[str] = ..., target_from_sensor: _Optional[_Iterable[float]] = ..., target_frame_id: _Optional[str] = ..., num_samples: _Optional[int] = ..., top_k: _Optional[int] = ..., epsilon: _Optional[float] = ..., seed: _Optional[int] = ..., scene: _Optional[_Union[Scene, _Mapping]] = ..., model: _Optional[_Union[ModelRef, _Mapping]] = ..., expand_joints: _Optional[bool] = ..., include_matrix: _Optional[bool] = ..., downsample: _Optional[bool] = ..., validation: _Optional[_Union[ValidationOptions, _Mapping]] = ..., collision_free_only: _Optional[bool] = ...) -> None: ...

class PalmPose(_message.Message):
    __slots__ = ("position", "quaternion_xyzw", "matrix", "frame_id")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    QUATERNION_XYZW_FIELD_NUMBER: _ClassVar[int]
    MATRIX_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    position: _containers.RepeatedScalarFieldContainer[float]
    quaternion_xyzw: _containers.RepeatedScalarFieldContainer[float]
    matrix: _containers.RepeatedScalarFieldContainer[float]
    frame_id: str
    def __init__(self, position: _Optional[_Iterable[float]] = ..., quaternion_xyzw: _Optional[_Iterable[float]] = ..., matrix: _Optional[_Iterable[float]] = ..., frame_id: _Optional[str] = ...) -> None: ...

class Scores(_message.Message):
    __slots__ = ("evaluator_success_prob", "grasp_log_likelihood", "view_certainty", "score", "view_rank")
    EVALUATOR_SUCCESS_PROB_FIELD_NUMBER: _ClassVar[int]
    GRASP_LOG_LIKELIHOOD_FIELD_NUMBER: _ClassVar[int]
    VIEW_CERTAINTY_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    VIEW_RANK_FIELD_NUMBER: _ClassVar[int]
    evaluator_success_prob: float
    grasp_log_likelihood: float
    view_certainty: float
    score: float
    view_rank: float
    def __init__(self, evaluator_success_prob: _Optional[float] = ..., grasp_log_likelihood: _Optional[float] = ..., view_certainty: _Optional[float] = ..., score: _Optional[float] = ..., view_rank: _Optional[float] = ...) -> None: ...

class Contact(_message.Message):
    __slots__ = ("link", "other")
    LINK_FIELD_NUMBER: _ClassVar[int]
    OTHER_FIELD_NUMBER: _ClassVar[int]
    link: str
    other: str
    def __init__(self, link: _Optional[str] = ..., other: _Optional[str] = ...) -> None: ...

class Collision(_message.Message):
    __slots__ = ("in_collision", "links", "contacts", "backoff_m")
    IN_COLLISION_FIELD_NUMBER: _ClassVar[int]
    LINKS_FIELD_NUMBER: _ClassVar[int]
    CONTACTS_FIELD_NUMBER: _ClassVar[int]
    BACKOFF_M_FIELD_NUMBER: _ClassVar[int]
    in_collision: bool
    links: _containers.RepeatedScalarFieldContainer[str]
    contacts: _containers.RepeatedCompositeFieldContainer[Contact]
    backoff_m: float
    def __init__(self, in_collision: _Optional[bool] = ..., links: _Optional[_Iterable[str]] = ..., contacts: _Optional[_Iterable[_Union[Contact, _Mapping]]] = ..., backoff_m: _Optional[float] = ...) -> None: ...

class Grasp(_message.Message):
    __slots__ = ("id", "rank", "palm_pose", "joint_positions", "joint_positions_20", "scores", "collision", "closing")
    ID_FIELD_NUMBER: _ClassVar[int]
    RANK_FIELD_NUMBER: _ClassVar[int]
    PALM_POSE_FIELD_NUMBER: _ClassVar[int]
    JOINT_POSITIONS_FIELD_NUMBER: _ClassVar[int]
    JOINT_POSITIONS_20_FIELD_NUMBER: _ClassVar[int]
    SCORES_FIELD_NUMBER: _ClassVar[int]
    COLLISION_FIELD_NUMBER: _ClassVar[int]
    CLOSING_FIELD_NUMBER: _ClassVar[int]
    id: str
    rank: int
    palm_pose: PalmPose
    joint_positions: _containers.RepeatedScalarFieldContainer[float]
    joint_positions_20: _containers.RepeatedScalarFieldContainer[float]
    scores: Scores
    collision: Collision
    closing: ClosingCheck
    def __init__(self, id: _Optional[str] = ..., rank: _Optional[int] = ..., palm_pose: _Optional[_Union[PalmPose, _Mapping]] = ..., joint_positions: _Optional[_Iterable[float]] = ..., joint_positions_20: _Optional[_Iterable[float]] = ..., scores: _Optional[_Union[Scores, _Mapping]] = ..., collision: _Optional[_Union[Collision, _Mapping]] = ..., closing: _Optional[_Union[ClosingCheck, _Mapping]] = ...) -> None: ...

class ClosingCheck(_message.Message):
    __slots__ = ("checked", "fingers", "grasp_centre_above_top_m", "preferred")
    CHECKED_FIELD_NUMBER: _ClassVar[int]
    FINGERS_FIELD_NUMBER: _ClassVar[int]
    GRASP_CENTRE_ABOVE_TOP_M_FIELD_NUMBER: _ClassVar[int]
    PREFERRED_FIELD_NUMBER: _ClassVar[int]
    checked: bool
    fingers: _containers.RepeatedScalarFieldContainer[str]
    grasp_centre_above_top_m: float
    preferred: bool
    def __init__(self, checked: _Optional[bool] = ..., fingers: _Optional[_Iterable[str]] = ..., grasp_centre_above_top_m: _Optional[float] = ..., preferred: _Optional[bool] = ...) -> None: ...

class Hand(_message.Message):
    __slots__ = ("name", "grasp_frame", "joint_names", "joint_names_20")
    NAME_FIELD_NUMBER: _ClassVar[int]
    GRASP_FRAME_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_20_FIELD_NUMBER: _ClassVar[int]
    name: str
    grasp_frame: str
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    joint_names_20: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, name: _Optional[str] = ..., grasp_frame: _Optional[str] = ..., joint_names: _Optional[_Iterable[str]] = ..., joint_names_20: _Optional[_Iterable[str]] = ...) -> None: ...

class ObjectUncertainty(_message.Message):
    __slots__ = ("prior_log_likelihood", "ood_percentile", "out_of_distribution", "shape_distance_m", "shape_percentile", "ood_source")
    PRIOR_LOG_LIKELIHOOD_FIELD_NUMBER: _ClassVar[int]
    OOD_PERCENTILE_FIELD_NUMBER: _ClassVar[int]
    OUT_OF_DISTRIBUTION_FIELD_NUMBER: _ClassVar[int]
    SHAPE_DISTANCE_M_FIELD_NUMBER: _ClassVar[int]
    SHAPE_PERCENTILE_FIELD_NUMBER: _ClassVar[int]
    OOD_SOURCE_FIELD_NUMBER: _ClassVar[int]
    prior_log_likelihood: float
    ood_percentile: float
    out_of_distribution: bool
    shape_distance_m: float
    shape_percentile: float
    ood_source: str
    def __init__(self, prior_log_likelihood: _Optional[float] = ..., ood_percentile: _Optional[float] = ..., out_of_distribution: _Optional[bool] = ..., shape_distance_m: _Optional[float] = ..., shape_percentile: _Optional[float] = ..., ood_source: _Optional[str] = ...) -> None: ...

class ModelId(_message.Message):
    __slots__ = ("name", "version")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ...) -> None: ...

class GenerateResponse(_message.Message):
    __slots__ = ("request_id", "model", "frame_id", "hand", "epsilon", "object", "timings_ms", "grasps", "validation_job_id")
    class TimingsMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    HAND_FIELD_NUMBER: _ClassVar[int]
    EPSILON_FIELD_NUMBER: _ClassVar[int]
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_MS_FIELD_NUMBER: _ClassVar[int]
    GRASPS_FIELD_NUMBER: _ClassVar[int]
    VALIDATION_JOB_ID_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    model: ModelId
    frame_id: str
    hand: Hand
    epsilon: float
    object: ObjectUncertainty
    timings_ms: _containers.ScalarMap[str, float]
    grasps: _containers.RepeatedCompositeFieldContainer[Grasp]
    validation_job_id: str
    def __init__(self, request_id: _Optional[str] = ..., model: _Optional[_Union[ModelId, _Mapping]] = ..., frame_id: _Optional[str] = ..., hand: _Optional[_Union[Hand, _Mapping]] = ..., epsilon: _Optional[float] = ..., object: _Optional[_Union[ObjectUncertainty, _Mapping]] = ..., timings_ms: _Optional[_Mapping[str, float]] = ..., grasps: _Optional[_Iterable[_Union[Grasp, _Mapping]]] = ..., validation_job_id: _Optional[str] = ...) -> None: ...

class GraspIn(_message.Message):
    __slots__ = ("position", "quaternion_xyzw", "matrix", "joint_positions", "joint_names")
    POSITION_FIELD_NUMBER: _ClassVar[int]
    QUATERNION_XYZW_FIELD_NUMBER: _ClassVar[int]
    MATRIX_FIELD_NUMBER: _ClassVar[int]
    JOINT_POSITIONS_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    position: _containers.RepeatedScalarFieldContainer[float]
    quaternion_xyzw: _containers.RepeatedScalarFieldContainer[float]
    matrix: _containers.RepeatedScalarFieldContainer[float]
    joint_positions: _containers.RepeatedScalarFieldContainer[float]
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, position: _Optional[_Iterable[float]] = ..., quaternion_xyzw: _Optional[_Iterable[float]] = ..., matrix: _Optional[_Iterable[float]] = ..., joint_positions: _Optional[_Iterable[float]] = ..., joint_names: _Optional[_Iterable[str]] = ...) -> None: ...

class EvaluateRequest(_message.Message):
    __slots__ = ("request_id", "points", "frame_id", "grasps", "scene", "model")
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    POINTS_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    GRASPS_FIELD_NUMBER: _ClassVar[int]
    SCENE_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    points: bytes
    frame_id: str
    grasps: _containers.RepeatedCompositeFieldContainer[GraspIn]
    scene: Scene
    model: ModelRef
    def __init__(self, request_id: _Optional[str] = ..., points: _Optional[bytes] = ..., frame_id: _Optional[str] = ..., grasps: _Optional[_Iterable[_Union[GraspIn, _Mapping]]] = ..., scene: _Optional[_Union[Scene, _Mapping]] = ..., model: _Optional[_Union[ModelRef, _Mapping]] = ...) -> None: ...

class EvaluatedGrasp(_message.Message):
    __slots__ = ("index", "evaluator_success_prob", "grasp_log_likelihood", "collision", "closing")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    EVALUATOR_SUCCESS_PROB_FIELD_NUMBER: _ClassVar[int]
    GRASP_LOG_LIKELIHOOD_FIELD_NUMBER: _ClassVar[int]
    COLLISION_FIELD_NUMBER: _ClassVar[int]
    CLOSING_FIELD_NUMBER: _ClassVar[int]
    index: int
    evaluator_success_prob: float
    grasp_log_likelihood: float
    collision: Collision
    closing: ClosingCheck
    def __init__(self, index: _Optional[int] = ..., evaluator_success_prob: _Optional[float] = ..., grasp_log_likelihood: _Optional[float] = ..., collision: _Optional[_Union[Collision, _Mapping]] = ..., closing: _Optional[_Union[ClosingCheck, _Mapping]] = ...) -> None: ...

class EvaluateResponse(_message.Message):
    __slots__ = ("request_id", "model", "frame_id", "object", "timings_ms", "results")
    class TimingsMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    REQUEST_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_MS_FIELD_NUMBER: _ClassVar[int]
    RESULTS_FIELD_NUMBER: _ClassVar[int]
    request_id: str
    model: ModelId
    frame_id: str
    object: ObjectUncertainty
    timings_ms: _containers.ScalarMap[str, float]
    results: _containers.RepeatedCompositeFieldContainer[EvaluatedGrasp]
    def __init__(self, request_id: _Optional[str] = ..., model: _Optional[_Union[ModelId, _Mapping]] = ..., frame_id: _Optional[str] = ..., object: _Optional[_Union[ObjectUncertainty, _Mapping]] = ..., timings_ms: _Optional[_Mapping[str, float]] = ..., results: _Optional[_Iterable[_Union[EvaluatedGrasp, _Mapping]]] = ...) -> None: ...

class SubmitValidationRequest(_message.Message):
    __slots__ = ("job_id", "object", "frame_id", "object_from_frame", "grasps", "object_pose", "settings", "timeout_s")
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    OBJECT_FIELD_NUMBER: _ClassVar[int]
    FRAME_ID_FIELD_NUMBER: _ClassVar[int]
    OBJECT_FROM_FRAME_FIELD_NUMBER: _ClassVar[int]
    GRASPS_FIELD_NUMBER: _ClassVar[int]
    OBJECT_POSE_FIELD_NUMBER: _ClassVar[int]
    SETTINGS_FIELD_NUMBER: _ClassVar[int]
    TIMEOUT_S_FIELD_NUMBER: _ClassVar[int]
    job_id: str
    object: ObjectRef
    frame_id: str
    object_from_frame: _containers.RepeatedScalarFieldContainer[float]
    grasps: _containers.RepeatedCompositeFieldContainer[GraspIn]
    object_pose: _containers.RepeatedScalarFieldContainer[float]
    settings: _struct_pb2.Struct
    timeout_s: float
    def __init__(self, job_id: _Optional[str] = ..., object: _Optional[_Union[ObjectRef, _Mapping]] = ..., frame_id: _Optional[str] = ..., object_from_frame: _Optional[_Iterable[float]] = ..., grasps: _Optional[_Iterable[_Union[GraspIn, _Mapping]]] = ..., object_pose: _Optional[_Iterable[float]] = ..., settings: _Optional[_Union[_struct_pb2.Struct, _Mapping]] = ..., timeout_s: _Optional[float] = ...) -> None: ...

class GetValidationRequest(_message.Message):
    __slots__ = ("job_id",)
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    job_id: str
    def __init__(self, job_id: _Optional[str] = ...) -> None: ...

class TrialOutcome(_message.Message):
    __slots__ = ("index", "label", "lift_height_m", "reason", "contact_links")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    LIFT_HEIGHT_M_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    CONTACT_LINKS_FIELD_NUMBER: _ClassVar[int]
    index: int
    label: str
    lift_height_m: float
    reason: str
    contact_links: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, index: _Optional[int] = ..., label: _Optional[str] = ..., lift_height_m: _Optional[float] = ..., reason: _Optional[str] = ..., contact_links: _Optional[_Iterable[str]] = ...) -> None: ...

class JobError(_message.Message):
    __slots__ = ("code", "message", "field")
    CODE_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    FIELD_FIELD_NUMBER: _ClassVar[int]
    code: str
    message: str
    field: str
    def __init__(self, code: _Optional[str] = ..., message: _Optional[str] = ..., field: _Optional[str] = ...) -> None: ...

class ValidationJob(_message.Message):
    __slots__ = ("job_id", "kind", "state", "attempts", "results", "error", "submitted_at", "finished_at")
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    ATTEMPTS_FIELD_NUMBER: _ClassVar[int]
    RESULTS_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    SUBMITTED_AT_FIELD_NUMBER: _ClassVar[int]
    FINISHED_AT_FIELD_NUMBER: _ClassVar[int]
    job_id: str
    kind: str
    state: str
    attempts: int
    results: _containers.RepeatedCompositeFieldContainer[TrialOutcome]
    error: JobError
    submitted_at: float
    finished_at: float
    def __init__(self, job_id: _Optional[str] = ..., kind: _Optional[str] = ..., state: _Optional[str] = ..., attempts: _Optional[int] = ..., results: _Optional[_Iterable[_Union[TrialOutcome, _Mapping]]] = ..., error: _Optional[_Union[JobError, _Mapping]] = ..., submitted_at: _Optional[float] = ..., finished_at: _Optional[float] = ...) -> None: ...

class ListModelsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Limits(_message.Message):
    __slots__ = ("max_points", "max_samples", "default_num_samples", "default_top_k", "max_request_bytes", "max_grasps_evaluate")
    MAX_POINTS_FIELD_NUMBER: _ClassVar[int]
    MAX_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_NUM_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_TOP_K_FIELD_NUMBER: _ClassVar[int]
    MAX_REQUEST_BYTES_FIELD_NUMBER: _ClassVar[int]
    MAX_GRASPS_EVALUATE_FIELD_NUMBER: _ClassVar[int]
    max_points: int
    max_samples: int
    default_num_samples: int
    default_top_k: int
    max_request_bytes: int
    max_grasps_evaluate: int
    def __init__(self, max_points: _Optional[int] = ..., max_samples: _Optional[int] = ..., default_num_samples: _Optional[int] = ..., default_top_k: _Optional[int] = ..., max_request_bytes: _Optional[int] = ..., max_grasps_evaluate: _Optional[int] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("name", "version", "kind", "ready", "hand", "grasp_frame", "joint_names", "joint_names_20", "epsilon", "max_samples", "input_frame", "scores", "limits", "error", "view_ranker", "shape_bank", "backoff_step_m", "backoff_max_m")
    class ScoresEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: str
        def __init__(self, key: _Optional[str] = ..., value: _Optional[str] = ...) -> None: ...
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    READY_FIELD_NUMBER: _ClassVar[int]
    HAND_FIELD_NUMBER: _ClassVar[int]
    GRASP_FRAME_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_FIELD_NUMBER: _ClassVar[int]
    JOINT_NAMES_20_FIELD_NUMBER: _ClassVar[int]
    EPSILON_FIELD_NUMBER: _ClassVar[int]
    MAX_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    INPUT_FRAME_FIELD_NUMBER: _ClassVar[int]
    SCORES_FIELD_NUMBER: _ClassVar[int]
    LIMITS_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    VIEW_RANKER_FIELD_NUMBER: _ClassVar[int]
    SHAPE_BANK_FIELD_NUMBER: _ClassVar[int]
    BACKOFF_STEP_M_FIELD_NUMBER: _ClassVar[int]
    BACKOFF_MAX_M_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    kind: str
    ready: bool
    hand: str
    grasp_frame: str
    joint_names: _containers.RepeatedScalarFieldContainer[str]
    joint_names_20: _containers.RepeatedScalarFieldContainer[str]
    epsilon: float
    max_samples: int
    input_frame: str
    scores: _containers.ScalarMap[str, str]
    limits: Limits
    error: str
    view_ranker: bool
    shape_bank: bool
    backoff_step_m: float
    backoff_max_m: float
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ..., kind: _Optional[str] = ..., ready: _Optional[bool] = ..., hand: _Optional[str] = ..., grasp_frame: _Optional[str] = ..., joint_names: _Optional[_Iterable[str]] = ..., joint_names_20: _Optional[_Iterable[str]] = ..., epsilon: _Optional[float] = ..., max_samples: _Optional[int] = ..., input_frame: _Optional[str] = ..., scores: _Optional[_Mapping[str, str]] = ..., limits: _Optional[_Union[Limits, _Mapping]] = ..., error: _Optional[str] = ..., view_ranker: _Optional[bool] = ..., shape_bank: _Optional[bool] = ..., backoff_step_m: _Optional[float] = ..., backoff_max_m: _Optional[float] = ...) -> None: ...

class ListModelsResponse(_message.Message):
    __slots__ = ("models",)
    MODELS_FIELD_NUMBER: _ClassVar[int]
    models: _containers.RepeatedCompositeFieldContainer[ModelInfo]
    def __init__(self, models: _Optional[_Iterable[_Union[ModelInfo, _Mapping]]] = ...) -> None: ...
