"""REST against a real server over the real tiny model (``real_server``)."""

from __future__ import annotations

import ast
import io
import json
from pathlib import Path

import httpx
import numpy as np
import pytest

from service.geometry.rotations import quaternion_to_matrix
from service.hand.joints import JOINT_NAMES_15, JOINT_NAMES_20, expand_15_to_20
from tests.protocol.conftest import API_KEY, make_settings, start_service
from tests.protocol.doubles import DeterministicPipeline, StaticRegistry

MODEL = "ffhflow-lvm"
TABLE = {
    "support_plane": {"point": [0.0, 0.05, 0.0], "normal": [0.0, -1.0, 0.0]},
    "use_cloud": False,
}
"""A table just below the sphere: the tiny model puts most of its samples through it."""


def body(points: np.ndarray, **fields: object) -> dict[str, object]:
    return {"points": points.tolist(), "frame_id": "camera_optical", "seed": 7, **fields}


def assert_error(
    response: httpx.Response, status: int, code: str, field: str | None = None
) -> dict:
    assert response.status_code == status, response.text
    payload = response.json()
    assert set(payload) == {"error", "request_id"}
    assert payload["error"]["code"] == code
    assert payload["request_id"] == response.headers["x-request-id"]
    if field is not None:
        assert payload["error"]["field"] == field
    return payload


def test_generate_json_returns_ranked_grasps(http: httpx.Client, cloud: np.ndarray) -> None:
    response = http.post("/v1/grasps/generate", json=body(cloud, num_samples=50, top_k=10))
    assert response.status_code == 200, response.text
    out = response.json()
    assert out["model"] == {"name": MODEL, "version": "1"}
    assert out["frame_id"] == "camera_optical"
    assert out["hand"]["grasp_frame"] == "palm_link"
    assert out["hand"]["joint_names"] == list(JOINT_NAMES_15)
    assert set(out["object"]) == {
        "prior_log_likelihood", "ood_percentile", "out_of_distribution",
        "shape_distance_m", "shape_percentile", "ood_source",
    }  # fmt: skip
    assert {"bps", "prior_flow", "grasp_flow", "total", "queue"} <= set(out["timings"])
    grasps = out["grasps"]
    assert len(grasps) == 10
    assert [g["rank"] for g in grasps] == list(range(1, 11))
    assert len({g["id"] for g in grasps}) == 10
    scores = [g["scores"]["score"] for g in grasps]
    assert scores == sorted(scores, reverse=True)
    for grasp in grasps:
        assert np.isclose(np.linalg.norm(grasp["palm_pose"]["quaternion_xyzw"]), 1.0)
        assert grasp["palm_pose"]["quaternion_xyzw"][3] >= 0
        assert grasp["palm_pose"]["frame_id"] == "camera_optical"
        assert grasp["palm_pose"]["matrix"] is None
        assert len(grasp["joint_positions"]) == 15 and grasp["joint_names"] == list(JOINT_NAMES_15)
        assert grasp["joint_positions_20"] is None
        assert 0.0 <= grasp["scores"]["evaluator_success_prob"] <= 1.0
        assert 0.0 <= grasp["scores"]["view_certainty"] <= 1.0
        assert grasp["collision"] is None
    # the centroid is restored: palms sit around the object, 0.6 m in front of the camera
    positions = np.array([g["palm_pose"]["position"] for g in grasps])
    assert np.all(np.linalg.norm(positions - cloud.mean(axis=0), axis=1) < 0.5)


def test_defaults_and_request_id(http: httpx.Client, cloud: np.ndarray) -> None:
    response = http.post(
        "/v1/grasps/generate", json=body(cloud), headers={"x-request-id": "abc-123"}
    )
    assert response.status_code == 200
    assert response.headers["x-request-id"] == "abc-123"
    assert response.json()["request_id"] == "abc-123"
    assert len(response.json()["grasps"]) == 20  # default top_k
    in_body = http.post("/v1/grasps/generate", json=body(cloud, request_id="from-body"))
    assert in_body.json()["request_id"] == "from-body"
    assert in_body.headers["x-request-id"] == "from-body"
    bad = http.post("/v1/grasps/generate", json=body(cloud), headers={"x-request-id": "a b\tc"})
    assert bad.headers["x-request-id"] != "a b\tc" and len(bad.headers["x-request-id"]) == 32


