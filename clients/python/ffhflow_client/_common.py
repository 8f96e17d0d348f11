"""What the REST (sync and async) and gRPC clients share: options, retries, request building.

The request builders turn numpy arrays and keyword arguments into transport-neutral
``*Spec`` objects once; each transport only renders a spec (query parameters + binary body,
a JSON body, or a protobuf message) and parses the answer.
"""

from __future__ import annotations

import base64
import difflib
import math
import random
import re
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Final, Literal, TypedDict

import numpy as np
import numpy.typing as npt

from ffhflow_client.errors import GraspClientError, InvalidRequest
from ffhflow_client.types import Grasp, GraspInput, ObjectRef

DEFAULT_CONNECT_TIMEOUT_S: Final = 5.0
DEFAULT_READ_TIMEOUT_S: Final = 60.0
DEFAULT_MAX_RETRIES: Final = 2
DEFAULT_MAX_MESSAGE_BYTES: Final = 64 * 1024 * 1024
MAX_RETRY_AFTER_S: Final = 60.0
_REQUEST_ID = re.compile(r"^[A-Za-z0-9._:-]{1,128}$")


class _NotGiven(Enum):
    NOT_GIVEN = "NOT_GIVEN"

    def __repr__(self) -> str:
        return "NOT_GIVEN"


NOT_GIVEN: Final = _NotGiven.NOT_GIVEN
"""Default of per-call options: "use the client's setting" (distinct from ``None``)."""


@dataclass(frozen=True)
class Timeout:
    """Connect and read timeouts [s]; ``None`` = wait forever.

    Over gRPC the call deadline is ``connect + read`` (gRPC has one deadline per call).
    """

    connect: float | None = DEFAULT_CONNECT_TIMEOUT_S
    read: float | None = DEFAULT_READ_TIMEOUT_S

    @property
    def total(self) -> float | None:
        if self.connect is None or self.read is None:
            return None
        return self.connect + self.read


DEFAULT_TIMEOUT: Final = Timeout()
"""Connect 5 s, read 60 s (serving conventions section 11)."""

TimeoutArg = Timeout | float | None | _NotGiven
"""Per-call ``timeout``: a :class:`Timeout`, one number for both, ``None`` for none, or
:data:`NOT_GIVEN` for the client's."""


def resolve_timeout(value: TimeoutArg, default: Timeout) -> Timeout:
    if value is NOT_GIVEN:
        return default
    if value is None:
        return Timeout(None, None)
    if isinstance(value, Timeout):
        return value
    return Timeout(float(value), float(value))


@dataclass(frozen=True)
class RetryPolicy:
    """Retries with exponential backoff and jitter (serving conventions section 11).

    Only connection errors, 429 ``queue_full``, the 503 family (``model_not_ready``,
    ``overloaded``) and gRPC UNAVAILABLE are retried; a server ``Retry-After`` is honoured
    (up to 60 s). 4xx and 500 answers are never retried.

    Attributes:
        max_retries: Retries after the first attempt (0 = none).
        initial_backoff_s: Delay before the first retry [s].
        max_backoff_s: Cap of the exponential delay [s].
        jitter: Fraction of the delay drawn at random (0 = none): delay * (1 - jitter * U).
    """

    max_retries: int = DEFAULT_MAX_RETRIES
    initial_backoff_s: float = 0.5
    max_backoff_s: float = 8.0
    jitter: float = 0.25

    def delay(self, retry: int, retry_after_s: float | None = None) -> float:
        """Seconds to sleep before retry number ``retry`` (0-based)."""
        if retry_after_s is not None and retry_after_s >= 0:
            return min(float(retry_after_s), MAX_RETRY_AFTER_S)
        base = min(self.max_backoff_s, self.initial_backoff_s * (2.0**retry))
        return max(0.0, base * (1.0 - self.jitter * random.random()))


def should_retry(error: GraspClientError) -> bool:
    """Whether ``error`` is one the SDK retries."""
    return error.retryable


def new_request_id() -> str:
    """A fresh ``x-request-id`` (``ffc-`` + 24 hex digits)."""
    return f"ffc-{uuid.uuid4().hex[:24]}"


