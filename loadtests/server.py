"""Start a grasp server for a load test, and read a server's resident memory.

:class:`SpawnedServer` runs ``python -m service serve`` (the ``ffhflow serve`` command) on
free loopback ports with a model store, waits for ``/v2/health/ready`` and stops it with
SIGTERM (the server drains, then exits). :func:`rss_bytes` reads a server's RSS from
``/proc/<pid>/statm`` when the pid is known (this machine) or from the
``process_resident_memory_bytes`` gauge of its ``/metrics``.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType

import httpx

METRIC_RSS = re.compile(r"^process_resident_memory_bytes\s+([0-9.eE+]+)\s*$", re.MULTILINE)


def free_port() -> int:
    """A TCP port that was free on 127.0.0.1 a moment ago."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


class ServerStartError(RuntimeError):
    """The spawned server exited or never became ready."""


class SpawnedServer:
    """``python -m service serve`` on loopback, as a context manager.

    Arguments:
        model_store: The model store root (``model_store`` = the bundled default model).
        log_path: File for the server's stdout and stderr.
        ready_timeout_s: How long to wait for ``/v2/health/ready``.
        env: Extra environment (``FFHFLOW_*`` settings).
    """

    def __init__(
        self,
        model_store: Path,
        *,
        log_path: Path,
        ready_timeout_s: float = 180.0,
        env: dict[str, str] | None = None,
    ) -> None:
        self.model_store = model_store
        self.log_path = log_path
        self.ready_timeout_s = ready_timeout_s
        self.env = env or {}
        self.http_port = free_port()
        self.grpc_port = free_port()
        self.process: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        """The REST base URL."""
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def grpc_target(self) -> str:
        """The gRPC ``host:port``."""
        return f"127.0.0.1:{self.grpc_port}"

    @property
    def pid(self) -> int:
        """The server's process id."""
        assert self.process is not None, "not started"
        return self.process.pid

    def start(self) -> None:
        """Start the server and wait until it is ready; raises :class:`ServerStartError`."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        command = [
            sys.executable,
            "-m",
            "service",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.http_port),
            "--grpc-port",
            str(self.grpc_port),
            "--model-store",
            str(self.model_store),
        ]
        env = {**os.environ, "FFHFLOW_LOG_LEVEL": "warning", **self.env}
        with self.log_path.open("wb") as log:
            self.process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env)
        deadline = time.monotonic() + self.ready_timeout_s
        with httpx.Client(base_url=self.url, timeout=2.0) as client:
            while True:
                if self.process.poll() is not None:
                    raise ServerStartError(
                        f"server exited with {self.process.returncode}; log:\n{self._log_tail()}"
                    )
                try:
                    if client.get("/v2/health/ready").status_code == 200:
                        return
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline:
                    self.stop()
                    raise ServerStartError(
                        f"server not ready after {self.ready_timeout_s:.0f} s; log:\n"
                        f"{self._log_tail()}"
                    )
                time.sleep(0.2)

    def stop(self, timeout_s: float = 45.0) -> int | None:
        """SIGTERM, wait for the drain, SIGKILL if it hangs; returns the exit code."""
        if self.process is None or self.process.poll() is not None:
            return None if self.process is None else self.process.returncode
        self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait(10)

    def _log_tail(self, chars: int = 3000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-chars:]
        except OSError:
            return "(no log)"

    def __enter__(self) -> SpawnedServer:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.stop()


def rss_from_proc(pid: int) -> int | None:
    """Resident set size [bytes] of a local process, or None when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/statm").read_text().split()
    except OSError:
        return None
    return int(fields[1]) * os.sysconf("SC_PAGE_SIZE")


def rss_from_metrics(text: str) -> int | None:
    """``process_resident_memory_bytes`` from a Prometheus text page, or None."""
    match = METRIC_RSS.search(text)
    return None if match is None else int(float(match.group(1)))


async def rss_bytes(
    *, pid: int | None, client: httpx.AsyncClient | None, api_key: str | None = None
) -> int | None:
    """The server's RSS: from ``/proc`` when ``pid`` is known, else from ``/metrics``."""
    if pid is not None:
        return rss_from_proc(pid)
    if client is None:
        return None
    headers = {"authorization": f"Bearer {api_key}"} if api_key else {}
    try:
        reply = await client.get("/metrics", headers=headers)
    except httpx.HTTPError:
        return None
    return rss_from_metrics(reply.text) if reply.status_code == 200 else None