def test_same_seed_same_grasps_for_json_float32_and_npy(
    http: httpx.Client, cloud: np.ndarray
) -> None:
    params = {"frame_id": "camera_optical", "seed": 7, "num_samples": 40, "top_k": 8}
    as_json = http.post("/v1/grasps/generate", json=body(cloud, num_samples=40, top_k=8)).json()
    raw = http.post(
        "/v1/grasps/generate",
        content=cloud.astype("<f4").tobytes(),
        params=params,
        headers={"content-type": "application/octet-stream"},
    )
    assert raw.status_code == 200, raw.text
    buffer = io.BytesIO()
    np.save(buffer, cloud)
    npy = http.post(
        "/v1/grasps/generate",
        content=buffer.getvalue(),
        params=params,
        headers={"content-type": "application/x-npy"},
    )
    assert npy.status_code == 200, npy.text
    for other in (raw.json(), npy.json()):
        assert [g["palm_pose"] for g in other["grasps"]] == [
            g["palm_pose"] for g in as_json["grasps"]
        ]
        assert [g["scores"] for g in other["grasps"]] == [g["scores"] for g in as_json["grasps"]]


def test_matrix_and_twenty_joints(http: httpx.Client, cloud: np.ndarray) -> None:
    out = http.post(
        "/v1/grasps/generate",
        json=body(cloud, num_samples=10, top_k=3, expand_joints=True, include_matrix=True),
    ).json()
    assert out["hand"]["joint_names_20"] == list(JOINT_NAMES_20)
    for grasp in out["grasps"]:
        matrix = np.array(grasp["palm_pose"]["matrix"])
        rotation = quaternion_to_matrix([grasp["palm_pose"]["quaternion_xyzw"]], order="xyzw")[0]
        np.testing.assert_allclose(matrix[:3, :3], rotation, atol=1e-9)
        np.testing.assert_allclose(matrix[:3, 3], grasp["palm_pose"]["position"])
        np.testing.assert_allclose(
            grasp["joint_positions_20"], expand_15_to_20(grasp["joint_positions"])
        )


