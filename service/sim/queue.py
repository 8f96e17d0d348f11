"""The durable sim job queue: huey as the transport, plus a lease record per job.

Why this shape (measurements in ``docs/sim-queue.md``): huey's SQLite and Redis storages
*dequeue before executing*, so a consumer killed with SIGKILL mid-task loses the task (measured;
huey's docs say so). We keep huey as the transport (one API for an embedded SQLite file and for
Redis, atomic dequeue, blocking pops on Redis) and add, in the same store, one **job record**
per job id: its state, attempts, a **lease** (owner token + expiry) while it runs, and its
result. The record, not the message, is the source of truth:

- **submit** creates the record only if the id is new (idempotent), then enqueues a message
  carrying the id. A second submission with the same id enqueues nothing.
- a worker **claims** a message's job atomically (queued, or running with an expired lease ->
  running, attempts + 1, fresh lease); a message for a job that is running elsewhere or done is
  dropped, so duplicate messages are harmless.
- the running worker **renews** the lease; the **reaper** (every worker runs it) moves jobs
  whose lease expired (their worker died) back to queued and enqueues them again, or fails
  them with ``worker_lost`` after ``max_attempts``. It also re-enqueues queued jobs whose
  message was lost (a worker killed between dequeue and claim, a client killed between record
  and message) once the transport's queue has drained.
- **finish** writes the result only if the job is not finished yet (first result wins), so a
  job run twice (at-least-once) has one result.

All state changes are read-modify-write transactions on one record (SQLite ``BEGIN
IMMEDIATE``; Redis ``WATCH`` / ``MULTI``), so the state machine below is written once, in
Python, for both stores. Clocks: Redis uses the server's ``TIME`` (workers on several machines
agree on lease expiry); SQLite is one machine, ``time.time()``.

Configuration comes in one :class:`QueueSettings`; nothing here reads the environment.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import sqlite3
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Protocol

from pydantic import BaseModel, ConfigDict, Field, field_validator

from service.errors import InvalidInput, JobNotFound, QueueFull
from service.sim.messages import (
    TERMINAL_STATES,
    JobError,
    JobState,
    JobTimings,
    SimJob,
    SimResult,
    TrialOutcome,
)

logger = logging.getLogger(__name__)

_TASK_NAME = "ffhflow.sim.run_job"
"""Name of the huey task whose messages carry job ids (never executed by huey itself)."""


class QueueSettings(BaseModel):
    """Where the queue lives and how leases behave (shared by clients and workers)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    url: str
    """``sqlite:///relative/path.db``, ``sqlite:////absolute/path.db`` (embedded, one
    machine) or ``redis://host:port/db`` (several machines)."""
    name: str = Field(default="ffhflow_sim", pattern=r"^[A-Za-z0-9_]{1,64}$")
    """Queue name: the key prefix in Redis, the queue column in SQLite. Clients and workers
    of one queue must agree on it."""
    lease_s: float = Field(default=30.0, gt=0.0)
    """Lease of a running job [s]; renewed every ``lease_s / 3`` while it runs. A job whose
    worker died runs again about ``lease_s`` after the last renewal."""
    max_attempts: int = Field(default=3, ge=1)
    """A job whose worker died this many times fails with ``worker_lost``."""
    max_pending: int = Field(default=10_000, ge=1)
    """Most queued jobs; :meth:`SimQueue.submit` raises ``QueueFull`` (429) beyond it."""
    result_ttl_s: float = Field(default=7 * 24 * 3600.0, gt=0.0)
    """How long finished jobs (and their results) are kept [s]; afterwards the id is free."""
    poll_s: float = Field(default=0.2, gt=0.0, le=5.0)
    """How long a worker waits for a message per call [s] (Redis blocks, SQLite sleeps)."""
    stale_queued_s: float = Field(default=3600.0, gt=0.0)
    """A job queued this long without being claimed gets a second message even while the
    transport queue is busy (in case its message was lost) [s]."""

    @field_validator("url")
    @classmethod
    def _known_scheme(cls, url: str) -> str:
        if url.startswith("sqlite:///") and len(url) > len("sqlite:///"):
            return url
        if url.startswith(("redis://", "rediss://", "unix://")):
            return url
        raise ValueError("expected sqlite:///path.db or redis://host:port/db")

    @property
    def backend(self) -> str:
        """``"sqlite"`` or ``"redis"``."""
        return "sqlite" if self.url.startswith("sqlite:") else "redis"

    @property
    def sqlite_path(self) -> Path:
        """The database file of a ``sqlite:///`` url."""
        return Path(self.url[len("sqlite:///") :])


