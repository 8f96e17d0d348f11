"""``ffhflow robustness``: re-execute a dataset's successes under small perturbations.

    ffhflow robustness --data data/dataset --objects data/objects [--splits train]
                       [--limit N] [--checks 4] [--shift-m 0.005] [--angle-rad 0.05]
                       [--seed 0] [--workers 2]

Writes ``robustness.npz`` beside each object's ``grasps.npz`` (``service.data.robustness``);
``ffhflow train ... --min-robustness R`` then trains on the robust successes only. Resumable:
objects already done with the same settings are skipped.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options on ``parser``."""
    from service.data.robustness import RobustnessSettings

    defaults = RobustnessSettings()
    parser.add_argument("--data", required=True, type=Path, help="dataset folder (datagen)")
    parser.add_argument(
        "--objects", required=True, type=Path, help="the object set it was made from"
    )
    parser.add_argument("--splits", nargs="+", default=["train"], help="splits (default train)")
    parser.add_argument("--limit", type=int, default=None, help="first N objects per split")
    parser.add_argument(
        "--checks", type=int, default=defaults.checks, help="perturbed copies per success"
    )
    parser.add_argument(
        "--shift-m", type=float, default=defaults.shift_m, help="[m] exact shift of each copy"
    )
    parser.add_argument(
        "--angle-rad",
        type=float,
        default=defaults.angle_rad,
        help="[rad] exact turn of each copy about its grasp point",
    )
    parser.add_argument("--seed", type=int, default=defaults.seed)
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def run(args: argparse.Namespace) -> int:
    """Compute the missing files and print the summary; returns the exit code."""
    from pydantic import ValidationError

    from service.data.robustness import RobustnessSettings, run_robustness
    from service.errors import InvalidInput

    try:
        settings = RobustnessSettings(
            checks=args.checks, shift_m=args.shift_m, angle_rad=args.angle_rad, seed=args.seed
        )
    except ValidationError as error:
        first = error.errors()[0]
        sys.stderr.write(f"ffhflow robustness: {first['loc'][-1]}: {first['msg']}\n")
        return 2

    tty = sys.stderr.isatty()

    def progress(done: int, total: int) -> None:
        if args.quiet or not (tty or done == total or done % 10 == 0):
            return  # on a pipe or log file: a plain line every 10 objects and the last
        sys.stderr.write(f"\r{done}/{total} objects" if tty else f"{done}/{total} objects\n")
        sys.stderr.flush()

    try:
        summary = run_robustness(
            args.data,
            args.objects,
            settings,
            splits=args.splits,
            limit=args.limit,
            workers=args.workers,
            progress=progress,
        )
    except InvalidInput as error:
        sys.stderr.write(f"ffhflow robustness: {error.message}\n")
        return 2
    if not args.quiet and summary.computed and tty:
        sys.stderr.write("\n")
    shares = ", ".join(f">= {t:g}: {100 * s:.1f} %" for t, s in summary.robust_share.items())
    sys.stdout.write(
        f"{summary.objects} objects ({summary.computed} computed now), {summary.successes} "
        f"successes re-executed x {settings.checks}, in {summary.seconds:.1f} s; "
        f"robust fraction {shares}\n"
    )
    return 0
