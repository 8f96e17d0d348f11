"""Why do executed grasps fail? What the hand touches once it has closed, by outcome.

Every collision-free candidate of a method on the first ``--trials`` trials of each object is
executed (the scenes of ``ffhflow eval-sim run`` with the same seed), and the lift test is
observed at the end of the squeeze, just before the lift: which hand links touch the object
(fingers, palm ``base_link``, the thumb), the total normal force, and how far closing pushed
the object (translation [m] and rotation [rad] of its frame from the trial start). The trial
code is unchanged; :class:`ObservedTrial` only reads the world between the phases.

Run (2026-12-17, ``docs/evaluation.md`` "What fails: the thumb"; about 4 min alone on
the 2-core machine for 60 trials):

    python benchmarks/closing_contacts.py --method ffhflow-lvm@7 --objects similar \\
        --limit 12 --trials 5
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service.evaluation.methods import load_method
from service.evaluation.objects import resolve_objects
from service.evaluation.runner import EvalSettings
from service.evaluation.scene import build_scene, trial_seeds
from service.hand.urdf import BASE_LINK
from service.sim import trial as sim_trial
from service.sim.pybullet_world import pybullet
from service.typed import Float64Array

THUMB = "Thumb"


class ObservedTrial(sim_trial._Trial):
    """The benchmark's trial, observed after closing and after the squeeze."""

    observations: list[dict[str, Any]] = []
    _shift: tuple[float, float] | None = None
    """Translation [m] and rotation [rad] of the object while closing (this trial)."""
    _closed: dict[str, Any] | None = None
    """Contact links and normal force [N] after the squeeze (this trial)."""

    def _close(self, preshape20: Float64Array) -> None:
        start = self.world.body_pose(self.object)
        super()._close(preshape20)
        end = self.world.body_pose(self.object)
        cosine = (np.trace(start[:3, :3].T @ end[:3, :3]) - 1.0) / 2.0
        self._shift = (
            float(np.linalg.norm(end[:3, 3] - start[:3, 3])),
            float(np.arccos(np.clip(cosine, -1.0, 1.0))),
        )

    def _squeeze(self, preshape20: Float64Array) -> None:
        super()._squeeze(preshape20)
        bullet = pybullet()
        points = bullet.getContactPoints(self.hand, self.object, physicsClientId=self.world.client)
        self._closed = {
            "links": sorted(self.world.hand_contact_links(self.object)),
            "normal_force_n": float(sum(p[9] for p in points)),
        }

    def run(self, palm_pose: Float64Array, preshape20: Float64Array) -> sim_trial.TrialResult:
        self._shift = None
        self._closed = None
        result = super().run(palm_pose, preshape20)
        if self._closed is not None and self._shift is not None:
            ObservedTrial.observations.append(
                {
                    "outcome": result.failure_reason or result.label,
                    **self._closed,
                    "shift_m": self._shift[0],
                    "turn_rad": self._shift[1],
                }
            )
        return result


def observe(method_name: str, objects: Sequence[Any], trials: int) -> list[dict[str, Any]]:
    """Execute every collision-free candidate of ``method_name`` on the trials' scenes."""
    settings = EvalSettings(seed=0, trials=trials)
    method = load_method(method_name, "model_store")
    sim_trial._Trial = ObservedTrial  # type: ignore[misc]  # TrialWorld.run builds _Trial
    for obj in objects:
        for trial in range(trials):
            seeds = trial_seeds(settings.seed, obj.id, trial)
            scene = build_scene(
                obj.urdf, seeds, trial_settings=settings.trial, view_settings=settings.views
            )
            try:
                candidates = method.generate(
                    scene.points_camera, scene.scene_spec(), seed=seeds.method, num_samples=100
                )
                free = np.flatnonzero(~candidates.in_collision)
                if len(free):
                    scene.world.run(scene.to_object(candidates.grasps)[free])
            finally:
                scene.close()
    return ObservedTrial.observations


def _fingers(links: Sequence[str]) -> int:
    return len({link.split("_")[0] for link in links if link != BASE_LINK})


def _thumb(links: Sequence[str]) -> bool:
    return any(link.startswith(THUMB) for link in links)


def summary(observations: Sequence[dict[str, Any]]) -> str:
    """A Markdown table per outcome (grasps that touched the object after closing)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for entry in observations:
        groups.setdefault(entry["outcome"], []).append(entry)
    lines = [
        "| outcome | grasps | fingers touching (mean) | 5 fingers | thumb touching | palm "
        "touching | object pushed while closing (median) | turned (median) | normal force "
        "(median) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for outcome, entries in sorted(groups.items(), key=lambda kv: -len(kv[1])):
        fingers = [_fingers(e["links"]) for e in entries]
        thumb_rate = np.mean([_thumb(e["links"]) for e in entries])
        palm = np.mean([BASE_LINK in e["links"] for e in entries])
        lines.append(
            f"| {outcome} | {len(entries)} | {np.mean(fingers):.2f} | "
            f"{100 * np.mean(np.asarray(fingers) == 5):.0f} % | {100 * thumb_rate:.0f} % | "
            f"{100 * palm:.0f} % | {1000 * np.median([e['shift_m'] for e in entries]):.1f} mm | "
            f"{np.median([e['turn_rad'] for e in entries]):.2f} rad | "
            f"{np.median([e['normal_force_n'] for e in entries]):.0f} N |"
        )
    touched = [e for e in observations if e["links"]]
    ok = np.array([e["outcome"] == "success" for e in touched])
    thumb = np.array([_thumb(e["links"]) for e in touched], dtype=bool)
    lines += [
        "",
        f"Success of the executed grasps touching the object: {100 * ok.mean():.1f} % "
        f"({len(touched)}); with the thumb touching {100 * ok[thumb].mean():.1f} % "
        f"({int(thumb.sum())}), without {100 * ok[~thumb].mean():.1f} % ({int((~thumb).sum())}).",
    ]
    fingers_touching = np.array([_fingers(e["links"]) for e in touched])
    counts = Counter(fingers_touching.tolist())
    rates = [
        f"{k}: {100 * ok[fingers_touching == k].mean():.1f} % ({n})"
        for k, n in sorted(counts.items())
    ]
    lines.append("By fingers touching: " + ", ".join(rates) + ".")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", default="ffhflow-lvm@7")
    parser.add_argument("--objects", default="similar")
    parser.add_argument("--objects-root", type=Path, default=Path("data/objects"))
    parser.add_argument("--limit", type=int, default=12)
    parser.add_argument("--trials", type=int, default=5)
    parser.add_argument("--out", type=Path, default=None, help="also write the observations")
    args = parser.parse_args(argv)
    objects = resolve_objects(args.objects, objects_root=args.objects_root, limit=args.limit)
    observations = observe(args.method, objects, args.trials)
    if args.out is not None:
        args.out.write_text(json.dumps(observations))
    print(summary(observations))
    return 0


if __name__ == "__main__":
    sys.exit(main())
