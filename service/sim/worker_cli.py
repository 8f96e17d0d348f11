"""``ffhflow sim-worker``: run the PyBullet sim worker pool on a job queue.

- ``ffhflow sim-worker --queue sqlite:////var/lib/ffhflow/sim.db --workers 2`` (one machine)
- ``ffhflow sim-worker --queue redis://10.0.0.5:6379/0 --workers 4`` (on every machine)

SIGTERM or Ctrl-C stops it gracefully: running jobs get ``--drain`` seconds to finish, then
go back to the queue. See ``docs/sim-queue.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from service.sim.queue import QueueSettings
from service.sim.worker import WorkerSettings, configure_logging, run_workers


def add_queue_arguments(parser: argparse.ArgumentParser, *, required: bool = True) -> None:
    """``--queue`` / ``--queue-name`` (shared with ``ffhflow sim-jobs``)."""
    parser.add_argument(
        "--queue",
        required=required,
        metavar="URL",
        help="sqlite:///relative.db, sqlite:////absolute.db or redis://host:port/db",
    )
    parser.add_argument(
        "--queue-name",
        default="ffhflow_sim",
        metavar="NAME",
        help="queue name / key prefix; clients and workers must agree (default ffhflow_sim)",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the worker's options on ``parser``."""
    add_queue_arguments(parser)
    parser.add_argument("--workers", type=int, default=1, metavar="N", help="worker processes")
    parser.add_argument(
        "--objects",
        action="append",
        type=Path,
        default=[],
        metavar="DIR",
        help="folder of registered objects (<DIR>/<id>/model.urdf); repeatable",
    )
    parser.add_argument(
        "--lease", type=float, default=30.0, metavar="S", help="job lease [s] (default 30)"
    )
    parser.add_argument(
        "--max-attempts",
        type=int,
        default=3,
        metavar="K",
        help="a job whose worker died K times fails with worker_lost (default 3)",
    )
    parser.add_argument(
        "--drain",
        type=float,
        default=30.0,
        metavar="S",
        help="on SIGTERM, how long running jobs may finish [s] (default 30)",
    )
    parser.add_argument(
        "--enable-test-kinds",
        action="store_true",
        help="also run the 'test.sleep' job kind (queue tests, smoke checks)",
    )
    parser.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING"])


def run(args: argparse.Namespace) -> int:
    """Run the pool until SIGTERM / SIGINT; returns the exit code."""
    if args.workers < 1:
        raise SystemExit("ffhflow sim-worker: --workers must be at least 1")
    configure_logging(args.log_level)
    queue = QueueSettings(
        url=args.queue,
        name=args.queue_name,
        lease_s=args.lease,
        max_attempts=args.max_attempts,
    )
    settings = WorkerSettings(
        queue=queue,
        workers=args.workers,
        object_roots=tuple(path.resolve() for path in args.objects),
        drain_s=args.drain,
        enable_test_kinds=args.enable_test_kinds,
        log_level=args.log_level,
    )
    return run_workers(settings)
