"""The REST clients (sync and async) against real servers."""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import httpx
import numpy as np
import pytest
from ffhflow_client import (
    AsyncGraspClient,
    GraspClient,
    GraspInput,
    Scene,
    SceneBox,
    Timeout,
)
from ffhflow_client import errors as E
from ffhflow_client.types import GenerateResult, PalmPose

from tests.clients.conftest import SLOW_S
from tests.protocol.conftest import Running
from tests.protocol.doubles import DOUBLE_MODEL

MODEL = "ffhflow-lvm"


class Counter:
    """Counts the HTTP requests an ``httpx.Client`` sends (retries included)."""

    def __init__(self) -> None:
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> None:
        self.requests.append(request)

    def client(self, url: str, **kwargs: Any) -> GraspClient:
        http = httpx.Client(event_hooks={"request": [self]})
        return GraspClient(url, http_client=http, **kwargs)


@pytest.fixture()
def client(real_server: Running) -> Any:
    with GraspClient(real_server.http_url) as c:
        yield c


def test_generate_binary_and_json_return_the_same_typed_grasps(
    client: GraspClient, cloud: np.ndarray
) -> None:
    binary = client.generate(cloud, frame_id="camera", num_samples=20, top_k=5, seed=7)
    as_json = client.generate(
        cloud.astype(np.float64),
        frame_id="camera",
        num_samples=20,
        top_k=5,
        seed=7,
        transport="json",
    )
    assert isinstance(binary, GenerateResult) and len(binary) == 5
    assert binary.model.name == MODEL and binary.model.version == "1"
    np.testing.assert_allclose(binary.matrices(), as_json.matrices(), atol=1e-6)
    np.testing.assert_allclose(binary.joint_positions(), as_json.joint_positions(), atol=1e-6)
    assert binary.request_id.startswith("ffc-") and binary.request_id != as_json.request_id
    best = binary.grasps[0]
    assert best.rank == 1 and best.id == "g1" and best.frame_id == "camera"
    assert len(best.joint_names) == 15 and len(best.joint_positions) == 15
    assert best.joints_by_name()[best.joint_names[0]] == best.joint_positions[0]
    # pose helpers: the quaternion order is in the name; matrix and quaternion agree
    x, y, z, w = best.quaternion_xyzw
    assert best.quaternion_wxyz == (w, x, y, z) and w >= 0
    matrix = best.matrix
    np.testing.assert_allclose(matrix[:3, 3], best.position)
    np.testing.assert_allclose(matrix[:3, :3] @ matrix[:3, :3].T, np.eye(3), atol=1e-9)
    again = PalmPose.from_matrix(matrix, "camera")
    np.testing.assert_allclose(again.quaternion_xyzw, best.quaternion_xyzw, atol=1e-9)
    assert list(binary.scores()) == sorted(binary.scores(), reverse=True)
    assert binary.timings["total"] > 0
    assert binary.object.prior_log_likelihood is not None
    assert binary.to_dict()["grasps"][0]["id"] == "g1"
    with pytest.raises(AttributeError):
        best.rank = 3  # type: ignore[misc]  # frozen


def test_generate_options(client: GraspClient, cloud: np.ndarray) -> None:
    shift = np.eye(4)
    shift[:3, 3] = (1.0, 2.0, 3.0)
    result = client.generate(
        cloud,
        frame_id="camera",
        num_samples=10,
        top_k=3,
        seed=1,
        expand_joints=True,
        T_target_from_sensor=shift,
        target_frame_id="base_link",
        scene=Scene(
            support_plane=((0.0, 0.2, 0.0), (0.0, -1.0, 0.0)),
            boxes=(SceneBox("wall", (0.5, 0.5, 0.01)),),
        ),
    )
    plain = client.generate(cloud, frame_id="camera", num_samples=10, top_k=3, seed=1)
    assert result.frame_id == "base_link" and result.grasps[0].frame_id == "base_link"
    np.testing.assert_allclose(result.positions(), plain.positions() + [1.0, 2.0, 3.0], atol=1e-5)
    assert all(
        g.joint_positions_20 is not None and len(g.joint_positions_20) == 20 for g in result.grasps
    )
    assert result.hand.joint_names_20 is not None
    assert all(g.collision is not None for g in result.grasps)
    assert plain.grasps[0].collision is None


