"""Open Inference Protocol (KServe V2) health and metadata, verbatim paths and bodies.

``/v2/health/live``, ``/v2/health/ready`` (strict: every model loaded and warmed up, not
draining, the sim queue if required), ``/v2``, ``/v2/models/{m}[/versions/{v}]`` and
``.../ready``. Errors here are OIP's ``{"error": "..."}``. Health routes need no token.
"""

from __future__ import annotations

from importlib import metadata
from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from service.protocol.dataplane import SERVER_NAME, DataPlane
from service.protocol.rest.deps import AuthDep, DataPlaneDep
from service.protocol.schemas import (
    V2Error,
    V2Live,
    V2ModelMetadata,
    V2ModelReady,
    V2Ready,
    V2ServerMetadata,
)

router = APIRouter(prefix="/v2", tags=["oip"])

_ERRORS: dict[int | str, dict[str, Any]] = {404: {"model": V2Error}, 401: {"model": V2Error}}

OIP_INPUTS = [{"name": "points", "datatype": "FP32", "shape": [-1, 3]}]
"""OIP input tensors of a grasp model (serving conventions section 1)."""
OIP_OUTPUTS = [
    {"name": "poses", "datatype": "FP32", "shape": [-1, 7]},
    {"name": "joints", "datatype": "FP32", "shape": [-1, 15]},
    {"name": "success_prob", "datatype": "FP32", "shape": [-1]},
    {"name": "view_log_likelihood", "datatype": "FP32", "shape": [-1]},
    {"name": "ranking_score", "datatype": "FP32", "shape": [-1]},
    {"name": "in_collision", "datatype": "BOOL", "shape": [-1]},
    {"name": "object_log_likelihood", "datatype": "FP32", "shape": [1]},
]
"""OIP output tensors of a grasp model."""


def server_version() -> str:
    """The installed distribution's version (``0.0.0`` from a bare checkout)."""
    try:
        return metadata.version("ffhflow-service")
    except metadata.PackageNotFoundError:
        return "0.0.0"


@router.get("/health/live", response_model=V2Live, summary="Server live")
async def live(dataplane: DataPlaneDep) -> V2Live:
    """200 while the process answers."""
    return V2Live(live=dataplane.live)


@router.get(
    "/health/ready",
    response_model=V2Ready,
    responses={503: {"model": V2Ready}},
    summary="Server ready",
)
async def ready(dataplane: DataPlaneDep) -> JSONResponse:
    """200 when every model is loaded and warmed up; 503 while loading or draining."""
    ok, reason = await dataplane.readiness()
    body: dict[str, object] = {"ready": ok}
    if not ok:
        body["reason"] = reason
    return JSONResponse(body, status_code=200 if ok else 503)


@router.get("", response_model=V2ServerMetadata, responses=_ERRORS, dependencies=[AuthDep])
async def server_metadata() -> V2ServerMetadata:
    """Server name, version and OIP extensions."""
    return V2ServerMetadata(name=SERVER_NAME, version=server_version(), extensions=[])


def _metadata(dataplane: DataPlane, name: str, version: str | None) -> V2ModelMetadata:
    info = dataplane.model_info(name, version)
    versions = [m.version for m in dataplane.model_versions(name)]
    return V2ModelMetadata.model_validate(
        {
            "name": info.name,
            "versions": versions if version is None else [info.version],
            "platform": "onnxruntime_onnx",
            "inputs": OIP_INPUTS,
            "outputs": OIP_OUTPUTS,
        }
    )


@router.get(
    "/models/{name}", response_model=V2ModelMetadata, responses=_ERRORS, dependencies=[AuthDep]
)
async def model_metadata(name: str, dataplane: DataPlaneDep) -> V2ModelMetadata:
    """OIP model metadata (every version)."""
    return _metadata(dataplane, name, None)


@router.get(
    "/models/{name}/versions/{version}",
    response_model=V2ModelMetadata,
    responses=_ERRORS,
    dependencies=[AuthDep],
)
async def model_version_metadata(
    name: str, version: str, dataplane: DataPlaneDep
) -> V2ModelMetadata:
    """OIP model metadata of one version."""
    return _metadata(dataplane, name, version)


def _model_ready(dataplane: DataPlane, name: str, version: str | None) -> JSONResponse:
    info = dataplane.model_info(name, version)
    ok = info.ready and not dataplane.draining
    return JSONResponse({"name": info.name, "ready": ok}, status_code=200 if ok else 503)


@router.get(
    "/models/{name}/ready",
    response_model=V2ModelReady,
    responses={**_ERRORS, 503: {"model": V2ModelReady}},
)
async def model_ready(name: str, dataplane: DataPlaneDep) -> JSONResponse:
    """Per-model readiness (informational; probe /v2/health/ready instead)."""
    return _model_ready(dataplane, name, None)


@router.get(
    "/models/{name}/versions/{version}/ready",
    response_model=V2ModelReady,
    responses={**_ERRORS, 503: {"model": V2ModelReady}},
)
async def model_version_ready(name: str, version: str, dataplane: DataPlaneDep) -> JSONResponse:
    """Per-version readiness."""
    return _model_ready(dataplane, name, version)
