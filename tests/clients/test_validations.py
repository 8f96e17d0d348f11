"""Validation jobs end to end: a real sim worker runs the lift test (REST and gRPC)."""

from __future__ import annotations

import numpy as np
import pytest
from ffhflow_client import GraspClient, GraspInput
from ffhflow_client import errors as E
from ffhflow_client._common import validation_options
from ffhflow_client.grpc import GrpcGraspClient

from tests.protocol.conftest import Running

pytest.importorskip("pybullet")


def test_submit_and_wait(sim_server: Running, cloud: np.ndarray) -> None:
    assert sim_server.grpc_target is not None
    # an open hand 25 cm above the bottle: the lift fails, but the trial runs to the end
    pose = np.eye(4)
    pose[:3, 3] = (0.0, 0.0, 0.25)
    grasp = GraspInput.from_arrays(pose[None], np.zeros((1, 15)))[0]
    with GraspClient(sim_server.http_url) as client:
        job = client.submit_validation(
            [grasp], object="YcbMustardBottle", job_id="client-val-1", request_id="val-req"
        )
        assert job.job_id == "client-val-1" and job.state in ("queued", "running")
        assert job.request_id == "val-req"
        done = client.wait_validation(job.job_id, timeout_s=240, poll_s=0.5)
        assert done.state == "succeeded" and done.done
        assert len(done.results) == 1 and done.results[0].label in ("failure", "collision")
        again = client.submit_validation([grasp], object="YcbMustardBottle", job_id="client-val-1")
        assert again.job_id == "client-val-1"  # idempotent on job_id
        with pytest.raises(E.JobNotFound):
            client.wait_validation("nope", timeout_s=1)
        with pytest.raises(E.WaitTimeout):
            queued = client.submit_validation([grasp] * 2, object="YcbMustardBottle")
            client.wait_validation(queued.job_id, timeout_s=0.0)
        generated = client.generate(
            cloud,
            frame_id="object",
            num_samples=4,
            top_k=1,
            validation=validation_options("YcbMustardBottle", job_id="client-val-gen"),
        )
        assert generated.validation_job_id == "client-val-gen"
    with GrpcGraspClient(sim_server.grpc_target) as grpc_client:
        same = grpc_client.wait_validation("client-val-1", timeout_s=10)
        assert same.results == done.results
        with pytest.raises(E.InvalidRequest):
            grpc_client.submit_validation([grasp], object={})
