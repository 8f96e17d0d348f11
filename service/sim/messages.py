"""Typed messages across the sim worker's process boundary: :class:`SimJob` and :class:`SimResult`.

A :class:`SimJob` is what a client submits (REST service, CLI, tests): a client-chosen id, a job
kind, the object (a registered id, or a URDF / mesh sent inline), the grasps and the trial
settings. A :class:`SimResult` is what anyone reads back by job id: the state, the number of
attempts, the per-grasp outcomes or an error with a machine-readable code.

This module is a leaf (pydantic and the hand's joint names only): the REST process imports it
without PyBullet. Cheap checks run here, at construction, and name the field at fault (id
pattern, shapes, NaN / inf, inline size limits); checks that need to parse the mesh run in the
worker, which fails the job with a clear error instead (``docs/sim-queue.md``).
"""

from __future__ import annotations

import base64
import binascii
import re
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    FiniteFloat,
    PlainSerializer,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from service.errors import InvalidInput, PayloadTooLarge
from service.hand.joints import JOINT_NAMES_15

JOB_ID_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"
"""Client-chosen job ids: 1-64 characters of letters, digits, ``_``, ``.`` and ``-``."""

OBJECT_ID_PATTERN = r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}$"
"""Registered object ids (a folder or file name under the worker's object roots)."""

ASSET_NAME_PATTERN = r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}$"
"""File names of the meshes an inline URDF refers to (flat: no folders, no leading dot)."""

MAX_INLINE_OBJECT_BYTES = 16 * 1024 * 1024
"""Largest inline object (URDF text plus assets, or a bare mesh) after base64 decoding [B]."""

MAX_GRASPS = 1000
"""Most grasps in one job (the ``num_samples`` limit of the serving conventions)."""

MAX_TIMEOUT_S = 3600.0
"""Longest per-job timeout a client may ask for [s]."""


def _from_base64(value: object) -> object:
    if not isinstance(value, str):
        return value  # bytes from Python callers stay as they are
    try:
        return base64.b64decode("".join(value.split()), validate=True)
    except (binascii.Error, ValueError) as error:
        raise ValueError(f"not valid base64 ({error})") from error


def _to_base64(value: bytes) -> str:
    return base64.b64encode(value).decode("ascii")


InlineBytes = Annotated[
    bytes, BeforeValidator(_from_base64), PlainSerializer(_to_base64, when_used="json")
]
"""Bytes that travel as base64 text in JSON and as ``bytes`` in Python."""

MeshFormat = Literal["obj", "stl"]
JobState = Literal["queued", "running", "succeeded", "failed"]
TERMINAL_STATES: frozenset[str] = frozenset({"succeeded", "failed"})
"""States after which a job never changes again."""


