"""The cVAE baseline served over REST and gRPC: the scores it cannot give are null (REST) and
NaN (gRPC), its grasps come ranked by the evaluator, and the server keeps serving."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from tests.fixtures import CVAE_NAME, LVM_NAME, sphere_cloud, tiny_model_store
from tests.protocol.conftest import make_settings, start_service


@pytest.fixture(scope="module")
def cvae_server(tmp_path_factory):
    pytest.importorskip("onnxruntime")
    root = tiny_model_store(tmp_path_factory.mktemp("served_cvae"), kinds=("lvm", "cvae"))
    with start_service(make_settings(model_store=root, default_model=LVM_NAME)) as running:
        yield running


def test_rest_generate_sends_null_for_scores_the_cvae_cannot_give(cvae_server):
    cloud = sphere_cloud(1500, seed=4)
    with cvae_server.http() as client:
        response = client.post(
            "/v1/grasps/generate",
            params={"frame_id": "camera", "top_k": 5, "seed": 1, "model": CVAE_NAME},
            content=cloud.astype("<f4").tobytes(),
            headers={"content-type": "application/octet-stream"},
        )
        assert response.status_code == 200, response.text
        body = response.json()
        assert body["model"]["name"] == CVAE_NAME
        assert body["object"]["prior_log_likelihood"] is None
        scores = [g["scores"] for g in body["grasps"]]
        assert len(scores) == 5
        assert all(
            s["grasp_log_likelihood"] is None and s["view_certainty"] is None for s in scores
        )
        probabilities = [s["evaluator_success_prob"] for s in scores]
        assert probabilities == sorted(probabilities, reverse=True)
        # The flow model beside it still reports everything.
        lvm = client.post(
            "/v1/grasps/generate",
            params={"frame_id": "camera", "top_k": 2, "seed": 1},
            content=cloud.astype("<f4").tobytes(),
            headers={"content-type": "application/octet-stream"},
        ).json()
        assert lvm["object"]["prior_log_likelihood"] is not None
        assert all(g["scores"]["grasp_log_likelihood"] is not None for g in lvm["grasps"])


def test_grpc_generate_sends_nan_for_the_missing_scores(cvae_server):
    cloud = sphere_cloud(1500, seed=4).astype("<f4")
    with cvae_server.grpc_channel() as channel:
        stub = pb_grpc.GraspServiceStub(channel)
        reply = stub.Generate(
            pb.GenerateRequest(
                points=cloud.tobytes(),
                frame_id="camera",
                top_k=3,
                seed=1,
                model=pb.ModelRef(name=CVAE_NAME),
            )
        )
    assert len(reply.grasps) == 3
    assert all(math.isnan(g.scores.grasp_log_likelihood) for g in reply.grasps)
    assert np.all(np.diff([g.scores.evaluator_success_prob for g in reply.grasps]) <= 1e-9)