def test_target_frame_transform(http: httpx.Client, cloud: np.ndarray) -> None:
    transform = np.eye(4)
    transform[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    transform[:3, 3] = [0.5, 0.0, 1.0]
    plain = http.post("/v1/grasps/generate", json=body(cloud, num_samples=20, top_k=5)).json()
    moved = http.post(
        "/v1/grasps/generate",
        json=body(
            cloud,
            num_samples=20,
            top_k=5,
            T_target_from_sensor=transform.tolist(),
            target_frame_id="world",
        ),
    ).json()
    assert moved["frame_id"] == "world"
    for a, b in zip(plain["grasps"], moved["grasps"], strict=True):
        expected = transform[:3, :3] @ np.array(a["palm_pose"]["position"]) + transform[:3, 3]
        np.testing.assert_allclose(b["palm_pose"]["position"], expected, atol=1e-6)


def test_scene_collision_fields(http: httpx.Client, cloud: np.ndarray) -> None:
    scene = {
        "support_plane": {"point": [0.0, 0.05, 0.0], "normal": [0.0, -1.0, 0.0]},
        "boxes": [{"name": "shelf", "half_extents": [0.05, 0.05, 0.05]}],
        "use_cloud": True,
    }
    response = http.post(
        "/v1/grasps/generate", json=body(cloud, num_samples=30, top_k=10, scene=scene)
    )
    assert response.status_code == 200, response.text
    for grasp in response.json()["grasps"]:
        collision = grasp["collision"]
        assert isinstance(collision["in_collision"], bool)
        assert collision["in_collision"] == bool(collision["links"])
        assert {c["link"] for c in collision["contacts"]} == set(collision["links"])


def test_collision_free_only_over_json_and_binary(http: httpx.Client, cloud: np.ndarray) -> None:
    full = http.post(
        "/v1/grasps/generate", json=body(cloud, num_samples=40, top_k=40, scene=TABLE)
    ).json()
    free = [g for g in full["grasps"] if not g["collision"]["in_collision"]]
    assert free and any(g["collision"]["in_collision"] for g in full["grasps"][:5])
    response = http.post(
        "/v1/grasps/generate",
        json=body(cloud, num_samples=40, top_k=5, scene=TABLE, collision_free_only=True),
    )
    assert response.status_code == 200, response.text
    grasps = response.json()["grasps"]
    assert 0 < len(grasps) == min(5, len(free))
    assert [g["rank"] for g in grasps] == list(range(1, len(grasps) + 1))
    assert [g["id"] for g in grasps] == [f"g{i}" for i in range(1, len(grasps) + 1)]
    assert not any(g["collision"]["in_collision"] for g in grasps)
    assert all(g["collision"]["contacts"] == [] for g in grasps)
    # the first free grasps of the full ranking, with the scores over all 40 samples
    assert [g["scores"] for g in grasps] == [g["scores"] for g in free[: len(grasps)]]
    assert [g["palm_pose"] for g in grasps] == [g["palm_pose"] for g in free[: len(grasps)]]
    raw = http.post(
        "/v1/grasps/generate",
        content=cloud.astype("<f4").tobytes(),
        params={
            "frame_id": "camera_optical",
            "seed": 7,
            "num_samples": 40,
            "top_k": 5,
            "scene": json.dumps(TABLE),
            "collision_free_only": "true",
        },
        headers={"content-type": "application/octet-stream"},
    )
    assert raw.status_code == 200, raw.text
    assert [g["palm_pose"] for g in raw.json()["grasps"]] == [g["palm_pose"] for g in grasps]


def test_collision_free_only_may_answer_no_grasp_and_no_job(
    http: httpx.Client, cloud: np.ndarray
) -> None:
    crate = {"boxes": [{"name": "crate", "half_extents": [1.0, 1.0, 1.0]}], "use_cloud": False}
    response = http.post(
        "/v1/grasps/generate",
        json=body(
            cloud,
            num_samples=10,
            top_k=3,
            scene=crate,
            collision_free_only=True,
            validation={
                "object": {"registered_id": "YcbMustardBottle"},
                "object_from_frame": np.eye(4).tolist(),
            },
        ),
    )
    assert response.status_code == 200, response.text
    assert response.json()["grasps"] == [] and response.json()["validation_job_id"] is None


def test_collision_free_only_needs_a_scene(http: httpx.Client, cloud: np.ndarray) -> None:
    response = http.post("/v1/grasps/generate", json=body(cloud[:200], collision_free_only=True))
    payload = assert_error(response, 400, "invalid_request", "collision_free_only")
    assert "collision_free_only" in payload["error"]["message"]
    assert "scene" in payload["error"]["message"]
    raw = http.post(
        "/v1/grasps/generate",
        content=cloud[:200].astype("<f4").tobytes(),
        params={"frame_id": "camera_optical", "collision_free_only": "true"},
        headers={"content-type": "application/octet-stream"},
    )
    assert_error(raw, 400, "invalid_request", "collision_free_only")


def test_evaluate_scores_supplied_grasps(http: httpx.Client, cloud: np.ndarray) -> None:
    generated = http.post("/v1/grasps/generate", json=body(cloud, num_samples=20, top_k=4)).json()
    grasps = [
        {
            "palm_pose": {
                "position": g["palm_pose"]["position"],
                "quaternion_xyzw": g["palm_pose"]["quaternion_xyzw"],
            },
            "joint_positions": g["joint_positions"],
        }
        for g in generated["grasps"]
    ]
    response = http.post(
        "/v1/grasps/evaluate",
        json={"points": cloud.tolist(), "frame_id": "camera_optical", "grasps": grasps},
    )
    assert response.status_code == 200, response.text
    out = response.json()
    assert out["model"]["name"] == MODEL
    assert [r["index"] for r in out["results"]] == [0, 1, 2, 3]
    for result in out["results"]:
        assert 0.0 <= result["scores"]["evaluator_success_prob"] <= 1.0
        assert result["collision"] is None


def test_models(http: httpx.Client) -> None:
    listing = http.get("/v1/models").json()["models"]
    assert [m["name"] for m in listing] == ["ffhflow-cnf", MODEL]
    detail = http.get(f"/v1/models/{MODEL}").json()
    assert detail["versions"] == ["1"] and detail["ready"] is True
    assert detail["joint_names"] == list(JOINT_NAMES_15)
    assert detail["sampling"] == {"prior_temperature": 1.0, "grasp_temperature": 1.0}
    assert detail["limits"]["max_points"] == 100_000 and detail["limits"]["max_samples"] == 1000
    assert set(detail["scores"]) == {
        "evaluator_success_prob",
        "grasp_log_likelihood",
        "view_certainty",
        "score",
        "view_rank",
    }
    assert detail["view_ranker"] is False
    assert http.get(f"/v1/models/{MODEL}/versions/1").status_code == 200
    assert_error(http.get("/v1/models/nope"), 404, "model_not_found")
    assert_error(http.get(f"/v1/models/{MODEL}/versions/9"), 404, "model_not_found")


def test_oip_v2(http: httpx.Client) -> None:
    assert http.get("/v2/health/live").json() == {"live": True}
    assert http.get("/v2/health/ready").json() == {"ready": True}
    server = http.get("/v2").json()
    assert server["name"] == "ffhflow-service" and "extensions" in server
    meta = http.get(f"/v2/models/{MODEL}").json()
    assert meta["name"] == MODEL and meta["versions"] == ["1"]
    assert meta["inputs"] == [{"name": "points", "datatype": "FP32", "shape": [-1, 3]}]
    assert http.get(f"/v2/models/{MODEL}/versions/1").status_code == 200
    assert http.get(f"/v2/models/{MODEL}/ready").json() == {"name": MODEL, "ready": True}
    missing = http.get("/v2/models/nope")
    assert missing.status_code == 404 and isinstance(missing.json()["error"], str)


def test_metrics(http: httpx.Client, cloud: np.ndarray) -> None:
    http.post("/v1/grasps/generate", json=body(cloud, num_samples=10, top_k=2))
    http.post("/v1/grasps/generate", json={"points": [], "frame_id": "c"})
    text = http.get("/metrics").text
    assert 'grasp_requests_total{endpoint="generate",protocol="rest",status="200"}' in text
    assert 'grasp_requests_total{endpoint="generate",protocol="rest",status="400"}' in text
    assert "grasp_request_duration_seconds_bucket{" in text
    assert (
        f'grasp_stage_duration_seconds_count{{model="{MODEL}",stage="grasp_flow",version="1"}}'
        in text
    )
    for name in (
        "grasp_queue_duration_seconds",
        "grasp_batch_size",
        "grasp_requests_in_flight",
        "grasp_model_ready",
        "grasp_model_load_duration_seconds",
        "grasp_object_log_likelihood",
    ):
        assert f"# TYPE {name} " in text


def test_openapi_documents_the_api(http: httpx.Client) -> None:
    spec = http.get("/openapi.json").json()
    generate = spec["paths"]["/v1/grasps/generate"]["post"]
    assert set(generate["requestBody"]["content"]) == {
        "application/json",
        "application/octet-stream",
        "application/x-npy",
    }
    assert "GenerateGraspsRequest" in spec["components"]["schemas"]
    assert "Scene" in spec["components"]["schemas"]
    for path in ("/v1/grasps/evaluate", "/v1/validations", "/v1/models", "/v2/health/ready"):
        assert path in spec["paths"]
    assert http.get("/docs").status_code == 200


def test_validation_jobs(http: httpx.Client, cloud: np.ndarray) -> None:
    generated = http.post(
        "/v1/grasps/generate",
        json=body(
            cloud,
            num_samples=10,
            top_k=3,
            validation={
                "object": {"registered_id": "YcbMustardBottle"},
                "object_from_frame": np.eye(4).tolist(),
                "top_k": 2,
            },
        ),
    )
    assert generated.status_code == 200, generated.text
    job_id = generated.json()["validation_job_id"]
    assert job_id
    job = http.get(f"/v1/validations/{job_id}")
    assert job.status_code == 200
    assert job.json()["state"] == "queued" and job.json()["job_id"] == job_id

    grasp = generated.json()["grasps"][0]
    wire_grasps = [
        {
            "palm_pose": {
                "position": grasp["palm_pose"]["position"],
                "quaternion_xyzw": grasp["palm_pose"]["quaternion_xyzw"],
            },
            "joint_positions": grasp["joint_positions"],
        }
    ]
    submitted = http.post(
        "/v1/validations",
        json={
            "job_id": "val-test-1",
            "object": {"registered_id": "YcbMustardBottle"},
            "grasps": wire_grasps,
        },
    )
    assert submitted.status_code == 202, submitted.text
    assert submitted.headers["location"] == "/v1/validations/val-test-1"
    assert submitted.json()["state"] == "queued"
    assert_error(http.get("/v1/validations/unknown-job"), 404, "job_not_found")
    needs_frame = http.post(
        "/v1/grasps/generate",
        json=body(cloud, num_samples=5, top_k=2, validation={"object": {"registered_id": "x"}}),
    )
    assert_error(needs_frame, 400, "invalid_request", "object_from_frame")
    bad_object = http.post("/v1/validations", json={"object": {}, "grasps": wire_grasps})
    assert_error(bad_object, 400, "invalid_request", "object")


def test_validations_without_queue_answer_501(cloud: np.ndarray) -> None:
    registry = StaticRegistry([DeterministicPipeline()])
    with start_service(make_settings(grpc_port=None), registry) as running, running.http() as http:
        assert_error(http.get("/v1/validations/x"), 501, "not_installed")
        response = http.post(
            "/v1/grasps/generate",
            json=body(cloud, validation={"object": {"registered_id": "x"}}),
        )
        assert_error(response, 501, "not_installed", "validate")


@pytest.mark.parametrize(
    ("path", "method"),
    [("/v1/models", "get"), ("/v1/grasps/generate", "post"), ("/metrics", "get"), ("/v2", "get")],
)
def test_bearer_token_required_except_health(path: str, method: str) -> None:
    registry = StaticRegistry([DeterministicPipeline()])
    settings = make_settings(grpc_port=None, api_keys=API_KEY)
    with start_service(settings, registry) as running, running.http() as http:
        assert http.get("/v2/health/live").status_code == 200
        assert http.get("/v2/health/ready").status_code == 200
        denied = http.request(method, path, json={})
        assert denied.status_code == 401
        assert denied.headers["www-authenticate"].startswith("Bearer")
        wrong = http.request(method, path, json={}, headers={"authorization": "Bearer nope-nope"})
        assert wrong.status_code == 401
        allowed = http.request(
            method, path, json={}, headers={"authorization": f"Bearer {API_KEY}"}
        )
        assert allowed.status_code != 401


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_transports_never_import_each_other_and_schemas_are_leaves() -> None:
    protocol = Path(__file__).resolve().parents[2] / "service/protocol"
    for path in (protocol / "rest").rglob("*.py"):
        bad = {n for n in _imports(path) if n.startswith(("grpc", "service.protocol.grpc"))}
        assert not bad, (path, bad)
    for path in (protocol / "grpc").glob("*.py"):
        bad = {n for n in _imports(path) if n.startswith(("fastapi", "service.protocol.rest"))}
        assert not bad, (path, bad)
    assert not {n for n in _imports(protocol / "schemas.py") if n.startswith("service")}