class ObjectRef(BaseModel):
    """The object to grasp: exactly one of ``registered_id``, ``urdf_text`` or ``mesh_bytes``.

    Inline bytes are base64 in JSON and ``bytes`` in Python.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    registered_id: str | None = Field(default=None, pattern=OBJECT_ID_PATTERN)
    """Name of an object known to the worker (a folder with ``model.urdf`` under one of its
    object roots, e.g. ``"YcbFoamBrick"``)."""
    urdf_text: str | None = None
    """An inline URDF; every mesh it names must be one of ``assets``."""
    assets: dict[str, InlineBytes] = Field(default_factory=dict)
    """Files referred to by ``urdf_text`` (file name -> content)."""
    mesh_bytes: InlineBytes | None = None
    """An inline bare mesh [m], one rigid body (mass from the trial settings)."""
    mesh_format: MeshFormat | None = None
    """File type of ``mesh_bytes``."""
    require_watertight: bool = True
    """A bare mesh must be closed: its centre of mass and inertia come from its volume."""

    @field_validator("assets")
    @classmethod
    def _asset_names(cls, assets: dict[str, bytes]) -> dict[str, bytes]:
        for name in assets:
            if not re.fullmatch(ASSET_NAME_PATTERN, name):
                raise ValueError(f"asset name {name!r} must match {ASSET_NAME_PATTERN}")
        return assets

    @model_validator(mode="after")
    def _exactly_one_source(self) -> ObjectRef:
        given = [
            name
            for name in ("registered_id", "urdf_text", "mesh_bytes")
            if getattr(self, name) is not None
        ]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of registered_id, urdf_text, mesh_bytes"
                + (f" (got {', '.join(given)})" if given else "")
            )
        if (self.mesh_bytes is None) != (self.mesh_format is None):
            raise ValueError("mesh_format is required with mesh_bytes, and only with it")
        if self.assets and self.urdf_text is None:
            raise ValueError("assets are only used with urdf_text")
        size = self.inline_bytes
        if size > MAX_INLINE_OBJECT_BYTES:
            raise PydanticCustomError(
                "payload_too_large",
                "inline object is {size} bytes, the limit is {limit} bytes",
                {"size": size, "limit": MAX_INLINE_OBJECT_BYTES},
            )
        return self

    @property
    def inline_bytes(self) -> int:
        """Size of the inline content [B] (0 for a registered object)."""
        text = len(self.urdf_text.encode("utf-8")) if self.urdf_text is not None else 0
        mesh = len(self.mesh_bytes) if self.mesh_bytes is not None else 0
        return text + mesh + sum(len(data) for data in self.assets.values())


Row3 = list[FiniteFloat]


class GraspSet(BaseModel):
    """N grasps in the object frame, as nested lists (the wire form of ``GraspBatch``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    rotations: list[list[Row3]]
    """(N, 3, 3) orientation of ``palm_link`` in the object frame."""
    translations: list[Row3]
    """(N, 3) [m] origin of ``palm_link`` in the object frame."""
    joints: list[list[FiniteFloat]]
    """(N, 15) [rad] pre-shape joint values in ``joint_names`` order."""
    frame_id: Literal["object"] = "object"
    """The lift test takes grasps in the object frame (the object's URDF base link, see
    ``docs/frames.md``)."""
    joint_names: list[str] = Field(default_factory=lambda: list(JOINT_NAMES_15))
    """The hand's 15 controlled joints, in the order of ``joints``' columns."""

    @field_validator("rotations")
    @classmethod
    def _rotations_3x3(cls, value: list[list[list[float]]]) -> list[list[list[float]]]:
        for i, matrix in enumerate(value):
            if len(matrix) != 3 or any(len(row) != 3 for row in matrix):
                raise ValueError(f"grasp {i}: expected a 3x3 matrix, shape (N, 3, 3)")
        return value

    @field_validator("translations")
    @classmethod
    def _translations_3(cls, value: list[list[float]]) -> list[list[float]]:
        for i, row in enumerate(value):
            if len(row) != 3:
                raise ValueError(f"grasp {i}: expected 3 values, shape (N, 3), got {len(row)}")
        return value

    @field_validator("joints")
    @classmethod
    def _joints_15(cls, value: list[list[float]]) -> list[list[float]]:
        for i, row in enumerate(value):
            if len(row) != len(JOINT_NAMES_15):
                raise ValueError(
                    f"grasp {i}: expected {len(JOINT_NAMES_15)} joint values, shape (N, 15), "
                    f"got {len(row)}"
                )
        return value

    @field_validator("joint_names")
    @classmethod
    def _hand_joints(cls, value: list[str]) -> list[str]:
        if sorted(value) != sorted(JOINT_NAMES_15):
            raise ValueError(f"expected the hand's 15 joints {list(JOINT_NAMES_15)}")
        return value

    @model_validator(mode="after")
    def _same_count(self) -> GraspSet:
        counts = {len(self.rotations), len(self.translations), len(self.joints)}
        if len(counts) != 1:
            raise ValueError(
                f"rotations, translations and joints disagree on N: {len(self.rotations)}, "
                f"{len(self.translations)}, {len(self.joints)}"
            )
        if not 1 <= len(self.rotations) <= MAX_GRASPS:
            raise ValueError(f"expected 1 to {MAX_GRASPS} grasps, got {len(self.rotations)}")
        return self

    def __len__(self) -> int:
        return len(self.rotations)


class SimJob(BaseModel):
    """One simulation job: validate ``grasps`` on ``object`` with the trial ``settings``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    job_id: str = Field(pattern=JOB_ID_PATTERN)
    """Client-chosen id; submitting the same job twice under one id runs it once."""
    kind: str = Field(default="validate", pattern=r"^[a-z][a-z0-9_.-]{0,31}$")
    """What the worker runs: ``"validate"`` is the lift test; workers started with
    ``--enable-test-kinds`` also run ``"test.sleep"`` (queue tests, smoke checks)."""
    object: ObjectRef | None = None
    """The object; required by ``"validate"``."""
    grasps: GraspSet | None = None
    """The grasps; required by ``"validate"``."""
    object_pose: list[Row3] | None = None
    """(4, 4) world pose requested for the object frame (identity when omitted)."""
    settings: dict[str, Any] = Field(default_factory=dict)
    """Settings of the job kind (``TrialSettings`` fields for ``"validate"``); checked by the
    worker, which fails the job naming the field."""
    timeout_s: float = Field(default=300.0, gt=0.0, le=MAX_TIMEOUT_S)
    """Wall-clock limit for the whole job [s]; beyond it the job fails with
    ``simulation_timeout``."""

    @field_validator("object_pose")
    @classmethod
    def _pose_4x4(cls, value: list[list[float]] | None) -> list[list[float]] | None:
        if value is not None and (len(value) != 4 or any(len(row) != 4 for row in value)):
            raise ValueError("expected a 4x4 matrix")
        return value

    @model_validator(mode="after")
    def _validate_needs_inputs(self) -> SimJob:
        if self.kind == "validate":
            missing = [name for name in ("object", "grasps") if getattr(self, name) is None]
            if missing:
                raise ValueError(f"kind 'validate' needs {' and '.join(missing)}")
        return self


class JobError(BaseModel):
    """Why a job failed: ``code`` is a :class:`~service.errors.GraspServiceError` code."""

    model_config = ConfigDict(frozen=True)

    code: str
    """e.g. ``"invalid_object"``, ``"invalid_request"``, ``"simulation_timeout"``,
    ``"worker_lost"``, ``"internal"``."""
    message: str
    """Human-readable, naming the field at fault where there is one."""
    field: str | None = None
    """The job field at fault, if any (e.g. ``"object.mesh_bytes"``)."""


class TrialOutcome(BaseModel):
    """The outcome of one grasp (the fields of ``service.sim.trial.TrialResult``)."""

    model_config = ConfigDict(frozen=True)

    label: Literal["success", "failure", "collision"]
    lift_height_m: float
    """Rise [m] of the object during the trial."""
    contact_links: list[str] = Field(default_factory=list)
    """Hand links touching the object at the end of the trial."""
    failure_reason: str | None = None
    """Why the grasp is not a success; ``None`` for successes."""
    sim_time_s: float = 0.0
    wall_time_s: float = 0.0


class JobTimings(BaseModel):
    """When things happened (Unix time [s]) and how long they took [s]."""

    model_config = ConfigDict(frozen=True)

    submitted_at: float | None = None
    started_at: float | None = None
    """Start of the latest attempt."""
    finished_at: float | None = None
    queue_s: float | None = None
    """Submission to the start of the latest attempt."""
    run_s: float | None = None
    """Start of the latest attempt to its end."""


class SimResult(BaseModel):
    """The state of a job as read back by its id; ``results`` is filled once it succeeded."""

    model_config = ConfigDict(frozen=True)

    job_id: str
    kind: str
    state: JobState
    attempts: int = 0
    """How many times a worker started the job (more than one after a worker died)."""
    results: list[TrialOutcome] = Field(default_factory=list)
    """One outcome per grasp, in the order of the job's grasps."""
    error: JobError | None = None
    timings: JobTimings = Field(default_factory=JobTimings)

    @property
    def done(self) -> bool:
        """True once the job succeeded or failed (its result never changes again)."""
        return self.state in TERMINAL_STATES


def field_path(location: tuple[int | str, ...]) -> str:
    """``("grasps", "joints", 0)`` -> ``"grasps.joints.0"``."""
    return ".".join(str(part) for part in location)


def error_from_validation(
    error: ValidationError, *, prefix: str = ""
) -> InvalidInput | PayloadTooLarge:
    """Our error for a pydantic :class:`ValidationError`, naming the first field at fault.

    Arguments:
        error: The validation error.
        prefix: Field path prepended to the reported location (e.g. ``"settings"``).
    """
    first = error.errors()[0]
    location = tuple(part for part in (prefix, *first["loc"]) if part != "")
    field = field_path(location) or "job"
    message = f"{field}: {first['msg']}"
    if len(error.errors()) > 1:
        message += f" (and {len(error.errors()) - 1} more)"
    if first["type"] == "payload_too_large":
        return PayloadTooLarge(message, field=field)
    return InvalidInput(message, field=field)


def parse_job(data: object) -> SimJob:
    """Validate a job given as a mapping or as JSON text / bytes.

    Raises:
        InvalidInput: A field is malformed; ``field`` names it (e.g. ``"grasps.joints.0"``).
        PayloadTooLarge: The inline object is larger than :data:`MAX_INLINE_OBJECT_BYTES`.
    """
    try:
        if isinstance(data, str | bytes | bytearray):
            return SimJob.model_validate_json(data)
        return SimJob.model_validate(data)
    except ValidationError as error:
        raise error_from_validation(error) from error
