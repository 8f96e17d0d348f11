"""The two transports under load: REST (httpx.AsyncClient, binary body) and gRPC (grpc.aio).

Each target prepares its request bytes once (:meth:`prepare`), then answers ``call(op)``
with an :class:`Outcome`, classifying every answer the same way on both protocols:

- ``ok``: 200 / OK.
- ``shed``: the server refused quickly because it is full: REST 503 or 429; gRPC
  RESOURCE_EXHAUSTED or UNAVAILABLE with trailing ``code`` ``overloaded``, ``queue_full`` or
  ``model_not_ready`` (docs/api.md, "Errors"). Sheds are what overload should produce.
- ``timeout``: the client's deadline passed (httpx timeout, gRPC DEADLINE_EXCEEDED) or the
  server answered 504. Timeouts under overload mean shedding failed.
- ``error``: anything else (4xx, 500, RESOURCE_EXHAUSTED ``payload_too_large``, connection
  refused or reset).

Only loopback targets are accepted unless ``allow_remote`` is given (:func:`check_loopback`):
a load test is a denial-of-service tool.
"""

from __future__ import annotations

import ipaddress
import json
from dataclasses import dataclass
from typing import Any, Literal, Protocol
from urllib.parse import urlencode, urlsplit

import grpc
import grpc.aio
import httpx
import numpy as np

from loadtests.payloads import FRAME_ID, cloud_bytes
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc

Kind = Literal["ok", "shed", "error", "timeout"]
Op = Literal["generate", "evaluate"]
SHED_CODES = frozenset({"overloaded", "queue_full", "model_not_ready"})
GRPC_LIMIT = 64 * 1024 * 1024
"""gRPC message limit both ways: the server's default ``max_request_bytes``."""


@dataclass(frozen=True)
class Outcome:
    """How one request ended.

    Attributes:
        kind: ``ok``, ``shed``, ``error`` or ``timeout`` (module docstring).
        status: HTTP status or gRPC status name, plus ``:code`` where the server sent one
            (``503:overloaded``, ``RESOURCE_EXHAUSTED:overloaded``) or the exception name.
    """

    kind: Kind
    status: str


@dataclass(frozen=True)
class Workload:
    """What every request of a run carries.

    Attributes:
        cloud: (N, 3) float32 points [m] in the camera frame.
        num_samples: Grasps sampled and scored per request.
        top_k: Grasps returned by generate.
        seed: Sampling seed sent with every generate (fixed: same work per request).
    """

    cloud: np.ndarray
    num_samples: int = 100
    top_k: int = 20
    seed: int = 0


class LoopbackError(ValueError):
    """The target is not on this machine and ``allow_remote`` was not given."""


def check_loopback(host: str, *, allow_remote: bool = False) -> None:
    """Refuse any host but ``localhost`` and loopback addresses unless ``allow_remote``."""
    if allow_remote or host.lower() in ("localhost", "localhost."):
        return
    try:
        if ipaddress.ip_address(host.strip("[]")).is_loopback:
            return
    except ValueError:
        pass
    raise LoopbackError(
        f"target {host!r} is not a loopback address; load tests only run against this "
        "machine unless --allow-remote is given"
    )


def url_host(url: str) -> str:
    """The host part of an http(s) URL."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"url: {url!r} is not an http(s) URL with a host")
    return parts.hostname


def grpc_host(target: str) -> str:
    """The host part of a ``host:port`` gRPC target (``[::1]:8001`` allowed)."""
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ValueError(f"grpc target: {target!r} is not host:port")
    return host.strip("[]")


class Target(Protocol):
    """A transport under load."""

    protocol: str

    async def prepare(self, workload: Workload, *, evaluate: bool) -> None:
        """Build the request bytes; with ``evaluate`` also fetch grasps to evaluate."""

    async def call(self, op: Op) -> Outcome:
        """Send one prepared request and classify its answer."""

    async def aclose(self) -> None:
        """Close connections."""


def grasps_json(grasps: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A generate answer's grasps as an evaluate request's ``grasps`` (pose and joints)."""
    return [
        {
            "palm_pose": {
                "position": g["palm_pose"]["position"],
                "quaternion_xyzw": g["palm_pose"]["quaternion_xyzw"],
            },
            "joint_positions": g["joint_positions"],
        }
        for g in grasps
    ]


