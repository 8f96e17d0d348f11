"""The FastAPI application: routers, the one error mapping, request ids, access logs, metrics.

``create_app(settings, registry, sim_client=None)`` builds a self-contained app (it loads the
models at startup); the composition root (``service/server.py``) instead passes the data
plane it shares with the gRPC server, and loads the models itself.
"""

from __future__ import annotations

import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.openapi.utils import get_openapi
from fastapi.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.config import ServiceSettings
from service.protocol.dataplane import REQUEST_ID, DataPlane, SimClientProtocol
from service.protocol.metrics import CONTENT_TYPE
from service.protocol.rest.deps import DataPlaneDep, require_auth
from service.protocol.rest.errors import install_error_handlers
from service.protocol.rest.routes import grasps, models, v2, validations
from service.protocol.schemas import (
    ErrorResponse,
    EvaluateGraspsRequest,
    GenerateGraspsRequest,
    ValidationRequest,
)
from service.types import ModelRegistryProtocol

ACCESS_LOG = logging.getLogger("service.protocol.access")

_BODY_MODELS = (GenerateGraspsRequest, EvaluateGraspsRequest, ValidationRequest, ErrorResponse)
"""Schemas of bodies we parse ourselves, added to the OpenAPI components."""


class RequestIdMiddleware:
    """Pure ASGI middleware: choose the request id, echo it as ``x-request-id``, log access.

    The id comes from the ``x-request-id`` header when well formed, else a fresh one; routes
    may switch to one named in the body (``request.state.request_id``).
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        header = None
        for name, value in scope.get("headers", []):
            if name == b"x-request-id":
                header = value.decode("latin-1")
                break
        state = scope.setdefault("state", {})
        state["request_id"] = DataPlane.request_id(header)
        token = REQUEST_ID.set(state["request_id"])
        started = time.perf_counter()
        status_holder = {"status": 500}

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                status_holder["status"] = message["status"]
                headers = list(message.get("headers", []))
                if not any(name.lower() == b"x-request-id" for name, _ in headers):
                    headers.append((b"x-request-id", state["request_id"].encode("latin-1")))
                message["headers"] = headers
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            ACCESS_LOG.info(
                "%s %s %d",
                scope.get("method", "-"),
                scope.get("path", "-"),
                status_holder["status"],
                extra={
                    "request_id": state["request_id"],
                    "method": scope.get("method"),
                    "path": scope.get("path"),
                    "status": status_holder["status"],
                    "duration_ms": round((time.perf_counter() - started) * 1000.0, 3),
                    "protocol": "rest",
                },
            )
            REQUEST_ID.reset(token)


def _custom_openapi(app: FastAPI) -> dict[str, Any]:
    if app.openapi_schema:
        return app.openapi_schema
    schema = get_openapi(
        title=app.title,
        version=app.version,
        description=app.description,
        routes=app.routes,
        tags=app.openapi_tags,
    )
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for model in _BODY_MODELS:
        model_schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
        for name, definition in model_schema.pop("$defs", {}).items():
            components.setdefault(name, definition)
        components[model.__name__] = model_schema
    if app.state.dataplane.auth_enabled:
        components_root = schema["components"]
        components_root["securitySchemes"] = {"bearer": {"type": "http", "scheme": "bearer"}}
        schema["security"] = [{"bearer": []}]
    app.openapi_schema = schema
    return schema


def create_app(
    settings: ServiceSettings,
    registry: ModelRegistryProtocol,
    sim_client: SimClientProtocol | None = None,
    *,
    dataplane: DataPlane | None = None,
) -> FastAPI:
    """The REST application.

    Arguments:
        settings: Server settings.
        registry: The models (ignored when ``dataplane`` is given).
        sim_client: The sim job queue client (ignored when ``dataplane`` is given).
        dataplane: A data plane shared with the gRPC server; when None the app builds its
            own, loads the models at startup and closes it at shutdown.
    """
    own = dataplane is None
    plane = dataplane or DataPlane(settings=settings, registry=registry, sim_client=sim_client)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if own:
            await plane.load_models()
        yield
        if own:
            plane.close()

    app = FastAPI(
        title="FFHFlow grasp service",
        version=v2.server_version(),
        description=(
            "Dexterous grasps for the DLR-HIT Hand II from one object's point cloud "
            "(FFHFlow), with object and view uncertainty. See docs/api.md."
        ),
        lifespan=lifespan,
    )
    app.state.dataplane = plane
    install_error_handlers(app)
    app.add_middleware(RequestIdMiddleware)
    for module in (grasps, models, validations, v2):
        app.include_router(module.router)

    @app.get(
        "/metrics",
        tags=["metrics"],
        dependencies=[Depends(require_auth)],
        response_class=Response,
        summary="Prometheus metrics",
    )
    async def metrics(request: Request, dataplane: DataPlaneDep) -> Response:
        del request
        return Response(dataplane.metrics.render(), media_type=CONTENT_TYPE)

    app.openapi = lambda: _custom_openapi(app)  # type: ignore[method-assign]
    return app
