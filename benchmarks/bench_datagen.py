"""Benchmark: dataset generation throughput (trials/s per core, views/s) and dataset sizing.

Run on one core: ``OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/bench_datagen.py``.
It generates an object set into a temporary folder (``ffhflow objects generate``), then for
the first ``--objects`` train objects (the families take turns, so 10 covers every family)
times each stage of :mod:`service.data.datagen` exactly as ``ffhflow datagen`` runs it: the
trial world (spawn + settle), the K partial views (cropped ray cast; the full 640x480 cast is
timed beside it), the heuristic sampler and the M lift tests, split by label. With
``--parallel N`` it also runs ``generate_dataset`` with N processes on the same objects to
measure the scaling. It prints Markdown for ``docs/benchmarks.md`` and ``docs/data.md``,
ending with the predicted duration of a few dataset sizes.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from service.data import datagen
from service.data.objects import generate_object_set, load_manifest
from service.geometry.render import load_object_mesh, render_partial_view
from service.sim.trial import TrialWorld


@dataclass
class Timings:
    """Seconds spent per stage, summed over objects, and the per-trial times by label."""

    objects: int = 0
    world: float = 0.0
    render: float = 0.0
    render_full: float = 0.0
    render_full_wall: float = 0.0
    views: int = 0
    sample: float = 0.0
    trials: float = 0.0
    write: float = 0.0
    trial_s: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    reasons: Counter[str] = field(default_factory=Counter)


def machine() -> str:
    """One line naming the CPU, core count and Python."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    threads = os.environ.get("OMP_NUM_THREADS", "unset")
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"OMP_NUM_THREADS={threads}"
    )


def time_object(
    task: datagen.ObjectTask,
    settings: datagen.DatagenSettings,
    timings: Timings,
    full: bool,
    clock: Callable[[], float],
) -> None:
    """Run one object stage by stage (what :func:`datagen.generate_object` does), timed."""
    start = clock()
    with TrialWorld(
        task.urdf, settings.trial, object_pose=datagen.requested_pose(), isolate_grasps=False
    ) as world:  # as the data generator runs it
        pose = world.object_pose
        t_world = clock()
        seeds = datagen.object_seeds(settings.seed, task.spec.id, settings.views.count)
        views = datagen.render_views(task.urdf, pose, settings.views, seeds)
        t_render = clock()
        grasps = datagen.sample_object_grasps(
            views, settings.grasps, settings.heuristic, seeds.grasps
        )
        t_sample = clock()
        results = world.run(grasps)
        t_trials = clock()
    for k, view in enumerate(views):
        datagen.write_view(task.folder / datagen.view_file(k), view)
    t_write = clock()
    if full:  # the same views cast over the whole image, for comparison
        mesh = load_object_mesh(task.urdf)
        began, began_wall = clock(), time.perf_counter()
        for view, seed in zip(views, seeds.views, strict=True):
            render_partial_view(mesh, view.T_world_camera, T_world_object=pose, seed=seed)
        timings.render_full += clock() - began
        timings.render_full_wall += time.perf_counter() - began_wall
    timings.objects += 1
    timings.world += t_world - start
    timings.render += t_render - t_world
    timings.views += len(views)
    timings.sample += t_sample - t_render
    timings.trials += t_trials - t_sample
    timings.write += t_write - t_trials
    for result in results:
        timings.trial_s[result.label].append(result.wall_time_s)
        if result.failure_reason:
            timings.reasons[result.failure_reason] += 1


def stage_table(t: Timings, settings: datagen.DatagenSettings) -> list[str]:
    """Markdown rows: per-object cost of each stage."""
    per = 1.0 / max(t.objects, 1)
    lines = [
        "| stage | per object (ms) | notes |",
        "|---|---|---|",
        f"| trial world: spawn + settle | {1000 * t.world * per:.0f} | once per object |",
        f"| {settings.views.count} views, cropped cast | {1000 * t.render * per:.0f} "
        f"| {t.views / t.render:.0f} views/s |",
    ]
    if t.render_full:
        lines.append(
            f"| (same views, full 640x480 cast) | {1000 * t.render_full * per:.0f} "
            f"| {t.views / t.render_full:.0f} views/s |"
        )
    lines += [
        f"| heuristic sampler, {settings.grasps} grasps | {1000 * t.sample * per:.1f} | |",
        f"| {settings.grasps} lift tests | {1000 * t.trials * per:.0f} "
        f"| {t.objects * settings.grasps / t.trials:.1f} trials/s |",
        f"| writing the views (npz) | {1000 * t.write * per:.0f} | |",
    ]
    return lines


def label_table(t: Timings) -> list[str]:
    """Markdown rows: count and mean wall time per trial label."""
    lines = ["| label | trials | share | mean ms / trial | p90 ms |", "|---|---|---|---|---|"]
    total = sum(len(v) for v in t.trial_s.values())
    for label in datagen.LABELS:
        values = t.trial_s.get(label, [])
        if not values:
            lines.append(f"| {label} | 0 | 0.0% | - | - |")
            continue
        p90 = float(np.percentile(values, 90))
        lines.append(
            f"| {label} | {len(values)} | {len(values) / total:.1%} "
            f"| {1000 * statistics.fmean(values):.1f} | {1000 * p90:.1f} |"
        )
    return lines


