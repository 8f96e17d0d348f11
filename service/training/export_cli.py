"""``ffhflow export``: write a checkpoint's ONNX graphs and manifest into the model store.

    ffhflow export CHECKPOINT --to model_store/NAME/VERSION [--evaluator CHECKPOINT]
                   [--epsilon E] [--calibration FILE.json] [--opset N] [--force] [--no-verify]
    ffhflow export EVALUATOR_CHECKPOINT --to model_store/NAME/NEW --generator-from
                   model_store/NAME/OLD [--epsilon E] [--force] [--no-verify]
    ffhflow export GENERATOR_CHECKPOINT --to model_store/NAME/NEW --evaluator-from
                   model_store/NAME/OLD [--epsilon E] [--calibration FILE.json] [--force]

The second form makes a new version from an existing one with only its evaluator replaced
(the generator graphs copied byte for byte, its calibration kept; ε a placeholder unless
given): for an evaluator retrained on new data when the generator's checkpoint is not kept.
The third is its mirror: a retrained generator beside the existing version's evaluator
(copied byte for byte); the calibration and ε are placeholders unless given, since both
belong to the old generator.

torch is imported only when the command runs, so ``ffhflow --help`` stays fast and works
without the ``train`` extra.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the export options on ``parser``."""
    parser.add_argument("checkpoint", type=Path, help="generator (lvm/cnf/cvae) checkpoint")
    parser.add_argument(
        "--to", dest="out_dir", required=True, type=Path, help="model_store/NAME/VERSION"
    )
    parser.add_argument(
        "--evaluator", type=Path, default=None, help="evaluator checkpoint to export beside it"
    )
    parser.add_argument(
        "--epsilon", type=float, default=None, help="ranking weight (default: a placeholder)"
    )
    parser.add_argument(
        "--calibration",
        type=Path,
        default=None,
        help="JSON file with the uncertainty percentiles block (default: a placeholder)",
    )
    parser.add_argument(
        "--generator-from",
        type=Path,
        default=None,
        metavar="DIR",
        help="CHECKPOINT is an evaluator: copy this version's generator graphs and replace "
        "only its evaluator",
    )
    parser.add_argument(
        "--evaluator-from",
        type=Path,
        default=None,
        metavar="DIR",
        help="CHECKPOINT is a generator: export it beside this version's evaluator (copied)",
    )
    parser.add_argument("--opset", type=int, default=17, help="ONNX opset (default 17)")
    parser.add_argument("--force", action="store_true", help="replace an existing folder")
    parser.add_argument(
        "--no-verify", action="store_true", help="skip the onnxruntime parity check"
    )


def run(args: argparse.Namespace) -> int:
    """Export; returns 0 on success, 1 when the output folder exists, 2 without torch."""
    try:
        from service.training.export import export_model, replace_evaluator, replace_generator
    except ImportError as error:  # torch or onnx missing: the serving-only install
        sys.stderr.write(f"ffhflow export needs the train extra ({error})\n")
        return 2
    if args.epsilon is not None and not 0.0 <= args.epsilon <= 1.0:
        sys.stderr.write("--epsilon must lie in [0, 1]\n")
        return 1
    if args.generator_from is not None and args.evaluator_from is not None:
        sys.stderr.write("--generator-from and --evaluator-from exclude each other\n")
        return 1
    if args.generator_from is not None:
        if args.evaluator is not None or args.calibration is not None:
            sys.stderr.write(
                "--generator-from: CHECKPOINT is the evaluator; no --evaluator or "
                "--calibration (the source's calibration is kept)\n"
            )
            return 1
        done = f"evaluator replaced, generator graphs of {args.generator_from}"
        return _derive(args, replace_evaluator, args.generator_from, done)
    calibration = json.loads(args.calibration.read_text()) if args.calibration else None
    if args.evaluator_from is not None:
        if args.evaluator is not None:
            sys.stderr.write("--evaluator-from: the evaluator is the source's; no --evaluator\n")
            return 1
        done = f"generator exported, evaluator of {args.evaluator_from}"
        return _derive(args, replace_generator, args.evaluator_from, done, calibration=calibration)
    try:
        manifest = export_model(
            args.checkpoint,
            args.out_dir,
            evaluator_checkpoint=args.evaluator,
            epsilon=args.epsilon,
            calibration=calibration,
            opset=args.opset,
            overwrite=args.force,
            verify=not args.no_verify,
        )
    except FileExistsError as error:
        sys.stderr.write(f"{error}\n")
        return 1
    graphs = ", ".join(manifest["graphs"])
    sys.stdout.write(f"wrote {args.out_dir}: {graphs}, {len(manifest['files'])} files\n")
    return 0


def _derive(
    args: argparse.Namespace,
    derive: Callable[..., dict[str, Any]],
    source: Path,
    done: str,
    **extra: Any,
) -> int:
    """A new version from ``source`` by ``derive`` (``replace_evaluator`` or
    ``replace_generator``); 1 with the reason on stderr when refused."""
    try:
        manifest = derive(
            args.checkpoint,
            source,
            args.out_dir,
            epsilon=args.epsilon,
            opset=args.opset,
            overwrite=args.force,
            verify=not args.no_verify,
            **extra,
        )
    except (FileExistsError, ValueError) as error:
        sys.stderr.write(f"{error}\n")
        return 1
    sys.stdout.write(f"wrote {args.out_dir}: {done}, {len(manifest['files'])} files\n")
    return 0
