"""The shape bank on the wire: REST, gRPC and the SDK report the same shape novelty of the
same cloud (``object.shape_distance_m``, ``shape_percentile``, ``ood_source``) for generate and
evaluate; a familiar sphere is not flagged, a long thin bar is; versions without a bank leave
the fields null (gRPC: unset) and say what set the flag instead; ``/v1/models`` and
``ListModels`` say which versions have a bank, and ``/v1/models`` publishes its curve."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from loadtests.targets import grasps_json
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from tests.fixtures import LVM_NAME, add_shape_bank_version, box_cloud, copy_store, sphere_cloud
from tests.protocol.conftest import Running, make_settings, start_service

pytest.importorskip("onnxruntime")

REQUEST = {"seed": 3, "num_samples": 20, "top_k": 5}
SPHERE = sphere_cloud(radius=0.045, seed=99)
"""Familiar: the bank holds spheres of radius 3-6 cm."""
BAR = box_cloud((0.12, 0.01, 0.01))
"""Novel: a 24 cm long, 2 cm thick bar."""
CURVE_PERCENTILES = [1.0, 5.0, 10.0, 25.0, 50.0, 75.0, 90.0, 95.0, 99.0]
OBJECT_KEYS = {
    "prior_log_likelihood",
    "ood_percentile",
    "out_of_distribution",
    "shape_distance_m",
    "shape_percentile",
    "ood_source",
}


def _measured_prior_curve(source: Path, target: Path) -> Path:
    """Version ``target``: ``source`` with a measured Prior Flow curve far above anything the
    tiny model gives, so every object falls at percentile 0 and is flagged by the Prior Flow
    (below its 5th percentile)."""
    from service.evaluation.manifest_edit import derive_version

    def edit(data: dict[str, Any]) -> None:
        block = data["uncertainty"]
        block.update(
            placeholder=False,
            percentiles=CURVE_PERCENTILES,
            object_log_prob=[1000.0 + i for i in range(len(CURVE_PERCENTILES))],
            view_log_prob=None,
            ood_threshold_percentile=5.0,
        )

    derive_version(source, target, edit, changed="uncertainty")
    return target


@pytest.fixture(scope="module")
def banked_store(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny lvm as version 1 (placeholder calibration, no bank), 2 (1 plus a shape bank of
    spheres), 3 (1 with a measured Prior Flow curve that flags everything) and 4 (3 plus the
    bank)."""
    store = copy_store(tiny_store, tmp_path_factory.mktemp("shape_bank") / "store")
    versions = store / LVM_NAME
    add_shape_bank_version(versions / "1", versions / "2")
    _measured_prior_curve(versions / "1", versions / "3")
    add_shape_bank_version(versions / "3", versions / "4")
    return store


@pytest.fixture(scope="module")
def bank_server(banked_store: Path) -> Iterator[Running]:
    settings = make_settings(model_store=banked_store, default_model=LVM_NAME, model_versions="all")
    with start_service(settings) as running:
        yield running


def _bank_entry(store: Path, version: str) -> dict[str, Any]:
    manifest = json.loads((store / LVM_NAME / version / "manifest.json").read_text())
    entry: dict[str, Any] = manifest["uncertainty"]["shape_bank"]
    return entry


def _rest(running: Running, points: np.ndarray, version: str) -> dict[str, Any]:
    body = {
        "points": points.tolist(),
        "frame_id": "camera_optical",
        "model": {"name": LVM_NAME, "version": version},
        **REQUEST,
    }
    with running.http() as client:
        response = client.post("/v1/grasps/generate", json=body)
    assert response.status_code == 200, response.text
    answer: dict[str, Any] = response.json()
    return answer


def _grpc(running: Running, points: np.ndarray, version: str) -> pb.GenerateResponse:
    request = pb.GenerateRequest(
        points=points.astype("<f4").tobytes(),
        frame_id="camera_optical",
        model=pb.ModelRef(name=LVM_NAME, version=version),
        **REQUEST,
    )
    with running.grpc_channel() as channel:
        return pb_grpc.GraspServiceStub(channel).Generate(request)


def _evaluate_body(points: np.ndarray, version: str, grasps: list[dict[str, Any]]) -> dict:
    return {
        "points": points.tolist(),
        "frame_id": "camera_optical",
        "model": {"name": LVM_NAME, "version": version},
        "grasps": grasps_json(grasps),
    }


