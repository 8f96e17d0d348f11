"""gRPC against the same real server as the REST tests: same data plane, same grasps."""

from __future__ import annotations

import time

import grpc
import httpx
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from service.hand.joints import JOINT_NAMES_15
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from tests.protocol.conftest import API_KEY, Running, make_settings, start_service
from tests.protocol.doubles import DeterministicPipeline, StaticRegistry

MODEL = "ffhflow-lvm"


def generate_request(cloud: np.ndarray, **fields: object) -> pb.GenerateRequest:
    return pb.GenerateRequest(
        points=cloud.astype("<f4").tobytes(), frame_id="camera_optical", seed=7, **fields
    )


def wait_serving(channel: grpc.Channel, service: str = "") -> int:
    health = health_pb2_grpc.HealthStub(channel)
    deadline = time.monotonic() + 10
    while True:
        status = health.Check(health_pb2.HealthCheckRequest(service=service)).status
        if status == health_pb2.HealthCheckResponse.SERVING or time.monotonic() > deadline:
            return int(status)
        time.sleep(0.05)


def rpc_error(call: object, *args: object, **kwargs: object) -> grpc.RpcError:
    with pytest.raises(grpc.RpcError) as caught:
        call(*args, **kwargs)  # type: ignore[operator]
    return caught.value


def trailing(error: grpc.RpcError) -> dict[str, str]:
    return dict(error.trailing_metadata() or ())  # type: ignore[attr-defined]


def test_rest_and_grpc_return_the_same_grasps(
    http: httpx.Client, grpc_stub: pb_grpc.GraspServiceStub, cloud: np.ndarray
) -> None:
    rest = http.post(
        "/v1/grasps/generate",
        json={
            "points": cloud.tolist(),
            "frame_id": "camera_optical",
            "seed": 7,
            "num_samples": 60,
            "top_k": 12,
            "expand_joints": True,
        },
    ).json()
    reply, call = grpc_stub.Generate.with_call(
        generate_request(cloud, num_samples=60, top_k=12, expand_joints=True),
        metadata=(("x-request-id", "grpc-req-1"),),
    )
    assert reply.request_id == "grpc-req-1"
    assert dict(call.trailing_metadata())["x-request-id"] == "grpc-req-1"
    assert reply.model.name == rest["model"]["name"] and reply.model.version == "1"
    assert list(reply.hand.joint_names) == list(JOINT_NAMES_15)
    assert len(reply.grasps) == len(rest["grasps"]) == 12
    for mine, theirs in zip(reply.grasps, rest["grasps"], strict=True):
        assert mine.id == theirs["id"] and mine.rank == theirs["rank"]
        assert list(mine.palm_pose.position) == theirs["palm_pose"]["position"]
        assert list(mine.palm_pose.quaternion_xyzw) == theirs["palm_pose"]["quaternion_xyzw"]
        assert list(mine.joint_positions) == theirs["joint_positions"]
        assert list(mine.joint_positions_20) == theirs["joint_positions_20"]
        assert mine.scores.score == theirs["scores"]["score"]
        assert mine.scores.grasp_log_likelihood == theirs["scores"]["grasp_log_likelihood"]
    assert reply.object.prior_log_likelihood == rest["object"]["prior_log_likelihood"]
    assert {"bps", "grasp_flow", "total"} <= set(reply.timings_ms)


def test_generate_options(grpc_stub: pb_grpc.GraspServiceStub, cloud: np.ndarray) -> None:
    transform = np.eye(4)
    transform[:3, 3] = [1.0, 2.0, 3.0]
    reply = grpc_stub.Generate(
        generate_request(
            cloud,
            num_samples=20,
            top_k=3,
            include_matrix=True,
            target_from_sensor=transform.reshape(-1).tolist(),
            target_frame_id="world",
            scene=pb.Scene(
                support_plane=pb.SupportPlane(point=[0, 0.05, 0], normal=[0, -1, 0]),
                boxes=[pb.ObstacleBox(name="box", half_extents=[0.1, 0.1, 0.1])],
            ),
        )
    )
    assert reply.frame_id == "world"
    for grasp in reply.grasps:
        assert len(grasp.palm_pose.matrix) == 16 and grasp.palm_pose.frame_id == "world"
        assert grasp.HasField("collision")
        assert grasp.collision.in_collision == bool(grasp.collision.links)


