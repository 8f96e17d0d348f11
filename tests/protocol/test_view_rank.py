"""The view ranker on the wire: REST, gRPC and the SDK report the same ranker score of the
same grasps (``scores.view_rank``), the checked grasps first in decreasing score, nothing for
grasps in collision, for a model without a ranker or a request without the cloud; and
``/v1/models`` / ``ListModels`` say which versions have one."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from loadtests.targets import grasps_json
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from tests.fixtures import LVM_NAME, add_closing_version, add_synthetic_view_ranker, copy_store
from tests.protocol.conftest import Running, make_settings, start_service

pytest.importorskip("onnxruntime")

REQUEST = {"seed": 7, "num_samples": 120, "top_k": 120}
"""Every sample comes back: with the tiny model both collision-free and colliding ones."""


@pytest.fixture(scope="module")
def ranker_server(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    """The tiny lvm as version 1 (plain), 2 (a closing check, one finger, no reach test) and
    3 (2 plus a view ranker fitted on synthetic views)."""
    store = copy_store(tiny_store, tmp_path_factory.mktemp("view_rank") / "store")

    add_closing_version(store)
    add_synthetic_view_ranker(store / LVM_NAME / "2", store / LVM_NAME / "3")
    settings = make_settings(model_store=store, default_model=LVM_NAME, model_versions="all")
    with start_service(settings) as running:
        yield running


def _rest(running: Running, view: tuple, version: str, scene: bool | None = True) -> dict:
    """``scene``: True = plane and cloud, False = plane only, None = no scene."""
    cloud, point, normal = view
    body: dict = {
        "points": cloud.tolist(),
        "frame_id": "camera_optical",
        "model": {"name": LVM_NAME, "version": version},
        **REQUEST,
    }
    if scene is not None:
        body["scene"] = {"support_plane": {"point": point, "normal": normal}, "use_cloud": scene}
    with running.http() as client:
        response = client.post("/v1/grasps/generate", json=body)
    assert response.status_code == 200, response.text
    return response.json()


def _grpc(running: Running, view: tuple, version: str, scene: bool | None = True):
    cloud, point, normal = view
    request = pb.GenerateRequest(
        points=cloud.astype("<f4").tobytes(),
        frame_id="camera_optical",
        model=pb.ModelRef(name=LVM_NAME, version=version),
        **REQUEST,
    )
    if scene is not None:
        request.scene.CopyFrom(
            pb.Scene(support_plane=pb.SupportPlane(point=point, normal=normal), use_cloud=scene)
        )
    with running.grpc_channel() as channel:
        return pb_grpc.GraspServiceStub(channel).Generate(request)


def test_rest_serves_the_checked_grasps_first_in_decreasing_view_rank(ranker_server, view):
    body = _rest(ranker_server, view, "3")
    grasps = body["grasps"]
    assert "view_rank" in body["timings"]
    checked = [g["closing"]["checked"] for g in grasps]
    assert any(checked) and not all(checked), "the tiny model should give both kinds"
    count = sum(checked)
    assert checked == [True] * count + [False] * (len(grasps) - count)  # checked at the head
    ranks = [g["scores"]["view_rank"] for g in grasps]
    assert all(isinstance(r, float) for r in ranks[:count])
    assert all(r is None for r in ranks[count:])  # in collision: not ranked
    assert ranks[:count] == sorted(ranks[:count], reverse=True)
    assert len(set(ranks[:count])) > 1, "a ranker that scores every grasp alike proves nothing"
    for grasp in grasps:
        assert grasp["closing"]["checked"] == (not grasp["collision"]["in_collision"])
    # the ranker, not the closing rule, orders the checked grasps: version 2 serves the same
    # grasps in another order
    plain = _rest(ranker_server, view, "2")
    assert all(g["scores"]["view_rank"] is None for g in plain["grasps"])
    assert "view_rank" not in plain["timings"]
    positions = [g["palm_pose"]["position"] for g in grasps]
    before = [g["palm_pose"]["position"] for g in plain["grasps"]]
    assert sorted(positions) == sorted(before) and positions[:count] != before[:count]


def test_grpc_sends_the_same_view_rank_and_leaves_it_unset_where_rest_has_null(ranker_server, view):
    rest = _rest(ranker_server, view, "3")["grasps"]
    reply = _grpc(ranker_server, view, "3")
    assert "view_rank" in reply.timings_ms
    assert len(reply.grasps) == len(rest)
    for mine, theirs in zip(reply.grasps, rest, strict=True):
        assert list(mine.palm_pose.position) == theirs["palm_pose"]["position"]
        want = theirs["scores"]["view_rank"]
        assert mine.scores.HasField("view_rank") == (want is not None)
        assert mine.scores.HasField("view_rank") == mine.closing.checked
        if want is not None:
            assert mine.scores.view_rank == pytest.approx(want, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize(
    ("version", "scene"),
    [("2", True), ("1", True), ("3", None), ("3", False)],
    ids=["no-ranker", "no-closing-check", "no-scene", "scene-without-cloud"],
)
def test_no_view_rank_without_a_ranker_or_the_cloud(ranker_server, view, version, scene):
    rest = _rest(ranker_server, view, version, scene)
    assert rest["grasps"] and all(g["scores"]["view_rank"] is None for g in rest["grasps"])
    assert "view_rank" not in rest["timings"]
    reply = _grpc(ranker_server, view, version, scene)
    assert reply.grasps and not any(g.scores.HasField("view_rank") for g in reply.grasps)
    assert "view_rank" not in reply.timings_ms
    if version == "3" and scene is None:
        # without a scene: the score order, as any model without a closing check serves it
        scores = [g["scores"]["score"] for g in rest["grasps"]]
        assert scores == sorted(scores, reverse=True)


def test_evaluate_reports_no_view_rank(ranker_server, view):
    cloud, point, normal = view
    grasps = _rest(ranker_server, view, "3")["grasps"][:10]
    body = {
        "points": cloud.tolist(),
        "frame_id": "camera_optical",
        "model": {"name": LVM_NAME, "version": "3"},
        "scene": {"support_plane": {"point": point, "normal": normal}},
        "grasps": grasps_json(grasps),
    }
    with ranker_server.http() as client:
        response = client.post("/v1/grasps/evaluate", json=body)
    assert response.status_code == 200, response.text
    answer = response.json()
    assert all("view_rank" not in r["scores"] for r in answer["results"])
    assert "view_rank" not in answer["timings"] and "closing" in answer["timings"]


def test_the_model_list_says_which_versions_have_a_view_ranker(ranker_server):
    with ranker_server.http() as client:
        models = client.get("/v1/models").json()["models"]
        detail = client.get(f"/v1/models/{LVM_NAME}/versions/3").json()
    flags = {m["version"]: m["view_ranker"] for m in models if m["name"] == LVM_NAME}
    assert flags == {"1": False, "2": False, "3": True}
    assert detail["view_ranker"] is True
    assert "view_rank" in detail["scores"] and "view ranker" in detail["scores"]["view_rank"]
    with ranker_server.grpc_channel() as channel:
        reply = pb_grpc.GraspServiceStub(channel).ListModels(pb.ListModelsRequest())
    assert {m.version: m.view_ranker for m in reply.models if m.name == LVM_NAME} == flags
    assert all("view_rank" in m.scores for m in reply.models)


def test_the_sdk_parses_the_view_rank_and_the_flag(ranker_server, view):
    from ffhflow_client import GraspClient, GrpcGraspClient, Scene

    cloud, point, normal = view
    options = {**REQUEST, "scene": Scene(support_plane=(point, normal))}
    ask = {"frame_id": "camera_optical", "model": LVM_NAME}
    assert ranker_server.grpc_target is not None
    with (
        GraspClient(ranker_server.http_url) as rest,
        GrpcGraspClient(ranker_server.grpc_target) as grpc_client,
    ):
        over_rest = rest.generate(cloud, model_version="3", **ask, **options)
        over_grpc = grpc_client.generate(cloud, model_version="3", **ask, **options)
        plain = rest.generate(cloud, model_version="2", **ask, **options)
        no_scene = grpc_client.generate(cloud, model_version="3", **ask, **REQUEST)
        flags_rest = {m.version: m.view_ranker for m in rest.list_models() if m.name == LVM_NAME}
        flags_grpc = {
            m.version: m.view_ranker for m in grpc_client.list_models() if m.name == LVM_NAME
        }
        detail = grpc_client.get_model(LVM_NAME, "3")
    assert flags_rest == flags_grpc == {"1": False, "2": False, "3": True}
    assert detail.view_ranker is True and "view_rank" in detail.scores
    wire = _rest(ranker_server, view, "3")["grasps"]
    assert len(over_rest.grasps) == len(over_grpc.grasps) == len(wire)
    for a, b, g in zip(over_rest.grasps, over_grpc.grasps, wire, strict=True):
        assert a.closing is not None and b.closing is not None
        assert (a.scores.view_rank is None) == (not a.closing.checked)
        assert a.scores.view_rank == g["scores"]["view_rank"]
        if a.scores.view_rank is None:
            assert b.scores.view_rank is None
        else:
            assert b.scores.view_rank == pytest.approx(a.scores.view_rank, rel=1e-12, abs=1e-12)
    ranked = over_rest.scores("view_rank")  # NaN where None
    count = sum(1 for g in over_rest.grasps if g.scores.view_rank is not None)
    assert 0 < count < len(ranked)
    assert list(ranked[:count]) == sorted(ranked[:count], reverse=True)
    assert all(g.scores.view_rank is None for g in plain.grasps)
    assert all(g.scores.view_rank is None for g in no_scene.grasps)
    assert over_rest.to_dict()["grasps"][0]["scores"]["view_rank"] is not None
