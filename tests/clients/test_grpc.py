"""The gRPC client against real servers: the same results and errors as REST."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import pytest
from ffhflow_client import GraspClient, RetryPolicy, Scene, Timeout
from ffhflow_client import errors as E
from ffhflow_client.grpc import GrpcGraspClient

from tests.clients.conftest import SLOW_S
from tests.protocol.conftest import Running

MODEL = "ffhflow-lvm"


@pytest.fixture()
def client(real_server: Running) -> Any:
    assert real_server.grpc_target is not None
    with GrpcGraspClient(real_server.grpc_target) as c:
        yield c


def test_generate_matches_rest(
    client: GrpcGraspClient, real_server: Running, cloud: np.ndarray
) -> None:
    over_grpc = client.generate(
        cloud,
        frame_id="camera",
        num_samples=20,
        top_k=4,
        seed=11,
        request_id="grpc-1",
        expand_joints=True,
    )
    with GraspClient(real_server.http_url) as rest:
        over_rest = rest.generate(
            cloud, frame_id="camera", num_samples=20, top_k=4, seed=11, expand_joints=True
        )
    assert over_grpc.request_id == "grpc-1"
    assert over_grpc.model == over_rest.model and over_grpc.frame_id == "camera"
    np.testing.assert_allclose(over_grpc.matrices(), over_rest.matrices(), atol=1e-6)
    np.testing.assert_allclose(over_grpc.scores(), over_rest.scores(), atol=1e-6)
    assert over_grpc.hand == over_rest.hand
    assert [g.id for g in over_grpc.grasps] == [g.id for g in over_rest.grasps]
    assert over_grpc.grasps[0].joint_positions_20 is not None
    assert over_grpc.object.prior_log_likelihood == pytest.approx(
        over_rest.object.prior_log_likelihood, abs=1e-4
    )
    assert over_grpc.object.ood_percentile == over_rest.object.ood_percentile
    # the tiny model has no shape bank and a placeholder calibration: nothing sets the flag
    for answer in (over_grpc, over_rest):
        assert answer.object.shape_distance_m is None and answer.object.shape_percentile is None
        assert answer.object.ood_source == "none" and not answer.object.out_of_distribution


def test_generate_collision_free_only_matches_rest(
    client: GrpcGraspClient, real_server: Running, cloud: np.ndarray
) -> None:
    table = Scene(support_plane=((0.0, 0.05, 0.0), (0.0, -1.0, 0.0)), use_cloud=False)
    options: dict[str, Any] = {"num_samples": 40, "top_k": 5, "seed": 7, "scene": table}
    over_grpc = client.generate(cloud, frame_id="camera", collision_free_only=True, **options)
    with GraspClient(real_server.http_url) as rest:
        over_rest = rest.generate(cloud, frame_id="camera", collision_free_only=True, **options)
    assert 0 < len(over_grpc) == len(over_rest) <= 5
    assert all(g.collision is not None and not g.collision.in_collision for g in over_grpc.grasps)
    np.testing.assert_allclose(over_grpc.matrices(), over_rest.matrices(), atol=1e-6)
    assert [g.id for g in over_grpc.grasps] == [g.id for g in over_rest.grasps]
    with pytest.raises(E.InvalidRequest) as missing:
        client.generate(cloud, frame_id="camera", collision_free_only=True)
    assert missing.value.grpc_status == "INVALID_ARGUMENT"
    assert missing.value.field == "collision_free_only"


def test_evaluate_models_health(client: GrpcGraspClient, cloud: np.ndarray) -> None:
    generated = client.generate(cloud, frame_id="camera", num_samples=10, top_k=2, seed=4)
    evaluated = client.evaluate(cloud, generated.grasps, frame_id="camera")
    assert [r.index for r in evaluated.results] == [0, 1]
    models = client.list_models()
    assert MODEL in {m.name for m in models}
    info = client.get_model(MODEL)
    assert info.version == "1" and "1" in info.versions and info.limits is not None
    assert info.shape_bank is False
    with pytest.raises(E.ModelNotFound):
        client.get_model(MODEL, "99")
    health = client.health()
    assert health.live and health.ready


def test_errors_carry_code_field_status_and_request_id(
    client: GrpcGraspClient, cloud: np.ndarray
) -> None:
    bad = cloud[:40].copy()
    bad[0] = np.nan
    with pytest.raises(E.InvalidPointCloud) as nan:
        client.generate(bad, frame_id="camera", request_id="grpc-nan")
    error = nan.value
    assert error.grpc_status == "INVALID_ARGUMENT" and error.status == 400
    assert error.field == "points" and error.request_id == "grpc-nan"
    with pytest.raises(E.ModelNotFound) as missing:
        client.generate(cloud, frame_id="camera", model="nope")
    assert missing.value.grpc_status == "NOT_FOUND"
    with pytest.raises(E.PayloadTooLarge):
        client.generate(np.zeros((100_001, 3), np.float32), frame_id="camera")
    with pytest.raises(E.JobNotFound):
        client.get_validation("no-such-job")


def test_overloaded_resource_exhausted_is_retried(slow_server: Running, cloud: np.ndarray) -> None:
    assert slow_server.grpc_target is not None
    time.sleep(SLOW_S)
    blocker = threading.Thread(
        target=lambda: GraspClient(slow_server.http_url).generate(cloud, frame_id="camera")
    )
    blocker.start()
    time.sleep(0.3)
    try:
        with GrpcGraspClient(slow_server.grpc_target, max_retries=0) as once:
            with pytest.raises(E.Overloaded) as shed:
                once.generate(cloud, frame_id="camera")
            assert shed.value.grpc_status == "RESOURCE_EXHAUSTED"
            assert shed.value.retry_after_s == 1.0
        with GrpcGraspClient(slow_server.grpc_target) as retrying:
            started = time.monotonic()
            assert retrying.generate(cloud, frame_id="camera").grasps
            assert time.monotonic() - started >= 0.5
    finally:
        blocker.join()


def test_deadline_and_unreachable_server(slow_server: Running, cloud: np.ndarray) -> None:
    assert slow_server.grpc_target is not None
    time.sleep(SLOW_S)
    with GrpcGraspClient(slow_server.grpc_target, timeout=Timeout(0.1, 0.1)) as client:
        with pytest.raises(E.RequestTimeout):
            client.generate(cloud, frame_id="camera")
    time.sleep(SLOW_S)
    policy = RetryPolicy(max_retries=1, initial_backoff_s=0.05)
    with GrpcGraspClient("127.0.0.1:9", retry=policy, timeout=2.0) as nowhere:
        with pytest.raises(E.ConnectionFailed) as failed:
            nowhere.list_models()
        assert failed.value.grpc_status == "UNAVAILABLE"
        assert not nowhere.live()


def test_object_of_an_older_server_has_no_shape_fields() -> None:
    from ffhflow_client._generated.ffhflow.v1 import grasp_pb2 as pb
    from ffhflow_client.grpc import generate_dict
    from ffhflow_client.types import parse_generate

    old = pb.GenerateResponse(
        object=pb.ObjectUncertainty(prior_log_likelihood=-2.0, ood_percentile=float("nan"))
    )
    obj = parse_generate(generate_dict(old)).object
    assert obj.prior_log_likelihood == -2.0 and obj.ood_percentile is None
    assert obj.shape_distance_m is None and obj.shape_percentile is None
    assert obj.ood_source is None
    banked = pb.GenerateResponse(
        object=pb.ObjectUncertainty(
            out_of_distribution=True,
            shape_distance_m=0.0,  # set, even at zero: a code equal to a training view's
            shape_percentile=0.0,
            ood_source="shape_bank",
        )
    )
    obj = parse_generate(generate_dict(banked)).object
    assert (obj.shape_distance_m, obj.shape_percentile, obj.ood_source) == (0.0, 0.0, "shape_bank")