def test_collision_free_only_matches_rest(
    http: httpx.Client, grpc_stub: pb_grpc.GraspServiceStub, cloud: np.ndarray
) -> None:
    reply = grpc_stub.Generate(
        generate_request(
            cloud,
            num_samples=40,
            top_k=5,
            collision_free_only=True,
            scene=pb.Scene(
                support_plane=pb.SupportPlane(point=[0, 0.05, 0], normal=[0, -1, 0]),
                use_cloud=False,
            ),
        )
    )
    table = {
        "support_plane": {"point": [0.0, 0.05, 0.0], "normal": [0.0, -1.0, 0.0]},
        "use_cloud": False,
    }
    rest = http.post(
        "/v1/grasps/generate",
        json={
            "points": cloud.tolist(),
            "frame_id": "camera_optical",
            "seed": 7,
            "num_samples": 40,
            "top_k": 5,
            "scene": table,
            "collision_free_only": True,
        },
    ).json()
    assert 0 < len(reply.grasps) == len(rest["grasps"]) <= 5
    assert [g.rank for g in reply.grasps] == list(range(1, len(reply.grasps) + 1))
    for mine, theirs in zip(reply.grasps, rest["grasps"], strict=True):
        assert mine.HasField("collision") and not mine.collision.in_collision
        assert mine.id == theirs["id"] and mine.rank == theirs["rank"]
        assert list(mine.palm_pose.position) == theirs["palm_pose"]["position"]
        assert mine.scores.score == theirs["scores"]["score"]


def test_evaluate(grpc_stub: pb_grpc.GraspServiceStub, cloud: np.ndarray) -> None:
    generated = grpc_stub.Generate(generate_request(cloud, num_samples=10, top_k=3))
    grasps = [
        pb.GraspIn(
            position=g.palm_pose.position,
            quaternion_xyzw=g.palm_pose.quaternion_xyzw,
            joint_positions=g.joint_positions,
        )
        for g in generated.grasps
    ]
    reply = grpc_stub.Evaluate(
        pb.EvaluateRequest(
            points=cloud.astype("<f4").tobytes(), frame_id="camera_optical", grasps=grasps
        )
    )
    assert [r.index for r in reply.results] == [0, 1, 2]
    assert all(0.0 <= r.evaluator_success_prob <= 1.0 for r in reply.results)


def test_list_models(grpc_stub: pb_grpc.GraspServiceStub) -> None:
    reply = grpc_stub.ListModels(pb.ListModelsRequest())
    by_name = {m.name: m for m in reply.models}
    assert by_name[MODEL].ready and by_name[MODEL].limits.max_points == 100_000
    assert list(by_name[MODEL].joint_names) == list(JOINT_NAMES_15)
    assert "score" in by_name[MODEL].scores


def test_validations(grpc_stub: pb_grpc.GraspServiceStub, cloud: np.ndarray) -> None:
    generated = grpc_stub.Generate(generate_request(cloud, num_samples=10, top_k=2))
    job = grpc_stub.SubmitValidation(
        pb.SubmitValidationRequest(
            job_id="grpc-val-1",
            object=pb.ObjectRef(registered_id="YcbMustardBottle"),
            grasps=[
                pb.GraspIn(matrix=np.eye(4).reshape(-1).tolist(), joint_positions=g.joint_positions)
                for g in generated.grasps
            ],
        )
    )
    assert job.job_id == "grpc-val-1" and job.state == "queued"
    again = grpc_stub.GetValidation(pb.GetValidationRequest(job_id="grpc-val-1"))
    assert again.state == "queued"
    missing = rpc_error(grpc_stub.GetValidation, pb.GetValidationRequest(job_id="nope"))
    assert missing.code() == grpc.StatusCode.NOT_FOUND
    assert trailing(missing)["code"] == "job_not_found"


