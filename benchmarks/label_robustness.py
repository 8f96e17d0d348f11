"""Experiment: how far can a successful training grasp move and still succeed?

Why: every method's top grasps fail mostly by ``lost_contact`` (56 % of lvm trials,
docs/evaluation.md), and the flows reproduce the training grasps only to within about 1-2 cm.
If the dataset's successes hold only within a few millimetres of where the heuristic happened
to put them, no generative model with centimetre errors can reach the paper's rates on them:
the labels are the limit, not the ranking.

For the first ``--objects`` finished objects of a split of a generated dataset
(``ffhflow datagen``), up to ``--per-object`` of its successful grasps are re-executed in the
same trial world as the data generation (same trial settings from ``dataset.json``, same
spawn pose), each one unchanged and then moved: a translation of exactly ``d`` metres in a
random direction (object frame) and, separately, a rotation of exactly ``a`` radians about a
random axis through the grasp point (``service.data.heuristic.GRASP_OFFSET_M`` in the palm
plane, where the object sits in a power grasp). Seeded; one process.

Run::

    python benchmarks/label_robustness.py --dataset data/dataset --objects-root data/objects \\
        --objects 30 --per-object 8

Prints a Markdown table (success and the failure mix per perturbation) for docs/evaluation.md.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from service.data.datagen import LABELS, load_object_grasps
from service.data.robustness import rotated, shifted
from service.geometry.grasps import GraspBatch
from service.sim.trial import TrialResult, TrialSettings, TrialWorld

SHIFTS_M = (0.0025, 0.005, 0.01, 0.02)
ANGLES_RAD = (0.05, 0.1, 0.2)


def pick_grasps(
    dataset: Path,
    object_id: str,
    per_object: int,
    rng: np.random.Generator,
    labels: Sequence[str] = ("success",),
) -> GraspBatch | None:
    """Up to ``per_object`` of the object's stored grasps with one of ``labels``, drawn
    without replacement and kept in stored order (None: the object has none)."""
    stored = load_object_grasps(dataset, object_id)
    wanted = np.isin(np.asarray(stored.label), [LABELS.index(name) for name in labels])
    rows = np.flatnonzero(wanted)
    if not len(rows):
        return None
    pick = np.sort(rng.choice(rows, size=min(per_object, len(rows)), replace=False))
    return stored.grasps[pick]


def _tally(results: Sequence[TrialResult]) -> Counter[str]:
    return Counter(
        "success" if r.label == "success" else r.failure_reason or r.label for r in results
    )


def finished_objects(args: argparse.Namespace) -> tuple[TrialSettings, list[Path]]:
    """The dataset's trial settings and the folders of its first ``args.objects`` finished
    objects of ``args.split``."""
    info = json.loads((args.dataset / "dataset.json").read_text())
    folders = sorted(
        f for f in (args.dataset / args.split).iterdir() if (f / "done.json").is_file()
    )
    return TrialSettings(**info["settings"]["trial"]), folders[: args.objects]


def run(args: argparse.Namespace) -> dict[str, Counter[str]]:
    settings, folders = finished_objects(args)
    rng = np.random.default_rng(args.seed)
    tallies: dict[str, Counter[str]] = {}
    for folder in folders:
        grasps = pick_grasps(args.dataset, folder.name, args.per_object, rng)
        if grasps is None:
            continue
        urdf = args.objects_root / args.split / folder.name / "model.urdf"
        with TrialWorld(urdf, settings, object_pose=np.eye(4)) as world:
            cases = {"unchanged": grasps}
            cases |= {f"shift {100 * d:g} cm": shifted(grasps, d, rng) for d in SHIFTS_M}
            cases |= {f"rotate {a:g} rad": rotated(grasps, a, rng) for a in ANGLES_RAD}
            for name, batch in cases.items():
                tallies.setdefault(name, Counter()).update(_tally(world.run(batch)))
    return tallies


def table(tallies: dict[str, Counter[str]]) -> str:
    reasons = sorted({k for c in tallies.values() for k in c} - {"success"})
    head = ["perturbation", "grasps", "success", *reasons]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, counts in tallies.items():
        total = sum(counts.values())
        cells = [name, str(total)]
        cells += [f"{100 * counts[k] / total:.1f} %" for k in ("success", *reasons)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def dataset_parser(
    description: str, *, dataset: str = "data/dataset", objects: int = 30
) -> argparse.ArgumentParser:
    """The arguments of a per-object experiment on a generated dataset's grasps."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--dataset", type=Path, default=Path(dataset))
    parser.add_argument("--objects-root", type=Path, default=Path("data/objects"))
    parser.add_argument("--split", default="train")
    parser.add_argument("--objects", type=int, default=objects)
    parser.add_argument("--per-object", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    args = dataset_parser(__doc__.splitlines()[0]).parse_args(argv)
    start = time.perf_counter()
    tallies = run(args)
    print(table(tallies))
    print(f"\n{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
