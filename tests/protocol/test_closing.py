"""The closing check on the wire: REST, gRPC and the SDK report the same check of the same
grasps, preferred grasps first from generate, in the caller's order from evaluate, and nothing
when the model or the scene has none."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from tests.fixtures import LVM_NAME, add_closing_version, copy_store
from tests.protocol.conftest import Running, make_settings, start_service

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def closing_server(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    """The tiny lvm as version 2 with a closing check (one finger, no reach test) beside 1."""
    store = copy_store(tiny_store, tmp_path_factory.mktemp("closing") / "store")

    add_closing_version(store)
    settings = make_settings(model_store=store, default_model=LVM_NAME, model_versions="all")
    with start_service(settings) as running:
        yield running


def _rest(
    running: Running, view: tuple, version: str, use_cloud: bool = True, **extra: object
) -> dict:
    cloud, point, normal = view
    body = {
        "points": cloud.tolist(),
        "frame_id": "camera_optical",
        "seed": 7,
        "num_samples": 120,
        "top_k": 120,
        "model": {"name": LVM_NAME, "version": version},
        "scene": {
            "support_plane": {"point": point, "normal": normal},
            "use_cloud": use_cloud,
        },
        **extra,
    }
    with running.http() as client:
        response = client.post("/v1/grasps/generate", json=body)
    assert response.status_code == 200, response.text
    return response.json()


def test_rest_and_grpc_report_the_same_closing_check(closing_server, view):
    rest = _rest(closing_server, view, "2")
    cloud, point, normal = view
    checks = [g["closing"] for g in rest["grasps"]]
    assert all(c is not None for c in checks)
    preferred = [c["preferred"] for c in checks]
    assert any(preferred) and not all(preferred), "the tiny model should give both kinds"
    assert preferred == sorted(preferred, reverse=True)  # preferred grasps come first
    for grasp, check in zip(rest["grasps"], checks, strict=True):
        assert check["checked"] == (not grasp["collision"]["in_collision"])
        assert check["preferred"] == (check["checked"] and len(check["fingers"]) >= 1)
        assert set(check["fingers"]) <= {"Thumb", "Index", "Middle", "Ring", "Little"}
        above = check["grasp_centre_above_top_m"]
        assert (above is None) == (not check["checked"])
    with closing_server.grpc_channel() as channel:
        reply = pb_grpc.GraspServiceStub(channel).Generate(
            pb.GenerateRequest(
                points=cloud.astype("<f4").tobytes(),
                frame_id="camera_optical",
                seed=7,
                num_samples=120,
                top_k=120,
                model=pb.ModelRef(name=LVM_NAME, version="2"),
                scene=pb.Scene(support_plane=pb.SupportPlane(point=point, normal=normal)),
            )
        )
    assert len(reply.grasps) == len(rest["grasps"])
    for mine, theirs in zip(reply.grasps, rest["grasps"], strict=True):
        assert list(mine.palm_pose.position) == theirs["palm_pose"]["position"]
        assert mine.HasField("closing")
        check = theirs["closing"]
        assert (mine.closing.checked, mine.closing.preferred) == (
            check["checked"],
            check["preferred"],
        )
        assert list(mine.closing.fingers) == check["fingers"]
        above = mine.closing.grasp_centre_above_top_m
        if check["grasp_centre_above_top_m"] is None:
            assert math.isnan(above)
        else:
            assert above == pytest.approx(check["grasp_centre_above_top_m"])


def test_no_closing_check_without_the_rule_or_the_cloud(closing_server, view):
    assert all(g["closing"] is None for g in _rest(closing_server, view, "1")["grasps"])
    assert all(
        g["closing"] is None for g in _rest(closing_server, view, "2", use_cloud=False)["grasps"]
    )


def test_the_sdk_parses_the_closing_check(closing_server, view):
    from ffhflow_client import GraspClient, GrpcGraspClient, Scene

    cloud, point, normal = view
    scene = Scene(support_plane=(point, normal))
    options = {"seed": 7, "num_samples": 120, "top_k": 120, "scene": scene}
    with GraspClient(closing_server.http_url) as rest:
        over_rest = rest.generate(
            cloud, frame_id="camera_optical", model=LVM_NAME, model_version="2", **options
        )
    assert closing_server.grpc_target is not None
    with GrpcGraspClient(closing_server.grpc_target) as client:
        over_grpc = client.generate(
            cloud, frame_id="camera_optical", model=LVM_NAME, model_version="2", **options
        )
    for a, b in zip(over_rest.grasps, over_grpc.grasps, strict=True):
        assert a.closing is not None and b.closing is not None
        assert a.closing.fingers == b.closing.fingers and a.closing.preferred == b.closing.preferred
        assert a.closing.checked == b.closing.checked
    assert [g.closing.preferred for g in over_rest.grasps if g.closing] == sorted(
        (g.closing.preferred for g in over_rest.grasps if g.closing), reverse=True
    )


def test_the_model_list_names_each_versions_closing_rule(closing_server):
    with closing_server.http() as client:
        models = client.get("/v1/models").json()["models"]
    rules = {m["version"]: m["closing"] for m in models if m["name"] == LVM_NAME}
    assert rules == {"1": None, "2": {"min_fingers": 1, "reach_margin_m": None}}


# --------------------------------------------------------------------------- evaluate


def _rest_evaluate(
    running: Running, view: tuple, grasps: list[dict], version: str, scene: bool | None = True
) -> dict:
    """``scene``: True = plane and cloud, False = plane only, None = no scene."""
    cloud, point, normal = view
    body: dict = {
        "points": cloud.tolist(),
        "frame_id": "camera_optical",
        "model": {"name": LVM_NAME, "version": version},
        "grasps": grasps,
    }
    if scene is not None:
        body["scene"] = {"support_plane": {"point": point, "normal": normal}, "use_cloud": scene}
    with running.http() as client:
        response = client.post("/v1/grasps/evaluate", json=body)
    assert response.status_code == 200, response.text
    return response.json()


@pytest.fixture(scope="module")
def generated(closing_server, view) -> dict:
    """Version 2's generate answer, with exact 4x4 poses to send back."""
    return _rest(closing_server, view, "2", include_matrix=True)