def test_rest_flags_the_bar_and_not_the_sphere(bank_server, banked_store):
    curve = _bank_entry(banked_store, "2")["distance_m"]
    sphere, bar = _rest(bank_server, SPHERE, "2"), _rest(bank_server, BAR, "2")
    for answer in (sphere, bar):
        assert set(answer["object"]) == OBJECT_KEYS
        assert answer["object"]["ood_source"] == "shape_bank"
        assert "novelty" in answer["timings"]
        # the Prior Flow's number is still reported beside the bank's
        assert isinstance(answer["object"]["prior_log_likelihood"], float)
    familiar, novel = sphere["object"], bar["object"]
    assert familiar["out_of_distribution"] is False
    assert 0.0 < familiar["shape_distance_m"] < curve[-1]  # nearer than the farthest familiar
    assert 0.0 <= familiar["shape_percentile"] < 95.0
    assert novel["out_of_distribution"] is True
    assert novel["shape_distance_m"] > curve[-1] > 0.0
    assert novel["shape_percentile"] == 100.0
    assert novel["shape_distance_m"] > 1.2 * familiar["shape_distance_m"]


def test_grpc_sends_the_same_shape_novelty_as_rest(bank_server):
    for points in (SPHERE, BAR):
        rest = _rest(bank_server, points, "2")["object"]
        reply = _grpc(bank_server, points, "2")
        mine = reply.object
        assert mine.HasField("shape_distance_m") and mine.HasField("shape_percentile")
        assert mine.shape_distance_m == pytest.approx(rest["shape_distance_m"], rel=1e-12)
        assert mine.shape_percentile == pytest.approx(rest["shape_percentile"], abs=1e-9)
        assert mine.ood_source == rest["ood_source"] == "shape_bank"
        assert mine.out_of_distribution == rest["out_of_distribution"]
        assert "novelty" in reply.timings_ms
    assert _grpc(bank_server, BAR, "2").object.out_of_distribution is True
    assert _grpc(bank_server, SPHERE, "2").object.out_of_distribution is False


@pytest.mark.parametrize(
    ("version", "source", "flagged"),
    [("1", "none", False), ("3", "prior_flow", True)],
    ids=["placeholder-calibration", "measured-prior-curve"],
)
def test_without_a_bank_the_shape_fields_are_null(bank_server, version, source, flagged):
    rest = _rest(bank_server, BAR, version)
    obj = rest["object"]
    assert set(obj) == OBJECT_KEYS
    assert obj["shape_distance_m"] is None and obj["shape_percentile"] is None
    assert obj["ood_source"] == source
    assert obj["out_of_distribution"] is flagged  # the bar, novel or not: no bank to tell
    assert obj["ood_percentile"] == (0.0 if flagged else None)
    assert "novelty" not in rest["timings"]
    reply = _grpc(bank_server, BAR, version)
    assert not reply.object.HasField("shape_distance_m")
    assert not reply.object.HasField("shape_percentile")
    assert reply.object.ood_source == source
    assert reply.object.out_of_distribution is flagged
    assert "novelty" not in reply.timings_ms


def test_the_bank_sets_the_flag_over_the_prior_flow(bank_server):
    """Version 3's Prior Flow curve flags the familiar sphere; version 4 (3 plus the bank)
    does not, yet still reports the Prior Flow's percentile."""
    prior = _rest(bank_server, SPHERE, "3")["object"]
    banked = _rest(bank_server, SPHERE, "4")["object"]
    assert prior["ood_source"] == "prior_flow" and prior["out_of_distribution"] is True
    assert banked["ood_source"] == "shape_bank" and banked["out_of_distribution"] is False
    assert banked["ood_percentile"] == prior["ood_percentile"] == 0.0
    assert banked["prior_log_likelihood"] == prior["prior_log_likelihood"]
    assert banked["shape_percentile"] < 95.0
    # the bank's reading of the bar does not depend on the Prior Flow's curve
    assert _rest(bank_server, BAR, "4")["object"] == {
        **_rest(bank_server, BAR, "2")["object"],
        "ood_percentile": 0.0,
    }


