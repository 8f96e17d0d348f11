"""Locust users for exploratory load runs (REST and gRPC); numbers come from the open loop.

Locust is closed-loop: each simulated user waits for its answer before pacing the next
request, so a slow server lowers the offered load and hides its tail (coordinated omission).
Use it to explore (watch the web UI, ramp users, mix tasks); take the figures of record from
``python -m loadtests`` (:mod:`loadtests.openloop`). Locust is not a project dependency: this
file imports it only when it is installed, so ruff, mypy and the tests pass without it.

Run (the server must be on this machine; see loadtests/README.md)::

    pip install locust==2.47.0
    ffhflow serve --host 127.0.0.1 --model-store model_store &
    locust -f loadtests/locustfile.py --host http://127.0.0.1:8000          # UI on :8089
    locust -f loadtests/locustfile.py --host http://127.0.0.1:8000 --headless \\
        -u 8 -r 2 -t 60s --csv out/locust/steady RestUser
    LOADTEST_GRPC_TARGET=127.0.0.1:8001 locust -f loadtests/locustfile.py \\
        --host http://127.0.0.1:8000 --headless -u 4 -r 4 -t 60s GrpcUser

Users (each paced at one request per ``LOADTEST_PACING_S`` seconds, default 1):

- ``RestUser``: binary generate on 20,000 points (weight 8), on 100,000 points (1), JSON
  evaluate of 100 grasps (1). A 503 / 429 is reported as a failure named "shed".
- ``GrpcUser``: the same generate over gRPC (gevent-friendly channel,
  ``grpc.experimental.gevent.init_gevent``), reported through ``events.request``.

Environment: ``LOADTEST_POINTS`` (20000), ``LOADTEST_LARGE_POINTS`` (100000),
``LOADTEST_SAMPLES`` (100), ``LOADTEST_TOP_K`` (20), ``LOADTEST_GRPC_TARGET``
(the host's address, port 8001), ``LOADTEST_API_KEY``, ``LOADTEST_ALLOW_REMOTE=1`` to target
another machine.
"""

from __future__ import annotations

import importlib
import json
import os
import time
from types import ModuleType
from typing import Any
from urllib.parse import urlsplit

from loadtests.payloads import DEFAULT_POINTS, FRAME_ID, LARGE_POINTS, cloud_bytes, make_cloud
from loadtests.targets import GRPC_LIMIT, check_loopback

TIMEOUT_S = 30.0


def _optional(name: str) -> ModuleType | None:
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


locust: Any = _optional("locust")
"""The locust package, or None where it is not installed."""


def _env_int(name: str, default: int) -> int:
    return int(os.environ.get(name, default))


def generate_request(
    *, num_points: int = DEFAULT_POINTS, num_samples: int = 100, top_k: int = 20
) -> tuple[bytes, dict[str, Any]]:
    """The binary body and query parameters of one generate request."""
    query = {"frame_id": FRAME_ID, "num_samples": num_samples, "top_k": top_k, "seed": 0}
    return cloud_bytes(make_cloud(num_points, seed=0)), query


def _guard(host: str) -> None:
    check_loopback(host, allow_remote=os.environ.get("LOADTEST_ALLOW_REMOTE") == "1")


def _auth() -> dict[str, str]:
    key = os.environ.get("LOADTEST_API_KEY")
    return {"authorization": f"Bearer {key}"} if key else {}


