"""Readiness, overload shedding, thread offload and the SIGTERM drain, with slow test doubles
(``doubles.py``) because the real runtime cannot be made slow on purpose."""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import grpc
import httpx
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from pydantic import ValidationError

from service.config import ServiceSettings
from service.protocol import serve_cli
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from tests.protocol.conftest import make_settings, start_service
from tests.protocol.doubles import DeterministicPipeline, StaticRegistry

ROOT = Path(__file__).resolve().parents[2]
CLOUD = np.random.default_rng(0).normal([0.0, 0.0, 0.6], 0.03, size=(300, 3)).astype(np.float32)
BODY = {"points": CLOUD.tolist(), "frame_id": "camera", "num_samples": 20, "top_k": 5, "seed": 1}


def _post_in_thread(url: str, results: list[Any]) -> threading.Thread:
    def run() -> None:
        with httpx.Client(base_url=url, timeout=30) as client:
            results.append(client.post("/v1/grasps/generate", json=BODY))

    thread = threading.Thread(target=run)
    thread.start()
    return thread


def _wait_until(predicate: Any, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.01)


def test_readiness_follows_model_load() -> None:
    registry = StaticRegistry([DeterministicPipeline()], load_delay_s=1.5)
    with start_service(make_settings(grpc_port=None), registry, wait_ready=False) as running:
        with running.http() as client:
            assert client.get("/v2/health/live").status_code == 200
            not_ready = client.get("/v2/health/ready")
            assert not_ready.status_code == 503 and not_ready.json()["ready"] is False
            early = client.post("/v1/grasps/generate", json=BODY)
            assert early.status_code == 503
            assert early.json()["error"]["code"] == "model_not_ready"
            assert early.headers["retry-after"] == "1"
            _wait_until(lambda: client.get("/v2/health/ready").status_code == 200)
            assert client.post("/v1/grasps/generate", json=BODY).status_code == 200
            assert 'grasp_model_ready{model="ffhflow-double",version="1"} 1.0' in (
                client.get("/metrics").text
            )


def test_overload_sheds_with_503_and_resource_exhausted() -> None:
    registry = StaticRegistry([DeterministicPipeline(delay_s=1.0)])
    settings = make_settings(max_in_flight=2, worker_threads=2, retry_after_s=2)
    with start_service(settings, registry) as running:
        results: list[Any] = []
        threads = [_post_in_thread(running.http_url, results) for _ in range(2)]
        _wait_until(lambda: running.service.dataplane.in_flight == 2)
        with running.http() as client:
            shed = client.post("/v1/grasps/generate", json=BODY)
            assert shed.status_code == 503
            assert shed.json()["error"]["code"] == "overloaded"
            assert shed.headers["retry-after"] == "2"
            # cheap endpoints are not admission-controlled
            assert client.get("/v1/models").status_code == 200
            assert client.get("/v2/health/live").status_code == 200
        with running.grpc_channel() as channel:
            stub = pb_grpc.GraspServiceStub(channel)
            with pytest.raises(grpc.RpcError) as caught:
                stub.Generate(
                    pb.GenerateRequest(points=CLOUD.tobytes(), frame_id="camera", num_samples=5)
                )
            assert caught.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
            meta = dict(caught.value.trailing_metadata())  # type: ignore[attr-defined]
            assert meta["code"] == "overloaded" and meta["retry-after"] == "2"
        for thread in threads:
            thread.join()
        assert [r.status_code for r in results] == [200, 200]
        with running.http() as client:
            text = client.get("/metrics").text
            assert 'grasp_requests_total{endpoint="generate",protocol="rest",status="503"}' in text
            assert 'grasp_requests_total{endpoint="generate",protocol="grpc",status="503"}' in text


def test_cpu_work_runs_off_the_event_loop() -> None:
    registry = StaticRegistry([DeterministicPipeline(delay_s=1.5)])
    with start_service(make_settings(grpc_port=None), registry) as running:
        results: list[Any] = []
        thread = _post_in_thread(running.http_url, results)
        _wait_until(lambda: running.service.dataplane.in_flight == 1)
        with running.http() as client:
            started = time.perf_counter()
            assert client.get("/v2/health/live").status_code == 200
            assert client.get("/v1/models").status_code == 200
            assert time.perf_counter() - started < 1.0  # the busy request takes 1.5 s
        thread.join()
        assert results[0].status_code == 200


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


