"""Proto <-> domain conversion for ``ffhflow.v1`` (the only module that knows both).

The stubs in ``_generated/`` are generated from ``proto/ffhflow/v1/grasp.proto`` and committed;
``tests/contract/test_proto_in_sync.py`` fails when they drift. Regenerate from the
repository root with::

    G=service/protocol/grpc/_generated
    .venv/bin/python -m grpc_tools.protoc -I service/protocol/grpc/proto \\
        --python_out=$G --pyi_out=$G --grpc_python_out=$G \\
        service/protocol/grpc/proto/ffhflow/v1/grasp.proto
    sed -i 's/^from ffhflow\\.v1 import grasp_pb2/from . import grasp_pb2/' \\
        $G/ffhflow/v1/grasp_pb2_grpc.py

(the ``sed`` makes the service stub import its messages relative to the package).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
from google.protobuf import json_format

from service.errors import InvalidInput
from service.geometry.grasps import GraspBatch
from service.hand.joints import JOINT_NAMES_15, JOINT_NAMES_20
from service.pipeline.closing import ClosingCheck
from service.protocol.dataplane import (
    INPUT_FRAME,
    SCORE_DEFINITIONS,
    GenerateOutcome,
    GraspInput,
    JobStatus,
    Limits,
    ValidationSpec,
    build_grasps,
    grasp_view,
    points_from_float32_bytes,
)
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.typed import Float64Array
from service.types import (
    CollisionFlags,
    EvaluateRequest,
    EvaluateResult,
    GenerateRequest,
    ModelInfo,
    ObjectUncertainty,
    ObstacleBoxSpec,
    SceneSpec,
)

GenerateOptions = tuple[GenerateRequest, bool, ValidationSpec | None, bool]
"""A converted generate request: request, downsample, validation, include_matrix."""


def _matrix(values: Sequence[float], field: str) -> Float64Array | None:
    """16 row-major values as (4, 4); empty = None."""
    if not values:
        return None
    if len(values) != 16:
        raise InvalidInput(
            f"{field}: expected 16 values (row-major 4x4), got {len(values)}", field=field
        )
    return np.asarray(values, dtype=np.float64).reshape(4, 4)


def _vector(values: Sequence[float], n: int, field: str) -> Float64Array:
    if len(values) != n:
        raise InvalidInput(f"{field}: expected {n} values, got {len(values)}", field=field)
    return np.asarray(values, dtype=np.float64)


def scene_from_proto(scene: pb.Scene) -> SceneSpec:
    """The collision scene of a request."""
    point = normal = None
    if scene.HasField("support_plane"):
        point = _vector(scene.support_plane.point, 3, "scene.support_plane.point")
        normal = _vector(scene.support_plane.normal, 3, "scene.support_plane.normal")
    boxes = []
    for i, box in enumerate(scene.boxes):
        pose = _matrix(box.pose, f"scene.boxes.{i}.pose")
        boxes.append(
            ObstacleBoxSpec(
                name=box.name,
                half_extents=_vector(box.half_extents, 3, f"scene.boxes.{i}.half_extents"),
                pose=np.eye(4) if pose is None else pose,
            )
        )
    return SceneSpec(
        support_plane_point=point,
        support_plane_normal=normal,
        boxes=tuple(boxes),
        use_cloud=scene.use_cloud if scene.HasField("use_cloud") else True,
    )


def _object_ref(ref: pb.ObjectRef) -> dict[str, Any]:
    """The wire form ``service.sim.messages.ObjectRef`` validates (bytes stay bytes)."""
    out: dict[str, Any] = {}
    if ref.registered_id:
        out["registered_id"] = ref.registered_id
    if ref.urdf_text:
        out["urdf_text"] = ref.urdf_text
    if ref.assets:
        out["assets"] = dict(ref.assets)
    if ref.mesh_bytes:
        out["mesh_bytes"] = bytes(ref.mesh_bytes)
    if ref.mesh_format:
        out["mesh_format"] = ref.mesh_format
    if ref.HasField("require_watertight"):
        out["require_watertight"] = ref.require_watertight
    return out


def _settings(message: Any) -> dict[str, Any]:
    converted: dict[str, Any] = json_format.MessageToDict(message)
    return converted


def validation_from_proto(options: pb.ValidationOptions) -> ValidationSpec:
    """A generate request's validation options."""
    return ValidationSpec(
        object=_object_ref(options.object),
        object_from_frame=_matrix(options.object_from_frame, "validation.object_from_frame"),
        top_k=options.top_k or None,
        job_id=options.job_id or None,
        object_pose=_matrix(options.object_pose, "validation.object_pose"),
        settings=_settings(options.settings),
        timeout_s=options.timeout_s if options.HasField("timeout_s") else None,
    )


