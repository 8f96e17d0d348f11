"""``POST /v1/grasps/generate`` and ``POST /v1/grasps/evaluate``: parse -> data plane -> encode.

The converters between the REST schemas and ``service.types`` live here, at the edge.
Bodies are read with a size limit and parsed by hand (not by FastAPI) so that a cloud can
arrive as JSON, as raw float32 little-endian bytes or as a ``.npy`` file, and so that large
arrays go straight into numpy.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Query, Request

from service.errors import InvalidInput, InvalidPointCloud
from service.geometry.grasps import GraspBatch
from service.geometry.rotations import check_transform
from service.hand.joints import JOINT_NAMES_15, JOINT_NAMES_20
from service.pipeline.closing import ClosingCheck
from service.protocol.dataplane import (
    DataPlane,
    GenerateOutcome,
    GraspInput,
    ValidationSpec,
    build_grasps,
    check_points,
    grasp_view,
    points_from_float32_bytes,
)
from service.protocol.rest.deps import AuthDep, DataPlaneDep, body_kind, parse_json, read_body
from service.protocol.schemas import (
    ErrorResponse,
    EvaluateGraspsRequest,
    EvaluateGraspsResponse,
    GenerateGraspsRequest,
    GenerateGraspsResponse,
    GenerateQuery,
    GraspIn,
    ModelRef,
    Scene,
    ValidationOptions,
)
from service.typed import Float32Array, Float64Array
from service.types import (
    CollisionFlags,
    EvaluateRequest,
    EvaluateResult,
    GenerateRequest,
    ObjectUncertainty,
    ObstacleBoxSpec,
    SceneSpec,
)

router = APIRouter(prefix="/v1/grasps", tags=["grasps"], dependencies=[AuthDep])

ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorResponse, "description": text}
    for status, text in {
        400: "Invalid request or point cloud",
        401: "Missing or wrong bearer token",
        404: "Model or version not found",
        413: "Body or cloud too large",
        415: "Unsupported content type",
        422: "Body or query does not match the schema",
        501: "Validation requested but no sim queue configured",
        503: "Model not ready, draining or overloaded (Retry-After)",
    }.items()
}

_GENERATE_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/GenerateGraspsRequest"}},
            "application/octet-stream": {
                "schema": {
                    "type": "string",
                    "format": "binary",
                    "description": "N x 3 float32 little-endian (12 bytes per point); the "
                    "other fields as query parameters (frame_id required).",
                }
            },
            "application/x-npy": {
                "schema": {
                    "type": "string",
                    "format": "binary",
                    "description": "An (N, 3) float .npy array; the other fields as query "
                    "parameters.",
                }
            },
        },
    }
}


def json_body(model: str) -> dict[str, Any]:
    """OpenAPI ``requestBody`` of a JSON-only endpoint whose body we parse ourselves."""
    return {
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": {"$ref": f"#/components/schemas/{model}"}}},
        }
    }


# --- request converters -----------------------------------------------------------------


def _matrix(value: object, field: str) -> Float64Array:
    return check_transform(np.asarray(value, dtype=np.float64), name=field)


def _scene(scene: Scene | None) -> SceneSpec | None:
    if scene is None:
        return None
    plane = scene.support_plane
    boxes = tuple(
        ObstacleBoxSpec(
            name=box.name,
            half_extents=np.asarray(box.half_extents, dtype=np.float64),
            pose=(np.eye(4) if box.pose is None else _matrix(box.pose, f"scene.boxes.{i}.pose")),
        )
        for i, box in enumerate(scene.boxes)
    )
    return SceneSpec(
        support_plane_point=None if plane is None else np.asarray(plane.point, dtype=np.float64),
        support_plane_normal=(
            None if plane is None else np.asarray(plane.normal, dtype=np.float64)
        ),
        boxes=boxes,
        use_cloud=scene.use_cloud,
    )


def _validation(options: ValidationOptions | None) -> ValidationSpec | None:
    if options is None:
        return None
    return ValidationSpec(
        object=options.object.model_dump(exclude_none=True),
        object_from_frame=(
            None
            if options.object_from_frame is None
            else np.asarray(options.object_from_frame, dtype=np.float64)
        ),
        top_k=options.top_k,
        job_id=options.job_id,
        object_pose=(
            None if options.object_pose is None else np.asarray(options.object_pose, np.float64)
        ),
        settings=options.settings,
        timeout_s=options.timeout_s,
    )


def _model(ref: ModelRef | None) -> tuple[str | None, str | None]:
    return (None, None) if ref is None else (ref.name or None, ref.version or None)


def _flat_matrix(text: str | None) -> Float64Array | None:
    if text is None:
        return None
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError as error:
        raise InvalidInput(
            "T_target_from_sensor: expected 16 comma-separated numbers",
            field="T_target_from_sensor",
        ) from error
    if len(values) != 16:
        raise InvalidInput(
            f"T_target_from_sensor: expected 16 numbers (row-major 4x4), got {len(values)}",
            field="T_target_from_sensor",
        )
    return np.asarray(values, dtype=np.float64).reshape(4, 4)


def _npy_points(body: bytes) -> Float32Array:
    try:
        array = np.load(io.BytesIO(body), allow_pickle=False)
    except Exception as error:  # numpy raises ValueError, OSError, EOFError, ... on bad files
        raise InvalidPointCloud(
            f"body: not a readable .npy file ({error})", field="body"
        ) from error
    if not isinstance(array, np.ndarray) or array.dtype.kind not in "fiu":
        raise InvalidPointCloud(
            "body: expected a real-valued (N, 3) array in a .npy file", field="body"
        )
    return check_points(array, field="body")


def _generate_from_json(
    dataplane: DataPlane, body: GenerateGraspsRequest
) -> tuple[GenerateRequest, bool, ValidationSpec | None, bool]:
    limits = dataplane.limits
    name, version = _model(body.model)
    num_samples = body.num_samples if body.num_samples is not None else limits.default_num_samples
    request = GenerateRequest(
        points=check_points(body.points),
        frame_id=body.frame_id,
        target_from_sensor=(
            None
            if body.T_target_from_sensor is None
            else np.asarray(body.T_target_from_sensor, dtype=np.float64)
        ),
        target_frame_id=body.target_frame_id,
        num_samples=num_samples,
        top_k=body.top_k if body.top_k is not None else min(limits.default_top_k, num_samples),
        epsilon=body.epsilon,
        seed=body.seed,
        scene=_scene(body.scene),
        model=name,
        version=version,
        expand_joints=body.expand_joints,
        collision_free_only=body.collision_free_only,
    )
    return request, body.downsample, _validation(body.validation), body.include_matrix


def _generate_from_query(
    dataplane: DataPlane, points: Float32Array, query: GenerateQuery
) -> tuple[GenerateRequest, bool, ValidationSpec | None, bool]:
    limits = dataplane.limits
    if not query.frame_id:
        raise InvalidInput(
            "frame_id: required as a query parameter with a binary body", field="frame_id"
        )
    scene = None
    if query.scene is not None:
        scene = _scene(parse_json(Scene, query.scene.encode(), prefix="scene"))
    validation = None
    if query.validation is not None:
        validation = _validation(
            parse_json(ValidationOptions, query.validation.encode(), prefix="validation")
        )
    num_samples = query.num_samples if query.num_samples is not None else limits.default_num_samples
    request = GenerateRequest(
        points=points,
        frame_id=query.frame_id,
        target_from_sensor=_flat_matrix(query.T_target_from_sensor),
        target_frame_id=query.target_frame_id,
        num_samples=num_samples,
        top_k=query.top_k if query.top_k is not None else min(limits.default_top_k, num_samples),
        epsilon=query.epsilon,
        seed=query.seed,
        scene=scene,
        model=query.model or None,
        version=query.model_version or None,
        expand_joints=bool(query.expand_joints),
        collision_free_only=bool(query.collision_free_only),
    )
    return request, bool(query.downsample), validation, bool(query.include_matrix)


def grasps_from_wire(grasps: Sequence[GraspIn], *, frame_id: str, limit: int = 1000) -> GraspBatch:
    """Supplied grasps (matrix, or position + quaternion) as a :class:`GraspBatch`."""
    items = [
        GraspInput(
            matrix=g.palm_pose.matrix,
            position=g.palm_pose.position,
            quaternion_xyzw=g.palm_pose.quaternion_xyzw,
            joint_positions=g.joint_positions,
            joint_names=g.joint_names,
        )
        for g in grasps
    ]
    return build_grasps(items, frame_id=frame_id, limit=limit)


# --- response converters ---------------------------------------------------------------------


def _finite_or_none(value: float) -> float | None:
    number = float(value)
    return number if np.isfinite(number) else None


def _object(value: ObjectUncertainty) -> dict[str, Any]:
    return {
        "prior_log_likelihood": _finite_or_none(value.prior_log_likelihood),
        "ood_percentile": _finite_or_none(value.ood_percentile),
        "out_of_distribution": bool(value.out_of_distribution),
        "shape_distance_m": _finite_or_none(value.shape_distance_m),
        "shape_percentile": _finite_or_none(value.shape_percentile),
        "ood_source": value.ood_source,
    }


def _collision(flags: CollisionFlags | None, index: int, links: tuple[str, ...]) -> Any:
    if flags is None:
        return None
    return {
        "in_collision": bool(flags.in_collision[index]),
        "links": list(links),
        "contacts": [{"link": link, "other": other} for link, other in flags.contacts[index]],
        "backoff_m": flags.backoff_of(index),
    }


def _closing(check: ClosingCheck | None, index: int) -> Any:
    if check is None:
        return None
    return {
        "checked": bool(check.checked[index]),
        "fingers": list(check.finger_names(index)),
        "grasp_centre_above_top_m": _finite_or_none(check.above_top_m[index]),
        "preferred": bool(check.passes[index]),
    }


def encode_generate(
    outcome: GenerateOutcome, *, expand_joints: bool, include_matrix: bool
) -> GenerateGraspsResponse:
    """The REST response of a generate outcome."""
    result, info = outcome.result, outcome.info
    collision = result.collision
    view = grasp_view(
        result.grasps,
        None if collision is None else collision.contacts,
        expand_joints=expand_joints,
    )
    scores = result.scores
    grasps = []
    for i, grasp_id in enumerate(view.ids):
        grasps.append(
            {
                "id": grasp_id,
                "rank": i + 1,
                "palm_pose": {
                    "position": view.positions[i].tolist(),
                    "quaternion_xyzw": view.quaternions_xyzw[i].tolist(),
                    "matrix": view.matrices[i].tolist() if include_matrix else None,
                    "frame_id": view.frame_id,
                },
                "joint_names": list(JOINT_NAMES_15),
                "joint_positions": view.joints[i].tolist(),
                "joint_positions_20": (
                    None if view.joints_20 is None else view.joints_20[i].tolist()
                ),
                "scores": {
                    # null: a score this model cannot give (no evaluator; cVAE: no likelihood).
                    "evaluator_success_prob": _finite_or_none(scores.evaluator_success_prob[i]),
                    "grasp_log_likelihood": _finite_or_none(scores.grasp_log_likelihood[i]),
                    "view_certainty": _finite_or_none(scores.view_certainty[i]),
                    "score": float(scores.score[i]),
                    # null: no view ranker, nothing to rank (no scene with the cloud) or in
                    # collision (not checked)
                    "view_rank": None
                    if scores.view_rank is None
                    else _finite_or_none(scores.view_rank[i]),
                },
                "collision": _collision(collision, i, view.links[i] if view.links else ()),
                "closing": _closing(result.closing, i),
            }
        )
    return GenerateGraspsResponse.model_validate(
        {
            "request_id": outcome.request_id,
            "model": {"name": result.model, "version": result.version},
            "frame_id": view.frame_id,
            "hand": {
                "name": info.hand,
                "grasp_frame": info.grasp_frame,
                "joint_names": list(JOINT_NAMES_15),
                "joint_names_20": list(JOINT_NAMES_20) if expand_joints else None,
            },
            "epsilon": float(result.epsilon),
            "object": _object(result.object),
            "timings": {k: float(v) for k, v in result.timings_ms.items()},
            "grasps": grasps,
            "validation_job_id": outcome.validation_job_id,
        }
    )


def encode_evaluate(
    request_id: str, frame_id: str, result: EvaluateResult
) -> EvaluateGraspsResponse:
    """The REST response of an evaluate result."""
    collision = result.collision
    results = []
    for i in range(len(result.evaluator_success_prob)):
        links: tuple[str, ...] = ()
        if collision is not None:
            links = tuple(sorted({link for link, _ in collision.contacts[i]}))
        results.append(
            {
                "index": i,
                "scores": {
                    "evaluator_success_prob": _finite_or_none(result.evaluator_success_prob[i]),
                    "grasp_log_likelihood": _finite_or_none(result.grasp_log_likelihood[i]),
                },
                "collision": _collision(collision, i, links),
                "closing": _closing(result.closing, i),
            }
        )
    return EvaluateGraspsResponse.model_validate(
        {
            "request_id": request_id,
            "model": {"name": result.model, "version": result.version},
            "frame_id": frame_id,
            "object": _object(result.object),
            "timings": {k: float(v) for k, v in result.timings_ms.items()},
            "results": results,
        }
    )


# --- routes ---------------------------------------------------------------------------------


@router.post(
    "/generate",
    response_model=GenerateGraspsResponse,
    responses=ERROR_RESPONSES,
    openapi_extra=_GENERATE_BODY,
    summary="Ranked grasps for one segmented object's point cloud",
)
async def generate(
    request: Request,
    dataplane: DataPlaneDep,
    query: Annotated[GenerateQuery, Query()],
) -> GenerateGraspsResponse:
    """Sample ``num_samples`` grasps, score and rank them, return the best ``top_k``.

    JSON body (``GenerateGraspsRequest``), or the cloud as ``application/octet-stream``
    (N x 3 float32 little-endian) or ``application/x-npy`` with the other fields as query
    parameters.
    """
    async with dataplane.call("generate", "rest", request.state.request_id) as call:
        kind = body_kind(request, ("json", "float32", "npy"))
        body = await read_body(request, dataplane.limits.max_request_bytes)
        if kind == "json":
            given = sorted(k for k, v in query.model_dump().items() if v is not None)
            if given:
                raise InvalidInput(
                    f"query parameters {given} are only read with a binary body; put them "
                    "in the JSON body",
                    field=given[0],
                )
            parsed = parse_json(GenerateGraspsRequest, body)
            dataplane.adopt_request_id(call, parsed.request_id)
            converted = _generate_from_json(dataplane, parsed)
        else:
            dataplane.adopt_request_id(call, query.request_id)
            points = (
                points_from_float32_bytes(body, field="body")
                if kind == "float32"
                else (_npy_points(body))
            )
            converted = _generate_from_query(dataplane, points, query)
        request.state.request_id = call.request_id
        domain, downsample, validation, include_matrix = converted
        outcome = await dataplane.generate(
            domain, call=call, downsample=downsample, validation=validation
        )
        return encode_generate(
            outcome, expand_joints=domain.expand_joints, include_matrix=include_matrix
        )


@router.post(
    "/evaluate",
    response_model=EvaluateGraspsResponse,
    responses=ERROR_RESPONSES,
    openapi_extra=json_body("EvaluateGraspsRequest"),
    summary="Scores, likelihoods and collision flags for grasps you supply",
)
async def evaluate(request: Request, dataplane: DataPlaneDep) -> EvaluateGraspsResponse:
    """Score the supplied grasps on the cloud (results in the request's order)."""
    async with dataplane.call("evaluate", "rest", request.state.request_id) as call:
        body_kind(request)
        body = await read_body(request, dataplane.limits.max_request_bytes)
        parsed = parse_json(EvaluateGraspsRequest, body)
        dataplane.adopt_request_id(call, parsed.request_id)
        request.state.request_id = call.request_id
        name, version = _model(parsed.model)
        domain = EvaluateRequest(
            points=check_points(parsed.points),
            grasps=grasps_from_wire(
                parsed.grasps,
                frame_id=parsed.frame_id,
                limit=dataplane.limits.max_grasps_evaluate,
            ),
            scene=_scene(parsed.scene),
            model=name,
            version=version,
        )
        result = await dataplane.evaluate(domain, call=call)
        return encode_evaluate(call.request_id, parsed.frame_id, result)
