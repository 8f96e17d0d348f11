"""The REST mapping of ``service.errors``: one handler, one JSON shape.

``/v1`` (and ``/metrics``) errors: ``{"error": {"code", "message", "field"}, "request_id"}``
with the error class's status. ``/v2`` errors: OIP's ``{"error": "<message>"}``. Request
bodies or query strings that do not match the schema (missing field, wrong type, unknown
field) are 422 ``validation_error``; semantically bad values (NaN, empty cloud, non-rigid
transform, limits) are 400 and name the field. Nothing the client sends yields a 500.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.errors import GraspServiceError, InvalidInput
from service.protocol.dataplane import DataPlane
from service.protocol.schemas import ErrorResponse

LOG = logging.getLogger("service.protocol.rest")

RETRYABLE_CODES = frozenset({"overloaded", "model_not_ready", "queue_full", "job_pending"})
"""Codes answered with ``Retry-After`` (503 / 429)."""

_HTTP_CODES = {
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    413: "payload_too_large",
    415: "unsupported_media_type",
}


class SchemaValidationError(InvalidInput):
    """The body or query does not match the endpoint's schema (REST only, 422)."""

    status = 422
    code = "validation_error"


def _field_path(location: Sequence[int | str]) -> str:
    parts = [str(p) for p in location if p not in ("body", "query", "path")]
    return ".".join(parts)


def schema_error(errors: Sequence[Any], *, prefix: str = "") -> InvalidInput:
    """Our error for pydantic / FastAPI validation errors, naming the first field.

    Malformed JSON becomes a 400 ``invalid_request``; a schema mismatch a 422.
    """
    first = errors[0] if errors else {"loc": (), "msg": "invalid request", "type": ""}
    location = [prefix] if prefix else []
    field = _field_path([*location, *first.get("loc", ())]) or None
    message = f"{field}: {first.get('msg')}" if field else str(first.get("msg"))
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more)"
    if first.get("type") == "json_invalid":
        return InvalidInput(f"body is not valid JSON: {first.get('msg')}", field="body")
    return SchemaValidationError(message, field=field)


def request_id_of(request: Request) -> str:
    """The request id the middleware (or the route) chose for ``request``."""
    value = getattr(request.state, "request_id", None)
    return value if isinstance(value, str) else DataPlane.request_id()


def error_response(request: Request, error: GraspServiceError) -> JSONResponse:
    """Render ``error`` in the shape of the path it answers."""
    request_id = request_id_of(request)
    headers = {"x-request-id": request_id}
    if error.code in RETRYABLE_CODES:
        dataplane = getattr(request.app.state, "dataplane", None)
        retry = dataplane.settings.retry_after_s if dataplane is not None else 1
        headers["Retry-After"] = str(retry)
    if error.status == 401:
        headers["WWW-Authenticate"] = 'Bearer realm="ffhflow"'
    if request.url.path.startswith("/v2"):
        return JSONResponse({"error": error.message}, status_code=error.status, headers=headers)
    body = ErrorResponse.model_validate(
        {
            "error": {"code": error.code, "message": error.message, "field": error.field},
            "request_id": request_id,
        }
    )
    return JSONResponse(body.model_dump(), status_code=error.status, headers=headers)


async def _on_service_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, GraspServiceError)
    if exc.status >= 500 and exc.status not in (501, 503):
        LOG.error("request failed: %s", exc.message, exc_info=exc)
    return error_response(request, exc)


async def _on_request_validation(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    return error_response(request, schema_error(list(exc.errors())))


async def _on_pydantic_validation(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ValidationError)
    return error_response(request, schema_error(list(exc.errors())))


async def _on_http_exception(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    error = GraspServiceError(str(exc.detail))
    error.status = exc.status_code
    error.code = _HTTP_CODES.get(exc.status_code, "http_error")
    response = error_response(request, error)
    for name, value in (exc.headers or {}).items():
        response.headers[name] = value
    return response


async def _on_unexpected(request: Request, exc: Exception) -> JSONResponse:
    LOG.error("unhandled error", exc_info=exc)
    return error_response(request, GraspServiceError("internal server error"))


def install_error_handlers(app: FastAPI) -> None:
    """Register the one mapping of errors to responses on ``app``."""
    app.add_exception_handler(GraspServiceError, _on_service_error)
    app.add_exception_handler(RequestValidationError, _on_request_validation)
    app.add_exception_handler(ValidationError, _on_pydantic_validation)
    app.add_exception_handler(StarletteHTTPException, _on_http_exception)
    app.add_exception_handler(Exception, _on_unexpected)
