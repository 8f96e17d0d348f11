"""The job queue in one process: messages, idempotent submission, leases, the reaper.

Every queue test runs against both stores: SQLite in ``tmp_path`` and Redis at
127.0.0.1:6379 (a unique queue name per test, deleted afterwards; skipped with a reason when
Redis is unreachable). Worker processes are in ``test_worker.py``.
"""

from __future__ import annotations

import base64
import math
import time
import uuid
from collections.abc import Iterator

import pytest

from service.errors import (
    InvalidInput,
    JobNotFound,
    JobPending,
    PayloadTooLarge,
    QueueFull,
    SimulationTimeout,
)
from service.sim.client import SimQueueClient
from service.sim.messages import (
    MAX_INLINE_OBJECT_BYTES,
    JobError,
    ObjectRef,
    SimJob,
    TrialOutcome,
    parse_job,
)
from service.sim.queue import QueueSettings, SimQueue

REDIS_URL = "redis://127.0.0.1:6379/0"

IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]


def redis_unreachable() -> str | None:
    """Why Redis tests cannot run here, or ``None`` when Redis answers."""
    try:
        import redis
    except ImportError:
        return "the redis client is not installed"
    try:
        redis.Redis.from_url(REDIS_URL, socket_connect_timeout=1.0).ping()
    except redis.RedisError as error:
        return f"Redis at {REDIS_URL} is unreachable ({error})"
    return None


def grasp_payload(n: int = 2, **overrides: object) -> dict[str, object]:
    payload: dict[str, object] = {
        "rotations": [IDENTITY] * n,
        "translations": [[0.0, 0.0, 0.15]] * n,
        "joints": [[0.0] * 15] * n,
    }
    payload.update(overrides)
    return payload


def validate_payload(job_id: str = "job-1", **overrides: object) -> dict[str, object]:
    payload: dict[str, object] = {
        "job_id": job_id,
        "object": {"registered_id": "YcbFoamBrick"},
        "grasps": grasp_payload(),
    }
    payload.update(overrides)
    return payload


def sleep_job(job_id: str, seconds: float = 0.0) -> SimJob:
    return SimJob(job_id=job_id, kind="test.sleep", settings={"seconds": seconds})


@pytest.fixture(params=["sqlite", "redis"])
def settings(request: pytest.FixtureRequest, tmp_path: object) -> Iterator[QueueSettings]:
    """Queue settings with a 0.3 s lease, on a fresh SQLite file or a fresh Redis prefix."""
    if request.param == "redis":
        reason = redis_unreachable()
        if reason:
            pytest.skip(reason)
        url = REDIS_URL
    else:
        url = f"sqlite:///{tmp_path}/queue.db"
    result = QueueSettings(url=url, name=f"t_{uuid.uuid4().hex[:12]}", lease_s=0.3)
    yield result
    with SimQueue(result) as queue:
        queue.drop_all()


@pytest.fixture
def queue(settings: QueueSettings) -> Iterator[SimQueue]:
    with SimQueue(settings) as opened:
        yield opened


# -- messages --------------------------------------------------------------------------------


def test_job_round_trips_through_json_with_inline_bytes() -> None:
    mesh = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    job = parse_job(
        validate_payload(
            object={"mesh_bytes": base64.b64encode(mesh).decode(), "mesh_format": "obj"}
        )
    )
    assert job.object is not None and job.object.mesh_bytes == mesh
    assert parse_job(job.model_dump_json()) == job


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"job_id": "bad id!"}, "job_id"),
        ({"job_id": "x" * 65}, "job_id"),
        ({"grasps": grasp_payload(translations=[[0.0, 0.0, math.nan]] * 2)}, "grasps.translations"),
        ({"grasps": grasp_payload(translations=[[0.0, 0.0]] * 2)}, "grasps.translations"),
        ({"grasps": grasp_payload(rotations=[[[1.0, 0.0]] * 3] * 2)}, "grasps.rotations"),
        ({"grasps": grasp_payload(joints=[[0.0] * 14] * 2)}, "grasps.joints"),
        ({"grasps": grasp_payload(joints=[[0.0] * 15] * 3)}, "grasps"),
        ({"grasps": grasp_payload(frame_id="camera")}, "grasps.frame_id"),
        ({"object": {}}, "object"),
        ({"object": {"registered_id": "a", "urdf_text": "<robot/>"}}, "object"),
        ({"object": {"mesh_bytes": "AAAA"}}, "object"),
        ({"object": {"registered_id": "../etc"}}, "object.registered_id"),
        ({"object": None}, "job"),
        ({"timeout_s": 0}, "timeout_s"),
    ],
)
def test_bad_jobs_are_refused_naming_the_field(change: dict[str, object], field: str) -> None:
    with pytest.raises(InvalidInput) as caught:
        parse_job(validate_payload(**change))
    assert caught.value.field is not None and caught.value.field.startswith(field)
    assert caught.value.message.startswith(field)


def test_oversized_inline_object_is_payload_too_large() -> None:
    big = base64.b64encode(b"\0" * (MAX_INLINE_OBJECT_BYTES + 1)).decode()
    with pytest.raises(PayloadTooLarge) as caught:
        parse_job(validate_payload(object={"mesh_bytes": big, "mesh_format": "stl"}))
    assert caught.value.field == "object"


def test_object_ref_needs_assets_for_urdf_meshes_only() -> None:
    with pytest.raises(InvalidInput):
        parse_job(validate_payload(object={"registered_id": "a", "assets": {"m.obj": "AAAA"}}))
    ref = ObjectRef(urdf_text="<robot/>", assets={"m.obj": b"x"})
    assert ref.inline_bytes == len("<robot/>") + 1


# -- settings --------------------------------------------------------------------------------


