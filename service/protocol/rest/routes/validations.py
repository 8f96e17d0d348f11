"""``POST /v1/validations`` and ``GET /v1/validations/{job_id}``: PyBullet lift tests through
the sim job queue (``docs/sim-queue.md``). Without a configured queue both answer 501."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Request, Response

from service.protocol.dataplane import JobStatus, ValidationSpec
from service.protocol.rest.deps import AuthDep, DataPlaneDep, body_kind, parse_json, read_body
from service.protocol.rest.routes.grasps import ERROR_RESPONSES, grasps_from_wire, json_body
from service.protocol.schemas import ValidationJob, ValidationRequest

router = APIRouter(prefix="/v1/validations", tags=["validations"], dependencies=[AuthDep])


def encode_job(status: JobStatus) -> ValidationJob:
    """The REST view of a job's state."""
    return ValidationJob.model_validate(
        {
            "job_id": status.job_id,
            "kind": status.kind,
            "state": status.state,
            "attempts": status.attempts,
            "results": [
                {
                    "index": i,
                    "label": outcome.label,
                    "lift_height_m": outcome.lift_height_m,
                    "reason": outcome.failure_reason,
                    "contact_links": list(outcome.contact_links),
                }
                for i, outcome in enumerate(status.results)
            ],
            "error": None if status.error is None else status.error.model_dump(),
            "submitted_at": status.timings.submitted_at,
            "finished_at": status.timings.finished_at,
        }
    )


@router.post(
    "",
    status_code=202,
    response_model=ValidationJob,
    responses={**ERROR_RESPONSES, 429: {"description": "Sim queue full (Retry-After)"}},
    openapi_extra=json_body("ValidationRequest"),
    summary="Queue a PyBullet lift test of grasps",
)
async def submit_validation(
    request: Request, response: Response, dataplane: DataPlaneDep
) -> ValidationJob:
    """Queue a lift test (idempotent on ``job_id``); poll ``GET /v1/validations/{job_id}``."""
    async with dataplane.call("submit_validation", "rest", request.state.request_id) as call:
        body_kind(request)
        body = await read_body(request, dataplane.limits.max_request_bytes)
        parsed = parse_json(ValidationRequest, body)
        grasps = grasps_from_wire(parsed.grasps, frame_id=parsed.frame_id)
        spec = ValidationSpec(
            object=parsed.object.model_dump(exclude_none=True),
            object_from_frame=(
                None
                if parsed.object_from_frame is None
                else np.asarray(parsed.object_from_frame, dtype=np.float64)
            ),
            job_id=parsed.job_id,
            object_pose=(
                None
                if parsed.object_pose is None
                else np.asarray(parsed.object_pose, dtype=np.float64)
            ),
            settings=parsed.settings,
            timeout_s=parsed.timeout_s,
        )
        status = await dataplane.submit_validation(spec, grasps, call=call)
        response.headers["Location"] = f"/v1/validations/{status.job_id}"
        return encode_job(status)


@router.get(
    "/{job_id}",
    response_model=ValidationJob,
    responses=ERROR_RESPONSES,
    summary="A validation job's state and per-grasp outcomes",
)
async def get_validation(job_id: str, request: Request, dataplane: DataPlaneDep) -> ValidationJob:
    """State (queued, running, succeeded, failed), attempts, outcomes and error."""
    async with dataplane.call(
        "get_validation", "rest", request.state.request_id, admit=False
    ) as call:
        return encode_job(await dataplane.get_validation(job_id, call=call))
