"""``ffhflow sim-jobs``: submit validation jobs and read them back by id.

- ``ffhflow sim-jobs submit job.json --queue URL`` (``-`` reads stdin; ``--wait S`` waits)
- ``ffhflow sim-jobs status JOB_ID --queue URL``
- ``ffhflow sim-jobs wait JOB_ID --timeout S --queue URL``

Each prints the job's :class:`~service.sim.messages.SimResult` as JSON. Exit codes: 0 done or
accepted, 1 the job failed or the request was refused (message on stderr), 3 ``wait`` timed out
before the job finished.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from service.errors import GraspServiceError
from service.sim.client import SimQueueClient
from service.sim.messages import SimResult
from service.sim.queue import QueueSettings
from service.sim.worker_cli import add_queue_arguments

EXIT_FAILED = 1
EXIT_NOT_FINISHED = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``submit``, ``status`` and ``wait`` actions on ``parser``."""
    actions = parser.add_subparsers(dest="jobs_command", required=True, metavar="ACTION")
    submit = actions.add_parser("submit", help="submit a job (SimJob JSON)")
    submit.add_argument("file", metavar="FILE.json", help="the job; '-' reads stdin")
    submit.add_argument("--wait", type=float, default=0.0, metavar="S", help="then wait S s")
    status = actions.add_parser("status", help="print a job's status")
    status.add_argument("job_id", metavar="JOB_ID")
    wait = actions.add_parser("wait", help="wait for a job to finish")
    wait.add_argument("job_id", metavar="JOB_ID")
    wait.add_argument("--timeout", type=float, required=True, metavar="S", help="seconds")
    for action in (submit, status, wait):
        add_queue_arguments(action)


def _print(result: SimResult) -> None:
    sys.stdout.write(result.model_dump_json(indent=2) + "\n")


def _exit_code(result: SimResult) -> int:
    if result.state == "failed":
        return EXIT_FAILED
    return 0 if result.done else EXIT_NOT_FINISHED


def run(args: argparse.Namespace) -> int:
    """Run the chosen action; returns the exit code."""
    settings = QueueSettings(url=args.queue, name=args.queue_name)
    try:
        with SimQueueClient(settings) as client:
            if args.jobs_command == "submit":
                text = sys.stdin.read() if args.file == "-" else Path(args.file).read_text()
                result = client.submit(text)
                if args.wait > 0:
                    result = client.wait(result.job_id, timeout_s=args.wait)
                    _print(result)
                    return _exit_code(result)
                _print(result)
                return EXIT_FAILED if result.state == "failed" else 0
            if args.jobs_command == "status":
                result = client.status(args.job_id)
                _print(result)
                return EXIT_FAILED if result.state == "failed" else 0
            result = client.wait(args.job_id, timeout_s=args.timeout)
            _print(result)
            return _exit_code(result)
    except GraspServiceError as error:
        sys.stderr.write(f"ffhflow sim-jobs: {error.code}: {error.message}\n")
        return EXIT_FAILED
