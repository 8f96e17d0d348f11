"""``ffhflow train``: train one model on a generated dataset.

    ffhflow train {lvm,cnf,cvae,evaluator} --data DIR --config FILE --out DIR
                  [--steps N] [--batch-size B] [--max-minutes M] [--threads T] [--seed S]
                  [--val-every N] [--ckpt-every N] [--log-every N] [--val-examples N]
                  [--cache-dir DIR] [--workers W] [--basis FILE] [--no-resume]
                  [--evaluator-joints] [--init-from CKPT] [--extra-grasps DIR ...]
                  [--min-robustness R]

Running the same command again with the same ``--out`` resumes from ``last.pt``. torch is
imported only when the command runs, so ``ffhflow --help`` works without the ``train`` extra.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

KINDS = ("lvm", "cnf", "cvae", "evaluator")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the training options on ``parser``."""
    parser.add_argument("kind", choices=KINDS, help="model kind (must match the config)")
    parser.add_argument("--data", required=True, type=Path, help="dataset folder (datagen)")
    parser.add_argument(
        "--config", required=True, type=Path, help="model config (configs/models/*.json)"
    )
    parser.add_argument("--out", required=True, type=Path, help="run folder (resumed if present)")
    parser.add_argument(
        "--steps", type=_positive_int, default=None, help="total steps (default: the config's)"
    )
    parser.add_argument(
        "--batch-size", type=_positive_int, default=None, help="default: the config's"
    )
    parser.add_argument(
        "--max-minutes",
        type=_positive_float,
        default=None,
        help="wall-clock budget of this run; checkpoints and stops cleanly when spent",
    )
    parser.add_argument("--threads", type=_positive_int, default=None, help="torch threads")
    parser.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    parser.add_argument(
        "--init-from",
        type=Path,
        default=None,
        help="start a new run from this checkpoint's weights (fresh optimiser and schedule)",
    )
    parser.add_argument(
        "--min-robustness",
        type=float,
        default=None,
        metavar="R",
        help="train on --data's successes whose robust fraction (`ffhflow robustness`) is at "
        "least R only (e.g. 0.5); the others are dropped",
    )
    parser.add_argument(
        "--extra-grasps",
        type=Path,
        action="append",
        default=[],
        metavar="DIR",
        help="add the executed grasps of this dataset (same object set, e.g. on-policy data "
        "from `ffhflow datagen --sampler-model`) to --data's; repeatable",
    )
    parser.add_argument(
        "--val-every",
        type=_non_negative_int,
        default=1000,
        help="validate on the 'similar' split every N steps (0: at the end only; default 1000)",
    )
    parser.add_argument(
        "--ckpt-every",
        type=_non_negative_int,
        default=5000,
        help="write step_N.pt and last.pt every N steps (0: at the end only; default 5000)",
    )
    parser.add_argument(
        "--log-every", type=_positive_int, default=50, help="progress line and CSV row period"
    )
    parser.add_argument(
        "--val-examples", type=_positive_int, default=4096, help="validation examples (max)"
    )
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="BPS cache (default ~/.cache/ffhflow/bps)"
    )
    parser.add_argument(
        "--workers", type=_positive_int, default=2, help="threads encoding the BPS cache"
    )
    parser.add_argument(
        "--basis", type=Path, default=None, help="BPS basis .npy (default: the seeded ball)"
    )
    parser.add_argument(
        "--bps-voxel-size",
        type=_positive_float,
        default=None,
        help="[m] voxel reduction of each cloud before BPS encoding (default: exact); "
        "recorded in the checkpoint and the exported manifest, so serving encodes the same way",
    )
    parser.add_argument(
        "--no-resume", action="store_true", help="start over even if --out has last.pt"
    )
    parser.add_argument(
        "--evaluator-joints",
        action="store_true",
        help='the evaluator also reads the 15 pre-shape joints (same as "joints": true in '
        "its config; exported and served with a 27-wide pose input)",
    )


def run(args: argparse.Namespace) -> int:
    """Train; 0 when done or stopped cleanly (time budget, signal, early stop), 1 on bad
    input, 2 without torch."""
    try:
        from service.training.config import load_config
        from service.training.train import TrainOptions, train
    except ImportError as error:  # torch missing: the serving-only install
        sys.stderr.write(f"ffhflow train needs the train extra ({error})\n")
        return 2
    try:
        config = load_config(args.config)
    except (OSError, ValueError) as error:
        sys.stderr.write(f"--config {args.config}: {error}\n")
        return 1
    if config.kind != args.kind:
        sys.stderr.write(f"--config {args.config} is a {config.kind!r} config, not {args.kind}\n")
        return 1
    if args.evaluator_joints:
        if config.kind != "evaluator":
            sys.stderr.write("--evaluator-joints: only for the evaluator\n")
            return 1
        config = config.model_copy(update={"joints": True})
    if not (args.data / "dataset.json").is_file():
        sys.stderr.write(f"--data {args.data}: no dataset.json\n")
        return 1
    options = TrainOptions(
        data=args.data,
        out=args.out,
        steps=args.steps,
        batch_size=args.batch_size,
        max_minutes=args.max_minutes,
        threads=args.threads,
        seed=args.seed,
        val_every=args.val_every,
        ckpt_every=args.ckpt_every,
        log_every=args.log_every,
        init_from=args.init_from,
        extra_grasps=tuple(args.extra_grasps),
        min_robustness=args.min_robustness,
        val_examples=args.val_examples,
        cache_dir=args.cache_dir,
        workers=args.workers,
        basis=args.basis,
        voxel_size=args.bps_voxel_size,
        resume=not args.no_resume,
    )
    try:
        result = train(config, options)
    except ValueError as error:
        sys.stderr.write(f"{error}\n")
        return 1
    sys.stderr.write(
        f"{result.status}: step {result.step}/{result.steps} in {result.seconds:.0f} s; "
        f"last {result.last}, best {result.best}\n"
    )
    return 0