@dataclass(frozen=True)
class JobRecord:
    """The stored state of one job (both stores keep exactly these fields)."""

    job_id: str
    kind: str
    job_json: str
    job_hash: str
    state: JobState
    attempts: int = 0
    token: str = ""
    """Owner of the current lease (empty when not running)."""
    worker: str = ""
    lease_expires: float = 0.0
    created_at: float = 0.0
    enqueued_at: float = 0.0
    """When the latest message for this job was sent (for lost-message recovery)."""
    started_at: float = 0.0
    finished_at: float = 0.0
    result_json: str = ""
    """The :class:`SimResult` once finished."""

    @property
    def done(self) -> bool:
        return self.state in TERMINAL_STATES

    def job(self) -> SimJob:
        """The job as submitted (validated again)."""
        return SimJob.model_validate_json(self.job_json)

    def to_result(self) -> SimResult:
        """The record as a :class:`SimResult` (the stored one once finished)."""
        if self.result_json:
            return SimResult.model_validate_json(self.result_json)
        return SimResult(
            job_id=self.job_id,
            kind=self.kind,
            state=self.state,
            attempts=self.attempts,
            timings=self.timings(),
        )

    def timings(self, *, finished_at: float | None = None) -> JobTimings:
        started = self.started_at or None
        finished = finished_at if finished_at is not None else (self.finished_at or None)
        return JobTimings(
            submitted_at=self.created_at or None,
            started_at=started,
            finished_at=finished,
            queue_s=started - self.created_at if started else None,
            run_s=finished - started if started and finished else None,
        )


_RECORD_FIELDS = tuple(f.name for f in fields(JobRecord))
_FLOAT_FIELDS = {"lease_expires", "created_at", "enqueued_at", "started_at", "finished_at"}

Update = Callable[[JobRecord, float], JobRecord | None]
"""A state change: (current record, store time) -> new record, or ``None`` to leave it."""


class _Store(Protocol):
    """The primitive operations of a job-record store (all atomic)."""

    def now(self) -> float: ...

    def create(self, record: JobRecord, max_pending: int) -> tuple[bool, JobRecord]: ...

    def get(self, job_id: str) -> JobRecord | None: ...

    def update(self, job_id: str, change: Update) -> JobRecord | None: ...

    def expired_running(self, now: float) -> list[str]: ...

    def stale_queued(self, before: float) -> list[str]: ...

    def count_queued(self) -> int: ...

    def purge_finished(self, before: float) -> int: ...

    def drop_all(self) -> None: ...

    def close(self) -> None: ...


