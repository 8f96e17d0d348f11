"""Real servers for the SDK tests, from the protocol tests' machinery.

``real_server`` (tiny exported model, SQLite sim queue without a worker), ``start_service``,
``make_settings`` and the ``cloud`` come from ``tests/protocol/conftest.py``; this module adds
``slow_server`` (a slow test-double pipeline, one request in flight: overload, retry and
timeout tests) and ``sim_server`` (the tiny model plus a real ``sim-worker`` subprocess on
a SQLite queue, for validations that finish).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.protocol.conftest import (  # noqa: F401 - fixtures re-exported for this folder
    Running,
    cloud,
    make_settings,
    real_server,
    start_service,
    tiny_store,
)
from tests.protocol.doubles import DeterministicPipeline, StaticRegistry

ROOT = Path(__file__).resolve().parents[2]
YCB = ROOT / "tests" / "testdata" / "ycb"
SLOW_S = 0.8
"""How long the slow pipeline's generate takes [s]."""


@pytest.fixture(scope="module")
def slow_server() -> Iterator[Running]:
    """The test-double pipeline taking SLOW_S per call, one request in flight at a time,
    ``Retry-After: 1``; no sim queue (validations answer 501)."""
    registry = StaticRegistry([DeterministicPipeline(delay_s=SLOW_S)])
    settings = make_settings(max_in_flight=1, retry_after_s=1, worker_threads=2)
    with start_service(settings, registry) as running:
        yield running


@pytest.fixture(scope="module")
def sim_server(
    tiny_store: Path,  # noqa: F811 - the fixture imported above
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[Running]:
    """The tiny model with a SQLite sim queue that a real ``sim-worker`` process consumes."""
    folder = tmp_path_factory.mktemp("client_sim")
    url = f"sqlite:///{folder}/queue.db"
    name = f"c_{uuid.uuid4().hex[:10]}"
    log = open(folder / "worker.log", "ab")  # noqa: SIM115 - closed below
    worker = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "service",
            "sim-worker",
            "--queue",
            url,
            "--queue-name",
            name,
            "--objects",
            str(YCB),
            "--lease",
            "20",
        ],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    settings = make_settings(
        model_store=tiny_store,
        default_model="ffhflow-lvm",
        sim_queue_url=url,
        sim_queue_name=name,
        max_in_flight=8,
    )
    try:
        with start_service(settings) as running:
            yield running
    finally:
        if worker.poll() is None:
            worker.send_signal(signal.SIGTERM)
            try:
                worker.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(worker.pid, signal.SIGKILL)
                worker.wait(10)
        log.close()