def test_evaluate_carries_the_shape_fields(bank_server):
    grasps = _rest(bank_server, BAR, "2")["grasps"][:3]
    answers = {}
    with bank_server.http() as client:
        for name, points, version in (("bar", BAR, "2"), ("sphere", SPHERE, "2"), ("v1", BAR, "1")):
            response = client.post(
                "/v1/grasps/evaluate", json=_evaluate_body(points, version, grasps)
            )
            assert response.status_code == 200, response.text
            answers[name] = response.json()
    bar, sphere, plain = (answers[k]["object"] for k in ("bar", "sphere", "v1"))
    generated = _rest(bank_server, BAR, "2")["object"]
    assert bar["ood_source"] == "shape_bank" and bar["out_of_distribution"] is True
    assert bar["shape_percentile"] == 100.0
    # the same cloud, the same distance as generate's
    assert bar["shape_distance_m"] == pytest.approx(generated["shape_distance_m"], rel=1e-12)
    assert sphere["ood_source"] == "shape_bank" and sphere["out_of_distribution"] is False
    assert 0.0 < sphere["shape_distance_m"] < bar["shape_distance_m"]
    assert "novelty" in answers["bar"]["timings"]
    assert plain["shape_distance_m"] is None and plain["shape_percentile"] is None
    assert plain["ood_source"] == "none" and "novelty" not in answers["v1"]["timings"]
    # gRPC evaluate
    request = pb.EvaluateRequest(
        points=BAR.astype("<f4").tobytes(),
        frame_id="camera_optical",
        model=pb.ModelRef(name=LVM_NAME, version="2"),
        grasps=[
            pb.GraspIn(
                position=g["palm_pose"]["position"],
                quaternion_xyzw=g["palm_pose"]["quaternion_xyzw"],
                joint_positions=g["joint_positions"],
            )
            for g in grasps
        ],
    )
    with bank_server.grpc_channel() as channel:
        stub = pb_grpc.GraspServiceStub(channel)
        reply = stub.Evaluate(request)
        request.model.version = "1"
        unbanked = stub.Evaluate(request)
    assert reply.object.HasField("shape_distance_m")
    assert reply.object.shape_distance_m == pytest.approx(bar["shape_distance_m"], rel=1e-12)
    assert reply.object.shape_percentile == 100.0 and reply.object.out_of_distribution
    assert reply.object.ood_source == "shape_bank"
    assert not unbanked.object.HasField("shape_distance_m")
    assert not unbanked.object.HasField("shape_percentile")
    assert unbanked.object.ood_source == "none"


def test_the_model_list_says_which_versions_have_a_bank_and_its_curve(bank_server, banked_store):
    want = {"1": False, "2": True, "3": False, "4": True}
    with bank_server.http() as client:
        models = client.get("/v1/models").json()["models"]
        detail = client.get(f"/v1/models/{LVM_NAME}/versions/2").json()
    lvm = {m["version"]: m for m in models if m["name"] == LVM_NAME}
    assert {v: m["shape_bank"] for v, m in lvm.items()} == want
    assert detail["shape_bank"] is True
    for version, has_bank in want.items():
        calibration = lvm[version]["calibration"]
        if has_bank:
            entry = _bank_entry(banked_store, version)
            assert calibration["shape_percentiles"] == entry["percentiles"]
            assert calibration["shape_distance_m"] == entry["distance_m"]
            assert calibration["shape_ood_threshold_percentile"] == 95.0
            assert len(calibration["shape_percentiles"]) > 2
        else:
            assert calibration["shape_percentiles"] == []
            assert calibration["shape_distance_m"] == []
            assert calibration["shape_ood_threshold_percentile"] is None
    assert detail["calibration"] == lvm["2"]["calibration"]
    # the Prior Flow's curve is untouched by the bank
    assert lvm["4"]["calibration"]["object_log_prob"] == lvm["3"]["calibration"]["object_log_prob"]
    with bank_server.grpc_channel() as channel:
        reply = pb_grpc.GraspServiceStub(channel).ListModels(pb.ListModelsRequest())
    assert {m.version: m.shape_bank for m in reply.models if m.name == LVM_NAME} == want


