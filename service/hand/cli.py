"""``ffhflow hand``: export the generated URDF or list the joint table.

- ``ffhflow hand urdf -o hand.urdf`` writes the URDF generated from the parameter table.
- ``ffhflow hand joints`` lists the 15 controlled and the 20 actual joints with limits.
"""

from __future__ import annotations

import argparse
import sys

from service.hand.joints import (
    JOINT_NAMES_15,
    JOINT_NAMES_20,
    LOWER_15,
    LOWER_20,
    UPPER_15,
    UPPER_20,
)
from service.hand.urdf import write_urdf
from service.typed import Float64Array


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the ``urdf`` and ``joints`` sub-subcommands on ``parser``."""
    actions = parser.add_subparsers(dest="hand_command", required=True, metavar="ACTION")
    urdf = actions.add_parser("urdf", help="write the hand's URDF", description="write the URDF")
    urdf.add_argument("-o", "--output", required=True, metavar="FILE", help="URDF file to write")
    actions.add_parser("joints", help="list joint names and limits [rad]")


def _joint_table(
    title: str, names: tuple[str, ...], lower: Float64Array, upper: Float64Array
) -> str:
    rows = [
        f"{name:<10} {low:+.6f} {high:+.6f}"
        for name, low, high in zip(names, lower, upper, strict=True)
    ]
    return f"# {title}: name lower upper [rad]\n" + "\n".join(rows) + "\n"


def run(args: argparse.Namespace) -> int:
    """Run the chosen action; returns the exit code."""
    if args.hand_command == "urdf":
        path = write_urdf(args.output)
        sys.stdout.write(f"wrote {path}\n")
        return 0
    sys.stdout.write(_joint_table("15 controlled joints", JOINT_NAMES_15, LOWER_15, UPPER_15))
    sys.stdout.write(_joint_table("20 joints", JOINT_NAMES_20, LOWER_20, UPPER_20))
    return 0