def check_request_id(value: str | None) -> str:
    """``value`` if it is a valid request id, a fresh one if None."""
    if value is None:
        return new_request_id()
    if not _REQUEST_ID.match(value):
        raise InvalidRequest(
            "request_id: 1-128 of A-Z a-z 0-9 . _ : -", field="request_id", status=0
        )
    return value


def parse_retry_after(value: str | None) -> float | None:
    """Seconds of a ``Retry-After`` header (delta seconds only; dates are ignored)."""
    if value is None:
        return None
    try:
        seconds = float(value)
    except ValueError:
        return None
    return seconds if math.isfinite(seconds) and seconds >= 0 else None


# --- inputs -------------------------------------------------------------------------------


def as_points(points: npt.ArrayLike, *, field_name: str = "points") -> npt.NDArray[np.float32]:
    """(N, 3) C-contiguous little-endian float32 copy of ``points`` (shape checked here; the
    server checks finiteness and limits and answers ``invalid_point_cloud``)."""
    array = np.asarray(points)
    if array.dtype.kind not in "fiu":
        raise InvalidRequest(f"{field_name}: expected real numbers", field=field_name, status=0)
    if array.ndim != 2 or array.shape[1] != 3:
        raise InvalidRequest(
            f"{field_name}: expected an (N, 3) array, got shape {array.shape}",
            field=field_name,
            status=0,
        )
    return np.ascontiguousarray(array, dtype="<f4")


def as_transform(value: npt.ArrayLike | None, name: str) -> tuple[float, ...] | None:
    """16 row-major floats of a (4, 4) transform (None stays None)."""
    if value is None:
        return None
    array = np.asarray(value, dtype=np.float64)
    if array.shape not in ((4, 4), (16,)):
        raise InvalidRequest(f"{name}: expected a 4x4 matrix", field=name, status=0)
    return tuple(float(v) for v in array.reshape(-1))


@dataclass(frozen=True)
class SceneBox:
    """An obstacle box for collision checks (request frame)."""

    name: str
    half_extents: tuple[float, float, float]
    pose: tuple[float, ...] | None = None
    """16 row-major values; None = identity."""


@dataclass(frozen=True)
class Scene:
    """What returned grasps are collision-checked against (request frame).

    Attributes:
        support_plane: ``(point, normal)``: solid below the plane through ``point`` with
            upward ``normal``.
        boxes: Obstacle boxes.
        use_cloud: Also test against the object's own points.
    """

    support_plane: tuple[Sequence[float], Sequence[float]] | None = None
    boxes: tuple[SceneBox, ...] = ()
    use_cloud: bool = True

    def to_wire(self) -> dict[str, Any]:
        body: dict[str, Any] = {"use_cloud": self.use_cloud, "boxes": []}
        if self.support_plane is not None:
            point, normal = self.support_plane
            body["support_plane"] = {
                "point": [float(v) for v in point],
                "normal": [float(v) for v in normal],
            }
        for box in self.boxes:
            item: dict[str, Any] = {"name": box.name, "half_extents": list(box.half_extents)}
            if box.pose is not None:
                item["pose"] = np.asarray(box.pose, dtype=np.float64).reshape(4, 4).tolist()
            body["boxes"].append(item)
        return body


GraspLike = Grasp | GraspInput
Transport = Literal["binary", "json"]


class CallOptions(TypedDict, total=False):
    """Per-call options of every method.

    The ``*Options`` TypedDicts are enforced at run time too: a keyword that the method's
    TypedDict does not declare raises ``TypeError`` (see :func:`check_options`).

    Attributes:
        request_id: The ``x-request-id`` to send (default: a fresh ``ffc-...`` id).
        timeout: :class:`Timeout`, a number for both, ``None`` for none; default the client's.
        max_retries: Overrides the client's ``RetryPolicy.max_retries``.
        extra_headers: Extra HTTP headers / gRPC metadata for this call.
    """

    request_id: str | None
    timeout: TimeoutArg
    max_retries: int | None
    extra_headers: Mapping[str, str] | None


