"""The composition root: settings -> model store -> data plane -> REST + gRPC, one process.

The only module that wires everything (engineering guide, guideline 5). Both servers share
one event loop and one :class:`~service.protocol.dataplane.DataPlane`, so admission limits,
metrics and readiness are common to REST and gRPC.

Lifecycle (serving conventions section 4): the servers start and answer liveness at once;
the models load in the background and readiness turns true after their warm-up. On SIGTERM
(or SIGINT) the server reports not-ready at once (503 / NOT_SERVING), refuses new work
(503 / UNAVAILABLE), lets in-flight requests finish for up to ``drain_timeout_s`` (30 s),
then stops both servers and exits.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import uvicorn

from service.config import ServiceSettings
from service.protocol.dataplane import REQUEST_ID, DataPlane, SimClientProtocol
from service.protocol.grpc.server import GrpcServer
from service.protocol.rest.app import create_app
from service.types import ModelRegistryProtocol

LOG = logging.getLogger("service.server")

_STANDARD_ATTRS = frozenset(vars(logging.LogRecord("", 0, "", 0, "", (), None)).keys()) | {
    "message",
    "asctime",
    "taskName",
}


class JsonFormatter(logging.Formatter):
    """One JSON object per line: time, level, logger, message, request_id, extra fields."""

    def format(self, record: logging.LogRecord) -> str:
        payload: dict[str, Any] = {
            "ts": round(record.created, 6),
            "level": record.levelname.lower(),
            "logger": record.name,
            "message": record.getMessage(),
            "request_id": getattr(record, "request_id", None) or REQUEST_ID.get(),
        }
        for key, value in vars(record).items():
            if key not in _STANDARD_ATTRS and key not in payload:
                payload[key] = value
        if record.exc_info:
            payload["exc_info"] = self.formatException(record.exc_info)
        return json.dumps(payload, default=str)


def configure_logging(settings: ServiceSettings) -> None:
    """Route every logger (ours, uvicorn's, grpc's) to stderr, JSON by default."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        JsonFormatter()
        if settings.log_json
        else logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    )
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(settings.log_level.upper())
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
        logging.getLogger(name).handlers[:] = []
        logging.getLogger(name).propagate = True


def build_registry(settings: ServiceSettings) -> ModelRegistryProtocol:
    """The model store under ``settings.model_store`` (loaded later, in the background)."""
    from service.runtime.model_store import ModelStore

    return ModelStore(
        settings.model_store,
        intra_op_threads=settings.intra_op_threads,
        inter_op_threads=settings.inter_op_threads,
        default_model=settings.default_model,
        version_policy=settings.model_versions,
        max_samples=settings.max_samples,
        max_points=settings.max_points,
    )


def build_sim_client(settings: ServiceSettings) -> SimClientProtocol | None:
    """The sim job queue client, or None when no queue is configured."""
    if settings.sim_queue_url is None:
        return None
    from service.sim.client import SimQueueClient
    from service.sim.queue import QueueSettings

    return SimQueueClient(QueueSettings(url=settings.sim_queue_url, name=settings.sim_queue_name))


class _UvicornServer(uvicorn.Server):
    """uvicorn without its own signal handling: :class:`Service` owns SIGTERM / SIGINT."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


class Service:
    """REST and gRPC over one data plane.

    Arguments:
        settings: Server settings.
        registry: The models; None = :func:`build_registry` (the model store).
        sim_client: The sim queue client; None = :func:`build_sim_client`.
    """

    def __init__(
        self,
        settings: ServiceSettings,
        *,
        registry: ModelRegistryProtocol | None = None,
        sim_client: SimClientProtocol | None = None,
    ) -> None:
        self.settings = settings
        self.registry = registry if registry is not None else build_registry(settings)
        if sim_client is None:
            sim_client = build_sim_client(settings)
        self.dataplane = DataPlane(settings=settings, registry=self.registry, sim_client=sim_client)
        self.app = create_app(settings, self.registry, sim_client, dataplane=self.dataplane)
        self.http = _UvicornServer(
            uvicorn.Config(
                self.app,
                host=settings.host,
                port=settings.http_port,
                log_config=None,
                access_log=False,
                lifespan="on",
                timeout_graceful_shutdown=5,
            )
        )
        self.grpc: GrpcServer | None = None
        if settings.grpc_port is not None:
            self.grpc = GrpcServer(self.dataplane, host=settings.host, port=settings.grpc_port)
        self.started = threading.Event()
        """Set once both servers listen (models may still be loading)."""
        self.http_port = settings.http_port
        self.grpc_port: int | None = None
        self.drained: bool | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None

    def request_shutdown(self) -> None:
        """Begin the drain-and-stop sequence (thread-safe; idempotent)."""
        loop, stop = self._loop, self._stop
        if loop is None or stop is None:
            return
        loop.call_soon_threadsafe(stop.set)

    async def run(self, *, install_signal_handlers: bool = True) -> int:
        """Serve until SIGTERM / SIGINT (or :meth:`request_shutdown`); returns the exit code."""
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        if install_signal_handlers:
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._loop.add_signal_handler(sig, self._stop.set)
        if self.grpc is not None:
            self.grpc_port = await self.grpc.start()
        http_task = asyncio.create_task(self.http.serve())
        while not self.http.started:
            if http_task.done():
                await http_task
                raise RuntimeError(f"HTTP server failed to start on port {self.settings.http_port}")
            await asyncio.sleep(0.01)
        self.http_port = self.http.servers[0].sockets[0].getsockname()[1]
        LOG.info("serving REST on %d, gRPC on %s", self.http_port, self.grpc_port)
        load_task = asyncio.create_task(self.dataplane.load_models())
        self.started.set()
        stop_wait = asyncio.create_task(self._stop.wait())
        await asyncio.wait({stop_wait, http_task}, return_when=asyncio.FIRST_COMPLETED)
        return await self._shutdown(http_task, load_task, stop_wait)

    async def _shutdown(
        self,
        http_task: asyncio.Task[None],
        load_task: asyncio.Task[None],
        stop_wait: asyncio.Task[bool],
    ) -> int:
        started = time.monotonic()
        self.dataplane.begin_drain()
        if self.grpc is not None:
            await self.grpc.mark_not_serving()
        self.drained = await self.dataplane.wait_idle(self.settings.drain_timeout_s)
        LOG.info(
            "drained in %.2f s (%s); stopping",
            time.monotonic() - started,
            "clean" if self.drained else "timed out",
        )
        if not self.drained:
            # requests still running past the drain budget are cut, not awaited again
            self.http.config.timeout_graceful_shutdown = 0
        self.http.should_exit = True
        if self.grpc is not None:
            await self.grpc.stop(grace_s=1.0 if self.drained else 0.0)
        with contextlib.suppress(Exception):
            await http_task
        for task in (load_task, stop_wait):
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self.dataplane.close()
        return 0 if self.drained else 1


def serve(
    settings: ServiceSettings,
    *,
    registry: ModelRegistryProtocol | None = None,
    sim_client: SimClientProtocol | None = None,
) -> int:
    """Run the grasp service in this process until SIGTERM; returns the exit code.

    0 after a clean drain; 1 when requests were still running after ``drain_timeout_s``: then
    the process exits at once (``os._exit``) instead of waiting for their pool threads.
    """
    configure_logging(settings)
    service = Service(settings, registry=registry, sim_client=sim_client)
    code = asyncio.run(service.run())
    if code != 0:
        logging.shutdown()
        os._exit(code)
    return code