def test_generate_collision_free_only(client: GraspClient, cloud: np.ndarray) -> None:
    # a table just below the sphere: the tiny model puts most of its samples through it
    table = Scene(support_plane=((0.0, 0.05, 0.0), (0.0, -1.0, 0.0)), use_cloud=False)
    options: dict[str, Any] = {"num_samples": 40, "top_k": 5, "seed": 7, "scene": table}
    answers = [
        client.generate(
            cloud, frame_id="camera", collision_free_only=True, transport=transport, **options
        )
        for transport in ("binary", "json")
    ]
    for result in answers:
        assert 0 < len(result) <= 5
        assert [g.rank for g in result.grasps] == list(range(1, len(result) + 1))
        assert all(g.collision is not None and not g.collision.in_collision for g in result.grasps)
    np.testing.assert_allclose(answers[0].matrices(), answers[1].matrices(), atol=1e-6)
    plain = client.generate(cloud, frame_id="camera", **options)
    assert any(g.collision is not None and g.collision.in_collision for g in plain.grasps)
    with pytest.raises(E.InvalidRequest) as missing:
        client.generate(cloud, frame_id="camera", collision_free_only=True)
    assert missing.value.field == "collision_free_only" and missing.value.status == 400


def test_evaluate_scores_returned_and_array_grasps(client: GraspClient, cloud: np.ndarray) -> None:
    generated = client.generate(cloud, frame_id="camera", num_samples=10, top_k=3, seed=2)
    supplied = list(generated.grasps) + GraspInput.from_arrays(
        generated.matrices()[:1], generated.joint_positions()[:1]
    )
    result = client.evaluate(cloud, supplied, frame_id="camera", request_id="eval-1")
    assert result.request_id == "eval-1"
    assert [r.index for r in result.results] == [0, 1, 2, 3]
    first, last = result.results[0], result.results[3]
    assert first.evaluator_success_prob == pytest.approx(last.evaluator_success_prob, abs=1e-5)


def test_answers_of_older_servers_parse_without_the_shape_fields() -> None:
    from ffhflow_client.types import parse_evaluate, parse_model

    old = {"prior_log_likelihood": -3.5, "ood_percentile": 40.0, "out_of_distribution": False}
    answer = parse_evaluate(
        {
            "request_id": "r",
            "model": {"name": MODEL, "version": "1"},
            "frame_id": "camera",
            "object": old,
            "timings": {"total": 1.0},
            "results": [],
        }
    )
    obj = answer.object
    assert (obj.prior_log_likelihood, obj.ood_percentile) == (-3.5, 40.0)
    assert obj.shape_distance_m is None and obj.shape_percentile is None
    assert obj.ood_source is None
    assert parse_model({"name": MODEL, "version": "1"}).shape_bank is False
    new = parse_evaluate(
        {
            **answer.to_dict(),
            "object": {
                **old,
                "out_of_distribution": True,
                "shape_distance_m": 0.0062,
                "shape_percentile": 100.0,
                "ood_source": "shape_bank",
            },
        }
    ).object
    assert (new.shape_distance_m, new.shape_percentile, new.ood_source) == (
        0.0062,
        100.0,
        "shape_bank",
    )
    assert parse_model({"name": MODEL, "version": "2", "shape_bank": True}).shape_bank is True


