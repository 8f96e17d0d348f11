"""The sim worker: N processes that take jobs from a :class:`~service.sim.queue.SimQueue`.

Process layout (``ffhflow sim-worker --workers N``)::

    supervisor            signals -> stop event; restarts a worker process that died
    +-- worker 1..N       spawned; loop: reap, take a message, claim, run an attempt
        +-- job child     forked per attempt; owns its PyBullet client; killed on timeout

- **Per-job timeout**: the job runs in a forked child, so a job past ``timeout_s`` (even one
  stuck inside PyBullet's C code) is killed with SIGKILL and fails with ``simulation_timeout``;
  the worker goes on with the next job. A child that dies on its own (a segfault in a mesh
  loader) fails its job with ``internal``; the worker goes on.
- **Bad input** (mesh that does not load, empty, not watertight, too large; wrong shapes, NaN;
  bad settings) fails the job with a clear error naming the field; the worker goes on.
- **Signals**: workers ignore SIGINT (the terminal's Ctrl-C is the supervisor's, which stops
  them); SIGTERM to the supervisor or a worker is graceful: no new jobs, a running job may
  finish for ``drain_s``, then it is killed and given back to the queue (not failed). Job
  children ignore SIGINT and SIGTERM: their worker decides when they stop.
- **SIGKILL** of anything (or the machine) is covered by the queue's leases: the job runs
  again on another worker once its lease expires (``docs/sim-queue.md``).

Job kinds are a registry (:data:`JOB_KINDS`): ``"validate"`` runs the lift test
(:func:`service.sim.trial.run_trials`). ``"test.sleep"`` (:data:`TEST_JOB_KINDS`, only with
``enable_test_kinds``) sleeps and returns no outcomes: it exercises the queue machinery (crash
recovery, idempotency, timeouts) without simulation, and serves as a smoke check of a pool.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import shutil
import signal
import socket
import tempfile
import time
import xml.etree.ElementTree as ElementTree
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from types import FrameType
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from service.errors import (
    GraspServiceError,
    InvalidInput,
    InvalidObject,
    PayloadTooLarge,
    SimulationTimeout,
)
from service.sim.messages import (
    JobError,
    ObjectRef,
    SimJob,
    TrialOutcome,
    error_from_validation,
)
from service.sim.queue import JobRecord, QueueSettings, SimQueue

logger = logging.getLogger(__name__)

MAX_MESH_FACES = 200_000
"""Most triangles in an inline mesh (a simulation collision mesh needs far fewer)."""

MAX_OBJECT_EXTENT_M = 1.0
"""Largest side of an inline mesh's bounding box [m]; larger usually means millimetres."""


@dataclass(frozen=True)
class JobContext:
    """What a job function may use besides the job."""

    object_roots: tuple[Path, ...]
    """Folders holding registered objects (``<root>/<id>/model.urdf``)."""
    scratch: Path
    """An empty folder of this attempt (inline objects are written here), removed after."""


JobFunction = Callable[[SimJob, JobContext], list[TrialOutcome]]
"""A job kind: runs one job in the job child and returns one outcome per grasp.

Raise a :class:`~service.errors.GraspServiceError` (naming the field) for bad input."""


# -- objects ---------------------------------------------------------------------------------


def resolve_registered(object_id: str, roots: tuple[Path, ...]) -> Path:
    """Path of the registered object ``object_id``: ``<root>/<id>/model.urdf`` or a file.

    Raises:
        InvalidObject: No such object under any root (``field="object.registered_id"``).
    """
    for root in roots:
        for candidate in (
            root / object_id / "model.urdf",
            root / f"{object_id}.urdf",
            root / f"{object_id}.obj",
            root / f"{object_id}.stl",
        ):
            if candidate.is_file():
                return candidate
    where = ", ".join(str(root) for root in roots) or "(this worker has no object roots)"
    raise InvalidObject(
        f"object.registered_id: no object {object_id!r} under {where}",
        field="object.registered_id",
    )


