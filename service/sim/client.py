"""The Python API of the sim job queue: submit, status, wait, result.

The REST service (``POST /v1/validations``, ``GET /v1/validations/{id}``), the CLI and tests use
:class:`SimQueueClient`; workers run elsewhere (``ffhflow sim-worker``). The client is
synchronous (the data plane offloads it to its thread pool, guideline 12).

Example::

    client = SimQueueClient(QueueSettings(url="sqlite:////var/lib/ffhflow/sim.db"))
    client.submit(job)                       # idempotent on job.job_id
    status = client.wait(job.job_id, timeout_s=60.0)
    outcomes = client.result(job.job_id)     # raises the job's error if it failed
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from service.errors import GraspServiceError, JobPending
from service.sim.messages import SimJob, SimResult, TrialOutcome, parse_job
from service.sim.queue import QueueSettings, SimQueue


def _error_classes(base: type[GraspServiceError]) -> dict[str, type[GraspServiceError]]:
    found = {base.code: base}
    for sub in base.__subclasses__():
        for code, cls in _error_classes(sub).items():
            found.setdefault(code, cls)
    return found


def error_for(result: SimResult) -> GraspServiceError:
    """The :class:`~service.errors.GraspServiceError` of a failed job, by its error code.

    ``simulation_timeout`` becomes :class:`~service.errors.SimulationTimeout` (504),
    ``invalid_object`` :class:`~service.errors.InvalidObject` (400) and so on; codes without a
    class of their own (``worker_lost``, ``internal``) become a plain 500 error.
    """
    if result.error is None:
        raise ValueError(f"job {result.job_id!r} has no error (state {result.state})")
    cls = _error_classes(GraspServiceError).get(result.error.code, GraspServiceError)
    return cls(f"job {result.job_id}: {result.error.message}", field=result.error.field)


class SimQueueClient:
    """Submit validation jobs and read their results back by job id.

    Arguments:
        settings: Where the queue lives (the same settings as the workers').
    """

    def __init__(self, settings: QueueSettings) -> None:
        self.settings = settings
        self._queue = SimQueue(settings)

    def submit(self, job: SimJob | Mapping[str, Any] | str | bytes) -> SimResult:
        """Queue a job; a job with the same id and content is not queued again.

        Arguments:
            job: A :class:`SimJob` or its JSON / mapping form (validated here).

        Returns:
            The job's current status (``queued`` for a new job; for a resubmission, whatever
            the first submission has reached).

        Raises:
            InvalidInput: A malformed field (named), or the id is taken by a different job.
            PayloadTooLarge: The inline object is over the size limit.
            QueueFull: The queue holds ``max_pending`` jobs (429; retry later).
        """
        parsed = job if isinstance(job, SimJob) else parse_job(job)
        _, status = self._queue.submit(parsed)
        return status

    def status(self, job_id: str) -> SimResult:
        """The job's state now.

        Raises:
            JobNotFound: No job with this id (404).
        """
        return self._queue.get(job_id)

    def wait(self, job_id: str, *, timeout_s: float, poll_s: float = 0.05) -> SimResult:
        """Wait until the job has finished or ``timeout_s`` passed; returns the latest status.

        Check ``.done`` on the returned status: a job still queued or running after
        ``timeout_s`` is returned as it is.

        Raises:
            JobNotFound: No job with this id.
        """
        deadline = time.monotonic() + timeout_s
        delay = poll_s
        while True:
            status = self.status(job_id)
            remaining = deadline - time.monotonic()
            if status.done or remaining <= 0:
                return status
            time.sleep(min(delay, remaining))
            delay = min(delay * 1.5, 0.5)

    def result(self, job_id: str, *, timeout_s: float = 0.0) -> list[TrialOutcome]:
        """The per-grasp outcomes of a job that succeeded (waiting up to ``timeout_s``).

        Raises:
            JobNotFound: No job with this id.
            JobPending: Not finished yet (503; ask again later).
            GraspServiceError: The job failed; the subclass matches its error code, e.g.
                :class:`~service.errors.SimulationTimeout` (504) for a job past its timeout.
        """
        status = self.wait(job_id, timeout_s=timeout_s) if timeout_s > 0 else self.status(job_id)
        if status.state == "succeeded":
            return list(status.results)
        if status.state == "failed":
            raise error_for(status)
        raise JobPending(f"job {job_id}: still {status.state}; ask again later", field="job_id")

    def close(self) -> None:
        """Release the queue's connections."""
        self._queue.close()

    def __enter__(self) -> SimQueueClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
