"""Back-off: a colliding sample moved back along its approach axis until it is free.

The flows place grasps a little too deep as often as a little too far: most of the lvm's
samples collide with the observed cloud by a few millimetres to centimetres (docs/evaluation.md,
"Gaps", item 3), and a sample in collision is never served. Backing such a palm off along its
own approach axis (``palm_link`` +z, away from the surface it faces, see
:data:`service.hand.kinematics.APPROACH_AXIS`) in steps of ``step_m``, up to ``max_m``, and
keeping the first free placement turns many of them into usable grasps: the orientation and
the pre-shape stay the model's, only the stand-off changes. What the backed-off grasps are
worth is measured in the simulator ("Back-off" in docs/evaluation.md), not assumed.

Every step re-runs the pipeline's own collision check (the same scene, cloud inflation, plane
and boxes), so a backed-off grasp is free in exactly the sense a served one is. A grasp that is
still in collision after ``max_m`` keeps its original pose and its verdict.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.errors import InvalidInput
from service.hand.kinematics import APPROACH_AXIS
from service.pipeline.collision import CollisionScene, check_hand_collisions
from service.typed import BoolArray, Float64Array


@dataclass(frozen=True)
class BackoffRule:
    """How far colliding samples are backed off (manifest ``ranking.backoff``).

    Attributes:
        step_m: [m] the distance added per try (> 0).
        max_m: [m] the largest back-off tried (>= ``step_m``).
    """

    step_m: float = 0.005
    max_m: float = 0.04

    def __post_init__(self) -> None:
        if not 0.0 < self.step_m <= self.max_m:
            raise InvalidInput(
                f"backoff: need 0 < step_m <= max_m, got {self.step_m} and {self.max_m}",
                field="ranking.backoff",
            )

    @property
    def distances(self) -> Float64Array:
        """[m] the back-offs tried, increasing: step, 2 step, ..., at most ``max_m``."""
        count = int(np.floor(self.max_m / self.step_m + 1e-9))
        distances: Float64Array = self.step_m * np.arange(1, count + 1, dtype=np.float64)
        return distances


@dataclass(frozen=True)
class BackoffResult:
    """Poses after the back-off.

    Attributes:
        palm_poses: (N, 4, 4) [m] the palm poses, moved where a back-off freed them.
        in_collision: (N,) bool, the verdicts after the back-off.
        backoff_m: (N,) [m] how far each palm moved (0 = unmoved).
    """

    palm_poses: Float64Array
    in_collision: BoolArray
    backoff_m: Float64Array


def moved_back(palm_poses: Float64Array, distance_m: float | Float64Array) -> Float64Array:
    """``palm_poses`` (N, 4, 4) with each palm moved ``distance_m`` [m] (scalar or (N,))
    against its approach direction, i.e. along ``palm_link`` +z."""
    moved = palm_poses.copy()
    approach = palm_poses[:, :3, :3] @ APPROACH_AXIS
    moved[:, :3, 3] -= np.reshape(distance_m, (-1, 1)) * approach
    return moved


def back_off(
    palm_poses: Float64Array,
    joints15: Float64Array,
    in_collision: BoolArray,
    scene: CollisionScene,
    rule: BackoffRule,
) -> BackoffResult:
    """Back off every colliding placement to its smallest free distance in ``rule``.

    Arguments:
        palm_poses: (N, 4, 4) [m] ``palm_link`` poses in the scene's frame.
        joints15: (N, 15) [rad] pre-shapes, in ``JOINT_NAMES_15`` order.
        in_collision: (N,) the verdicts of the unmoved placements in ``scene``.
        scene: The collision scene (the one that gave ``in_collision``).
        rule: The back-off distances.
    """
    poses = palm_poses.copy()
    verdict = np.asarray(in_collision, dtype=bool).copy()
    distance = np.zeros(len(poses))
    pending = np.flatnonzero(verdict)
    for step in rule.distances:
        if len(pending) == 0:
            break
        moved = moved_back(palm_poses[pending], float(step))
        free = ~check_hand_collisions(
            moved, joints15[pending], scene, report_links=False
        ).in_collision
        freed = pending[free]
        poses[freed] = moved[free]
        verdict[freed] = False
        distance[freed] = step
        pending = pending[~free]
    return BackoffResult(palm_poses=poses, in_collision=verdict, backoff_m=distance)
