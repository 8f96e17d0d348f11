"""Real servers for the protocol tests: uvicorn + grpc.aio on free ports, in a thread.

``real_server`` serves the tiny exported model (``tests/fixtures.py::shared_tiny_store``,
the real ``ModelStore`` / onnxruntime pipeline) with a SQLite sim queue, exactly as
``service.server.serve`` wires it. ``start_service`` runs any registry, e.g. the test doubles
of ``doubles.py`` (slow pipelines for overload and drain tests).
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc
import httpx
import numpy as np
import pytest

from service.config import ServiceSettings
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from service.server import Service, build_sim_client
from service.types import ModelRegistryProtocol
from tests.fixtures import shared_tiny_store, sphere_cloud

API_KEY = "test-key-0123456789"


@dataclass
class Running:
    """A started service and how to reach it."""

    service: Service
    http_url: str
    grpc_target: str | None
    thread: threading.Thread

    def http(self, **kwargs: Any) -> httpx.Client:
        return httpx.Client(base_url=self.http_url, timeout=30.0, **kwargs)

    def grpc_channel(self) -> grpc.Channel:
        assert self.grpc_target is not None
        limit = self.service.settings.max_request_bytes
        return grpc.insecure_channel(
            self.grpc_target,
            options=[
                ("grpc.max_send_message_length", limit),
                ("grpc.max_receive_message_length", limit),
            ],
        )


def make_settings(**overrides: Any) -> ServiceSettings:
    """Settings for a test server: free ports, loopback, plain-text logs."""
    base: dict[str, Any] = {
        "host": "127.0.0.1",
        "http_port": 0,
        "grpc_port": 0,
        "log_json": True,
        "drain_timeout_s": 10.0,
    }
    base.update(overrides)
    return ServiceSettings(**base)


@contextmanager
def start_service(
    settings: ServiceSettings,
    registry: ModelRegistryProtocol | None = None,
    *,
    wait_ready: bool = True,
) -> Iterator[Running]:
    """Run :class:`Service` in a background thread; stop it (drain) on exit."""
    service = Service(settings, registry=registry, sim_client=build_sim_client(settings))
    result: dict[str, Any] = {}

    def target() -> None:
        try:
            result["rc"] = asyncio.run(service.run(install_signal_handlers=False))
        except BaseException as error:  # surfaced below
            result["error"] = error
            service.started.set()

    thread = threading.Thread(target=target, name="ffhflow-test-server", daemon=True)
    thread.start()
    assert service.started.wait(30), "server did not start"
    if "error" in result:
        raise result["error"]
    running = Running(
        service=service,
        http_url=f"http://127.0.0.1:{service.http_port}",
        grpc_target=None if service.grpc_port is None else f"127.0.0.1:{service.grpc_port}",
        thread=thread,
    )
    if wait_ready:
        deadline = time.monotonic() + 60
        with running.http() as client:
            while client.get("/v2/health/ready").status_code != 200:
                assert time.monotonic() < deadline, "server never became ready"
                time.sleep(0.05)
    try:
        yield running
    finally:
        service.request_shutdown()
        thread.join(timeout=60)
        assert not thread.is_alive(), "server did not stop"


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny exported FFHFlow-lvm model store (real ONNX graphs)."""
    return shared_tiny_store(tmp_path_factory)


@pytest.fixture(scope="session")
def real_server(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Running]:
    """REST + gRPC over the real model store, with a SQLite sim queue (no worker)."""
    queue = tmp_path_factory.mktemp("simqueue") / "sim.db"
    settings = make_settings(
        model_store=tiny_store,
        default_model="ffhflow-lvm",
        sim_queue_url=f"sqlite:///{queue}",
        max_in_flight=16,
    )
    with start_service(settings) as running:
        yield running


@pytest.fixture()
def http(real_server: Running) -> Iterator[httpx.Client]:
    with real_server.http() as client:
        yield client


@pytest.fixture()
def grpc_stub(real_server: Running) -> Iterator[pb_grpc.GraspServiceStub]:
    with real_server.grpc_channel() as channel:
        yield pb_grpc.GraspServiceStub(channel)


@pytest.fixture(scope="session")
def cloud() -> np.ndarray:
    """(3000, 3) float32 sphere points 0.6 m in front of a camera."""
    return sphere_cloud(3000, seed=3)


@pytest.fixture(scope="module")
def view(ycb_dir: Path) -> tuple[np.ndarray, list[float], list[float]]:
    """The mustard bottle's rendered view: cloud and table plane (point, normal), in the
    camera frame (tests of the closing check and the view ranker on the wire)."""
    from tests.fixtures import mustard_view

    rendered = mustard_view(ycb_dir)
    point, normal = rendered["table"]
    return rendered["points"], point.tolist(), normal.tolist()