def check_mesh(path: Path, *, field: str, file_type: str, watertight: bool) -> None:
    """Load a mesh with trimesh and check it is usable for simulation.

    Raises:
        InvalidObject: It does not load, is empty, spans more than
            :data:`MAX_OBJECT_EXTENT_M`, or is open while ``watertight`` is required.
        PayloadTooLarge: More than :data:`MAX_MESH_FACES` triangles.
    """
    import trimesh

    try:
        mesh = trimesh.load(str(path), file_type=file_type, force="mesh")
    except Exception as error:
        raise InvalidObject(
            f"{field}: could not be loaded as a {file_type.upper()} mesh "
            f"({type(error).__name__}: {error})",
            field=field,
        ) from error
    faces = len(getattr(mesh, "faces", ()))
    if not isinstance(mesh, trimesh.Trimesh) or faces == 0:
        raise InvalidObject(
            f"{field}: the {file_type.upper()} mesh is empty (no faces)", field=field
        )
    if faces > MAX_MESH_FACES:
        raise PayloadTooLarge(
            f"{field}: the mesh has {faces} faces, the limit is {MAX_MESH_FACES}", field=field
        )
    extent = float(max(mesh.extents))
    if extent > MAX_OBJECT_EXTENT_M:
        raise InvalidObject(
            f"{field}: the mesh spans {extent:.3g} m; meshes must be in metres and at most "
            f"{MAX_OBJECT_EXTENT_M} m across",
            field=field,
        )
    if watertight and not mesh.is_watertight:
        raise InvalidObject(
            f"{field}: the mesh is not watertight; a bare mesh's mass and inertia need a "
            "closed surface (repair it, or send a URDF with its own inertia, or set "
            "object.require_watertight=false)",
            field=field,
        )


def _urdf_meshes(urdf_text: str) -> list[str]:
    try:
        root = ElementTree.fromstring(urdf_text)
    except ElementTree.ParseError as error:
        raise InvalidObject(
            f"object.urdf_text: not valid XML ({error})", field="object.urdf_text"
        ) from error
    if root.tag != "robot" or root.find("link") is None:
        raise InvalidObject(
            "object.urdf_text: expected a <robot> with at least one <link>",
            field="object.urdf_text",
        )
    return [mesh.get("filename", "") for mesh in root.iter("mesh")]


def prepare_object(ref: ObjectRef, context: JobContext) -> Path:
    """Resolve or write the job's object and check it; returns the path for ``run_trials``.

    Raises:
        InvalidObject: Unknown id, unreadable URDF, a mesh that does not load or is empty,
            an open bare mesh, a URDF naming a mesh it was not sent with.
        PayloadTooLarge: A mesh with too many faces.
    """
    if ref.registered_id is not None:
        return resolve_registered(ref.registered_id, context.object_roots)
    if ref.mesh_bytes is not None:
        assert ref.mesh_format is not None
        path = context.scratch / f"object.{ref.mesh_format}"
        path.write_bytes(ref.mesh_bytes)
        check_mesh(
            path,
            field="object.mesh_bytes",
            file_type=ref.mesh_format,
            watertight=ref.require_watertight,
        )
        return path
    assert ref.urdf_text is not None
    for name in _urdf_meshes(ref.urdf_text):
        if name not in ref.assets:
            raise InvalidObject(
                f"object.urdf_text: mesh {name!r} is not among object.assets "
                f"({sorted(ref.assets)}); mesh file names must match an asset exactly",
                field="object.urdf_text",
            )
    for name, data in ref.assets.items():
        asset = context.scratch / name
        asset.write_bytes(data)
        suffix = asset.suffix.lower().lstrip(".")
        if suffix in ("obj", "stl"):
            check_mesh(asset, field=f"object.assets.{name}", file_type=suffix, watertight=False)
    path = context.scratch / "model.urdf"
    path.write_text(ref.urdf_text, encoding="utf-8")
    return path


# -- job kinds -------------------------------------------------------------------------------


def _settings_of(model: type[BaseModel], job: SimJob) -> Any:
    try:
        return model.model_validate(job.settings)
    except ValidationError as error:
        raise error_from_validation(error, prefix="settings") from error


def run_validation(job: SimJob, context: JobContext) -> list[TrialOutcome]:
    """The ``"validate"`` kind: the lift test of each grasp (``trial.run_trials``)."""
    import numpy as np

    from service.geometry.grasps import GraspBatch
    from service.sim.trial import TrialSettings, run_trials

    assert job.object is not None and job.grasps is not None  # SimJob checks it for validate
    settings = _settings_of(TrialSettings, job)
    grasps = job.grasps
    try:
        batch = GraspBatch(
            np.asarray(grasps.rotations, dtype=np.float64),
            np.asarray(grasps.translations, dtype=np.float64),
            np.asarray(grasps.joints, dtype=np.float64),
            grasps.frame_id,
            tuple(grasps.joint_names),
        )
    except InvalidInput as error:
        name = f"grasps.{error.field}" if error.field else "grasps"
        raise InvalidInput(f"grasps.{error.message}", field=name) from error
    path = prepare_object(job.object, context)
    pose = None if job.object_pose is None else np.asarray(job.object_pose, dtype=np.float64)
    trials = run_trials(path, batch, settings, object_pose=pose)
    return [TrialOutcome.model_validate(trial.model_dump()) for trial in trials]