def test_models_and_health(client: GraspClient) -> None:
    models = client.list_models()
    by_name = {m.name: m for m in models}
    assert MODEL in by_name and by_name[MODEL].ready
    info = client.get_model(MODEL)
    assert info.versions == ("1",) and info.limits is not None
    assert info.limits.max_points == 100_000 and len(info.joint_names) == 15
    assert info.calibration is None  # v1 servers publish none (see the pictures)
    assert info.shape_bank is False  # the tiny model has no shape bank
    assert client.get_model(MODEL, "1").version == "1"
    with pytest.raises(E.ModelNotFound) as missing:
        client.get_model("no-such-model")
    assert missing.value.status == 404 and missing.value.code == "model_not_found"
    health = client.health()
    assert health.live and health.ready and client.ready() and client.live()
    client.wait_until_ready(5)


@pytest.mark.parametrize("transport", ["binary", "json"])
def test_server_errors_map_to_one_class_per_code(
    real_server: Running, cloud: np.ndarray, transport: str
) -> None:
    counter = Counter()
    with counter.client(real_server.http_url) as client:
        bad = cloud[:50].copy()
        bad[3, 1] = np.nan
        with pytest.raises(E.InvalidPointCloud) as nan:
            client.generate(bad, frame_id="camera", transport=transport, request_id="nan-1")
        error = nan.value
        # JSON has no NaN: the JSON transport refuses it before sending (status 0)
        assert error.status == (400 if transport == "binary" else 0)
        assert error.code == "invalid_point_cloud" and error.exit_code == 5
        assert error.field in ("points", "body")  # the server names the cloud
        assert error.request_id == ("nan-1" if transport == "binary" else None)
        assert "invalid_point_cloud (" in str(error) and "\n" not in str(error)
        with pytest.raises(E.InvalidRequest) as too_many:
            client.generate(cloud, frame_id="camera", num_samples=1001, transport=transport)
        assert too_many.value.field == "num_samples"
        with pytest.raises(E.ModelNotFound):
            client.generate(cloud, frame_id="camera", model="nope", transport=transport)
    # 4xx answers are never retried: one request each
    assert len(counter.requests) == (3 if transport == "binary" else 2)


def test_client_side_checks_send_nothing(real_server: Running) -> None:
    counter = Counter()
    with counter.client(real_server.http_url) as client:
        with pytest.raises(E.InvalidRequest, match="frame_id"):
            client.generate(np.zeros((4, 3)), frame_id="")
        with pytest.raises(E.InvalidRequest, match=r"\(N, 3\)"):
            client.generate(np.zeros((4, 2)), frame_id="camera")
        with pytest.raises(E.InvalidRequest, match="request_id"):
            client.list_models(request_id="bad id with spaces")
    assert counter.requests == []


def test_request_id_is_sent_and_echoed(real_server: Running, cloud: np.ndarray) -> None:
    counter = Counter()
    with counter.client(real_server.http_url, api_key=None) as client:
        result = client.generate(
            cloud, frame_id="camera", top_k=2, num_samples=4, request_id="robot-42.a"
        )
        client.list_models()
    assert result.request_id == "robot-42.a"
    sent = [r.headers["x-request-id"] for r in counter.requests]
    assert sent[0] == "robot-42.a" and sent[1].startswith("ffc-")
    query = dict(counter.requests[0].url.params)
    assert query["frame_id"] == "camera" and query["top_k"] == "2"
    assert counter.requests[0].headers["content-type"] == "application/octet-stream"
    assert len(counter.requests[0].content) == 12 * len(cloud)


def test_async_client(real_server: Running, cloud: np.ndarray) -> None:
    async def run() -> tuple[Any, ...]:
        async with AsyncGraspClient(real_server.http_url) as client:
            results = await asyncio.gather(
                client.generate(cloud, frame_id="camera", num_samples=8, top_k=2, seed=3),
                client.generate(
                    cloud, frame_id="camera", num_samples=8, top_k=2, seed=3, transport="json"
                ),
            )
            models = await client.list_models()
            health = await client.health()
            with pytest.raises(E.InvalidPointCloud):
                await client.generate(np.full((5, 3), np.inf), frame_id="camera")
            return (*results, models, health)

    first, second, models, health = asyncio.run(run())
    np.testing.assert_allclose(first.matrices(), second.matrices(), atol=1e-6)
    assert models and health.ready


