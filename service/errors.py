"""One error hierarchy for the whole service.

Each class declares its HTTP status once; transports map it once (REST: one exception
handler, gRPC: one status table). Library code raises these (or ``ValueError`` subclasses
below) at public boundaries, always naming the offending argument in ``field``.
"""

from __future__ import annotations


class GraspServiceError(Exception):
    """Base class: a message for the caller, an HTTP status and a machine-readable code.

    Arguments:
        message: Human-readable explanation; names the field when one is at fault.
        field: The argument or request field at fault, if any.
    """

    status: int = 500
    code: str = "internal"

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field


class InvalidInput(GraspServiceError, ValueError):
    """An argument or request field is malformed (shape, NaN/inf, range, frame)."""

    status = 400
    code = "invalid_request"


class InvalidPointCloud(InvalidInput):
    """A point cloud is empty, non-finite, wrongly shaped or otherwise unusable."""

    code = "invalid_point_cloud"


class JointLimitError(InvalidInput):
    """Joint values outside the hand's documented limits."""

    code = "joint_limits"


class PayloadTooLarge(GraspServiceError):
    """A body or cloud is larger than the configured limit."""

    status = 413
    code = "payload_too_large"


class DependencyMissing(GraspServiceError):
    """An optional native dependency is not installed (e.g. the ``sim`` extra)."""

    status = 501
    code = "not_installed"


class InvalidObject(InvalidInput):
    """An object to simulate does not load, is empty, not watertight where it must be, or is
    otherwise unusable (a mesh or URDF sent to the sim worker)."""

    code = "invalid_object"


class JobNotFound(GraspServiceError):
    """No simulation job with this id (never submitted, or its result has expired)."""

    status = 404
    code = "job_not_found"


class QueueFull(GraspServiceError):
    """The simulation job queue holds its configured maximum of pending jobs; retry later."""

    status = 429
    code = "queue_full"


class JobPending(GraspServiceError):
    """A simulation job has not finished yet, so it has no result to read; retry later."""

    status = 503
    code = "job_pending"


class SimulationTimeout(GraspServiceError):
    """A simulation job ran longer than its ``timeout_s`` and was stopped."""

    status = 504
    code = "simulation_timeout"


class ModelNotFound(GraspServiceError):
    """No model with this name, or no such version of it."""

    status = 404
    code = "model_not_found"


class ModelNotReady(GraspServiceError):
    """The model exists but is not loaded (loading, failed its checksums, or draining)."""

    status = 503
    code = "model_not_ready"


class Overloaded(GraspServiceError):
    """Too many requests in flight; retry after a short delay."""

    status = 503
    code = "overloaded"


class Unauthorized(GraspServiceError):
    """Missing or wrong bearer token."""

    status = 401
    code = "unauthorized"


class UnsupportedMediaType(GraspServiceError):
    """A request body in a content type the endpoint does not read."""

    status = 415
    code = "unsupported_media_type"