class SleepSettings(BaseModel):
    """Settings of the ``"test.sleep"`` kind."""

    model_config = ConfigDict(extra="forbid")

    seconds: float = Field(default=0.0, ge=0.0, le=3600.0)
    """How long the job sleeps [s]."""
    record: str | None = None
    """A file to which every start of the job appends a line (tests count runs with it)."""


def run_test_sleep(job: SimJob, context: JobContext) -> list[TrialOutcome]:
    """The ``"test.sleep"`` kind: sleep ``settings.seconds`` and return no outcomes."""
    settings: SleepSettings = _settings_of(SleepSettings, job)
    if settings.record is not None:
        with open(settings.record, "a", encoding="utf-8") as handle:
            handle.write(f"{job.job_id} {os.getpid()}\n")
    time.sleep(settings.seconds)
    return []


JOB_KINDS: Mapping[str, JobFunction] = {"validate": run_validation}
"""The production job kinds."""

TEST_JOB_KINDS: Mapping[str, JobFunction] = {"test.sleep": run_test_sleep}
"""Kinds for queue tests and smoke checks, registered only with ``enable_test_kinds``."""


# -- settings --------------------------------------------------------------------------------


@dataclass(frozen=True)
class WorkerSettings:
    """How a worker pool runs (built by the CLI or a test, passed down)."""

    queue: QueueSettings
    workers: int = 1
    """Worker processes (each runs one job at a time)."""
    object_roots: tuple[Path, ...] = ()
    """Folders of registered objects."""
    drain_s: float = 30.0
    """After SIGTERM, how long a running job may still finish [s] before it is given back."""
    enable_test_kinds: bool = False
    """Also run :data:`TEST_JOB_KINDS`."""
    kinds: Mapping[str, JobFunction] = field(default_factory=dict)
    """Extra kinds (override the built-in ones)."""
    log_level: str = "INFO"

    def job_kinds(self) -> dict[str, JobFunction]:
        """The kinds this pool runs."""
        kinds = dict(JOB_KINDS)
        if self.enable_test_kinds:
            kinds.update(TEST_JOB_KINDS)
        kinds.update(self.kinds)
        return kinds


# -- one attempt -----------------------------------------------------------------------------


def _error_of(error: BaseException) -> JobError:
    if isinstance(error, GraspServiceError):
        return JobError(code=error.code, message=error.message, field=error.field)
    if isinstance(error, ValidationError):
        return _error_of(error_from_validation(error))
    return JobError(code="internal", message=f"{type(error).__name__}: {error}")


def _die_with_parent() -> None:
    """Linux: SIGKILL this process when its parent dies (no orphaned simulations)."""
    with contextlib.suppress(Exception):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL))


