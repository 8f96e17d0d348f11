"""The grpc.aio server: GraspService, grpc.health.v1 health checking and server reflection,
with explicit message-size limits (``max_request_bytes`` both ways; gRPC's 4 MB default
trips real clouds)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from service.protocol.dataplane import DataPlane
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2 as pb
from service.protocol.grpc._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from service.protocol.grpc.servicer import GraspServicer

LOG = logging.getLogger("service.protocol.grpc")

SERVICE_NAME: str = pb.DESCRIPTOR.services_by_name["GraspService"].full_name
"""``ffhflow.v1.GraspService``."""


class GrpcServer:
    """One grpc.aio server bound to ``host:port`` (0 = a free port), sharing ``dataplane``.

    Health reports NOT_SERVING until the data plane is ready and again once it drains; a
    background task follows readiness every ``health_poll_s``.
    """

    def __init__(
        self, dataplane: DataPlane, *, host: str, port: int, health_poll_s: float = 0.5
    ) -> None:
        self.dataplane = dataplane
        self.address = f"{host}:{port}"
        self.port: int | None = None
        """The bound port, once :meth:`start` ran."""
        self._health_poll_s = health_poll_s
        self._watch: asyncio.Task[None] | None = None
        self._server: grpc.aio.Server | None = None
        # grpc-stubs know only the sync health module; the aio servicer has the same API
        self.health: Any = health.aio.HealthServicer()  # type: ignore[attr-defined]

    def _build(self) -> grpc.aio.Server:
        # grpc.aio servers bind to the running event loop: build inside it.
        limit = self.dataplane.settings.max_request_bytes
        server = grpc.aio.server(
            options=[
                ("grpc.max_receive_message_length", limit),
                ("grpc.max_send_message_length", limit),
                ("grpc.so_reuseport", 0),
            ]
        )
        pb_grpc.add_GraspServiceServicer_to_server(  # type: ignore[no-untyped-call]
            GraspServicer(self.dataplane), server
        )
        health_pb2_grpc.add_HealthServicer_to_server(self.health, server)
        reflection.enable_server_reflection(
            (SERVICE_NAME, health.SERVICE_NAME, reflection.SERVICE_NAME), server
        )
        self.port = server.add_insecure_port(self.address)
        return server

    async def _set_health(self, serving: bool) -> None:
        status = (
            health_pb2.HealthCheckResponse.SERVING
            if serving
            else health_pb2.HealthCheckResponse.NOT_SERVING
        )
        for name in ("", SERVICE_NAME):
            await self.health.set(name, status)

    async def _follow_readiness(self) -> None:
        while True:
            ready, _ = await self.dataplane.readiness()
            await self._set_health(ready)
            await asyncio.sleep(self._health_poll_s)

    async def start(self) -> int:
        """Bind and start serving (health NOT_SERVING until ready); returns the port."""
        self._server = self._build()
        await self._set_health(False)
        await self._server.start()
        self._watch = asyncio.create_task(self._follow_readiness())
        LOG.info("gRPC listening on port %s", self.port)
        assert self.port is not None
        return self.port

    async def mark_not_serving(self) -> None:
        """Report NOT_SERVING at once (drain)."""
        if self._watch is not None:
            self._watch.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watch
            self._watch = None
        await self._set_health(False)

    async def stop(self, grace_s: float) -> None:
        """Stop accepting RPCs; RPCs still running get ``grace_s`` seconds."""
        await self.mark_not_serving()
        if self._server is not None:
            await self._server.stop(grace_s)