class _SqliteStore:
    """Job records in a table of the huey SQLite file (WAL; one writer at a time)."""

    _DDL = (
        "create table if not exists sim_job ("
        " queue text not null, job_id text not null, kind text not null,"
        " job_json text not null, job_hash text not null, state text not null,"
        " attempts integer not null default 0, token text not null default '',"
        " worker text not null default '', lease_expires real not null default 0,"
        " created_at real not null default 0, enqueued_at real not null default 0,"
        " started_at real not null default 0, finished_at real not null default 0,"
        " result_json text not null default '', primary key (queue, job_id))",
        "create index if not exists sim_job_state on sim_job (queue, state, lease_expires)",
    )

    def __init__(self, path: Path, queue: str) -> None:
        self._queue = queue
        self._lock = threading.Lock()
        path.parent.mkdir(parents=True, exist_ok=True)
        # Autocommit mode; transactions are explicit BEGIN IMMEDIATE below.
        self._conn = sqlite3.connect(
            str(path), timeout=30.0, isolation_level=None, check_same_thread=False
        )
        self._conn.execute("pragma busy_timeout = 30000")
        with contextlib.suppress(sqlite3.OperationalError):  # another process is switching
            self._conn.execute("pragma journal_mode = wal")
        with self._transaction() as conn:
            for statement in self._DDL:
                conn.execute(statement)

    @contextlib.contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._conn.execute("begin immediate")
            try:
                yield self._conn
            except BaseException:
                self._conn.execute("rollback")
                raise
            self._conn.execute("commit")

    def _row(self, conn: sqlite3.Connection, job_id: str) -> JobRecord | None:
        columns = ", ".join(_RECORD_FIELDS)
        row = conn.execute(
            f"select {columns} from sim_job where queue = ? and job_id = ?",
            (self._queue, job_id),
        ).fetchone()
        return JobRecord(*row) if row is not None else None

    def _write(self, conn: sqlite3.Connection, record: JobRecord) -> None:
        values = asdict(record)
        columns = ", ".join(("queue", *_RECORD_FIELDS))
        marks = ", ".join("?" for _ in range(len(_RECORD_FIELDS) + 1))
        conn.execute(
            f"insert or replace into sim_job ({columns}) values ({marks})",
            (self._queue, *(values[name] for name in _RECORD_FIELDS)),
        )

    def now(self) -> float:
        return time.time()

    def create(self, record: JobRecord, max_pending: int) -> tuple[bool, JobRecord]:
        with self._transaction() as conn:
            existing = self._row(conn, record.job_id)
            if existing is not None:
                return False, existing
            if self._count_queued(conn) >= max_pending:
                raise QueueFull(f"the sim queue holds {max_pending} pending jobs; retry later")
            now = self.now()
            record = replace(record, created_at=now, enqueued_at=now)
            self._write(conn, record)
            return True, record

    def get(self, job_id: str) -> JobRecord | None:
        with self._lock:
            return self._row(self._conn, job_id)

    def update(self, job_id: str, change: Update) -> JobRecord | None:
        with self._transaction() as conn:
            current = self._row(conn, job_id)
            if current is None:
                return None
            new = change(current, self.now())
            if new is not None:
                self._write(conn, new)
            return new

    def expired_running(self, now: float) -> list[str]:
        with self._lock:
            rows = self._conn.execute(
                "select job_id from sim_job where queue = ? and state = 'running'"
                " and lease_expires < ?",
                (self._queue, now),
            ).fetchall()
        return [row[0] for row in rows]

    def stale_queued(self, before: float) -> list[str]:
        with self._lock:
            rows = self._conn.execute(
                "select job_id from sim_job where queue = ? and state = 'queued'"
                " and enqueued_at < ? order by created_at",
                (self._queue, before),
            ).fetchall()
        return [row[0] for row in rows]

    def _count_queued(self, conn: sqlite3.Connection) -> int:
        row = conn.execute(
            "select count(*) from sim_job where queue = ? and state = 'queued'", (self._queue,)
        ).fetchone()
        return int(row[0])

    def count_queued(self) -> int:
        with self._lock:
            return self._count_queued(self._conn)

    def purge_finished(self, before: float) -> int:
        with self._transaction() as conn:
            cursor = conn.execute(
                "delete from sim_job where queue = ? and state in ('succeeded', 'failed')"
                " and finished_at < ?",
                (self._queue, before),
            )
            return int(cursor.rowcount)

    def drop_all(self) -> None:
        with self._transaction() as conn:
            conn.execute("delete from sim_job where queue = ?", (self._queue,))

    def close(self) -> None:
        with self._lock:
            self._conn.close()


