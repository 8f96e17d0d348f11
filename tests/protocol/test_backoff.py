"""The back-off on the wire: REST, gRPC and the SDK report the same ``collision.backoff_m``
of the same (moved) grasps, 0 for a model without one, and ``/v1/models`` / ``ListModels``
say which versions back off and how far."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.evaluation.manifest_edit import derive_version
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from tests.fixtures import LVM_NAME, add_synthetic_view_ranker, copy_store
from tests.protocol.conftest import Running, make_settings, start_service

pytest.importorskip("onnxruntime")

REQUEST = {"seed": 7, "num_samples": 120, "top_k": 120}
STEP_M, MAX_M = 0.005, 0.03


def _add_backoff(store: Path, source: str, target: str) -> None:
    def edit(data: dict[str, Any]) -> None:
        data["ranking"]["backoff"] = {"step_m": STEP_M, "max_m": MAX_M}

    derive_version(
        store / LVM_NAME / source, store / LVM_NAME / target, edit, changed="ranking.backoff"
    )


@pytest.fixture(scope="module")
def backoff_server(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    """The tiny lvm as version 1 (plain), 2 (1 backing off), 3 (a closing check), 4 (3 plus a
    view ranker), 5 (4 backing off: the served order's path) and 7 (3 plus a ranker of feature
    set 3, which reads the back-off, backing off)."""
    store = copy_store(tiny_store, tmp_path_factory.mktemp("backoff") / "store")
    _add_backoff(store, "1", "2")
    derive_version(
        store / LVM_NAME / "1",
        store / LVM_NAME / "3",
        lambda data: data["ranking"].update(closing={"min_fingers": 1, "reach_margin_m": None}),
        changed="ranking.closing",
    )
    add_synthetic_view_ranker(store / LVM_NAME / "3", store / LVM_NAME / "4")
    _add_backoff(store, "4", "5")
    add_synthetic_view_ranker(store / LVM_NAME / "3", store / LVM_NAME / "6", version=3)
    _add_backoff(store, "6", "7")
    settings = make_settings(model_store=store, default_model=LVM_NAME, model_versions="all")
    with start_service(settings) as running:
        yield running


def _rest(running: Running, view: tuple, version: str) -> list[dict]:
    cloud, point, normal = view
    body = {
        "points": cloud.tolist(),
        "frame_id": "camera_optical",
        "model": {"name": LVM_NAME, "version": version},
        "scene": {"support_plane": {"point": point, "normal": normal}, "use_cloud": True},
        **REQUEST,
    }
    with running.http() as client:
        response = client.post("/v1/grasps/generate", json=body)
    assert response.status_code == 200, response.text
    grasps: list[dict] = response.json()["grasps"]
    return grasps


def _grpc(running: Running, view: tuple, version: str):
    cloud, point, normal = view
    request = pb.GenerateRequest(
        points=cloud.astype("<f4").tobytes(),
        frame_id="camera_optical",
        model=pb.ModelRef(name=LVM_NAME, version=version),
        scene=pb.Scene(support_plane=pb.SupportPlane(point=point, normal=normal), use_cloud=True),
        **REQUEST,
    )
    with running.grpc_channel() as channel:
        return pb_grpc.GraspServiceStub(channel).Generate(request)


@pytest.mark.parametrize(
    "version", ["2", "5", "7"], ids=["score-order", "view-ranker", "ranker-reads-backoff"]
)
def test_backed_off_grasps_are_free_and_say_how_far_they_moved(backoff_server, view, version):
    grasps = _rest(backoff_server, view, version)
    distance = np.array([g["collision"]["backoff_m"] for g in grasps])
    moved = distance > 0
    assert moved.any(), "the tiny model's colliding samples should be backed off"
    assert distance.max() <= MAX_M + 1e-12
    np.testing.assert_allclose(distance / STEP_M, np.round(distance / STEP_M), atol=1e-9)
    for grasp in np.array(grasps, dtype=object)[moved]:
        assert grasp["collision"]["in_collision"] is False and grasp["collision"]["links"] == []
    if version != "2":  # the freed grasps are checked and ranked like any free one
        assert all(g["closing"]["checked"] for g in np.array(grasps, dtype=object)[moved])
        assert all(
            isinstance(g["scores"]["view_rank"], float) for g in grasps if g["closing"]["checked"]
        )
    plain = _rest(backoff_server, view, {"2": "1", "5": "4", "7": "6"}[version])
    assert all(g["collision"]["backoff_m"] == 0.0 for g in plain)
    free_plain = sum(not g["collision"]["in_collision"] for g in plain)
    free = sum(not g["collision"]["in_collision"] for g in grasps)
    assert free == free_plain + int(moved.sum())


def test_grpc_sends_the_same_backoff_as_rest(backoff_server, view):
    rest = _rest(backoff_server, view, "5")
    reply = _grpc(backoff_server, view, "5")
    assert len(reply.grasps) == len(rest)
    for mine, theirs in zip(reply.grasps, rest, strict=True):
        assert list(mine.palm_pose.position) == theirs["palm_pose"]["position"]
        assert mine.collision.backoff_m == theirs["collision"]["backoff_m"]
        assert mine.collision.in_collision == theirs["collision"]["in_collision"]


def test_the_model_list_and_the_sdk_say_which_versions_back_off(backoff_server, view):
    from ffhflow_client import GraspClient, GrpcGraspClient, Scene

    with backoff_server.http() as client:
        models = client.get("/v1/models").json()["models"]
    blocks = {m["version"]: m["backoff"] for m in models if m["name"] == LVM_NAME}
    rule = {"step_m": STEP_M, "max_m": MAX_M}
    assert blocks == {"1": None, "2": rule, "3": None, "4": None, "5": rule, "6": None, "7": rule}
    with backoff_server.grpc_channel() as channel:
        reply = pb_grpc.GraspServiceStub(channel).ListModels(pb.ListModelsRequest())
    wire = {m.version: (m.backoff_step_m, m.backoff_max_m) for m in reply.models}
    none, rule_pair = (0.0, 0.0), (STEP_M, MAX_M)
    assert wire == {
        "1": none, "2": rule_pair, "3": none, "4": none, "5": rule_pair, "6": none, "7": rule_pair
    }  # fmt: skip
    cloud, point, normal = view
    options = {**REQUEST, "scene": Scene(support_plane=(point, normal))}
    ask = {"frame_id": "camera_optical", "model": LVM_NAME, "model_version": "5"}
    assert backoff_server.grpc_target is not None
    with (
        GraspClient(backoff_server.http_url) as rest,
        GrpcGraspClient(backoff_server.grpc_target) as grpc_client,
    ):
        over_rest = rest.generate(cloud, **ask, **options)
        over_grpc = grpc_client.generate(cloud, **ask, **options)
        limits = {m.version: m.backoff_max_m for m in rest.list_models() if m.name == LVM_NAME}
        detail = grpc_client.get_model(LVM_NAME, "2")
    assert limits == {"1": 0.0, "2": MAX_M, "3": 0.0, "4": 0.0, "5": MAX_M, "6": 0.0, "7": MAX_M}
    assert detail.backoff_max_m == MAX_M
    wire_grasps = _rest(backoff_server, view, "5")
    for a, b, g in zip(over_rest.grasps, over_grpc.grasps, wire_grasps, strict=True):
        assert a.collision is not None and b.collision is not None
        assert a.collision.backoff_m == b.collision.backoff_m == g["collision"]["backoff_m"]
    assert any(g.collision is not None and g.collision.backoff_m > 0 for g in over_rest.grasps)
