"""``ffhflow.v1.GraspService`` on grpc.aio: parse (converters) -> data plane -> encode.

Errors are mapped once: :data:`STATUS_BY_HTTP` (the serving conventions' table) plus
:data:`STATUS_BY_CODE` for the codes whose gRPC status differs from their HTTP family, applied
by the :func:`rpc` decorator. Trailing metadata carries ``code``, ``field`` and
``x-request-id``; ``authorization: Bearer <key>`` is checked when keys are configured.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

import grpc

from service.errors import GraspServiceError
from service.protocol.dataplane import Call, DataPlane
from service.protocol.grpc import converters
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc

LOG = logging.getLogger("service.protocol.grpc")
ACCESS_LOG = logging.getLogger("service.protocol.access")

STATUS_BY_HTTP: dict[int, grpc.StatusCode] = {
    400: grpc.StatusCode.INVALID_ARGUMENT,
    401: grpc.StatusCode.UNAUTHENTICATED,
    404: grpc.StatusCode.NOT_FOUND,
    413: grpc.StatusCode.RESOURCE_EXHAUSTED,
    415: grpc.StatusCode.INVALID_ARGUMENT,
    422: grpc.StatusCode.INVALID_ARGUMENT,
    429: grpc.StatusCode.RESOURCE_EXHAUSTED,
    500: grpc.StatusCode.INTERNAL,
    501: grpc.StatusCode.UNIMPLEMENTED,
    503: grpc.StatusCode.UNAVAILABLE,
    504: grpc.StatusCode.DEADLINE_EXCEEDED,
}
"""gRPC status of each HTTP status a ``GraspServiceError`` declares."""

STATUS_BY_CODE: dict[str, grpc.StatusCode] = {
    # The issue asks for RESOURCE_EXHAUSTED when too many requests are in flight (the
    # server is out of a resource, grpc doc/statuscodes.md); REST answers 503 + Retry-After.
    "overloaded": grpc.StatusCode.RESOURCE_EXHAUSTED,
}
"""Overrides of :data:`STATUS_BY_HTTP` by error code."""

Req = TypeVar("Req")
Resp = TypeVar("Resp")
Handler = Callable[[Any, Req, grpc.aio.ServicerContext[Req, Resp], Call], Awaitable[Resp]]


def status_of(error: GraspServiceError) -> grpc.StatusCode:
    """The one mapping from our errors to gRPC status codes."""
    return STATUS_BY_CODE.get(error.code) or STATUS_BY_HTTP.get(
        error.status, grpc.StatusCode.UNKNOWN if error.status < 500 else grpc.StatusCode.INTERNAL
    )


def _ascii(value: str) -> str:
    text = value.encode("ascii", "backslashreplace").decode("ascii")
    return "".join(ch for ch in text if ch.isprintable())[:512]


def rpc(
    endpoint: str, *, admit: bool = True
) -> Callable[
    [Handler[Req, Resp]], Callable[[Any, Req, grpc.aio.ServicerContext[Req, Resp]], Awaitable[Resp]]
]:
    """Wrap a servicer method: request id, auth, admission, metrics, the error mapping."""

    def decorate(
        method: Handler[Req, Resp],
    ) -> Callable[[Any, Req, grpc.aio.ServicerContext[Req, Resp]], Awaitable[Resp]]:
        @functools.wraps(method)
        async def handler(
            self: GraspServicer, request: Req, context: grpc.aio.ServicerContext[Req, Resp]
        ) -> Resp:
            metadata = {key: value for key, value in (context.invocation_metadata() or ())}
            header = metadata.get("x-request-id")
            body_id = getattr(request, "request_id", "") or None
            request_id = self.dataplane.request_id(
                body_id, header if isinstance(header, str) else None
            )
            started = time.perf_counter()
            failure: GraspServiceError | None = None
            response: Resp | None = None
            try:
                authorization = metadata.get("authorization")
                self.dataplane.authenticate(
                    authorization if isinstance(authorization, str) else None
                )
                async with self.dataplane.call(endpoint, "grpc", request_id, admit=admit) as call:
                    response = await method(self, request, context, call)
            except GraspServiceError as error:
                failure = error
            except Exception as error:  # never leak a traceback to the client
                LOG.error("unhandled error in %s", endpoint, exc_info=error)
                failure = GraspServiceError("internal server error")
            status = grpc.StatusCode.OK if failure is None else status_of(failure)
            ACCESS_LOG.info(
                "grpc %s %s",
                endpoint,
                status.name,
                extra={
                    "request_id": request_id,
                    "method": endpoint,
                    "status": status.name,
                    "duration_ms": round((time.perf_counter() - started) * 1000.0, 3),
                    "protocol": "grpc",
                },
            )
            if failure is not None:
                trailing: list[tuple[str, str]] = [
                    ("code", failure.code),
                    ("x-request-id", request_id),
                ]
                if failure.field:
                    trailing.append(("field", _ascii(failure.field)))
                if failure.status in (429, 503):
                    retry_ms = str(int(self.dataplane.settings.retry_after_s * 1000))
                    trailing.append(("retry-after", str(self.dataplane.settings.retry_after_s)))
                    trailing.append(("grpc-retry-pushback-ms", retry_ms))
                await context.abort(status, failure.message, trailing_metadata=tuple(trailing))
            context.set_trailing_metadata((("x-request-id", request_id),))
            assert response is not None
            return response

        return handler

    return decorate


class GraspServicer(pb_grpc.GraspServiceServicer):
    """The gRPC face of the data plane."""

    def __init__(self, dataplane: DataPlane) -> None:
        self.dataplane = dataplane

    @rpc("generate")
    async def Generate(  # noqa: N802 - gRPC method names
        self,
        request: pb.GenerateRequest,
        context: grpc.aio.ServicerContext[pb.GenerateRequest, pb.GenerateResponse],
        call: Call,
    ) -> pb.GenerateResponse:
        domain, downsample, validation, include_matrix = converters.generate_from_proto(
            request, self.dataplane.limits
        )
        outcome = await self.dataplane.generate(
            domain, call=call, downsample=downsample, validation=validation
        )
        return converters.generate_to_proto(
            outcome, expand_joints=domain.expand_joints, include_matrix=include_matrix
        )

    @rpc("evaluate")
    async def Evaluate(  # noqa: N802
        self,
        request: pb.EvaluateRequest,
        context: grpc.aio.ServicerContext[pb.EvaluateRequest, pb.EvaluateResponse],
        call: Call,
    ) -> pb.EvaluateResponse:
        domain = converters.evaluate_from_proto(request, self.dataplane.limits)
        result = await self.dataplane.evaluate(domain, call=call)
        return converters.evaluate_to_proto(call.request_id, request.frame_id, result)

    @rpc("submit_validation")
    async def SubmitValidation(  # noqa: N802
        self,
        request: pb.SubmitValidationRequest,
        context: grpc.aio.ServicerContext[pb.SubmitValidationRequest, pb.ValidationJob],
        call: Call,
    ) -> pb.ValidationJob:
        spec, grasps = converters.validation_submission_from_proto(request)
        status = await self.dataplane.submit_validation(spec, grasps, call=call)
        return converters.job_to_proto(status)

    @rpc("get_validation", admit=False)
    async def GetValidation(  # noqa: N802
        self,
        request: pb.GetValidationRequest,
        context: grpc.aio.ServicerContext[pb.GetValidationRequest, pb.ValidationJob],
        call: Call,
    ) -> pb.ValidationJob:
        status = await self.dataplane.get_validation(request.job_id, call=call)
        return converters.job_to_proto(status)

    @rpc("list_models", admit=False)
    async def ListModels(  # noqa: N802
        self,
        request: pb.ListModelsRequest,
        context: grpc.aio.ServicerContext[pb.ListModelsRequest, pb.ListModelsResponse],
        call: Call,
    ) -> pb.ListModelsResponse:
        limits = self.dataplane.limits
        return pb.ListModelsResponse(
            models=[converters.model_to_proto(m, limits) for m in self.dataplane.list_models()]
        )