def test_the_openapi_schema_documents_the_fields(bank_server):
    with bank_server.http() as client:
        schemas = client.get("/openapi.json").json()["components"]["schemas"]
    fields = schemas["ObjectUncertaintyOut"]["properties"]
    assert "[m]" in fields["shape_distance_m"]["description"]
    assert "higher = more novel" in fields["shape_percentile"]["description"]
    assert "shape_bank" in fields["ood_source"]["description"]
    assert "shape_bank" in schemas["ModelOut"]["properties"]
    assert "[m]" in schemas["CalibrationOut"]["properties"]["shape_distance_m"]["description"]


def test_the_sdk_parses_the_shape_fields_over_rest_and_grpc(bank_server):
    from ffhflow_client import GraspClient, GrpcGraspClient

    ask = {"frame_id": "camera_optical", "model": LVM_NAME, **REQUEST}
    wire = _rest(bank_server, BAR, "2")["object"]
    assert bank_server.grpc_target is not None
    with (
        GraspClient(bank_server.http_url) as rest,
        GrpcGraspClient(bank_server.grpc_target) as grpc_client,
    ):
        for client in (rest, grpc_client):
            bar = client.generate(BAR, model_version="2", **ask)
            sphere = client.generate(SPHERE, model_version="2", **ask)
            plain = client.generate(BAR, model_version="1", **ask)
            prior = client.generate(BAR, model_version="3", **ask)
            evaluated = client.evaluate(
                BAR, bar.grasps[:2], frame_id="camera_optical", model=LVM_NAME, model_version="2"
            )
            flags = {m.version: m.shape_bank for m in client.list_models() if m.name == LVM_NAME}
            detail = client.get_model(LVM_NAME, "4")
            assert bar.object.ood_source == "shape_bank" and bar.object.out_of_distribution
            assert bar.object.shape_percentile == 100.0
            assert bar.object.shape_distance_m == pytest.approx(wire["shape_distance_m"])
            assert sphere.object.ood_source == "shape_bank"
            assert not sphere.object.out_of_distribution
            assert sphere.object.shape_distance_m is not None
            assert sphere.object.shape_percentile is not None
            assert 0.0 < sphere.object.shape_distance_m < bar.object.shape_distance_m
            assert sphere.object.shape_percentile < 95.0
            assert plain.object.shape_distance_m is None
            assert plain.object.shape_percentile is None
            assert plain.object.ood_source == "none" and not plain.object.out_of_distribution
            assert prior.object.ood_source == "prior_flow" and prior.object.out_of_distribution
            assert prior.object.shape_distance_m is None
            assert evaluated.object.ood_source == "shape_bank"
            assert evaluated.object.shape_percentile == 100.0
            assert evaluated.object.out_of_distribution
            assert flags == {"1": False, "2": True, "3": False, "4": True}
            assert detail.shape_bank is True
            dumped = bar.to_dict()["object"]
            assert dumped["ood_source"] == "shape_bank"
            assert math.isfinite(dumped["shape_distance_m"])


def test_the_cli_prints_the_shape_percentile_and_the_flag_source(bank_server, tmp_path, capsys):
    from ffhflow_client.cli import main

    path = tmp_path / "bar.npy"
    np.save(path, BAR)
    common = ["--frame-id", "camera", "--seed", "3", "--num-samples", "8", "--top-k", "2"]
    common += ["--model", LVM_NAME, "--url", bank_server.http_url]
    assert main(["generate", str(path), *common, "--model-version", "2"]) == 0
    banked = capsys.readouterr().out
    assert "shape percentile 100.0" in banked
    assert "out_of_distribution True (by shape_bank)" in banked
    assert main(["generate", str(path), *common, "--model-version", "1"]) == 0
    plain = capsys.readouterr().out
    assert "shape percentile" not in plain
    assert "out_of_distribution False (by none)" in plain


def test_the_uncertainty_picture_draws_a_banked_answer(bank_server, tmp_path):
    pytest.importorskip("matplotlib")
    from ffhflow_client import GraspClient
    from ffhflow_client.pictures import draw_object_uncertainty

    with GraspClient(bank_server.http_url) as client:
        result = client.generate(BAR, frame_id="camera", model=LVM_NAME, model_version="2")
        info = client.get_model(LVM_NAME, "2")
    path = draw_object_uncertainty(result, info, tmp_path / "bar.png")
    assert path.stat().st_size > 10_000