class _RedisStore:
    """Job records as Redis hashes, with sorted-set indexes of queued and running jobs.

    Keys: ``ffhflow:<name>:job:<id>`` (hash), ``ffhflow:<name>:queued`` (id -> enqueued_at),
    ``ffhflow:<name>:running`` (id -> lease expiry). Finished records expire after
    ``result_ttl_s``.
    """

    def __init__(self, url: str, name: str, result_ttl_s: float) -> None:
        import redis  # local: only the Redis backend needs the client

        self._redis = redis
        self._conn: Any = redis.Redis.from_url(url, socket_timeout=30.0)
        self._prefix = f"ffhflow:{name}"
        self._queued = f"{self._prefix}:queued"
        self._running = f"{self._prefix}:running"
        self._ttl_ms = max(1, int(result_ttl_s * 1000))

    def _key(self, job_id: str) -> str:
        return f"{self._prefix}:job:{job_id}"

    @staticmethod
    def _decode(raw: dict[bytes, bytes]) -> JobRecord | None:
        if not raw:
            return None
        values: dict[str, Any] = {k.decode(): v.decode() for k, v in raw.items()}
        for name in _FLOAT_FIELDS:
            values[name] = float(values.get(name, 0.0))
        values["attempts"] = int(values.get("attempts", 0))
        return JobRecord(**{name: values[name] for name in _RECORD_FIELDS if name in values})

    def _write(self, pipe: Any, record: JobRecord) -> None:
        key = self._key(record.job_id)
        pipe.hset(key, mapping={k: str(v) for k, v in asdict(record).items()})
        if record.state == "queued":
            pipe.zrem(self._running, record.job_id)
            pipe.zadd(self._queued, {record.job_id: record.enqueued_at})
        elif record.state == "running":
            pipe.zrem(self._queued, record.job_id)
            pipe.zadd(self._running, {record.job_id: record.lease_expires})
        else:
            pipe.zrem(self._queued, record.job_id)
            pipe.zrem(self._running, record.job_id)
            pipe.pexpire(key, self._ttl_ms)

    def now(self) -> float:
        seconds, micros = self._conn.time()
        return float(seconds) + float(micros) / 1e6

    def _transact(self, key: str, body: Callable[[Any], JobRecord | None]) -> JobRecord | None:
        """Run ``body(pipe)`` under WATCH ``key``, retrying when another client wrote it."""
        while True:
            with self._conn.pipeline() as pipe:
                try:
                    pipe.watch(key)
                    return body(pipe)
                except self._redis.WatchError:
                    continue

    def create(self, record: JobRecord, max_pending: int) -> tuple[bool, JobRecord]:
        created: list[bool] = []

        def body(pipe: Any) -> JobRecord | None:
            existing = self._decode(pipe.hgetall(self._key(record.job_id)))
            if existing is not None:
                created.append(False)
                return existing
            if int(pipe.zcard(self._queued)) >= max_pending:
                raise QueueFull(f"the sim queue holds {max_pending} pending jobs; retry later")
            now = self.now()
            new = replace(record, created_at=now, enqueued_at=now)
            pipe.multi()
            self._write(pipe, new)
            pipe.execute()
            created.append(True)
            return new

        result = self._transact(self._key(record.job_id), body)
        assert result is not None
        return created[-1], result

    def get(self, job_id: str) -> JobRecord | None:
        return self._decode(self._conn.hgetall(self._key(job_id)))

    def update(self, job_id: str, change: Update) -> JobRecord | None:
        def body(pipe: Any) -> JobRecord | None:
            current = self._decode(pipe.hgetall(self._key(job_id)))
            if current is None:
                return None
            new = change(current, self.now())
            if new is None:
                pipe.unwatch()
                return None
            pipe.multi()
            self._write(pipe, new)
            pipe.execute()
            return new

        return self._transact(self._key(job_id), body)

    def expired_running(self, now: float) -> list[str]:
        return [m.decode() for m in self._conn.zrangebyscore(self._running, "-inf", f"({now}")]

    def stale_queued(self, before: float) -> list[str]:
        return [m.decode() for m in self._conn.zrangebyscore(self._queued, "-inf", f"({before}")]

    def count_queued(self) -> int:
        return int(self._conn.zcard(self._queued))

    def purge_finished(self, before: float) -> int:
        return 0  # finished records expire by themselves (PEXPIRE in _write)

    def drop_all(self) -> None:
        keys = list(self._conn.scan_iter(match=f"{self._prefix}:*", count=500))
        if keys:
            self._conn.delete(*keys)

    def close(self) -> None:
        self._conn.close()


