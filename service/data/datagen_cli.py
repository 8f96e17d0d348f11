"""``ffhflow datagen``: generate the training dataset (views + simulated heuristic grasps).

    ffhflow datagen --objects data/objects --out data/dataset [--splits train similar]
                    [--views K] [--grasps M] [--seed S] [--workers N] [--limit N]
                    [--max-points N] [--voxel M] [--no-reject-collisions]
                    [--queue URL [--queue-name NAME]]
                    [--sampler-model NAME [--model-store DIR] [--samples-per-view N]]

With ``--sampler-model`` the grasps come from a served model instead of the heuristic (its
collision-free samples on every view, simulated and labelled the same way: on-policy data
for the evaluator; ``--grasps`` and ``--reject-collisions`` are then unused).

Re-running the same command resumes: complete objects are skipped. A progress bar with an
ETA goes to stderr, the summary (counts per split, family and label) to stdout; it is also
stored in ``<out>/dataset.json``. Exit codes: 0 done, 1 some objects failed (re-run to retry
them), 2 bad arguments. See ``docs/data.md`` ("The dataset").
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TextIO

from service.errors import GraspServiceError

# Equal to service.data.objects.SPLITS and service.data.datagen's defaults (a test checks
# it); not imported, so that ``ffhflow --help`` does not load trimesh and pydantic models.
SPLITS = ("train", "similar", "novel")
DEFAULT_VIEWS = 20
DEFAULT_GRASPS = 1200


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``datagen`` options on ``parser``."""
    parser.add_argument(
        "--objects", required=True, type=Path, metavar="DIR", help="object set (manifest.json)"
    )
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="dataset folder")
    parser.add_argument(
        "--splits",
        nargs="+",
        default=["train"],
        metavar="SPLIT",
        help=f"splits to generate, of {', '.join(SPLITS)} (default train)",
    )
    parser.add_argument(
        "--views",
        type=int,
        default=DEFAULT_VIEWS,
        metavar="K",
        help=f"views per object (default {DEFAULT_VIEWS})",
    )
    parser.add_argument(
        "--grasps",
        type=int,
        default=DEFAULT_GRASPS,
        metavar="M",
        help=f"grasps per object (default {DEFAULT_GRASPS})",
    )
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="dataset seed (default 0)")
    parser.add_argument(
        "--workers", type=int, default=1, metavar="N", help="local processes (default 1)"
    )
    parser.add_argument(
        "--limit", type=int, default=None, metavar="N", help="at most N objects per split"
    )
    parser.add_argument(
        "--max-points",
        type=int,
        default=0,
        metavar="N",
        help="keep at most N points per view (seeded random subset; default 0 = all)",
    )
    parser.add_argument(
        "--voxel",
        type=float,
        default=0.0,
        metavar="M",
        help="keep one point per voxel of M metres (default 0 = off)",
    )
    parser.add_argument(
        "--reject-collisions",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="sample only grasps whose hand clears the cloud and the table (fewer than M "
        "per object may be stored; default on)",
    )
    parser.add_argument(
        "--queue",
        default=None,
        metavar="URL",
        help="run the trials on the sim job queue (sqlite:///x.db, redis://host:port/db)",
    )
    parser.add_argument(
        "--queue-name",
        default="ffhflow_sim",
        metavar="NAME",
        help="queue name (default ffhflow_sim)",
    )
    parser.add_argument(
        "--sampler-model",
        default=None,
        metavar="NAME",
        help="sample the grasps with this model of --model-store (NAME: its latest version, "
        "or NAME@VERSION) instead of the heuristic",
    )
    parser.add_argument(
        "--model-store",
        type=Path,
        default=Path("model_store"),
        metavar="DIR",
        help="model store of --sampler-model (default model_store)",
    )
    parser.add_argument(
        "--samples-per-view",
        type=int,
        default=100,
        metavar="N",
        help="with --sampler-model: samples per view, collision-free ones simulated (default 100)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


class EtaPrinter:
    """A one-line progress bar with rate and ETA, redrawn in place on a terminal.

    On a pipe or file it writes a plain line at most every ``interval_s`` (and the last one).
    """

    def __init__(self, stream: TextIO, *, width: int = 30, interval_s: float = 10.0) -> None:
        self.stream = stream
        self.width = width
        self.interval_s = interval_s
        self.tty = stream.isatty()
        self._last = -float("inf")

    def __call__(self, event: object) -> None:
        from service.data.datagen import ProgressEvent

        assert isinstance(event, ProgressEvent)
        now = time.monotonic()
        final = event.done >= event.total
        if not self.tty and not final and now - self._last < self.interval_s:
            return
        self._last = now
        line = self.line(event)
        if self.tty:
            self.stream.write("\r" + line + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def line(self, event: object) -> str:
        """The progress line for ``event`` (a :class:`~service.data.datagen.ProgressEvent`)."""
        from service.data.datagen import ProgressEvent

        assert isinstance(event, ProgressEvent)
        fraction = event.done / event.total if event.total else 1.0
        filled = round(self.width * fraction)
        bar = "#" * filled + "." * (self.width - filled)
        rate = event.trials / event.elapsed_s if event.elapsed_s > 0 else 0.0
        remaining = event.total - event.done
        eta = event.elapsed_s / event.done * remaining if event.done else float("nan")
        failed = f", {event.failed} failed" if event.failed else ""
        return (
            f"[{bar}] {event.done}/{event.total} objects{failed}, {event.trials} trials "
            f"({rate:.1f}/s), elapsed {_clock(event.elapsed_s)}, ETA {_clock(eta)}"
        )


def _clock(seconds: float) -> str:
    """``h:mm:ss`` (``--:--`` when unknown)."""
    if seconds != seconds or seconds == float("inf"):
        return "--:--"
    whole = int(round(seconds))
    return f"{whole // 3600}:{whole % 3600 // 60:02d}:{whole % 60:02d}"


def run(args: argparse.Namespace) -> int:
    """Generate the dataset; returns the exit code (0 ok, 1 objects failed, 2 bad input)."""
    from service.data.datagen import (
        QueueOptions,
        format_summary,
        generate_dataset,
        make_settings,
    )

    try:
        sampler = None
        if args.sampler_model is not None:
            from service.data.model_sampler import model_sampler_settings

            sampler = model_sampler_settings(
                args.model_store, args.sampler_model, samples_per_view=args.samples_per_view
            )
        settings = make_settings(
            seed=args.seed,
            views=args.views,
            grasps=args.grasps,
            max_points=args.max_points,
            voxel_size_m=args.voxel,
            reject_collisions=args.reject_collisions,
            sampler=sampler,
        )
        queue = None if args.queue is None else QueueOptions(url=args.queue, name=args.queue_name)
        report = generate_dataset(
            args.objects,
            args.out,
            settings,
            splits=args.splits,
            limit=args.limit,
            workers=args.workers,
            queue=queue,
            progress=None if args.quiet else EtaPrinter(sys.stderr),
        )
    except GraspServiceError as error:
        sys.stderr.write(f"ffhflow datagen: {error.message}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(
            "\nffhflow datagen: interrupted; complete objects are kept, run the same command "
            "again to resume\n"
        )
        return 130
    summary = report.info.summary
    sys.stdout.write(
        f"{len(report.generated)} objects generated, {len(report.skipped)} already complete, "
        f"{len(report.failed)} failed, in {report.seconds:.1f} s; "
        f"{summary.total.objects} objects in {args.out / 'dataset.json'}\n\n"
    )
    sys.stdout.write(format_summary(summary) + "\n")
    for object_id, message in report.failed.items():
        sys.stderr.write(f"ffhflow datagen: {object_id} failed: {message}\n")
    return 1 if report.failed else 0