@pytest.mark.parametrize(
    ("request_fields", "status", "code", "field"),
    [
        (
            {"points": b"\x00" * 13},
            grpc.StatusCode.INVALID_ARGUMENT,
            "invalid_point_cloud",
            "points",
        ),
        ({"points": b""}, grpc.StatusCode.INVALID_ARGUMENT, "invalid_point_cloud", "points"),
        (
            {"points": np.full((4, 3), np.nan, "<f4").tobytes()},
            grpc.StatusCode.INVALID_ARGUMENT,
            "invalid_point_cloud",
            "points",
        ),
        ({"frame_id": ""}, grpc.StatusCode.INVALID_ARGUMENT, "invalid_request", "frame_id"),
        ({"num_samples": 1001}, grpc.StatusCode.INVALID_ARGUMENT, "invalid_request", "num_samples"),
        (
            {"collision_free_only": True},
            grpc.StatusCode.INVALID_ARGUMENT,
            "invalid_request",
            "collision_free_only",
        ),
        (
            {"model": pb.ModelRef(name="nope")},
            grpc.StatusCode.NOT_FOUND,
            "model_not_found",
            "model",
        ),
        (
            {"target_from_sensor": [2.0] * 16, "target_frame_id": "w"},
            grpc.StatusCode.INVALID_ARGUMENT,
            "invalid_request",
            "T_target_from_sensor",
        ),
        (
            {"points": np.zeros((100_001, 3), "<f4").tobytes()},
            grpc.StatusCode.RESOURCE_EXHAUSTED,
            "payload_too_large",
            "points",
        ),
    ],
)
def test_errors_map_to_status_and_trailing_code(
    grpc_stub: pb_grpc.GraspServiceStub,
    cloud: np.ndarray,
    request_fields: dict[str, object],
    status: grpc.StatusCode,
    code: str,
    field: str,
) -> None:
    message = generate_request(cloud[:100])
    for key, value in request_fields.items():
        if isinstance(value, pb.ModelRef):
            message.model.CopyFrom(value)
        elif key == "target_from_sensor":
            message.target_from_sensor[:] = value  # type: ignore[index]
        else:
            setattr(message, key, value)
    error = rpc_error(grpc_stub.Generate, message)
    assert error.code() == status, error.details()
    meta = trailing(error)
    assert meta["code"] == code and meta["field"] == field and meta["x-request-id"]


def test_health_and_reflection(real_server: Running) -> None:
    with real_server.grpc_channel() as channel:
        for service in ("", "ffhflow.v1.GraspService"):
            assert wait_serving(channel, service) == health_pb2.HealthCheckResponse.SERVING
        stub = reflection_pb2_grpc.ServerReflectionStub(channel)
        responses = stub.ServerReflectionInfo(
            iter([reflection_pb2.ServerReflectionRequest(list_services="")])
        )
        names = {s.name for r in responses for s in r.list_services_response.service}
        assert {"ffhflow.v1.GraspService", "grpc.health.v1.Health"} <= names


def test_message_size_limit_and_auth(cloud: np.ndarray) -> None:
    registry = StaticRegistry([DeterministicPipeline()])
    settings = make_settings(max_request_bytes=64 * 1024, api_keys=API_KEY)
    with start_service(settings, registry) as running, running.grpc_channel() as channel:
        stub = pb_grpc.GraspServiceStub(channel)
        auth = (("authorization", f"Bearer {API_KEY}"),)
        denied = rpc_error(stub.ListModels, pb.ListModelsRequest())
        assert denied.code() == grpc.StatusCode.UNAUTHENTICATED
        assert trailing(denied)["code"] == "unauthorized"
        assert stub.ListModels(pb.ListModelsRequest(), metadata=auth).models
        assert stub.Generate(generate_request(cloud[:200]), metadata=auth).grasps
        too_big = rpc_error(
            stub.Generate, generate_request(np.zeros((10_000, 3), np.float32)), metadata=auth
        )
        assert too_big.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        # health needs no token
        assert wait_serving(channel) == health_pb2.HealthCheckResponse.SERVING
