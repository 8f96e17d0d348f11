"""Real worker processes (``python -m service sim-worker``) consuming a real queue.

Both stores: SQLite in a temporary folder and Redis at 127.0.0.1:6379 (unique queue name per
test, deleted afterwards; skipped with a reason when Redis is unreachable). Leases are 1 s so
that crash recovery takes seconds. The ``test.sleep`` job kind (enabled with
``--enable-test-kinds``) exercises the queue machinery without simulation; ``validate`` jobs
run the real lift test on a vendored YCB object.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from service.sim.client import SimQueueClient
from service.sim.messages import GraspSet, ObjectRef, SimJob, SimResult
from service.sim.queue import QueueSettings, SimQueue
from tests.sim.test_queue import IDENTITY, REDIS_URL, redis_unreachable

ROOT = Path(__file__).resolve().parents[2]
YCB = ROOT / "tests" / "testdata" / "ycb"
LEASE_S = 1.0


class Worker:
    """A ``sim-worker`` subprocess in its own process group (so SIGKILL takes it all)."""

    def __init__(self, settings: QueueSettings, log: Path, *extra: str) -> None:
        self.log = log
        command = [
            sys.executable,
            "-m",
            "service",
            "sim-worker",
            "--queue",
            settings.url,
            "--queue-name",
            settings.name,
            "--lease",
            str(settings.lease_s),
            "--objects",
            str(YCB),
            "--enable-test-kinds",
            *extra,
        ]
        with open(log, "ab") as handle:
            self.process = subprocess.Popen(
                command, cwd=ROOT, stdout=handle, stderr=subprocess.STDOUT, start_new_session=True
            )

    def alive(self) -> bool:
        return self.process.poll() is None

    def kill_all(self) -> None:
        """SIGKILL the supervisor, its workers and their job children (a machine dying)."""
        os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait(10)

    def stop(self) -> int:
        if self.alive():
            self.process.send_signal(signal.SIGTERM)
            try:
                return self.process.wait(20)
            except subprocess.TimeoutExpired:
                pass
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGKILL)
        return self.process.wait(10)

    def output(self) -> str:
        return self.log.read_text(errors="replace")


def make_settings(backend: str, folder: Path) -> QueueSettings:
    if backend == "redis":
        reason = redis_unreachable()
        if reason:
            pytest.skip(reason)
        url = REDIS_URL
    else:
        url = f"sqlite:///{folder}/queue.db"
    return QueueSettings(url=url, name=f"t_{uuid.uuid4().hex[:12]}", lease_s=LEASE_S)


def drop(settings: QueueSettings) -> None:
    with SimQueue(settings) as queue:
        queue.drop_all()


@pytest.fixture(params=["sqlite", "redis"])
def settings(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[QueueSettings]:
    result = make_settings(request.param, tmp_path)
    yield result
    drop(result)


@pytest.fixture(scope="module", params=["sqlite", "redis"])
def pool(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[SimQueueClient, Worker]]:
    """One worker pool (2 processes) per store, shared by the tests that only submit jobs."""
    folder = tmp_path_factory.mktemp(request.param)
    settings = make_settings(request.param, folder)
    worker = Worker(settings, folder / "worker.log", "--workers", "2")
    client = SimQueueClient(settings)
    yield client, worker
    client.close()
    worker.stop()
    drop(settings)


def sleep_job(job_id: str, seconds: float, record: Path | None = None, **fields: object) -> SimJob:
    settings: dict[str, object] = {"seconds": seconds}
    if record is not None:
        settings["record"] = str(record)
    return SimJob(job_id=job_id, kind="test.sleep", settings=settings, **fields)


def grasps(n: int = 2) -> GraspSet:
    return GraspSet(
        rotations=[IDENTITY] * n,
        translations=[[0.0, 0.0, 0.12 + 0.02 * i] for i in range(n)],
        joints=[[0.0] * 15] * n,
    )


def wait_done(client: SimQueueClient, job_id: str, worker: Worker, timeout_s: float) -> SimResult:
    status = client.wait(job_id, timeout_s=timeout_s)
    assert status.done, f"job {job_id} still {status.state}; worker log:\n{worker.output()}"
    return status


def wait_state(client: SimQueueClient, job_id: str, state: str, timeout_s: float) -> SimResult:
    deadline = time.monotonic() + timeout_s
    while True:
        status = client.status(job_id)
        if status.state == state or time.monotonic() > deadline:
            return status
        time.sleep(0.05)


def runs(record: Path) -> int:
    return len(record.read_text().splitlines()) if record.exists() else 0


# -- crash recovery --------------------------------------------------------------------------


def test_sigkilled_worker_job_completes_after_restart(
    settings: QueueSettings, tmp_path: Path
) -> None:
    record = tmp_path / "runs.txt"
    with SimQueueClient(settings) as client:
        client.submit(sleep_job("crash-1", seconds=2.0, record=record))
        first = Worker(settings, tmp_path / "worker1.log")
        try:
            running = wait_state(client, "crash-1", "running", timeout_s=20.0)
            assert running.state == "running", first.output()
            time.sleep(0.3)  # mid-job
        finally:
            first.kill_all()
        assert client.status("crash-1").state == "running"  # nobody knows yet: the lease lives
        second = Worker(settings, tmp_path / "worker2.log")
        try:
            status = wait_done(client, "crash-1", second, timeout_s=25.0)
        finally:
            second.stop()
    assert status.state == "succeeded", status
    assert status.attempts == 2
    assert runs(record) == 2


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "State:\tZ" in state  # a zombie has stopped running


def test_killed_worker_process_is_restarted_and_its_job_child_dies(tmp_path: Path) -> None:
    settings = make_settings("sqlite", tmp_path)
    record = tmp_path / "runs.txt"
    with SimQueueClient(settings) as client, SimQueue(settings) as queue:
        client.submit(sleep_job("crash-2", seconds=1.5, record=record))
        worker = Worker(settings, tmp_path / "worker.log")
        try:
            assert wait_state(client, "crash-2", "running", timeout_s=20.0).state == "running"
            stored = queue.record("crash-2")
            assert stored is not None
            worker_pid = int(stored.worker.split(":")[1])
            time.sleep(0.2)
            child_pid = int(record.read_text().split()[1])
            os.kill(worker_pid, signal.SIGKILL)  # the worker only; the supervisor lives
            deadline = time.monotonic() + 5.0
            while not _gone(child_pid) and time.monotonic() < deadline:
                time.sleep(0.05)
            assert _gone(child_pid), "the job child must not outlive its worker"
            status = wait_done(client, "crash-2", worker, timeout_s=25.0)
            assert worker.alive()
        finally:
            worker.stop()
    assert (status.state, status.attempts) == ("succeeded", 2), worker.output()


def test_sigterm_drains_the_running_job(tmp_path: Path) -> None:
    settings = make_settings("sqlite", tmp_path)
    with SimQueueClient(settings) as client:
        client.submit(sleep_job("drain-1", seconds=1.5))
        worker = Worker(settings, tmp_path / "worker.log", "--drain", "10")
        assert wait_state(client, "drain-1", "running", timeout_s=20.0).state == "running"
        assert worker.stop() == 0
        status = client.status("drain-1")
    assert (status.state, status.attempts) == ("succeeded", 1), worker.output()


def test_sigterm_past_drain_gives_the_job_back(tmp_path: Path) -> None:
    settings = make_settings("sqlite", tmp_path)
    with SimQueueClient(settings) as client:
        client.submit(sleep_job("drain-2", seconds=30.0, timeout_s=60.0))
        worker = Worker(settings, tmp_path / "worker.log", "--drain", "0.2")
        assert wait_state(client, "drain-2", "running", timeout_s=20.0).state == "running"
        assert worker.stop() == 0
        status = client.status("drain-2")
    assert (status.state, status.attempts) == ("queued", 1), worker.output()


# -- served by a shared pool -----------------------------------------------------------------


def test_two_submissions_with_one_id_run_once(
    pool: tuple[SimQueueClient, Worker], tmp_path: Path
) -> None:
    client, worker = pool
    record = tmp_path / "runs.txt"
    job = sleep_job("dup-1", seconds=0.3, record=record)
    client.submit(job)
    client.submit(job)
    status = wait_done(client, "dup-1", worker, timeout_s=20.0)
    assert client.submit(job).state == "succeeded"  # after the fact, too
    time.sleep(0.3)
    assert (status.state, status.attempts) == ("succeeded", 1)
    assert runs(record) == 1


@pytest.mark.parametrize(
    ("job_id", "object_ref", "code", "field", "words"),
    [
        (
            "bad-garbage",
            ObjectRef(mesh_bytes=b"this is not a mesh", mesh_format="obj"),
            "invalid_object",
            "object.mesh_bytes",
            "empty",
        ),
        (
            "bad-open",
            ObjectRef(mesh_bytes=b"v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n", mesh_format="obj"),
            "invalid_object",
            "object.mesh_bytes",
            "not watertight",
        ),
        (
            "bad-urdf",
            ObjectRef(
                urdf_text="<robot><link name='a'><collision><geometry><mesh "
                "filename='/etc/passwd'/></geometry></collision></link></robot>"
            ),
            "invalid_object",
            "object.urdf_text",
            "not among object.assets",
        ),
        (
            "bad-unknown",
            ObjectRef(registered_id="NoSuchObject"),
            "invalid_object",
            "object.registered_id",
            "no object",
        ),
    ],
)
def test_bad_object_fails_the_job_and_the_worker_keeps_serving(
    pool: tuple[SimQueueClient, Worker],
    job_id: str,
    object_ref: ObjectRef,
    code: str,
    field: str,
    words: str,
) -> None:
    client, worker = pool
    client.submit(SimJob(job_id=job_id, object=object_ref, grasps=grasps()))
    status = wait_done(client, job_id, worker, timeout_s=20.0)
    assert status.state == "failed" and status.error is not None, status
    assert (status.error.code, status.error.field) == (code, field), status.error
    assert words in status.error.message and status.error.message.startswith(field)
    next_job = f"after-{job_id}"
    client.submit(sleep_job(next_job, seconds=0.0))
    assert wait_done(client, next_job, worker, timeout_s=20.0).state == "succeeded"
    assert worker.alive()


@pytest.mark.parametrize(
    ("job_id", "translations", "field"),
    [
        ("bad-nan", [[0.0, 0.0, math.nan], [0.0, 0.0, 0.1]], "grasps.translations.0.2"),
        ("bad-shape", [[0.0, 0.0], [0.0, 0.0]], "grasps.translations"),
    ],
)
def test_bad_grasps_from_an_unchecked_producer_fail_the_job(
    pool: tuple[SimQueueClient, Worker], job_id: str, translations: object, field: str
) -> None:
    """The client refuses these at submit; a producer that skipped validation gets a failed job."""
    client, worker = pool
    unchecked = GraspSet.model_construct(
        rotations=[IDENTITY] * 2,
        translations=translations,
        joints=[[0.0] * 15] * 2,
        frame_id="object",
        joint_names=list(grasps().joint_names),
    )
    job = SimJob.model_construct(
        job_id=job_id,
        kind="validate",
        object=ObjectRef(registered_id="YcbFoamBrick"),
        grasps=unchecked,
        object_pose=None,
        settings={},
        timeout_s=30.0,
    )
    client.submit(job)
    status = wait_done(client, job_id, worker, timeout_s=20.0)
    assert status.state == "failed" and status.error is not None
    assert status.error.code == "invalid_request"
    assert status.error.field == field, status.error
    assert worker.alive()


def test_job_past_its_timeout_fails_with_the_timeout_code(
    pool: tuple[SimQueueClient, Worker],
) -> None:
    client, worker = pool
    client.submit(sleep_job("slow-1", seconds=30.0, timeout_s=1.0))
    status = wait_done(client, "slow-1", worker, timeout_s=20.0)
    assert status.state == "failed" and status.error is not None
    assert (status.error.code, status.error.field) == ("simulation_timeout", "timeout_s")
    assert status.timings.run_s is not None and status.timings.run_s < 5.0
    client.submit(sleep_job("after-slow-1", seconds=0.0))
    assert wait_done(client, "after-slow-1", worker, timeout_s=20.0).state == "succeeded"
    assert worker.alive()


def test_bad_trial_settings_fail_naming_the_setting(pool: tuple[SimQueueClient, Worker]) -> None:
    client, worker = pool
    job = SimJob(
        job_id="bad-settings",
        object=ObjectRef(registered_id="YcbFoamBrick"),
        grasps=grasps(),
        settings={"friction": -1.0},
    )
    client.submit(job)
    status = wait_done(client, "bad-settings", worker, timeout_s=20.0)
    assert status.error is not None and status.error.field == "settings.friction", status


# -- the real trial --------------------------------------------------------------------------


@pytest.mark.sim
def test_validate_job_runs_the_lift_test_end_to_end(pool: tuple[SimQueueClient, Worker]) -> None:
    pytest.importorskip("pybullet")
    client, worker = pool
    by_id = SimJob(
        job_id="e2e-registered", object=ObjectRef(registered_id="YcbFoamBrick"), grasps=grasps(2)
    )
    brick = YCB / "YcbFoamBrick"
    inline = SimJob(
        job_id="e2e-inline",
        object=ObjectRef(
            urdf_text=(brick / "model.urdf").read_text(),
            assets={
                "collision.obj": (brick / "collision.obj").read_bytes(),
                "visual.obj": (brick / "visual.obj").read_bytes(),
            },
        ),
        grasps=grasps(2),
    )
    for job in (by_id, inline):
        client.submit(job.model_dump_json())  # the JSON form, as from the REST service
    results = {job.job_id: wait_done(client, job.job_id, worker, 60.0) for job in (by_id, inline)}
    for status in results.values():
        assert status.state == "succeeded", status
        assert len(status.results) == 2
        assert all(r.label in ("success", "failure", "collision") for r in status.results)
        assert all(r.label == "success" or r.failure_reason for r in status.results)
    # the same object and grasps, by id or inline, give the same outcomes (one world per job)
    labels = {
        job_id: [(r.label, r.failure_reason) for r in status.results]
        for job_id, status in results.items()
    }
    assert labels["e2e-registered"] == labels["e2e-inline"]
    assert client.result("e2e-registered") == results["e2e-registered"].results