if locust is not None:  # pragma: no cover - exercised only where Locust is installed
    import grpc

    importlib.import_module("grpc.experimental.gevent").init_gevent()
    from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
    from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc

    PACING_S = float(os.environ.get("LOADTEST_PACING_S", "1.0"))
    SAMPLES = _env_int("LOADTEST_SAMPLES", 100)
    TOP_K = _env_int("LOADTEST_TOP_K", 20)

    class RestUser(locust.HttpUser):
        """Binary generate (20k and 100k points) and JSON evaluate over REST."""

        wait_time = locust.constant_pacing(PACING_S)

        def on_start(self) -> None:
            _guard(urlsplit(self.host).hostname or "")
            points = _env_int("LOADTEST_POINTS", DEFAULT_POINTS)
            large = _env_int("LOADTEST_LARGE_POINTS", LARGE_POINTS)
            self.body, self.query = generate_request(
                num_points=points, num_samples=SAMPLES, top_k=TOP_K
            )
            self.large_body, _ = generate_request(num_points=large)
            self.label = f"generate {points // 1000}k"
            self.large_label = f"generate {large // 1000}k"
            self.evaluate_body = self._evaluate_body(points)

        def _evaluate_body(self, points: int) -> bytes:
            query = {**self.query, "top_k": SAMPLES}
            reply = self.client.post(
                "/v1/grasps/generate", params=query, data=self.body, name="setup", headers=self._h()
            )
            grasps = [
                {
                    "palm_pose": {
                        "position": g["palm_pose"]["position"],
                        "quaternion_xyzw": g["palm_pose"]["quaternion_xyzw"],
                    },
                    "joint_positions": g["joint_positions"],
                }
                for g in reply.json().get("grasps", [])
            ]
            cloud = make_cloud(points, seed=0).tolist()
            return json.dumps({"points": cloud, "frame_id": FRAME_ID, "grasps": grasps}).encode()

        def _h(self, content: str = "application/octet-stream") -> dict[str, str]:
            return {"content-type": content, **_auth()}

        def _post(self, path: str, body: bytes, name: str, content: str, **params: Any) -> None:
            with self.client.post(
                path, data=body, params=params or None, headers=self._h(content), name=name,
                catch_response=True, timeout=TIMEOUT_S,
            ) as reply:  # fmt: skip
                if reply.status_code in (429, 503):
                    reply.failure(f"shed {reply.status_code}")
                elif reply.status_code != 200:
                    reply.failure(f"error {reply.status_code}")

        @locust.task(8)
        def generate(self) -> None:
            path, ctype = "/v1/grasps/generate", "application/octet-stream"
            self._post(path, self.body, self.label, ctype, **self.query)

        @locust.task(1)
        def generate_large(self) -> None:
            path, ctype = "/v1/grasps/generate", "application/octet-stream"
            self._post(path, self.large_body, self.large_label, ctype, **self.query)

        @locust.task(1)
        def evaluate(self) -> None:
            self._post("/v1/grasps/evaluate", self.evaluate_body, "evaluate", "application/json")

    class GrpcUser(locust.User):
        """Generate over gRPC with the server's stubs, timed into Locust's statistics."""

        wait_time = locust.constant_pacing(PACING_S)

        def on_start(self) -> None:
            host = urlsplit(self.host or "http://127.0.0.1").hostname or "127.0.0.1"
            target = os.environ.get("LOADTEST_GRPC_TARGET", f"{host}:8001")
            _guard(target.rpartition(":")[0].strip("[]"))
            self.channel = grpc.insecure_channel(
                target,
                options=[
                    ("grpc.max_send_message_length", GRPC_LIMIT),
                    ("grpc.max_receive_message_length", GRPC_LIMIT),
                ],
            )
            self.stub = pb_grpc.GraspServiceStub(self.channel)  # type: ignore[no-untyped-call]
            points = _env_int("LOADTEST_POINTS", DEFAULT_POINTS)
            body, _ = generate_request(num_points=points)
            self.request = pb.GenerateRequest(
                points=body, frame_id=FRAME_ID, num_samples=SAMPLES, top_k=TOP_K, seed=0
            )
            self.name = f"Generate {points // 1000}k"

        def on_stop(self) -> None:
            self.channel.close()

        @locust.task
        def generate(self) -> None:
            started = time.perf_counter()
            error: Exception | None = None
            length = 0
            try:
                reply = self.stub.Generate(
                    self.request, timeout=TIMEOUT_S, metadata=tuple(_auth().items())
                )
                length = reply.ByteSize()
            except grpc.RpcError as rpc_error:
                error = rpc_error
            self.environment.events.request.fire(
                request_type="grpc",
                name=self.name,
                response_time=(time.perf_counter() - started) * 1000.0,
                response_length=length,
                exception=error,
                context={},
            )
