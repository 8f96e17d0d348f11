"""Offline comparison of evaluator checkpoints on the held-out "similar" split.

Scores the first N validation examples of epoch 0 (the 30 / 30 / 40 % mix of positives,
executed failures and hard negatives that training validates on) and prints, per checkpoint,
BCE, accuracy at 0.5, AUROC of positives against all negatives, and AUROC against the
executed failures alone (the ranking-relevant case: real grasps that failed). Used to choose
between the evaluator with and without the joints (docs/models.md).

    python benchmarks/offline_evaluator.py --data data/dataset CKPT [CKPT ...] \
        [--examples 8192] [--bps-voxel-size 0.005]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch  # noqa: TID251 (offline evaluation of training checkpoints)

from service.evaluation.stats import auroc
from service.training.data import HARD_NEGATIVE, NEGATIVE, POSITIVE, build_bps_cache
from service.training.models import Evaluator, load_checkpoint
from service.training.train import make_datasets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--examples", type=int, default=8192)
    parser.add_argument("--bps-voxel-size", type=float, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    columns = ("checkpoint", "joints", "step", "examples", "BCE", "accuracy", "AUROC all")
    print("| " + " | ".join(columns) + " | AUROC vs failures |")
    print("|---|---|---|---|---|---|---|---|")
    for path in args.checkpoints:
        ckpt = load_checkpoint(path)
        model = ckpt.model
        assert isinstance(model, Evaluator), f"{path}: not an evaluator"
        cache = build_bps_cache(args.data, ckpt.basis, voxel_size=args.bps_voxel_size)
        _, val = make_datasets(model, cache, args.data, seed=0)
        index = val.step_index(0, min(args.examples, len(val)))
        batch = val.batch(index)
        rows = batch.pose_with_joints() if model.config.joints else batch.pose
        probability = model.predict(batch.bps, rows).numpy().astype(np.float64)
        labels = batch.labels.numpy() > 0.5
        group = batch.group.numpy()
        eps = 1e-7
        p = np.clip(probability, eps, 1 - eps)
        bce = float(-np.mean(labels * np.log(p) + (~labels) * np.log(1 - p)))
        accuracy = float(np.mean((probability > 0.5) == labels))
        positive = probability[group == POSITIVE]
        failures = probability[group == NEGATIVE]
        negatives = probability[(group == NEGATIVE) | (group == HARD_NEGATIVE)]
        print(
            f"| {path} | {model.config.joints} | {ckpt.step} | {len(labels)} | {bce:.4f} | "
            f"{accuracy:.4f} | {auroc(positive, negatives):.4f} | {auroc(positive, failures):.4f} |"
        )


if __name__ == "__main__":
    main()