SERVER_SCRIPT = """
import sys
from service.config import ServiceSettings
from service.server import serve
from tests.protocol.doubles import DeterministicPipeline, StaticRegistry

settings = ServiceSettings(
    host="127.0.0.1", http_port=int(sys.argv[1]), grpc_port=int(sys.argv[2]),
    drain_timeout_s=float(sys.argv[3]),
)
registry = StaticRegistry([DeterministicPipeline(delay_s=float(sys.argv[4]))])
raise SystemExit(serve(settings, registry=registry))
"""


def _start_subprocess(drain_s: float, delay_s: float) -> tuple[subprocess.Popen[bytes], str, str]:
    http_port, grpc_port = _free_port(), _free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(
        [
            sys.executable,
            "-c",
            SERVER_SCRIPT,
            str(http_port),
            str(grpc_port),
            str(drain_s),
            str(delay_s),
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    url = f"http://127.0.0.1:{http_port}"

    def ready() -> bool:
        assert process.poll() is None, process.stderr.read() if process.stderr else ""
        try:
            return httpx.get(f"{url}/v2/health/ready", timeout=1).status_code == 200
        except httpx.HTTPError:
            return False

    _wait_until(ready, timeout=30)
    return process, url, f"127.0.0.1:{grpc_port}"


def test_sigterm_reports_not_ready_drains_then_exits() -> None:
    process, url, target = _start_subprocess(drain_s=10.0, delay_s=2.0)
    try:
        results: list[Any] = []
        thread = _post_in_thread(url, results)
        time.sleep(0.5)  # the slow request is in the pipeline now
        sent = time.monotonic()
        process.send_signal(signal.SIGTERM)
        time.sleep(0.2)
        with httpx.Client(base_url=url, timeout=5) as client:
            ready = client.get("/v2/health/ready")
            assert ready.status_code == 503 and "draining" in ready.json()["reason"]
            refused = client.post("/v1/grasps/generate", json=BODY)
            assert refused.status_code == 503 and refused.headers["retry-after"]
            assert client.get("/v2/health/live").status_code == 200
        with grpc.insecure_channel(target) as channel:
            health = health_pb2_grpc.HealthStub(channel)
            status = health.Check(health_pb2.HealthCheckRequest()).status
            assert status == health_pb2.HealthCheckResponse.NOT_SERVING
        thread.join(timeout=10)
        assert results and results[0].status_code == 200, "in-flight request was not drained"
        assert process.wait(timeout=15) == 0
        assert time.monotonic() - sent < 10
        log = process.stderr.read().decode() if process.stderr else ""
        assert '"message": "drained in' in log  # structured JSON logs
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_drain_timeout_bounds_shutdown() -> None:
    process, url, _ = _start_subprocess(drain_s=0.5, delay_s=5.0)
    try:
        results: list[Any] = []
        thread = _post_in_thread(url, results)
        time.sleep(0.5)
        sent = time.monotonic()
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=15) == 1  # drain timed out: in-flight work was cut
        assert time.monotonic() - sent < 4.5  # cut at the 0.5 s drain, not the 5 s request
        thread.join(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_settings_from_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FFHFLOW_API_KEYS", "first-key-1, second-key-2")
    monkeypatch.setenv("FFHFLOW_GRPC_PORT", "")
    monkeypatch.setenv("FFHFLOW_MAX_IN_FLIGHT", "7")
    settings = ServiceSettings()
    assert [k.get_secret_value() for k in settings.api_keys] == ["first-key-1", "second-key-2"]
    assert settings.grpc_port is None and settings.max_in_flight == 7
    assert settings.max_points == 100_000 and settings.max_request_bytes == 64 * 1024 * 1024
    monkeypatch.setenv("FFHFLOW_API_KEYS", "short")
    with pytest.raises(ValidationError):
        ServiceSettings()
    monkeypatch.delenv("FFHFLOW_API_KEYS")
    with pytest.raises(ValidationError):
        ServiceSettings(sim_required=True)
    with pytest.raises(ValidationError):
        ServiceSettings(http_port=9000, grpc_port=9000)


def test_serve_cli_flags_override_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FFHFLOW_HTTP_PORT", "9100")
    parser = argparse.ArgumentParser()
    serve_cli.add_arguments(parser)
    args = parser.parse_args(["--grpc-port", "9101", "--model-store", "/tmp/store"])
    settings = serve_cli.settings_from_args(args)
    assert (settings.http_port, settings.grpc_port) == (9100, 9101)
    assert settings.model_store == Path("/tmp/store")
    assert serve_cli.settings_from_args(parser.parse_args(["--no-grpc"])).grpc_port is None
    assert serve_cli.run(parser.parse_args(["--port", "70000"])) == 2
