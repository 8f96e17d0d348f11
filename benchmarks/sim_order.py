"""Experiment: does a grasp's simulated outcome depend on the grasps executed before it?

Why: two rankings of the very same samples execute them in different orders, and about 2 %
of the grasps simulated in both runs got the other label (docs/evaluation.md, "The same
grasp, simulated in two runs, can get another label"). ``TrialWorld.run`` executes a
trial's grasps one after another in one PyBullet world, restoring a state saved after the
object settled between them. This script separates the order from everything else: for the
first ``--objects`` finished objects of a dataset, up to ``--per-object`` of its executed
grasps are run three ways in the dataset's own trial settings and spawn pose:

* **forward**: all in one world, in stored order;
* **reversed**: all in one fresh world, in reverse order;
* **isolated**: each alone in its own fresh world (no predecessor at all).

It prints how often the labels differ between the three, and the cost of a fresh world
(load and settle) against a grasp's simulation. Seeded; one process.

Measured 2026-12-18 (25 objects, 372 grasps, 693 s): 0 labels differ in any of the three
comparisons; a fresh world costs 93 ms, a grasp 579 ms. The order is not the cause: the two
runs compared were made on two machines (docs/evaluation.md).

Run::

    python -m benchmarks.sim_order --dataset data/onpolicy_lvm7 --objects 10 --per-object 8
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

from benchmarks.label_robustness import dataset_parser, finished_objects, pick_grasps
from service.sim.trial import TrialWorld


def run(args: argparse.Namespace) -> dict[str, float]:
    settings, folders = finished_objects(args)
    rng = np.random.default_rng(args.seed)
    counts = {"grasps": 0, "forward_vs_reversed": 0, "forward_vs_isolated": 0}
    counts |= {"reversed_vs_isolated": 0, "build_s": 0.0, "builds": 0, "sim_s": 0.0, "sims": 0}
    for folder in folders:
        grasps = pick_grasps(
            args.dataset, folder.name, args.per_object, rng, ("success", "failure")
        )
        if grasps is None:
            continue
        urdf = args.objects_root / args.split / folder.name / "model.urdf"
        n = len(grasps)
        with TrialWorld(urdf, settings, object_pose=np.eye(4)) as world:
            start = time.perf_counter()
            forward = [r.label for r in world.run(grasps)]
            counts["sim_s"] += time.perf_counter() - start
            counts["sims"] += n
        with TrialWorld(urdf, settings, object_pose=np.eye(4)) as world:
            backward = [r.label for r in world.run(grasps[np.arange(n)[::-1]])][::-1]
        isolated = []
        for i in range(n):
            start = time.perf_counter()
            with TrialWorld(urdf, settings, object_pose=np.eye(4)) as world:
                counts["build_s"] += time.perf_counter() - start
                counts["builds"] += 1
                isolated.append(world.run(grasps[np.array([i])])[0].label)
        counts["grasps"] += n
        for name, a, b in (
            ("forward_vs_reversed", forward, backward),
            ("forward_vs_isolated", forward, isolated),
            ("reversed_vs_isolated", backward, isolated),
        ):
            counts[name] += sum(x != y for x, y in zip(a, b, strict=True))
    return counts


def table(counts: dict[str, float]) -> str:
    n = int(counts["grasps"])
    lines = ["| compared | grasps | labels differ |", "|---|---|---|"]
    for name in ("forward_vs_reversed", "forward_vs_isolated", "reversed_vs_isolated"):
        k = int(counts[name])
        lines.append(f"| {name.replace('_', ' ')} | {n} | {k} ({100 * k / n:.1f} %) |")
    build = 1000 * counts["build_s"] / max(1, counts["builds"])
    sim = 1000 * counts["sim_s"] / max(1, counts["sims"])
    lines.append(
        f"\nfresh world (load + settle): {build:.0f} ms; one grasp's simulation: {sim:.0f} ms"
    )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    description = __doc__.splitlines()[0]
    args = dataset_parser(description, dataset="data/onpolicy_lvm7", objects=10).parse_args(argv)
    start = time.perf_counter()
    print(table(run(args)))
    print(f"\n{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