def _reversed_inputs(generated: dict) -> list[dict]:
    """Generate's grasps as evaluate inputs, last first (its preferred grasps last)."""
    return [
        {"palm_pose": {"matrix": g["palm_pose"]["matrix"]}, "joint_positions": g["joint_positions"]}
        for g in reversed(generated["grasps"])
    ]


def test_rest_and_grpc_evaluate_report_generates_closing_check_in_the_callers_order(
    closing_server, view, generated
):
    inputs = _reversed_inputs(generated)
    expected = [g["closing"] for g in reversed(generated["grasps"])]
    assert all(c is not None for c in expected)
    rest = _rest_evaluate(closing_server, view, inputs, "2")
    assert [r["index"] for r in rest["results"]] == list(range(len(inputs)))
    checks = [r["closing"] for r in rest["results"]]
    # the same grasps' check, in the order they were sent
    height = "grasp_centre_above_top_m"
    for check, want in zip(checks, expected, strict=True):
        assert {**check, height: None} == {**want, height: None}
        if want[height] is None:
            assert check[height] is None
        else:
            assert check[height] == pytest.approx(want[height], rel=0, abs=1e-12)
    preferred = [c["preferred"] for c in checks]
    assert any(preferred) and preferred != sorted(preferred, reverse=True), "not reordered"
    for result, check in zip(rest["results"], checks, strict=True):
        assert check["checked"] == (not result["collision"]["in_collision"])
    assert "closing" in rest["timings"]
    reply = _grpc_evaluate(closing_server, view, inputs, use_cloud=True)
    assert len(reply.results) == len(checks)
    for mine, check in zip(reply.results, checks, strict=True):
        assert mine.HasField("closing")
        assert (mine.closing.checked, mine.closing.preferred) == (
            check["checked"],
            check["preferred"],
        )
        assert list(mine.closing.fingers) == check["fingers"]
        above = mine.closing.grasp_centre_above_top_m
        if check["grasp_centre_above_top_m"] is None:
            assert math.isnan(above)
        else:
            assert above == pytest.approx(check["grasp_centre_above_top_m"])