class GenerateOptions(CallOptions, total=False):
    """Keyword arguments of ``generate`` (meaning and defaults as in ``docs/api.md``).

    ``transport`` (REST only): ``"binary"`` (default: float32 body, fields as query
    parameters) or ``"json"``. ``collision_free_only`` (default False, needs ``scene``):
    return only collision-free grasps, the best ``top_k`` of them (fewer, possibly none).
    """

    num_samples: int | None
    top_k: int | None
    epsilon: float | None
    seed: int | None
    T_target_from_sensor: npt.ArrayLike | None
    target_frame_id: str | None
    scene: Scene | None
    model: str | None
    model_version: str | None
    expand_joints: bool
    include_matrix: bool
    downsample: bool
    collision_free_only: bool
    validation: ValidationSpec | None
    transport: Transport


class EvaluateOptions(CallOptions, total=False):
    """Keyword arguments of ``evaluate``."""

    scene: Scene | None
    model: str | None
    model_version: str | None


class SubmitOptions(CallOptions, total=False):
    """Keyword arguments of ``submit_validation``.

    ``frame_id`` of the grasps defaults to ``"object"``; other frames need
    ``object_from_frame`` (the pose of that frame in the object frame).
    """

    frame_id: str
    job_id: str | None
    object_from_frame: npt.ArrayLike | None
    object_pose: npt.ArrayLike | None
    settings: Mapping[str, Any] | None
    timeout_s: float | None


def option_keys(options_type: Any) -> frozenset[str]:
    """The keys a ``TypedDict`` of options allows (inherited ones included)."""
    keys: frozenset[str] = options_type.__required_keys__ | options_type.__optional_keys__
    return keys


def _closest_option(key: str, choices: Sequence[str]) -> str | None:
    """The allowed key ``key`` most likely meant: one that has ``key`` as whole ``_`` words
    (``version`` -> ``model_version``) first, else ``difflib``'s closest match, else None."""
    wrapped = f"_{key.lower()}_"
    containing = [c for c in choices if wrapped in f"_{c.lower()}_"]
    close = difflib.get_close_matches(key, containing, n=1, cutoff=0.0)
    close = close or difflib.get_close_matches(key, choices, n=1)
    return close[0] if close else None


def check_options(options: Mapping[str, Any], allowed_type: Any, method_name: str) -> None:
    """Raise ``TypeError`` for keywords of ``options`` that ``allowed_type`` (one of the
    ``*Options`` TypedDicts) does not declare, as Python does for a plain function.

    Called before anything is sent, so a misspelt option (``version=`` for
    ``model_version=``) fails loudly instead of being ignored. The message names the
    method and each unknown keyword, with the closest allowed one where there is one.
    """
    allowed = option_keys(allowed_type)
    unknown = [key for key in options if key not in allowed]
    if not unknown:
        return
    choices = sorted(allowed)
    parts = []
    for key in unknown:
        close = _closest_option(str(key), choices)
        parts.append(f"{key!r} (did you mean {close!r}?)" if close else repr(key))
    what = "an unexpected keyword argument" if len(unknown) == 1 else "unexpected keyword arguments"
    raise TypeError(f"{method_name}() got {what} {', '.join(parts)}")


def grasp_to_wire(grasp: GraspLike) -> dict[str, Any]:
    """The JSON ``GraspIn`` of a returned or supplied grasp."""
    if isinstance(grasp, Grasp):
        grasp = GraspInput.from_grasp(grasp)
    pose: dict[str, Any] = {}
    if grasp.matrix is not None:
        pose["matrix"] = [list(row) for row in grasp.matrix]
    else:
        if grasp.position is None or grasp.quaternion_xyzw is None:
            raise InvalidRequest(
                "grasps: a GraspInput needs matrix, or position and quaternion_xyzw",
                field="grasps",
                status=0,
            )
        pose["position"] = list(grasp.position)
        pose["quaternion_xyzw"] = list(grasp.quaternion_xyzw)
    body: dict[str, Any] = {"palm_pose": pose, "joint_positions": list(grasp.joint_positions)}
    if grasp.joint_names is not None:
        body["joint_names"] = list(grasp.joint_names)
    return body


