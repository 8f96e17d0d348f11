"""Bad input never yields a 500: targeted cases plus hypothesis fuzzing of every body path,
against the real server and the real tiny model."""

from __future__ import annotations

import io
import json
from typing import Any

import httpx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.protocol.conftest import Running, make_settings, start_service
from tests.protocol.doubles import DeterministicPipeline, StaticRegistry

ALLOWED = {200, 202, 400, 404, 413, 415, 422, 501, 503}
FUZZ = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def check_shape(response: httpx.Response) -> None:
    assert response.status_code in ALLOWED, (response.status_code, response.text[:500])
    if response.status_code >= 400:
        payload = response.json()
        if response.request.url.path.startswith("/v2"):
            assert isinstance(payload["error"], str)
            return
        assert set(payload) == {"error", "request_id"}, payload
        assert isinstance(payload["error"]["code"], str) and payload["error"]["message"]
        assert payload["request_id"] == response.headers["x-request-id"]


GOOD = np.random.default_rng(0).normal([0.0, 0.0, 0.6], 0.03, size=(200, 3)).round(4).tolist()

floats = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.sampled_from(
    [0.0, -0.0, 1e-300, 1e30, -1e30, 3.4e38, 1e39]
)
junk: st.SearchStrategy[Any] = st.recursive(
    st.none() | st.booleans() | st.integers() | floats | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=10,
)
points = st.one_of(
    st.just(GOOD),
    st.just([]),
    st.lists(st.lists(floats, min_size=3, max_size=3), min_size=1, max_size=40),
    st.lists(st.lists(floats, min_size=0, max_size=5), min_size=1, max_size=10),
    st.floats(min_value=-1e38, max_value=1e38).map(
        lambda scale: (np.asarray(GOOD) * scale).tolist()
    ),
    st.just([[0.0, 0.0, 0.0]] * 50),
    junk,
)
matrix = st.one_of(
    st.none(),
    st.just(np.eye(4).tolist()),
    st.lists(st.lists(floats, min_size=4, max_size=4), min_size=4, max_size=4),
    junk,
)
scene = st.one_of(
    st.none(),
    st.fixed_dictionaries(
        {},
        optional={
            "support_plane": st.fixed_dictionaries(
                {
                    "point": st.lists(floats, min_size=3, max_size=3),
                    "normal": st.lists(floats, min_size=3, max_size=3),
                }
            )
            | junk,
            "boxes": st.lists(
                st.fixed_dictionaries(
                    {
                        "name": st.text(max_size=4),
                        "half_extents": st.lists(floats, min_size=3, max_size=3),
                    },
                    optional={"pose": matrix},
                ),
                max_size=3,
            ),
            "use_cloud": st.booleans() | junk,
        },
    ),
    junk,
)
integers = st.none() | st.integers(min_value=-(2**70), max_value=2**70) | st.integers(-3, 1200)
generate_body = st.fixed_dictionaries(
    {"points": points, "frame_id": st.sampled_from(["camera", "", " ", "\x00"]) | junk},
    optional={
        "num_samples": integers,
        "top_k": integers,
        "epsilon": st.none() | floats,
        "seed": integers,
        "T_target_from_sensor": matrix,
        "target_frame_id": st.none() | st.text(max_size=5),
        "scene": scene,
        "model": st.none()
        | st.fixed_dictionaries(
            {"name": st.sampled_from(["ffhflow-lvm", "x", ""])},
            optional={"version": st.sampled_from(["1", "2", "01", "a"])},
        )
        | junk,
        "expand_joints": st.booleans(),
        "include_matrix": st.booleans(),
        "downsample": st.booleans(),
        "validation": st.none() | junk,
        "extra_field": junk,
    },
)
grasp = st.fixed_dictionaries(
    {
        "palm_pose": st.fixed_dictionaries(
            {},
            optional={
                "position": st.lists(floats, min_size=3, max_size=3) | junk,
                "quaternion_xyzw": st.lists(floats, min_size=4, max_size=4) | junk,
                "matrix": matrix,
            },
        )
        | junk,
        "joint_positions": st.lists(floats, min_size=15, max_size=15)
        | st.lists(floats, max_size=20),
    },
    optional={"joint_names": st.none() | st.lists(st.text(max_size=8), max_size=15)},
)
evaluate_body = st.fixed_dictionaries(
    {
        "points": points,
        "frame_id": st.sampled_from(["camera", ""]),
        "grasps": st.lists(grasp, max_size=4) | junk,
    },
    optional={"scene": scene},
)


def _post_json(client: httpx.Client, path: str, payload: Any) -> httpx.Response:
    content = json.dumps(payload, allow_nan=True).encode()
    return client.post(path, content=content, headers={"content-type": "application/json"})