def _child_main(conn: Connection, job: SimJob, function: JobFunction, context: JobContext) -> None:
    """Body of the job child: run the job, send ``{"results": [...]}`` or ``{"error": {...}}``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _die_with_parent()
    message: dict[str, Any]
    try:
        outcomes = function(job, context)
        message = {"results": [outcome.model_dump(mode="json") for outcome in outcomes]}
    except BaseException as error:  # the child reports everything; the worker decides
        message = {"error": _error_of(error).model_dump(mode="json")}
    conn.send(message)
    conn.close()


@dataclass
class _Stop:
    """When to stop: set by SIGTERM, the supervisor's event, or the supervisor's death."""

    event: Any = None
    requested_at: float | None = None
    parent: int = field(default_factory=os.getppid)

    def requested(self) -> bool:
        if self.requested_at is None and (
            (self.event is not None and self.event.is_set()) or os.getppid() != self.parent
        ):
            self.requested_at = time.monotonic()
        return self.requested_at is not None

    def request(self) -> None:
        if self.requested_at is None:
            self.requested_at = time.monotonic()


def _kill(process: multiprocessing.process.BaseProcess) -> None:
    if process.is_alive():
        process.kill()
    process.join(5.0)


def run_attempt(
    queue: SimQueue,
    record: JobRecord,
    settings: WorkerSettings,
    *,
    stop: _Stop | None = None,
) -> str:
    """Run one claimed attempt to its end and write the result; returns what happened.

    Returns ``"succeeded"``, ``"failed"``, ``"released"`` (given back on shutdown) or
    ``"superseded"`` (another attempt wrote the result first).
    """
    stop = stop or _Stop()
    try:
        job = record.job()
    except ValidationError as error:
        return _finish(queue, record, error=_error_of(error))
    function = settings.job_kinds().get(job.kind)
    if function is None:
        failure = JobError(
            code="invalid_request",
            message=f"kind: unknown job kind {job.kind!r}; this worker runs "
            f"{sorted(settings.job_kinds())}",
            field="kind",
        )
        return _finish(queue, record, error=failure)

    scratch = Path(tempfile.mkdtemp(prefix=f"ffhflow-sim-{job.job_id}-"))
    try:
        return _supervise(queue, record, job, function, settings, stop, scratch)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _supervise(
    queue: SimQueue,
    record: JobRecord,
    job: SimJob,
    function: JobFunction,
    settings: WorkerSettings,
    stop: _Stop,
    scratch: Path,
) -> str:
    """Fork the job child and watch it: lease renewal, timeout, drain on shutdown."""
    context = multiprocessing.get_context("fork")
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(
        target=_child_main,
        args=(sender, job, function, JobContext(settings.object_roots, scratch)),
        name=f"sim-job-{job.job_id}",
        daemon=True,
    )
    started = time.monotonic()
    child.start()
    sender.close()
    deadline = started + job.timeout_s
    renew_every = queue.settings.lease_s / 3.0
    next_renew = started + renew_every
    message: dict[str, Any] | None = None
    try:
        while True:
            now = time.monotonic()
            if stop.requested() and stop.requested_at is not None:
                if now >= stop.requested_at + settings.drain_s:
                    _kill(child)
                    queue.release(job.job_id, record.token)
                    logger.info("job %s: given back to the queue on shutdown", job.job_id)
                    return "released"
                horizon = min(next_renew, deadline, stop.requested_at + settings.drain_s)
            else:
                horizon = min(next_renew, deadline)
            if receiver.poll(max(0.01, min(horizon - now, 1.0))):
                try:
                    message = receiver.recv()
                except EOFError:
                    message = None
                break
            now = time.monotonic()
            if now >= deadline:
                _kill(child)
                timeout = SimulationTimeout(
                    f"timeout_s: the job ran longer than its timeout_s={job.timeout_s:g} s "
                    "and was stopped",
                    field="timeout_s",
                )
                return _finish(queue, record, error=_error_of(timeout))
            if now >= next_renew:
                next_renew = now + renew_every
                try:
                    if not queue.renew(job.job_id, record.token):
                        logger.warning("job %s: lease lost; finishing anyway", job.job_id)
                except Exception:  # a store hiccup: the job goes on, the lease may lapse
                    logger.exception("job %s: could not renew the lease", job.job_id)
    finally:
        receiver.close()
        child.join(5.0)
        if child.is_alive():
            _kill(child)
    if message is None:
        code = child.exitcode
        how = f"signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        failure = JobError(
            code="internal", message=f"the simulation process died ({how}) without a result"
        )
        return _finish(queue, record, error=failure)
    if "error" in message:
        return _finish(queue, record, error=JobError.model_validate(message["error"]))
    outcomes = [TrialOutcome.model_validate(item) for item in message["results"]]
    return _finish(queue, record, results=outcomes)


def _finish(
    queue: SimQueue,
    record: JobRecord,
    *,
    results: list[TrialOutcome] | None = None,
    error: JobError | None = None,
) -> str:
    if not queue.finish(record.job_id, results=results, error=error):
        logger.info("job %s: already finished by another attempt", record.job_id)
        return "superseded"
    if error is not None:
        logger.info("job %s failed: %s: %s", record.job_id, error.code, error.message)
        return "failed"
    logger.info("job %s succeeded (%d outcomes)", record.job_id, len(results or []))
    return "succeeded"


# -- the worker loop -------------------------------------------------------------------------


def _preload(kinds: Mapping[str, JobFunction]) -> None:
    """Import the simulation stack once per worker, so each forked job child starts warm."""
    if "validate" not in kinds:
        return
    try:
        from service.sim.pybullet_world import hand_urdf_path, pybullet

        pybullet()
        hand_urdf_path()
    except GraspServiceError as error:  # e.g. DependencyMissing: jobs fail with its code
        logger.warning("validate jobs will fail: %s", error.message)


def serve(settings: WorkerSettings, *, stop: _Stop, name: str) -> None:
    """The loop of one worker process until ``stop`` is requested."""
    _preload(settings.job_kinds())
    queue = SimQueue(settings.queue)
    reap_every = max(0.2, min(queue.settings.lease_s / 2.0, 10.0))
    next_reap = 0.0
    logger.info("worker %s serving queue %s", name, settings.queue.name)
    try:
        while not stop.requested():
            try:
                if time.monotonic() >= next_reap:
                    queue.requeue_expired()
                    next_reap = time.monotonic() + reap_every
                job_id = queue.next_job_id()
                if job_id is None:
                    continue
                if stop.requested():
                    queue.resend(job_id)  # not ours to run any more
                    break
                record = queue.claim(job_id, worker=name)
                if record is None:
                    continue  # a duplicate message: the job runs elsewhere or is finished
                logger.info("job %s: attempt %d", job_id, record.attempts)
                run_attempt(queue, record, settings, stop=stop)
            except Exception:  # a store hiccup must not end the worker
                logger.exception("worker %s: error in the serve loop; retrying in 1 s", name)
                time.sleep(1.0)
    finally:
        queue.close()
        logger.info("worker %s stopped", name)


def configure_logging(level: str) -> None:
    """Log to stderr with the process id (several workers share one terminal)."""
    logging.basicConfig(
        level=level,
        format="%(asctime)s %(levelname)s [%(process)d] %(name)s: %(message)s",
    )


def _worker_main(settings: WorkerSettings, event: Any, index: int) -> None:
    """Entry point of a spawned worker process."""
    configure_logging(settings.log_level)
    stop = _Stop(event=event)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the supervisor's business

    def on_term(signum: int, frame: FrameType | None) -> None:
        stop.request()

    signal.signal(signal.SIGTERM, on_term)
    serve(settings, stop=stop, name=f"{socket.gethostname()}:{os.getpid()}:{index}")


def run_workers(settings: WorkerSettings) -> int:
    """Run the supervisor and ``settings.workers`` worker processes until SIGTERM / SIGINT.

    A worker process that dies is started again. Returns the exit code (0).
    """
    context = multiprocessing.get_context("spawn")
    event = context.Event()
    stopping: list[int] = []

    def on_signal(signum: int, frame: FrameType | None) -> None:
        # Only a flag: setting the multiprocessing Event here could deadlock with a wait on
        # it that this very signal interrupted.
        stopping.append(signum)

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}

    def start(index: int) -> multiprocessing.process.BaseProcess:
        process = context.Process(
            target=_worker_main, args=(settings, event, index), name=f"sim-worker-{index}"
        )
        process.start()
        return process

    try:
        processes = [start(index) for index in range(settings.workers)]
        started = [time.monotonic()] * settings.workers
        delays = [0.0] * settings.workers
        restart_at: list[float | None] = [None] * settings.workers
        while not stopping:
            time.sleep(0.2)
            now = time.monotonic()
            for index, process in enumerate(processes):
                if process.is_alive() or stopping:
                    continue
                if restart_at[index] is None:
                    # A worker that dies soon after starting (bad queue url, full disk) is
                    # restarted with a growing delay instead of in a tight loop.
                    quick = now - started[index] < 10.0
                    delays[index] = min(30.0, max(1.0, 2.0 * delays[index])) if quick else 0.0
                    restart_at[index] = now + delays[index]
                    logger.warning(
                        "worker process %s exited (%s); starting it again in %g s",
                        process.pid,
                        process.exitcode,
                        delays[index],
                    )
                restart = restart_at[index]
                if restart is not None and now >= restart:
                    processes[index] = start(index)
                    started[index], restart_at[index] = time.monotonic(), None
        event.set()
        logger.info("stopping %d worker(s) (drain %g s)", len(processes), settings.drain_s)
        for process in processes:
            process.join(settings.drain_s + 10.0)
            if process.is_alive():
                _kill(process)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