def costs(t: Timings, grasps: int) -> tuple[float, float, float]:
    """Measured costs on one core [s]: per object, per view, per grasp (sampler + trial)."""
    per_object = (t.world + t.write) / t.objects
    per_view = t.render / t.views
    per_grasp = (t.trials + t.sample) / (t.objects * grasps)
    return per_object, per_view, per_grasp


def predict(
    t: Timings, grasps_measured: int, objects: int, views: int, grasps: int, cores: float
) -> float:
    """Predicted wall time [s] of ``objects`` x ``views`` x ``grasps`` on ``cores`` cores."""
    per_object, per_view, per_grasp = costs(t, grasps_measured)
    return objects * (per_object + views * per_view + grasps * per_grasp) / cores


def grasps_for(
    t: Timings, grasps_measured: int, objects: int, views: int, cores: float, seconds: float
) -> int:
    """The grasps per object that fill ``seconds`` on ``cores`` cores."""
    per_object, per_view, per_grasp = costs(t, grasps_measured)
    budget = seconds * cores / objects - per_object - views * per_view
    return max(0, int(budget / per_grasp))


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=10, help="train objects to time")
    parser.add_argument("--views", type=int, default=datagen.DEFAULT_VIEWS)
    parser.add_argument("--grasps", type=int, default=200, help="grasps per object timed")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--parallel", type=int, default=0, help="also time N processes")
    parser.add_argument("--cores", type=int, default=2, help="cores of the sizing table")
    parser.add_argument(
        "--efficiency",
        type=float,
        default=None,
        help="parallel efficiency for the sizing (default: measured with --parallel, else 0.9)",
    )
    parser.add_argument("--target-min", type=float, default=70.0, help="sizing target [min]")
    parser.add_argument(
        "--size-objects", type=int, default=360, help="objects of the sizing (train + similar)"
    )
    parser.add_argument("--no-full", action="store_true", help="skip the full-image cast")
    parser.add_argument(
        "--clock",
        choices=["cpu", "wall"],
        default="cpu",
        help="time stages in process CPU time (robust on a shared machine; default) or wall",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    settings = datagen.make_settings(seed=args.seed, views=args.views, grasps=args.grasps)
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(scratch)
        generate_object_set(root / "objects", counts={"train": args.objects}, seed=0)
        manifest = load_manifest(root / "objects" / "manifest.json")
        tasks = datagen.plan_tasks(root / "objects", root / "one", manifest, ["train"], None)
        timings = Timings()
        clock = time.process_time if args.clock == "cpu" else time.perf_counter
        load_before = os.getloadavg()[0]
        started = time.perf_counter()
        for task in tasks:
            time_object(task, settings, timings, not args.no_full, clock)
        serial = time.perf_counter() - started - timings.render_full_wall
        parallel = None
        if args.parallel > 1:
            began = time.perf_counter()
            datagen.generate_dataset(
                root / "objects", root / "many", settings, workers=args.parallel
            )
            parallel = time.perf_counter() - began
    trials = sum(len(v) for v in timings.trial_s.values())
    print(
        f"Machine: {machine()}; load average {load_before:.1f} before, "
        f"{os.getloadavg()[0]:.1f} after; stage times in {args.clock} time.\n"
    )
    print(
        f"The first {timings.objects} train objects (the families take turns), "
        f"{settings.views.count} views, "
        f"{settings.grasps} heuristic grasps each (default sampler and trial settings), "
        f"seed {args.seed}.\n"
    )
    print("\n".join(stage_table(timings, settings)) + "\n")
    print("\n".join(label_table(timings)) + "\n")
    print(f"Reasons: {dict(sorted(timings.reasons.items()))}\n")
    print(
        f"**{trials / timings.trials:.1f} trials/s per core** (lift tests only, this label mix); "
        f"{trials / serial:.1f} trials/s end to end in wall time; "
        f"{timings.views / timings.render:.0f} views/s per core; "
        f"{serial / timings.objects:.2f} s (wall) per object.\n"
    )
    efficiency = 0.9 if args.efficiency is None else args.efficiency
    if parallel is not None:
        measured = serial / parallel / args.parallel
        efficiency = measured if args.efficiency is None else efficiency
        print(
            f"{args.parallel} processes (`generate_dataset(workers={args.parallel})`, including "
            f"pool start-up): {parallel:.1f} s for the same objects, {serial / parallel:.2f}x "
            f"the single process ({measured:.0%} per process).\n"
        )
    cores = args.cores * efficiency
    per_object, per_view, per_grasp = costs(timings, settings.grasps)
    print(
        f"Cost model (one core): {1000 * per_object:.0f} ms per object + "
        f"{1000 * per_view:.1f} ms per view + {1000 * per_grasp:.2f} ms per grasp "
        f"(sampler + lift test at this label mix); {args.cores} cores at "
        f"{efficiency:.0%} efficiency.\n"
    )
    print("| objects | views | grasps | trials | predicted |")
    print("|---|---|---|---|---|")
    fit = grasps_for(
        timings, settings.grasps, args.size_objects, args.views, cores, 60 * args.target_min
    )
    rows = [(300, args.views, args.grasps), (args.size_objects, args.views, args.grasps)]
    rows += [(args.size_objects, args.views, g) for g in (1000, fit)]
    for objects, views, grasps in rows:
        seconds = predict(timings, settings.grasps, objects, views, grasps, cores)
        print(f"| {objects} | {views} | {grasps} | {objects * grasps} | {seconds / 60:.0f} min |")
    print(
        f"\n{args.size_objects} objects x {args.views} views fill {args.target_min:.0f} min "
        f"with --grasps {fit}."
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
