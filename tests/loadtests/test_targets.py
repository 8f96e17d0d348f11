"""Answer classification, the loopback guard, payloads and the RSS readers."""

from __future__ import annotations

import json
import os

import grpc
import numpy as np
import pytest

from loadtests.payloads import LARGE_POINTS, cloud_bytes, example_cloud, make_cloud
from loadtests.scenarios import rss_growth_mb
from loadtests.server import rss_from_metrics, rss_from_proc
from loadtests.targets import LoopbackError, check_loopback, classify_grpc, classify_http


def _err(code: str) -> bytes:
    return json.dumps({"error": {"code": code, "message": "x"}, "request_id": "r"}).encode()


def test_http_classification() -> None:
    assert classify_http(200, b"{}").kind == "ok"
    shed = classify_http(503, _err("overloaded"))
    assert shed.kind == "shed" and shed.status == "503:overloaded"
    assert classify_http(429, _err("queue_full")).kind == "shed"
    assert classify_http(504, _err("simulation_timeout")).kind == "timeout"
    assert classify_http(413, _err("payload_too_large")).kind == "error"
    assert classify_http(500, b"not json").status == "500"


def test_grpc_classification() -> None:
    shed = classify_grpc(grpc.StatusCode.RESOURCE_EXHAUSTED, "overloaded")
    assert shed.kind == "shed" and shed.status == "RESOURCE_EXHAUSTED:overloaded"
    assert classify_grpc(grpc.StatusCode.RESOURCE_EXHAUSTED, "payload_too_large").kind == "error"
    assert classify_grpc(grpc.StatusCode.UNAVAILABLE, "model_not_ready").kind == "shed"
    # the client's own "failed to connect" carries no code: an error, not a shed
    assert classify_grpc(grpc.StatusCode.UNAVAILABLE, "").kind == "error"
    assert classify_grpc(grpc.StatusCode.DEADLINE_EXCEEDED, "").kind == "timeout"
    assert classify_grpc(grpc.StatusCode.INVALID_ARGUMENT, "invalid_request").kind == "error"


@pytest.mark.parametrize("host", ["127.0.0.1", "127.3.2.1", "localhost", "::1", "[::1]"])
def test_loopback_hosts_are_allowed(host: str) -> None:
    check_loopback(host)


@pytest.mark.parametrize("host", ["10.0.0.5", "192.168.1.2", "example.com", "0.0.0.0"])
def test_other_hosts_are_refused_unless_allowed(host: str) -> None:
    with pytest.raises(LoopbackError):
        check_loopback(host)
    check_loopback(host, allow_remote=True)


def test_clouds_are_seeded_resamples_of_the_example() -> None:
    base = example_cloud()
    cloud = make_cloud(20_000, seed=0)
    assert cloud.shape == (20_000, 3) and cloud.dtype == np.dtype("<f4")
    assert np.array_equal(cloud, make_cloud(20_000, seed=0))
    assert not np.array_equal(cloud, make_cloud(20_000, seed=1))
    assert np.all(cloud.min(axis=0) > base.min(axis=0) - 0.01)
    assert np.all(cloud.max(axis=0) < base.max(axis=0) + 0.01)
    assert len(cloud_bytes(make_cloud(LARGE_POINTS))) == 12 * LARGE_POINTS
    with pytest.raises(ValueError):
        make_cloud(0)


def test_rss_readers() -> None:
    own = rss_from_proc(os.getpid())
    assert own is not None and own > 10_000_000
    text = "# HELP x\nprocess_resident_memory_bytes 1.2345e+08\nprocess_open_fds 12.0\n"
    assert rss_from_metrics(text) == 123_450_000
    assert rss_from_metrics("nothing here") is None
    samples = [(0.5, 100_000_000), (3.0, 100_000_000), (6.0, 101_000_000), (9.0, 130_000_000)]
    samples += [(12.0, 131_000_000), (15.0, 130_000_000)]
    # warm-up sample ignored; median of the last 2 minus median of the first 2
    assert rss_growth_mb(samples, after_s=1.0) == pytest.approx(30.0)
    assert rss_growth_mb(samples[:1]) is None