def generate_from_proto(request: pb.GenerateRequest, limits: Limits) -> GenerateOptions:
    """A ``GenerateRequest`` message as the domain request plus transport options.

    Raises:
        InvalidPointCloud: ``points`` not a whole number of float32 triples, or empty.
        InvalidInput: A malformed field (named).
    """
    num_samples = (
        request.num_samples if request.HasField("num_samples") else limits.default_num_samples
    )
    top_k = request.top_k if request.HasField("top_k") else min(limits.default_top_k, num_samples)
    domain = GenerateRequest(
        points=points_from_float32_bytes(request.points, field="points"),
        frame_id=request.frame_id,
        target_from_sensor=_matrix(request.target_from_sensor, "T_target_from_sensor"),
        target_frame_id=request.target_frame_id or None,
        num_samples=num_samples,
        top_k=top_k,
        epsilon=request.epsilon if request.HasField("epsilon") else None,
        seed=request.seed if request.HasField("seed") else None,
        scene=scene_from_proto(request.scene) if request.HasField("scene") else None,
        model=request.model.name or None,
        version=request.model.version or None,
        expand_joints=request.expand_joints,
        collision_free_only=request.collision_free_only,
    )
    validation = (
        validation_from_proto(request.validation) if request.HasField("validation") else None
    )
    return domain, request.downsample, validation, request.include_matrix


def grasps_from_proto(
    grasps: Sequence[pb.GraspIn], *, frame_id: str, limit: int = 1000
) -> GraspBatch:
    """Supplied grasps as a :class:`GraspBatch` (validated, joints reordered by name)."""
    items = [
        GraspInput(
            matrix=_matrix(g.matrix, f"grasps.{i}.palm_pose.matrix"),
            position=list(g.position) or None,
            quaternion_xyzw=list(g.quaternion_xyzw) or None,
            joint_positions=list(g.joint_positions),
            joint_names=list(g.joint_names) or None,
        )
        for i, g in enumerate(grasps)
    ]
    return build_grasps(items, frame_id=frame_id, limit=limit)


def evaluate_from_proto(request: pb.EvaluateRequest, limits: Limits) -> EvaluateRequest:
    """An ``EvaluateRequest`` message as the domain request."""
    return EvaluateRequest(
        points=points_from_float32_bytes(request.points, field="points"),
        grasps=grasps_from_proto(
            request.grasps, frame_id=request.frame_id, limit=limits.max_grasps_evaluate
        ),
        scene=scene_from_proto(request.scene) if request.HasField("scene") else None,
        model=request.model.name or None,
        version=request.model.version or None,
    )


def validation_submission_from_proto(
    request: pb.SubmitValidationRequest,
) -> tuple[ValidationSpec, GraspBatch]:
    """A ``SubmitValidationRequest`` as the job spec and its grasps."""
    grasps = grasps_from_proto(request.grasps, frame_id=request.frame_id or "object")
    spec = ValidationSpec(
        object=_object_ref(request.object),
        object_from_frame=_matrix(request.object_from_frame, "object_from_frame"),
        job_id=request.job_id or None,
        object_pose=_matrix(request.object_pose, "object_pose"),
        settings=_settings(request.settings),
        timeout_s=request.timeout_s if request.HasField("timeout_s") else None,
    )
    return spec, grasps


# --- domain -> proto ---------------------------------------------------------------------------


def _finite_or_unset(value: float) -> float | None:
    """``value``, or None (an unset ``optional double``) when it is NaN or infinite."""
    number = float(value)
    return number if math.isfinite(number) else None


def _object(value: ObjectUncertainty) -> pb.ObjectUncertainty:
    # the shape fields stay unset without a shape bank (NaN in the domain)
    return pb.ObjectUncertainty(
        prior_log_likelihood=float(value.prior_log_likelihood),
        ood_percentile=float(value.ood_percentile),
        out_of_distribution=bool(value.out_of_distribution),
        shape_distance_m=_finite_or_unset(value.shape_distance_m),
        shape_percentile=_finite_or_unset(value.shape_percentile),
        ood_source=value.ood_source,
    )


def _collision(flags: CollisionFlags, index: int) -> pb.Collision:
    pairs = flags.contacts[index]
    return pb.Collision(
        in_collision=bool(flags.in_collision[index]),
        links=sorted({link for link, _ in pairs}),
        contacts=[pb.Contact(link=link, other=other) for link, other in pairs],
        backoff_m=flags.backoff_of(index),
    )


def _closing(check: ClosingCheck, index: int) -> pb.ClosingCheck:
    return pb.ClosingCheck(
        checked=bool(check.checked[index]),
        fingers=list(check.finger_names(index)),
        grasp_centre_above_top_m=float(check.above_top_m[index]),
        preferred=bool(check.passes[index]),
    )