def _grpc_evaluate(running: Running, view: tuple, inputs: list, *, use_cloud: bool):
    """gRPC Evaluate of REST-shaped ``inputs`` on version 2, with the table as the scene."""
    cloud, point, normal = view
    with running.grpc_channel() as channel:
        return pb_grpc.GraspServiceStub(channel).Evaluate(
            pb.EvaluateRequest(
                points=cloud.astype("<f4").tobytes(),
                frame_id="camera_optical",
                model=pb.ModelRef(name=LVM_NAME, version="2"),
                scene=pb.Scene(
                    support_plane=pb.SupportPlane(point=point, normal=normal), use_cloud=use_cloud
                ),
                grasps=[
                    pb.GraspIn(
                        matrix=[v for row in g["palm_pose"]["matrix"] for v in row],
                        joint_positions=g["joint_positions"],
                    )
                    for g in inputs
                ],
            )
        )


def test_evaluate_reports_no_closing_check_without_the_rule_the_scene_or_the_cloud(
    closing_server, view, generated
):
    inputs = _reversed_inputs(generated)[:10]
    for version, scene in (("1", True), ("2", None), ("2", False)):
        results = _rest_evaluate(closing_server, view, inputs, version, scene)["results"]
        assert all(r["closing"] is None for r in results), (version, scene)
    reply = _grpc_evaluate(closing_server, view, inputs, use_cloud=False)
    assert len(reply.results) == len(inputs)
    assert not any(r.HasField("closing") for r in reply.results)


def test_the_sdk_parses_evaluates_closing_check(closing_server, view, generated):
    from ffhflow_client import GraspClient, GraspInput, GrpcGraspClient, Scene
    from ffhflow_client.types import ClosingCheck

    cloud, point, normal = view
    grasps = generated["grasps"][::-1]
    inputs = GraspInput.from_arrays(
        [g["palm_pose"]["matrix"] for g in grasps], [g["joint_positions"] for g in grasps]
    )
    options = {
        "model": LVM_NAME,
        "model_version": "2",
        "scene": Scene(support_plane=(point, normal)),
    }
    with GraspClient(closing_server.http_url) as rest:
        over_rest = rest.evaluate(cloud, inputs, frame_id="camera_optical", **options)
        plain = rest.evaluate(
            cloud, inputs[:5], frame_id="camera_optical", model=LVM_NAME, model_version="2"
        )
    assert closing_server.grpc_target is not None
    with GrpcGraspClient(closing_server.grpc_target) as client:
        over_grpc = client.evaluate(cloud, inputs, frame_id="camera_optical", **options)
    assert all(r.closing is None for r in plain.results)
    assert len(over_rest.results) == len(over_grpc.results) == len(grasps)
    for a, b, g in zip(over_rest.results, over_grpc.results, grasps, strict=True):
        assert isinstance(a.closing, ClosingCheck) and isinstance(b.closing, ClosingCheck)
        assert a.closing == b.closing  # NaN never reaches it: unknown heights are None
        wire = g["closing"]
        assert a.closing.fingers == tuple(wire["fingers"])
        assert (a.closing.checked, a.closing.preferred) == (wire["checked"], wire["preferred"])
        if wire["grasp_centre_above_top_m"] is None:
            assert a.closing.grasp_centre_above_top_m is None
        else:
            assert a.closing.grasp_centre_above_top_m == pytest.approx(
                wire["grasp_centre_above_top_m"]
            )
    assert over_rest.to_dict()["results"][0]["closing"] is not None