def test_overload_503_is_retried_honouring_retry_after(
    slow_server: Running, cloud: np.ndarray
) -> None:
    time.sleep(SLOW_S)  # let earlier requests of this server finish
    blocker = threading.Thread(
        target=lambda: GraspClient(slow_server.http_url).generate(
            cloud, frame_id="camera", num_samples=4, top_k=1
        )
    )
    blocker.start()
    time.sleep(0.3)
    counter = Counter()
    with counter.client(slow_server.http_url) as client:
        started = time.monotonic()
        result = client.generate(cloud, frame_id="camera", num_samples=4, top_k=1)
        elapsed = time.monotonic() - started
    blocker.join()
    assert result.model.name == DOUBLE_MODEL
    assert len(counter.requests) == 2  # one 503 overloaded, then served
    assert elapsed >= 1.0  # slept the server's Retry-After: 1
    ids = {r.headers["x-request-id"] for r in counter.requests}
    assert len(ids) == 1  # a retry keeps the call's request id


def test_overload_without_retries_raises_overloaded(
    slow_server: Running, cloud: np.ndarray
) -> None:
    time.sleep(SLOW_S)
    blocker = threading.Thread(
        target=lambda: GraspClient(slow_server.http_url).generate(cloud, frame_id="camera")
    )
    blocker.start()
    time.sleep(0.3)
    try:
        with (
            GraspClient(slow_server.http_url, max_retries=0) as client,
            pytest.raises(E.Overloaded) as shed,
        ):
            client.generate(cloud, frame_id="camera")
    finally:
        blocker.join()
    assert shed.value.status == 503 and shed.value.retry_after_s == 1.0
    assert shed.value.exit_code == 13 and shed.value.retryable


def test_read_timeout_is_not_retried(slow_server: Running, cloud: np.ndarray) -> None:
    time.sleep(SLOW_S)
    counter = Counter()
    with counter.client(slow_server.http_url, timeout=Timeout(connect=2.0, read=0.2)) as client:
        with pytest.raises(E.RequestTimeout):
            client.generate(cloud, frame_id="camera")
        assert len(counter.requests) == 1
        # a per-call override wins over the client's timeout
        assert client.generate(cloud, frame_id="camera", timeout=10.0).grasps
    time.sleep(SLOW_S)


def test_connection_errors_are_retried_with_backoff() -> None:
    from ffhflow_client import RetryPolicy

    counter = Counter()
    policy = RetryPolicy(max_retries=2, initial_backoff_s=0.05, max_backoff_s=0.1)
    with counter.client("http://127.0.0.1:9", retry=policy) as client:
        with pytest.raises(E.ConnectionFailed) as failed:
            client.list_models()
    assert len(counter.requests) == 3 and failed.value.exit_code == 20


def test_validation_without_queue_is_not_installed(slow_server: Running) -> None:
    with GraspClient(slow_server.http_url) as client, pytest.raises(E.NotInstalled) as error:
        client.get_validation("x")
    assert error.value.status == 501 and error.value.code == "not_installed"


def test_backoff_grows_exponentially_with_jitter() -> None:
    from ffhflow_client import RetryPolicy

    policy = RetryPolicy(initial_backoff_s=0.5, max_backoff_s=8.0, jitter=0.25)
    for retry, base in enumerate([0.5, 1.0, 2.0, 4.0, 8.0, 8.0]):
        delays = [policy.delay(retry) for _ in range(50)]
        assert all(0.75 * base <= d <= base for d in delays)
        assert len(set(delays)) > 1
    assert policy.delay(0, retry_after_s=3.0) == 3.0
