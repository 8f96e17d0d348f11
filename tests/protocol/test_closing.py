"""The closing check on the wire: REST, gRPC and the SDK report the same check of the same
grasps, preferred grasps first, and nothing when the model or the scene has none."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from tests.fixtures import LVM_NAME, copy_store, mustard_view
from tests.protocol.conftest import Running, make_settings, start_service

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def view(ycb_dir):
    """The mustard bottle's rendered view: cloud and table plane, in the camera frame."""
    rendered = mustard_view(ycb_dir)
    point, normal = rendered["table"]
    return rendered["points"], point.tolist(), normal.tolist()


@pytest.fixture(scope="module")
def closing_server(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    """The tiny lvm as version 2 with a closing check (one finger, no reach test) beside 1."""
    from service.evaluation.manifest_edit import derive_version

    store = copy_store(tiny_store, tmp_path_factory.mktemp("closing") / "store")

    def edit(data: dict) -> None:
        data["ranking"]["closing"] = {"min_fingers": 1, "reach_margin_m": None}

    derive_version(store / LVM_NAME / "1", store / LVM_NAME / "2", edit, changed="ranking.closing")
    settings = make_settings(model_store=store, default_model=LVM_NAME, model_versions="all")
    with start_service(settings) as running:
        yield running


def _rest(running: Running, view: tuple, version: str, use_cloud: bool = True) -> dict:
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
            cloud, frame_id="camera_optical", model=LVM_NAME, version="2", **options
        )
    assert closing_server.grpc_target is not None
    with GrpcGraspClient(closing_server.grpc_target) as client:
        over_grpc = client.generate(
            cloud, frame_id="camera_optical", model=LVM_NAME, version="2", **options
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