def test_queue_settings_parse_urls() -> None:
    assert QueueSettings(url="sqlite:////var/x.db").sqlite_path.as_posix() == "/var/x.db"
    assert QueueSettings(url="sqlite:///rel/x.db").sqlite_path.as_posix() == "rel/x.db"
    assert QueueSettings(url=REDIS_URL).backend == "redis"
    with pytest.raises(ValueError, match="sqlite"):
        QueueSettings(url="postgres://db")


# -- submission ------------------------------------------------------------------------------


def test_submit_is_idempotent_on_job_id(queue: SimQueue) -> None:
    created, first = queue.submit(sleep_job("dup"))
    again, second = queue.submit(sleep_job("dup"))
    assert (created, again) == (True, False)
    assert first.state == second.state == "queued"
    assert queue.pending_messages() == 1, "a resubmission must not send a second message"


def test_same_id_with_other_content_is_refused(queue: SimQueue) -> None:
    queue.submit(sleep_job("taken", seconds=1.0))
    with pytest.raises(InvalidInput) as caught:
        queue.submit(sleep_job("taken", seconds=2.0))
    assert caught.value.field == "job_id"


def test_unknown_job_is_not_found(queue: SimQueue) -> None:
    with pytest.raises(JobNotFound) as caught:
        queue.get("nope")
    assert caught.value.status == 404


def test_full_queue_refuses_with_429(settings: QueueSettings) -> None:
    with SimQueue(settings.model_copy(update={"max_pending": 2})) as small:
        small.submit(sleep_job("a"))
        small.submit(sleep_job("b"))
        with pytest.raises(QueueFull) as caught:
            small.submit(sleep_job("c"))
        assert (caught.value.status, caught.value.code) == (429, "queue_full")
        small.submit(sleep_job("a"))  # a resubmission is not a new pending job


# -- leases ----------------------------------------------------------------------------------


def test_claim_is_exclusive_while_the_lease_lives(queue: SimQueue) -> None:
    queue.submit(sleep_job("lease"))
    assert queue.next_job_id() == "lease"
    record = queue.claim("lease", worker="w1")
    assert record is not None and record.attempts == 1
    assert queue.claim("lease", worker="w2") is None
    assert queue.renew("lease", record.token)
    assert not queue.renew("lease", "someone-else")
    assert queue.get("lease").state == "running"


def test_reaper_requeues_a_job_whose_worker_died(queue: SimQueue) -> None:
    queue.submit(sleep_job("dead"))
    queue.claim(str(queue.next_job_id()), worker="w1")
    assert queue.requeue_expired() == []  # lease still alive
    time.sleep(queue.settings.lease_s + 0.1)
    assert queue.requeue_expired() == ["dead"]
    assert queue.requeue_expired() == [], "a second reaper must not send it again"
    assert queue.get("dead").state == "queued"
    assert queue.next_job_id() == "dead"
    record = queue.claim("dead", worker="w2")
    assert record is not None and record.attempts == 2


def test_job_fails_with_worker_lost_after_max_attempts(settings: QueueSettings) -> None:
    with SimQueue(settings.model_copy(update={"max_attempts": 1})) as queue:
        queue.submit(sleep_job("poison"))
        queue.claim(str(queue.next_job_id()), worker="w1")
        time.sleep(settings.lease_s + 0.1)
        assert queue.requeue_expired() == []
        status = queue.get("poison")
        assert status.state == "failed" and status.error is not None
        assert status.error.code == "worker_lost"


def test_lost_message_is_sent_again_once_the_queue_drained(queue: SimQueue) -> None:
    queue.submit(sleep_job("lost"))
    assert queue.next_job_id() == "lost"  # taken, then the taker "died" before claiming
    assert queue.requeue_expired() == []  # too recent to tell from a slow claim
    time.sleep(queue.settings.lease_s + 0.1)
    assert queue.requeue_expired() == ["lost"]
    assert queue.next_job_id() == "lost"


def test_first_result_wins(queue: SimQueue) -> None:
    queue.submit(sleep_job("once"))
    record = queue.claim(str(queue.next_job_id()), worker="w1")
    assert record is not None
    outcome = TrialOutcome(label="success", lift_height_m=0.2)
    assert queue.finish("once", results=[outcome])
    assert not queue.finish("once", error=JobError(code="internal", message="late"))
    status = queue.get("once")
    assert status.state == "succeeded" and status.results == [outcome]
    assert status.timings.run_s is not None and status.timings.run_s >= 0.0
    assert queue.claim("once", worker="w2") is None, "a finished job is never run again"


def test_release_gives_the_job_back(queue: SimQueue) -> None:
    queue.submit(sleep_job("back"))
    record = queue.claim(str(queue.next_job_id()), worker="w1")
    assert record is not None and queue.release("back", record.token)
    assert queue.get("back").state == "queued"
    assert queue.next_job_id() == "back"


# -- client ----------------------------------------------------------------------------------


def test_client_wait_returns_the_status_at_the_timeout(settings: QueueSettings) -> None:
    with SimQueueClient(settings) as client:
        client.submit({"job_id": "slow", "kind": "test.sleep"})
        started = time.monotonic()
        status = client.wait("slow", timeout_s=0.2)
        assert not status.done and time.monotonic() - started >= 0.2
        with pytest.raises(JobPending):
            client.result("slow")


def test_client_result_raises_the_jobs_error(settings: QueueSettings) -> None:
    with SimQueueClient(settings) as client, SimQueue(settings) as queue:
        client.submit(sleep_job("late"))
        queue.claim(str(queue.next_job_id()), worker="w1")
        queue.finish("late", error=JobError(code="simulation_timeout", message="too slow"))
        with pytest.raises(SimulationTimeout) as caught:
            client.result("late")
        assert caught.value.status == 504 and "too slow" in caught.value.message