def generate_to_proto(
    outcome: GenerateOutcome, *, expand_joints: bool, include_matrix: bool
) -> pb.GenerateResponse:
    """The ``GenerateResponse`` of a generate outcome."""
    result, info = outcome.result, outcome.info
    view = grasp_view(
        result.grasps,
        None if result.collision is None else result.collision.contacts,
        expand_joints=expand_joints,
    )
    scores = result.scores
    grasps = []
    for i, grasp_id in enumerate(view.ids):
        # unset: no view ranker, nothing to rank (no scene with the cloud) or not checked
        view_rank = math.nan if scores.view_rank is None else float(scores.view_rank[i])
        grasp = pb.Grasp(
            id=grasp_id,
            rank=i + 1,
            palm_pose=pb.PalmPose(
                position=view.positions[i].tolist(),
                quaternion_xyzw=view.quaternions_xyzw[i].tolist(),
                matrix=view.matrices[i].reshape(-1).tolist() if include_matrix else [],
                frame_id=view.frame_id,
            ),
            joint_positions=view.joints[i].tolist(),
            joint_positions_20=[] if view.joints_20 is None else view.joints_20[i].tolist(),
            scores=pb.Scores(
                evaluator_success_prob=float(scores.evaluator_success_prob[i]),
                grasp_log_likelihood=float(scores.grasp_log_likelihood[i]),
                view_certainty=float(scores.view_certainty[i]),
                score=float(scores.score[i]),
                view_rank=view_rank if math.isfinite(view_rank) else None,
            ),
        )
        if result.collision is not None:
            grasp.collision.CopyFrom(_collision(result.collision, i))
        if result.closing is not None:
            grasp.closing.CopyFrom(_closing(result.closing, i))
        grasps.append(grasp)
    return pb.GenerateResponse(
        request_id=outcome.request_id,
        model=pb.ModelId(name=result.model, version=result.version),
        frame_id=view.frame_id,
        hand=pb.Hand(
            name=info.hand,
            grasp_frame=info.grasp_frame,
            joint_names=list(JOINT_NAMES_15),
            joint_names_20=list(JOINT_NAMES_20) if expand_joints else [],
        ),
        epsilon=float(result.epsilon),
        object=_object(result.object),
        timings_ms={k: float(v) for k, v in result.timings_ms.items()},
        grasps=grasps,
        validation_job_id=outcome.validation_job_id or "",
    )


def evaluate_to_proto(
    request_id: str, frame_id: str, result: EvaluateResult
) -> pb.EvaluateResponse:
    """The ``EvaluateResponse`` of an evaluate result."""
    results = []
    for i in range(len(result.evaluator_success_prob)):
        item = pb.EvaluatedGrasp(
            index=i,
            evaluator_success_prob=float(result.evaluator_success_prob[i]),
            grasp_log_likelihood=float(result.grasp_log_likelihood[i]),
        )
        if result.collision is not None:
            item.collision.CopyFrom(_collision(result.collision, i))
        if result.closing is not None:
            item.closing.CopyFrom(_closing(result.closing, i))
        results.append(item)
    return pb.EvaluateResponse(
        request_id=request_id,
        model=pb.ModelId(name=result.model, version=result.version),
        frame_id=frame_id,
        object=_object(result.object),
        timings_ms={k: float(v) for k, v in result.timings_ms.items()},
        results=results,
    )


def job_to_proto(status: JobStatus) -> pb.ValidationJob:
    """A validation job's state."""
    job = pb.ValidationJob(
        job_id=status.job_id,
        kind=status.kind,
        state=status.state,
        attempts=status.attempts,
        results=[
            pb.TrialOutcome(
                index=i,
                label=outcome.label,
                lift_height_m=outcome.lift_height_m,
                reason=outcome.failure_reason or "",
                contact_links=list(outcome.contact_links),
            )
            for i, outcome in enumerate(status.results)
        ],
        submitted_at=status.timings.submitted_at or 0.0,
        finished_at=status.timings.finished_at or 0.0,
    )
    if status.error is not None:
        job.error.CopyFrom(
            pb.JobError(
                code=status.error.code,
                message=status.error.message,
                field=status.error.field or "",
            )
        )
    return job


def model_to_proto(info: ModelInfo, limits: Limits) -> pb.ModelInfo:
    """One served model version."""
    return pb.ModelInfo(
        name=info.name,
        version=info.version,
        kind=info.kind,
        ready=info.ready,
        hand=info.hand,
        grasp_frame=info.grasp_frame,
        joint_names=list(info.joint_names),
        joint_names_20=list(JOINT_NAMES_20),
        epsilon=float(info.epsilon),
        max_samples=min(info.max_samples, limits.max_samples),
        input_frame=INPUT_FRAME,
        scores=dict(SCORE_DEFINITIONS),
        limits=pb.Limits(**asdict(limits)),
        error=info.error or "",
        view_ranker=info.view_ranker,
        shape_bank=info.shape_bank,
        backoff_step_m=info.backoff_step_m,
        backoff_max_m=info.backoff_max_m,
    )