def job_hash(job: SimJob) -> str:
    """sha256 of the job's canonical JSON: tells a resubmission from a different job."""
    canonical = json.dumps(job.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def _job_message(job_id: str) -> None:
    """Body of the huey task: never run by huey (our workers read the id and claim the job)."""


class SimQueue:
    """One queue (transport + job records), opened from :class:`QueueSettings`.

    Clients use :meth:`submit` / :meth:`get` (usually through
    :class:`~service.sim.client.SimQueueClient`); workers use :meth:`next_job_id`,
    :meth:`claim`, :meth:`renew`, :meth:`finish`, :meth:`release` and :meth:`requeue_expired`.
    Each process opens its own instance; an instance may be shared by threads.
    """

    def __init__(self, settings: QueueSettings) -> None:
        import huey  # type: ignore[import-untyped]

        self.settings = settings
        self._store: _Store
        if settings.backend == "sqlite":
            path = settings.sqlite_path
            path.parent.mkdir(parents=True, exist_ok=True)
            self._huey = huey.SqliteHuey(
                name=settings.name, filename=str(path), results=False, utc=True, timeout=30
            )
            self._store = _SqliteStore(path, settings.name)
        else:
            self._huey = huey.RedisHuey(
                name=settings.name,
                url=settings.url,
                results=False,
                utc=True,
                blocking=True,
                read_timeout=settings.poll_s,
            )
            self._store = _RedisStore(settings.url, settings.name, settings.result_ttl_s)
        self._task = self._huey.task(name=_TASK_NAME)(_job_message)

    # -- clients -----------------------------------------------------------------------------

    def submit(self, job: SimJob) -> tuple[bool, SimResult]:
        """Queue ``job`` unless a job with its id exists; returns (created, status).

        Raises:
            InvalidInput: The id is taken by a *different* job (``field="job_id"``).
            QueueFull: ``max_pending`` jobs are queued already.
        """
        digest = job_hash(job)
        record = JobRecord(
            job_id=job.job_id,
            kind=job.kind,
            job_json=job.model_dump_json(),
            job_hash=digest,
            state="queued",
        )
        created, stored = self._store.create(record, self.settings.max_pending)
        if not created and stored.job_hash != digest:
            raise InvalidInput(
                f"job_id: {job.job_id!r} is already used by a different job", field="job_id"
            )
        if created:
            self._enqueue(job.job_id)
        return created, stored.to_result()

    def get(self, job_id: str) -> SimResult:
        """The job's current state (its stored result once finished).

        Raises:
            JobNotFound: No job with this id.
        """
        record = self._store.get(job_id)
        if record is None:
            raise JobNotFound(f"job_id: no sim job {job_id!r}", field="job_id")
        return record.to_result()

    def record(self, job_id: str) -> JobRecord | None:
        """The raw stored record (``None`` when absent)."""
        return self._store.get(job_id)

    def pending_messages(self) -> int:
        """Messages waiting in the transport (huey) queue."""
        return int(self._huey.pending_count())

    # -- workers -----------------------------------------------------------------------------

    def _enqueue(self, job_id: str) -> None:
        self._huey.enqueue(self._task.s(job_id))

    def resend(self, job_id: str) -> None:
        """Send another message for ``job_id`` (a worker that took one but will not run it)."""
        self._enqueue(job_id)

    def next_job_id(self) -> str | None:
        """Take the next message and return its job id (``None`` after ``poll_s`` without)."""
        try:
            task = self._huey.dequeue()
        except Exception:  # an undecodable or foreign message: drop it, keep serving
            logger.exception("dropping an unreadable message from queue %s", self.settings.name)
            return None
        if task is None:
            if self.settings.backend == "sqlite":
                time.sleep(self.settings.poll_s)  # SQLite cannot block on an empty queue
            return None
        args = getattr(task, "args", ())
        return str(args[0]) if args else None

    def claim(self, job_id: str, *, worker: str) -> JobRecord | None:
        """Take the lease of ``job_id``: queued (or running with an expired lease) -> running.

        Returns the claimed record (its ``token`` identifies this attempt), or ``None`` when
        the job is absent, finished or running under a live lease (a duplicate message).
        """
        token = uuid.uuid4().hex
        lease = self.settings.lease_s

        def change(record: JobRecord, now: float) -> JobRecord | None:
            if record.state == "running" and record.lease_expires > now:
                return None
            if record.state not in ("queued", "running"):
                return None
            return replace(
                record,
                state="running",
                attempts=record.attempts + 1,
                token=token,
                worker=worker,
                lease_expires=now + lease,
                started_at=now,
            )

        claimed = self._store.update(job_id, change)
        return claimed if claimed is not None and claimed.token == token else None

    def renew(self, job_id: str, token: str) -> bool:
        """Extend the lease of the attempt ``token``; False when it is no longer ours."""
        lease = self.settings.lease_s

        def change(record: JobRecord, now: float) -> JobRecord | None:
            if record.state != "running" or record.token != token:
                return None
            return replace(record, lease_expires=now + lease)

        return self._store.update(job_id, change) is not None

    def finish(
        self,
        job_id: str,
        *,
        results: list[TrialOutcome] | None = None,
        error: JobError | None = None,
    ) -> bool:
        """Write the job's final result, unless it has one already (first result wins).

        Any attempt may finish the job, also one whose lease was taken over: the work is the
        same, and idempotent writing keeps exactly one result. Returns True when written.
        """

        def change(record: JobRecord, now: float) -> JobRecord | None:
            if record.done:
                return None
            state: JobState = "failed" if error is not None else "succeeded"
            result = SimResult(
                job_id=record.job_id,
                kind=record.kind,
                state=state,
                attempts=record.attempts,
                results=results or [],
                error=error,
                timings=record.timings(finished_at=now),
            )
            return replace(
                record,
                state=state,
                token="",
                lease_expires=0.0,
                finished_at=now,
                result_json=result.model_dump_json(),
            )

        return self._store.update(job_id, change) is not None

    def release(self, job_id: str, token: str) -> bool:
        """Give a running job back (graceful shutdown): running -> queued, enqueued again."""

        def change(record: JobRecord, now: float) -> JobRecord | None:
            if record.state != "running" or record.token != token:
                return None
            return replace(record, state="queued", token="", lease_expires=0.0, enqueued_at=now)

        if self._store.update(job_id, change) is None:
            return False
        self._enqueue(job_id)
        return True

    def requeue_expired(self) -> list[str]:
        """The reaper: recover jobs of dead workers and lost messages; returns the ids sent.

        Safe to run from every worker at once: each step is a compare-and-set on the record.
        """
        settings, store = self.settings, self._store
        now = store.now()
        sent = [job_id for job_id in store.expired_running(now) if self._reap_running(job_id)]
        # A queued job's message is normally in the transport queue. It is missing only after
        # a crash between record and message or between dequeue and claim; once the queue has
        # drained (or after stale_queued_s) such jobs get a new message. Duplicates are
        # harmless: the claim drops them.
        drained = self.pending_messages() == 0
        cutoff = now - (settings.lease_s if drained else settings.stale_queued_s)
        for job_id in store.stale_queued(cutoff):
            if self._touch_queued(job_id, cutoff):
                sent.append(job_id)
        store.purge_finished(now - settings.result_ttl_s)
        return sent

    def _reap_running(self, job_id: str) -> bool:
        settings = self.settings
        outcome: list[str] = []

        def change(record: JobRecord, now: float) -> JobRecord | None:
            if record.state != "running" or record.lease_expires > now:
                return None
            if record.attempts >= settings.max_attempts:
                outcome.append("failed")
                error = JobError(
                    code="worker_lost",
                    message=(
                        f"the worker running this job died {record.attempts} time(s) "
                        f"(max_attempts={settings.max_attempts}); not retried"
                    ),
                )
                result = SimResult(
                    job_id=record.job_id,
                    kind=record.kind,
                    state="failed",
                    attempts=record.attempts,
                    error=error,
                    timings=record.timings(finished_at=now),
                )
                return replace(
                    record,
                    state="failed",
                    token="",
                    lease_expires=0.0,
                    finished_at=now,
                    result_json=result.model_dump_json(),
                )
            outcome.append("queued")
            return replace(record, state="queued", token="", lease_expires=0.0, enqueued_at=now)

        if self._store.update(job_id, change) is None or outcome[-1] != "queued":
            return False
        logger.warning("job %s: its worker died (lease expired); queued again", job_id)
        self._enqueue(job_id)
        return True

    def _touch_queued(self, job_id: str, cutoff: float) -> bool:
        def change(record: JobRecord, now: float) -> JobRecord | None:
            if record.state != "queued" or record.enqueued_at >= cutoff:
                return None
            return replace(record, enqueued_at=now)

        if self._store.update(job_id, change) is None:
            return False
        logger.warning("job %s: queued without a message; sent again", job_id)
        self._enqueue(job_id)
        return True

    # -- administration ----------------------------------------------------------------------

    def drop_all(self) -> None:
        """Delete every job record and message of this queue (tests, administration)."""
        self._store.drop_all()
        self._huey.flush()

    def close(self) -> None:
        """Release connections."""
        self._store.close()
        with contextlib.suppress(Exception):
            self._huey.storage.close()

    def __enter__(self) -> SimQueue:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