@FUZZ
@given(payload=generate_body)
def test_fuzz_generate_json(real_server: Running, payload: dict[str, Any]) -> None:
    with real_server.http() as client:
        check_shape(_post_json(client, "/v1/grasps/generate", payload))


@FUZZ
@given(payload=evaluate_body)
def test_fuzz_evaluate_json(real_server: Running, payload: dict[str, Any]) -> None:
    with real_server.http() as client:
        check_shape(_post_json(client, "/v1/grasps/evaluate", payload))


@FUZZ
@given(
    payload=st.fixed_dictionaries(
        {"object": junk, "grasps": st.lists(grasp, max_size=2) | junk},
        optional={"job_id": junk, "frame_id": junk, "object_from_frame": matrix, "timeout_s": junk},
    )
)
def test_fuzz_validations(real_server: Running, payload: dict[str, Any]) -> None:
    with real_server.http() as client:
        check_shape(_post_json(client, "/v1/validations", payload))


@FUZZ
@given(
    content=st.binary(max_size=400)
    | st.sampled_from([b"", b"{", b"null", b"[]", b'{"points": 1}']),
    content_type=st.sampled_from(
        [
            "application/json",
            "application/octet-stream",
            "application/x-npy",
            "text/plain",
            "multipart/form-data",
            "application/x-www-form-urlencoded",
            "",
        ]
    ),
    query=st.dictionaries(
        st.sampled_from(
            [
                "frame_id",
                "num_samples",
                "top_k",
                "epsilon",
                "seed",
                "T_target_from_sensor",
                "scene",
                "model",
                "model_version",
                "downsample",
                "bogus",
            ]
        ),
        st.text(max_size=12) | st.integers().map(str),
        max_size=4,
    ),
)
def test_fuzz_raw_bodies(
    real_server: Running, content: bytes, content_type: str, query: dict[str, str]
) -> None:
    headers = {"content-type": content_type} if content_type else {}
    with real_server.http() as client:
        for path in ("/v1/grasps/generate", "/v1/grasps/evaluate", "/v1/validations"):
            check_shape(client.post(path, content=content, params=query, headers=headers))


@FUZZ
@given(path=st.text(alphabet="abc/%.-_ 0123456789", max_size=20))
def test_fuzz_paths(real_server: Running, path: str) -> None:
    with real_server.http() as client:
        for prefix in ("/v1/models/", "/v1/validations/", "/v2/models/"):
            response = client.get(prefix + path)
            assert response.status_code < 500, response.text