def object_to_wire(obj: ObjectRef | str | Mapping[str, Any]) -> dict[str, Any]:
    """The JSON ``ObjectRefIn`` (bytes as base64); a string is a ``registered_id``."""
    if isinstance(obj, str):
        return {"registered_id": obj}
    if isinstance(obj, Mapping):
        return dict(obj)
    body: dict[str, Any] = {"require_watertight": obj.require_watertight}
    if obj.registered_id is not None:
        body["registered_id"] = obj.registered_id
    if obj.urdf_text is not None:
        body["urdf_text"] = obj.urdf_text
    if obj.assets:
        body["assets"] = {k: base64.b64encode(v).decode() for k, v in obj.assets.items()}
    if obj.mesh_bytes is not None:
        body["mesh_bytes"] = base64.b64encode(obj.mesh_bytes).decode()
        body["mesh_format"] = obj.mesh_format
    return body


@dataclass(frozen=True)
class ModelSel:
    """A model name and optional version (None = the server's default / latest)."""

    name: str | None = None
    version: str | None = None


@dataclass(frozen=True)
class ValidationSpec:
    """``validation`` of generate: lift-test the best grasps."""

    object: dict[str, Any]
    object_from_frame: tuple[float, ...] | None = None
    top_k: int | None = None
    job_id: str | None = None
    object_pose: tuple[float, ...] | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)
    timeout_s: float | None = None

    def to_wire(self) -> dict[str, Any]:
        body: dict[str, Any] = {"object": self.object}
        if self.object_from_frame is not None:
            body["object_from_frame"] = _m4(self.object_from_frame)
        if self.object_pose is not None:
            body["object_pose"] = _m4(self.object_pose)
        for key in ("top_k", "job_id", "timeout_s"):
            if getattr(self, key) is not None:
                body[key] = getattr(self, key)
        if self.settings:
            body["settings"] = dict(self.settings)
        return body


def _m4(values: Sequence[float]) -> list[list[float]]:
    return np.asarray(values, dtype=np.float64).reshape(4, 4).tolist()


@dataclass(frozen=True)
class GenerateSpec:
    """A generate request, transport neutral."""

    points: npt.NDArray[np.float32]
    frame_id: str
    request_id: str
    num_samples: int | None = None
    top_k: int | None = None
    epsilon: float | None = None
    seed: int | None = None
    T_target_from_sensor: tuple[float, ...] | None = None
    target_frame_id: str | None = None
    scene: Scene | None = None
    model: ModelSel = ModelSel()
    expand_joints: bool = False
    include_matrix: bool = False
    downsample: bool = False
    collision_free_only: bool = False
    validation: ValidationSpec | None = None

    def scalar_fields(self) -> dict[str, Any]:
        """The non-array fields that are set (the query parameters of a binary body)."""
        fields: dict[str, Any] = {"frame_id": self.frame_id}
        for key in ("num_samples", "top_k", "epsilon", "seed", "target_frame_id"):
            if getattr(self, key) is not None:
                fields[key] = getattr(self, key)
        for key in ("expand_joints", "include_matrix", "downsample", "collision_free_only"):
            if getattr(self, key):
                fields[key] = True
        return fields


def build_generate(points: npt.ArrayLike, frame_id: str, options: GenerateOptions) -> GenerateSpec:
    """Check and normalise the arguments of ``generate`` (shared by every client)."""
    check_options(options, GenerateOptions, "generate")
    if not frame_id:
        raise InvalidRequest(
            "frame_id: required (the frame of the points, e.g. the camera optical frame)",
            field="frame_id",
            status=0,
        )
    return GenerateSpec(
        points=as_points(points),
        frame_id=frame_id,
        request_id=check_request_id(options.get("request_id")),
        num_samples=options.get("num_samples"),
        top_k=options.get("top_k"),
        epsilon=options.get("epsilon"),
        seed=options.get("seed"),
        T_target_from_sensor=as_transform(
            options.get("T_target_from_sensor"), "T_target_from_sensor"
        ),
        target_frame_id=options.get("target_frame_id"),
        scene=options.get("scene"),
        model=ModelSel(options.get("model"), options.get("model_version")),
        expand_joints=bool(options.get("expand_joints", False)),
        include_matrix=bool(options.get("include_matrix", False)),
        downsample=bool(options.get("downsample", False)),
        collision_free_only=bool(options.get("collision_free_only", False)),
        validation=options.get("validation"),
    )


