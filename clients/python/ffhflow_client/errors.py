"""One exception class per server error code, for REST and gRPC alike.

Every error the server answers with carries ``code`` (machine readable, e.g.
``invalid_point_cloud``), ``message``, ``field`` (the request field at fault, or None), the
HTTP-style ``status`` and the ``request_id`` of the call. REST errors come from the JSON
shape ``{"error": {"code", "message", "field"}, "request_id"}``; gRPC errors from the status
code plus the trailing metadata ``code``, ``field`` and ``x-request-id``
(``docs/api.md``, "Errors"). Transport failures the server never answered are
:class:`ConnectionFailed` and :class:`RequestTimeout`.

Every class has an ``exit_code`` that the CLI returns (``ffhflow-client --help`` lists them).
"""

from __future__ import annotations

from typing import ClassVar


class GraspClientError(Exception):
    """Base of every error this SDK raises.

    Attributes:
        message: Human readable text (the server's, for server errors).
        code: The server's error code (``invalid_point_cloud``, ``overloaded``, ...), or the
            client's own (``connection_error``, ``timeout``, ``invalid_response``).
        field: The request field at fault, or None.
        status: HTTP-style status (400, 404, 503, ...); 0 for client-side failures.
        request_id: The ``x-request-id`` of the call (sent by the SDK, echoed by the server).
        grpc_status: Name of the gRPC status code (``"INVALID_ARGUMENT"``) over gRPC, else None.
        retry_after_s: The server's ``Retry-After`` [s], when it sent one.
    """

    default_code: ClassVar[str] = "client_error"
    default_status: ClassVar[int] = 0
    exit_code: ClassVar[int] = 1
    retryable: ClassVar[bool] = False

    def __init__(
        self,
        message: str,
        *,
        code: str | None = None,
        field: str | None = None,
        status: int | None = None,
        request_id: str | None = None,
        grpc_status: str | None = None,
        retry_after_s: float | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.code = code or self.default_code
        self.field = field
        self.status = self.default_status if status is None else status
        self.request_id = request_id
        self.grpc_status = grpc_status
        self.retry_after_s = retry_after_s

    def one_line(self) -> str:
        """``<code> (<status>): <message> [field=..] [request_id=..]``, no newlines."""
        status = self.grpc_status or (str(self.status) if self.status else "client")
        parts = [f"{self.code} ({status}): {self.message}"]
        if self.field:
            parts.append(f"field={self.field}")
        if self.request_id:
            parts.append(f"request_id={self.request_id}")
        return " ".join(parts).replace("\n", " ").replace("\r", " ")

    def __str__(self) -> str:
        return self.one_line()


class ConnectionFailed(GraspClientError):
    """The server could not be reached (refused, reset, DNS, gRPC UNAVAILABLE on connect)."""

    default_code = "connection_error"
    exit_code = 20
    retryable = True


class RequestTimeout(GraspClientError):
    """The connect or read timeout (or gRPC deadline) expired before an answer arrived."""

    default_code = "timeout"
    exit_code = 21


class InvalidResponse(GraspClientError):
    """The server's answer could not be understood (not JSON, missing fields)."""

    default_code = "invalid_response"
    exit_code = 22


class APIError(GraspClientError):
    """An error the server answered with (base of the per-code classes below)."""

    default_code = "http_error"
    exit_code = 3


class InvalidRequest(APIError):
    """400 ``invalid_request`` / INVALID_ARGUMENT: a bad value (range, frame, transform)."""

    default_code, default_status, exit_code = "invalid_request", 400, 4


class InvalidPointCloud(InvalidRequest):
    """400 ``invalid_point_cloud``: empty, NaN / inf, wrong width, bad byte length."""

    default_code, exit_code = "invalid_point_cloud", 5


class JointLimitError(InvalidRequest):
    """400 ``joint_limits``: a supplied joint value is outside the hand's limits."""

    default_code, exit_code = "joint_limits", 4


class InvalidObject(InvalidRequest):
    """400 ``invalid_object``: the object of a validation cannot be loaded."""

    default_code, exit_code = "invalid_object", 4


class SchemaValidationError(APIError):
    """422 ``validation_error`` (REST only): missing field, wrong type, unknown field."""

    default_code, default_status, exit_code = "validation_error", 422, 6


class Unauthorized(APIError):
    """401 ``unauthorized`` / UNAUTHENTICATED: missing or wrong bearer token."""

    default_code, default_status, exit_code = "unauthorized", 401, 7


class NotFound(APIError):
    """404 ``not_found`` / NOT_FOUND: unknown route."""

    default_code, default_status, exit_code = "not_found", 404, 8


class ModelNotFound(NotFound):
    """404 ``model_not_found``: unknown model or version."""

    default_code = "model_not_found"


class JobNotFound(NotFound):
    """404 ``job_not_found``: unknown validation job."""

    default_code = "job_not_found"


class PayloadTooLarge(APIError):
    """413 ``payload_too_large`` / RESOURCE_EXHAUSTED: body or cloud over the limits."""

    default_code, default_status, exit_code = "payload_too_large", 413, 9


class UnsupportedMediaType(APIError):
    """415 ``unsupported_media_type`` (REST only)."""

    default_code, default_status, exit_code = "unsupported_media_type", 415, 10


class QueueFull(APIError):
    """429 ``queue_full`` / RESOURCE_EXHAUSTED: the sim queue is full (retried)."""

    default_code, default_status, exit_code, retryable = "queue_full", 429, 11, True


class ServiceUnavailable(APIError):
    """503 / UNAVAILABLE without a more specific code (retried)."""

    default_code, default_status, exit_code, retryable = "unavailable", 503, 12, True


class ModelNotReady(ServiceUnavailable):
    """503 ``model_not_ready`` / UNAVAILABLE: loading, failed checksums, or draining (retried)."""

    default_code = "model_not_ready"


class Overloaded(ServiceUnavailable):
    """503 ``overloaded`` (gRPC RESOURCE_EXHAUSTED): too many requests in flight (retried)."""

    default_code, exit_code = "overloaded", 13


class JobPending(ServiceUnavailable):
    """503 ``job_pending``: the validation job has no result yet."""

    default_code = "job_pending"


class SimulationTimeout(APIError):
    """504 ``simulation_timeout`` / DEADLINE_EXCEEDED: a lift test ran past its timeout."""

    default_code, default_status, exit_code = "simulation_timeout", 504, 14


class NotInstalled(APIError):
    """501 ``not_installed`` / UNIMPLEMENTED: e.g. validation without a sim queue."""

    default_code, default_status, exit_code = "not_installed", 501, 15


class InternalServerError(APIError):
    """500 ``internal`` / INTERNAL: a server bug."""

    default_code, default_status, exit_code = "internal", 500, 16


class ValidationFailed(GraspClientError):
    """A validation job ended in state ``failed`` (raised by ``wait_validation``)."""

    default_code = "validation_failed"
    exit_code = 17


class WaitTimeout(GraspClientError):
    """``wait_validation`` / ``wait_until_ready`` gave up before the job or server was done."""

    default_code = "wait_timeout"
    exit_code = 18


ERRORS_BY_CODE: dict[str, type[APIError]] = {
    cls.default_code: cls
    for cls in (
        InvalidRequest,
        InvalidPointCloud,
        JointLimitError,
        InvalidObject,
        SchemaValidationError,
        Unauthorized,
        NotFound,
        ModelNotFound,
        JobNotFound,
        PayloadTooLarge,
        UnsupportedMediaType,
        QueueFull,
        ModelNotReady,
        Overloaded,
        JobPending,
        SimulationTimeout,
        NotInstalled,
        InternalServerError,
    )
}
"""The class of each server error ``code``."""

ERRORS_BY_STATUS: dict[int, type[APIError]] = {
    400: InvalidRequest,
    401: Unauthorized,
    404: NotFound,
    413: PayloadTooLarge,
    415: UnsupportedMediaType,
    422: SchemaValidationError,
    429: QueueFull,
    500: InternalServerError,
    501: NotInstalled,
    503: ServiceUnavailable,
    504: SimulationTimeout,
}
"""Fallback class by HTTP status when the code is unknown (e.g. a proxy's answer)."""

HTTP_STATUS_BY_GRPC: dict[str, int] = {
    "INVALID_ARGUMENT": 400,
    "UNAUTHENTICATED": 401,
    "PERMISSION_DENIED": 403,
    "NOT_FOUND": 404,
    "RESOURCE_EXHAUSTED": 413,
    "UNIMPLEMENTED": 501,
    "INTERNAL": 500,
    "UNKNOWN": 500,
    "UNAVAILABLE": 503,
    "DEADLINE_EXCEEDED": 504,
}
"""HTTP-style status of a gRPC status, when the trailing ``code`` does not say more."""

RETRYABLE_CODES = frozenset({"queue_full", "model_not_ready", "overloaded", "unavailable"})
"""Server codes the SDK retries (429 and 503 families, gRPC UNAVAILABLE)."""


def error_for(
    *,
    code: str | None,
    status: int,
    message: str,
    field: str | None = None,
    request_id: str | None = None,
    grpc_status: str | None = None,
    retry_after_s: float | None = None,
) -> APIError:
    """The exception for a server error: by ``code``, else by ``status``."""
    cls = ERRORS_BY_CODE.get(code or "")
    if cls is None:
        cls = ERRORS_BY_STATUS.get(status, InternalServerError if status >= 500 else APIError)
    if code is None or code == "":
        code = cls.default_code
    if status == 0:
        status = cls.default_status
    return cls(
        message,
        code=code,
        field=field,
        status=status,
        request_id=request_id,
        grpc_status=grpc_status,
        retry_after_s=retry_after_s,
    )


EXIT_CODES: tuple[tuple[int, str], ...] = (
    (0, "success"),
    (1, "other client error"),
    (2, "usage error (bad arguments, unreadable cloud file)"),
    (3, "other server error"),
    (InvalidRequest.exit_code, "invalid_request, joint_limits, invalid_object (400)"),
    (InvalidPointCloud.exit_code, "invalid_point_cloud (400)"),
    (SchemaValidationError.exit_code, "validation_error (422)"),
    (Unauthorized.exit_code, "unauthorized (401)"),
    (NotFound.exit_code, "not_found, model_not_found, job_not_found (404)"),
    (PayloadTooLarge.exit_code, "payload_too_large (413)"),
    (UnsupportedMediaType.exit_code, "unsupported_media_type (415)"),
    (QueueFull.exit_code, "queue_full (429)"),
    (ServiceUnavailable.exit_code, "model_not_ready, job_pending, unavailable (503)"),
    (Overloaded.exit_code, "overloaded (503)"),
    (SimulationTimeout.exit_code, "simulation_timeout (504)"),
    (NotInstalled.exit_code, "not_installed (501)"),
    (InternalServerError.exit_code, "internal (500)"),
    (ValidationFailed.exit_code, "validation job failed"),
    (WaitTimeout.exit_code, "gave up waiting for a job or for readiness"),
    (ConnectionFailed.exit_code, "server unreachable"),
    (RequestTimeout.exit_code, "request timed out"),
    (InvalidResponse.exit_code, "unreadable server answer"),
)
"""The CLI's exit codes, documented in ``--help`` and the README."""