def _npy(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


@pytest.mark.parametrize(
    ("content", "content_type", "params", "status", "code", "field"),
    [
        (
            b"\x00" * 13,
            "application/octet-stream",
            {"frame_id": "c"},
            400,
            "invalid_point_cloud",
            "body",
        ),
        (b"", "application/octet-stream", {"frame_id": "c"}, 400, "invalid_point_cloud", "body"),
        (
            np.zeros((5, 3), "<f4").tobytes(),
            "application/octet-stream",
            {},
            400,
            "invalid_request",
            "frame_id",
        ),
        (
            np.full((5, 3), np.inf, "<f4").tobytes(),
            "application/octet-stream",
            {"frame_id": "c"},
            400,
            "invalid_point_cloud",
            "points",
        ),
        (
            _npy(np.zeros((5, 4))),
            "application/x-npy",
            {"frame_id": "c"},
            400,
            "invalid_point_cloud",
            "body",
        ),
        (
            _npy(np.array(["a", "b"])),
            "application/x-npy",
            {"frame_id": "c"},
            400,
            "invalid_point_cloud",
            "body",
        ),
        (b"not npy", "application/x-npy", {"frame_id": "c"}, 400, "invalid_point_cloud", "body"),
        (
            np.zeros((100_001, 3), "<f4").tobytes(),
            "application/octet-stream",
            {"frame_id": "c"},
            413,
            "payload_too_large",
            "points",
        ),
        (
            np.ones((5, 3), "<f4").tobytes(),
            "application/octet-stream",
            {"frame_id": "c", "T_target_from_sensor": "1,2,3"},
            400,
            "invalid_request",
            "T_target_from_sensor",
        ),
        (
            np.ones((5, 3), "<f4").tobytes(),
            "application/octet-stream",
            {"frame_id": "c", "num_samples": "x"},
            422,
            "validation_error",
            "num_samples",
        ),
        (
            np.ones((5, 3), "<f4").tobytes(),
            "application/octet-stream",
            {"frame_id": "c", "bogus": "1"},
            422,
            "validation_error",
            "bogus",
        ),
        (b"{}", "text/plain", {}, 415, "unsupported_media_type", "content-type"),
        (b"{not json", "application/json", {}, 400, "invalid_request", "body"),
        (b'{"frame_id": "c"}', "application/json", {}, 422, "validation_error", "points"),
        (
            b'{"points": [[0,0,0]], "frame_id": "c"}',
            "application/json",
            {"top_k": "3"},
            400,
            "invalid_request",
            "top_k",
        ),
    ],
)
def test_binary_and_header_errors(
    http: httpx.Client,
    content: bytes,
    content_type: str,
    params: dict[str, str],
    status: int,
    code: str,
    field: str,
) -> None:
    response = http.post(
        "/v1/grasps/generate",
        content=content,
        params=params,
        headers={"content-type": content_type},
    )
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert (error["code"], error["field"]) == (code, field), error


CLOUD = [[0.01 * i, 0.0, 0.6] for i in range(10)]


@pytest.mark.parametrize(
    ("fields", "status", "code", "field"),
    [
        ({"points": [[float("nan"), 0, 0]] + CLOUD}, 400, "invalid_point_cloud", "points"),
        ({"points": [[1e39, 0, 0]]}, 400, "invalid_point_cloud", "points"),
        ({"points": []}, 400, "invalid_point_cloud", "points"),
        ({"points": [[0, 0, 0, 0]]}, 400, "invalid_point_cloud", "points"),
        ({"points": [[0, 0], [0, 0, 0]]}, 400, "invalid_point_cloud", "points"),
        ({"points": "abc"}, 400, "invalid_point_cloud", "points"),
        ({"frame_id": ""}, 400, "invalid_request", "frame_id"),
        ({"num_samples": 0}, 400, "invalid_request", "num_samples"),
        ({"num_samples": 1001}, 400, "invalid_request", "num_samples"),
        ({"top_k": 200}, 400, "invalid_request", "top_k"),
        ({"epsilon": 1.5}, 400, "invalid_request", "epsilon"),
        ({"seed": -1}, 400, "invalid_request", "seed"),
        ({"model": {"name": "nope"}}, 404, "model_not_found", "model"),
        ({"model": {"name": "ffhflow-lvm", "version": "7"}}, 404, "model_not_found", "version"),
        (
            {"T_target_from_sensor": (2 * np.eye(4)).tolist(), "target_frame_id": "w"},
            400,
            "invalid_request",
            "T_target_from_sensor",
        ),
        ({"T_target_from_sensor": np.eye(4).tolist()}, 400, "invalid_request", "target_frame_id"),
        (
            {"scene": {"support_plane": {"point": [0, 0, 0], "normal": [0, 0, 0]}}},
            400,
            "invalid_request",
            "scene.support_plane.normal",
        ),
        (
            {"scene": {"boxes": [{"name": "b", "half_extents": [0, 1, 1]}]}},
            400,
            "invalid_request",
            "scene.boxes.0.half_extents",
        ),
        ({"unknown": 1}, 422, "validation_error", "unknown"),
        ({"num_samples": "many"}, 422, "validation_error", "num_samples"),
        ({"points": [[0, 0, 0]] * 100_001}, 413, "payload_too_large", "points"),
    ],
)
def test_json_errors(
    http: httpx.Client, fields: dict[str, Any], status: int, code: str, field: str
) -> None:
    payload: dict[str, Any] = {"points": CLOUD, "frame_id": "c", "num_samples": 100, **fields}
    response = _post_json(http, "/v1/grasps/generate", payload)
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert (error["code"], error["field"]) == (code, field), error


def test_downsample_accepts_large_clouds(http: httpx.Client) -> None:
    rng = np.random.default_rng(1)
    big = rng.normal([0, 0, 0.6], 0.03, size=(120_000, 3)).astype("<f4")
    response = http.post(
        "/v1/grasps/generate",
        content=big.tobytes(),
        params={"frame_id": "c", "downsample": "true", "num_samples": 10, "top_k": 2},
        headers={"content-type": "application/octet-stream"},
    )
    assert response.status_code == 200, response.text


def test_oversized_body_is_413_before_reading() -> None:
    registry = StaticRegistry([DeterministicPipeline()])
    settings_ = make_settings(grpc_port=None, max_request_bytes=4096)
    with start_service(settings_, registry) as running, running.http() as client:
        big = np.zeros((1000, 3), "<f4").tobytes()
        response = client.post(
            "/v1/grasps/generate",
            content=big,
            params={"frame_id": "c"},
            headers={"content-type": "application/octet-stream"},
        )
        assert response.status_code == 413
        assert response.json()["error"]["code"] == "payload_too_large"

        def chunks() -> Any:
            for _ in range(10):
                yield b"\x00" * 1200

        streamed = client.post(
            "/v1/grasps/generate",
            content=chunks(),
            params={"frame_id": "c"},
            headers={"content-type": "application/octet-stream"},
        )
        assert streamed.status_code == 413
        assert client.get("/v1/nowhere").status_code == 404
        assert client.get("/v1/nowhere").json()["error"]["code"] == "not_found"
        assert client.put("/v1/grasps/generate").status_code == 405
