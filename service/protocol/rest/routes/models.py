"""``GET /v1/models`` and ``GET /v1/models/{name}[/versions/{version}]``: what a client needs
to know about each served model (hand, joint names, frames, score definitions, epsilon,
limits)."""

from __future__ import annotations

from dataclasses import asdict

from fastapi import APIRouter, Request

from service.hand.joints import JOINT_NAMES_20
from service.protocol.dataplane import INPUT_FRAME, SCORE_DEFINITIONS, DataPlane
from service.protocol.rest.deps import AuthDep, DataPlaneDep
from service.protocol.rest.routes.grasps import ERROR_RESPONSES
from service.protocol.schemas import ModelDetail, ModelList
from service.types import ModelInfo

router = APIRouter(prefix="/v1/models", tags=["models"], dependencies=[AuthDep])


def encode_model(dataplane: DataPlane, info: ModelInfo) -> dict[str, object]:
    """The wire fields of one model version."""
    return {
        "name": info.name,
        "version": info.version,
        "kind": info.kind,
        "ready": info.ready,
        "hand": info.hand,
        "grasp_frame": info.grasp_frame,
        "joint_names": list(info.joint_names),
        "joint_names_20": list(JOINT_NAMES_20),
        "epsilon": info.epsilon,
        "max_samples": min(info.max_samples, dataplane.limits.max_samples),
        "input_frame": INPUT_FRAME,
        "scores": dict(SCORE_DEFINITIONS),
        "limits": asdict(dataplane.limits),
        "error": info.error,
        "calibration": None if info.calibration is None else asdict(info.calibration),
        "sampling": {
            "prior_temperature": info.prior_temperature,
            "grasp_temperature": info.grasp_temperature,
        },
        "closing": None
        if info.closing_min_fingers is None
        else {
            "min_fingers": info.closing_min_fingers,
            "reach_margin_m": info.closing_reach_margin_m,
        },
        "view_ranker": info.view_ranker,
        "shape_bank": info.shape_bank,
        "backoff": None
        if info.backoff_max_m == 0.0
        else {"step_m": info.backoff_step_m, "max_m": info.backoff_max_m},
    }


@router.get("", response_model=ModelList, responses=ERROR_RESPONSES, summary="Served models")
async def list_models(request: Request, dataplane: DataPlaneDep) -> ModelList:
    """Every model version this server loaded (ready or not)."""
    async with dataplane.call("list_models", "rest", request.state.request_id, admit=False):
        return ModelList.model_validate(
            {"models": [encode_model(dataplane, m) for m in dataplane.list_models()]}
        )


def _detail(dataplane: DataPlane, name: str, version: str | None) -> ModelDetail:
    info = dataplane.model_info(name, version)
    versions = [m.version for m in dataplane.model_versions(name)]
    return ModelDetail.model_validate({**encode_model(dataplane, info), "versions": versions})


@router.get("/{name}", response_model=ModelDetail, responses=ERROR_RESPONSES, summary="One model")
async def get_model(name: str, request: Request, dataplane: DataPlaneDep) -> ModelDetail:
    """The latest version of ``name``, and the list of its versions."""
    async with dataplane.call("get_model", "rest", request.state.request_id, admit=False):
        return _detail(dataplane, name, None)


@router.get(
    "/{name}/versions/{version}",
    response_model=ModelDetail,
    responses=ERROR_RESPONSES,
    summary="One model version",
)
async def get_model_version(
    name: str, version: str, request: Request, dataplane: DataPlaneDep
) -> ModelDetail:
    """One version of ``name``."""
    async with dataplane.call("get_model", "rest", request.state.request_id, admit=False):
        return _detail(dataplane, name, version)