class RestTarget:
    """``POST /v1/grasps/generate`` with an octet-stream body; evaluate as JSON.

    Arguments:
        url: Base URL, e.g. ``http://127.0.0.1:8000``.
        timeout_s: Client deadline per request (connect, pool wait, read).
        max_connections: Connection pool size; ≥ the run's in-flight cap so that requests
            never wait for a connection hidden from the measurement.
        api_key: Bearer token, when the server has ``FFHFLOW_API_KEYS``.
    """

    protocol = "rest"

    def __init__(
        self, url: str, *, timeout_s: float, max_connections: int, api_key: str | None = None
    ) -> None:
        headers = {"authorization": f"Bearer {api_key}"} if api_key else {}
        self._client = httpx.AsyncClient(
            base_url=url,
            timeout=httpx.Timeout(timeout_s),
            limits=httpx.Limits(
                max_connections=max_connections, max_keepalive_connections=max_connections
            ),
            headers=headers,
        )
        self._generate_path = ""
        self._generate_body = b""
        self._evaluate_body = b""

    async def prepare(self, workload: Workload, *, evaluate: bool) -> None:
        query = urlencode(
            {
                "frame_id": FRAME_ID,
                "num_samples": workload.num_samples,
                "top_k": workload.top_k,
                "seed": workload.seed,
            }
        )
        self._generate_path = f"/v1/grasps/generate?{query}"
        self._generate_body = cloud_bytes(workload.cloud)
        if evaluate:
            query_all = urlencode(
                {
                    "frame_id": FRAME_ID,
                    "num_samples": workload.num_samples,
                    "top_k": workload.num_samples,
                    "seed": workload.seed,
                }
            )
            reply = await self._client.post(
                f"/v1/grasps/generate?{query_all}",
                content=self._generate_body,
                headers={"content-type": "application/octet-stream"},
            )
            reply.raise_for_status()
            body = {
                "points": workload.cloud.tolist(),
                "frame_id": FRAME_ID,
                "grasps": grasps_json(reply.json()["grasps"]),
            }
            self._evaluate_body = json.dumps(body).encode()

    async def call(self, op: Op) -> Outcome:
        try:
            if op == "generate":
                reply = await self._client.post(
                    self._generate_path,
                    content=self._generate_body,
                    headers={"content-type": "application/octet-stream"},
                )
            else:
                reply = await self._client.post(
                    "/v1/grasps/evaluate",
                    content=self._evaluate_body,
                    headers={"content-type": "application/json"},
                )
        except httpx.TimeoutException as error:
            return Outcome("timeout", type(error).__name__)
        except httpx.HTTPError as error:
            return Outcome("error", type(error).__name__)
        return classify_http(reply.status_code, reply.content)

    async def aclose(self) -> None:
        await self._client.aclose()


def classify_http(status: int, body: bytes) -> Outcome:
    """Classify a REST answer (module docstring)."""
    if status == 200:
        return Outcome("ok", "200")
    code = ""
    try:
        error = json.loads(body).get("error")
        if isinstance(error, dict):
            code = str(error.get("code", ""))
    except (ValueError, AttributeError):
        pass
    label = f"{status}:{code}" if code else str(status)
    if status in (429, 503):
        return Outcome("shed", label)
    if status == 504:
        return Outcome("timeout", label)
    return Outcome("error", label)


def classify_grpc(code: grpc.StatusCode, error_code: str) -> Outcome:
    """Classify a gRPC failure by status and the trailing ``code`` metadata."""
    label = f"{code.name}:{error_code}" if error_code else code.name
    # UNAVAILABLE without our ``code`` is the client's own "failed to connect": an error
    if code in (grpc.StatusCode.RESOURCE_EXHAUSTED, grpc.StatusCode.UNAVAILABLE) and (
        error_code in SHED_CODES
    ):
        return Outcome("shed", label)
    if code == grpc.StatusCode.DEADLINE_EXCEEDED:
        return Outcome("timeout", label)
    return Outcome("error", label)


class GrpcTarget:
    """``ffhflow.v1.GraspService`` over grpc.aio with the server's generated stubs.

    Arguments:
        target: ``host:port``, e.g. ``127.0.0.1:8001``.
        timeout_s: Deadline per call.
        api_key: Bearer token (metadata ``authorization``).
    """

    protocol = "grpc"

    def __init__(self, target: str, *, timeout_s: float, api_key: str | None = None) -> None:
        self._channel = grpc.aio.insecure_channel(
            target,
            options=[
                ("grpc.max_send_message_length", GRPC_LIMIT),
                ("grpc.max_receive_message_length", GRPC_LIMIT),
            ],
        )
        self._stub = pb_grpc.GraspServiceStub(self._channel)  # type: ignore[no-untyped-call]
        self._timeout_s = timeout_s
        self._metadata: tuple[tuple[str, str], ...] = (
            (("authorization", f"Bearer {api_key}"),) if api_key else ()
        )
        self._generate: pb.GenerateRequest | None = None
        self._evaluate: pb.EvaluateRequest | None = None

    async def prepare(self, workload: Workload, *, evaluate: bool) -> None:
        points = cloud_bytes(workload.cloud)
        self._generate = pb.GenerateRequest(
            points=points,
            frame_id=FRAME_ID,
            num_samples=workload.num_samples,
            top_k=workload.top_k,
            seed=workload.seed,
        )
        if evaluate:
            reply = await self._stub.Generate(
                pb.GenerateRequest(
                    points=points,
                    frame_id=FRAME_ID,
                    num_samples=workload.num_samples,
                    top_k=workload.num_samples,
                    seed=workload.seed,
                ),
                timeout=60.0,
                metadata=self._metadata,
            )
            grasps = [
                pb.GraspIn(
                    position=list(g.palm_pose.position),
                    quaternion_xyzw=list(g.palm_pose.quaternion_xyzw),
                    joint_positions=list(g.joint_positions),
                )
                for g in reply.grasps
            ]
            self._evaluate = pb.EvaluateRequest(points=points, frame_id=FRAME_ID, grasps=grasps)

    async def call(self, op: Op) -> Outcome:
        try:
            if op == "generate":
                assert self._generate is not None, "prepare() first"
                await self._stub.Generate(
                    self._generate, timeout=self._timeout_s, metadata=self._metadata
                )
            else:
                assert self._evaluate is not None, "prepare(evaluate=True) first"
                await self._stub.Evaluate(
                    self._evaluate, timeout=self._timeout_s, metadata=self._metadata
                )
        except grpc.aio.AioRpcError as error:
            # grpc.aio.Metadata at run time: (key, value) pairs (grpc-stubs types it otherwise)
            trailing: Any = error.trailing_metadata()
            meta = {str(key): str(value) for key, value in (trailing or ())}
            return classify_grpc(error.code(), meta.get("code", ""))
        return Outcome("ok", "OK")

    async def aclose(self) -> None:
        await self._channel.close(None)