@dataclass(frozen=True)
class EvaluateSpec:
    """An evaluate request, transport neutral."""

    points: npt.NDArray[np.float32]
    frame_id: str
    request_id: str
    grasps: tuple[dict[str, Any], ...]
    scene: Scene | None = None
    model: ModelSel = ModelSel()


def build_evaluate(
    points: npt.ArrayLike, grasps: Sequence[GraspLike], frame_id: str, options: EvaluateOptions
) -> EvaluateSpec:
    """Check and normalise the arguments of ``evaluate``."""
    check_options(options, EvaluateOptions, "evaluate")
    if not frame_id:
        raise InvalidRequest("frame_id: required", field="frame_id", status=0)
    return EvaluateSpec(
        points=as_points(points),
        frame_id=frame_id,
        request_id=check_request_id(options.get("request_id")),
        grasps=tuple(grasp_to_wire(g) for g in grasps),
        scene=options.get("scene"),
        model=ModelSel(options.get("model"), options.get("model_version")),
    )


@dataclass(frozen=True)
class SubmitSpec:
    """A validation submission, transport neutral."""

    request_id: str
    object: dict[str, Any]
    grasps: tuple[dict[str, Any], ...]
    frame_id: str = "object"
    job_id: str | None = None
    object_from_frame: tuple[float, ...] | None = None
    object_pose: tuple[float, ...] | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)
    timeout_s: float | None = None

    def json_body(self) -> dict[str, Any]:
        body: dict[str, Any] = {
            "object": self.object,
            "grasps": list(self.grasps),
            "frame_id": self.frame_id,
        }
        if self.job_id is not None:
            body["job_id"] = self.job_id
        if self.object_from_frame is not None:
            body["object_from_frame"] = _m4(self.object_from_frame)
        if self.object_pose is not None:
            body["object_pose"] = _m4(self.object_pose)
        if self.settings:
            body["settings"] = dict(self.settings)
        if self.timeout_s is not None:
            body["timeout_s"] = self.timeout_s
        return body


def build_submit(
    grasps: Sequence[GraspLike],
    obj: ObjectRef | str | Mapping[str, Any],
    options: SubmitOptions,
) -> SubmitSpec:
    """Check and normalise the arguments of ``submit_validation``."""
    check_options(options, SubmitOptions, "submit_validation")
    return SubmitSpec(
        request_id=check_request_id(options.get("request_id")),
        object=object_to_wire(obj),
        grasps=tuple(grasp_to_wire(g) for g in grasps),
        frame_id=options.get("frame_id") or "object",
        job_id=options.get("job_id"),
        object_from_frame=as_transform(options.get("object_from_frame"), "object_from_frame"),
        object_pose=as_transform(options.get("object_pose"), "object_pose"),
        settings=dict(options.get("settings") or {}),
        timeout_s=options.get("timeout_s"),
    )


def validation_options(
    object: ObjectRef | str | Mapping[str, Any],  # noqa: A002 - the API's field name
    *,
    object_from_frame: npt.ArrayLike | None = None,
    top_k: int | None = None,
    job_id: str | None = None,
    object_pose: npt.ArrayLike | None = None,
    settings: Mapping[str, Any] | None = None,
    timeout_s: float | None = None,
) -> ValidationSpec:
    """The ``validation`` argument of ``generate``: queue a lift test of the best grasps."""
    return ValidationSpec(
        object=object_to_wire(object),
        object_from_frame=as_transform(object_from_frame, "validation.object_from_frame"),
        top_k=top_k,
        job_id=job_id,
        object_pose=as_transform(object_pose, "validation.object_pose"),
        settings=dict(settings or {}),
        timeout_s=timeout_s,
    )
