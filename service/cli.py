"""The ``ffhflow`` command: one subcommand per job, each with ``--help``.

Each subcommand lives beside the code it drives and exposes two functions:
``add_arguments(parser)`` and ``run(args) -> int``. They are imported lazily so that
``ffhflow --help`` stays fast and heavy dependencies load only for the job that needs them.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

# subcommand -> (module with add_arguments/run, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "serve": ("service.protocol.serve_cli", "run the REST + gRPC grasp service"),
    "train": (
        "service.training.train_cli",
        "train a model (lvm, cnf, cvae, evaluator) on a dataset",
    ),
    "export": ("service.training.export_cli", "export a checkpoint to ONNX + manifest"),
    "view-ranker": (
        "service.training.view_ranker_cli",
        "fit the view ranker on labelled train views and add it to a model version",
    ),
    "shape-bank": (
        "service.training.shape_bank",
        "build a model version's shape bank (novel-shape detection from train views)",
    ),
    "hand": ("service.hand.cli", "the DLR-HIT II hand model (URDF export, joint tables)"),
    "render": ("service.geometry.render_cli", "render partial point clouds of an object"),
    "sim-worker": ("service.sim.worker_cli", "run the PyBullet sim worker on the job queue"),
    "sim-jobs": ("service.sim.jobs_cli", "submit / inspect validation jobs"),
    "objects": ("service.data.objects_cli", "generate and list the procedural object sets"),
    "calibrate": (
        "service.evaluation.calibration",
        "write a model's uncertainty percentiles (in-distribution validation views)",
    ),
    "datagen": (
        "service.data.datagen_cli",
        "generate the training dataset: views + simulated heuristic grasps",
    ),
    "robustness": (
        "service.data.robustness_cli",
        "re-execute a dataset's successes under small perturbations (robust labels)",
    ),
    "eval-sim": (
        "service.evaluation.cli",
        "the simulation benchmark: success rates, ranking ablation, uncertainty analyses",
    ),
}


def make_parser() -> argparse.ArgumentParser:
    """Build the argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="ffhflow", description="FFHFlow grasp service for the DLR-HIT Hand II."
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        module = importlib.import_module(module_name)
        subparser = subparsers.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(subparser)
        subparser.set_defaults(_module=module)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; returns the process exit code."""
    args = make_parser().parse_args(list(argv) if argv is not None else sys.argv[1:])
    return int(args._module.run(args))


if __name__ == "__main__":
    raise SystemExit(main())
