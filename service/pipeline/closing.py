"""Closing check: which fingers close onto the observed surface (a kinematic sweep), and
whether the hand reaches down far enough.

The lift test (:mod:`service.sim.trial`) closes every flexion joint from the pre-shape toward
its upper limit at one speed; a finger stops where it meets the object. A grasp whose fingers
close on nothing cannot hold the object, and one that touches with only two or three fingers
loses it during the lift far more often than one that touches with four or five. This module
replays the closing kinematically against the request's own cloud: each finger's proximal and
medial flexion (the distal joint follows the medial, as on the hand) is advanced by the same
angle, step by step, and the first step at which one of the finger's moving links comes
within the cloud radius of an observed point is that finger's *closure at contact*.

It sees only the observed side: a finger that wraps around the unseen back touches nothing
here. The check is therefore a ranking signal, not a verdict (``docs/evaluation.md``,
"The closing check", has the measured success rates per number of touching fingers).

A second, simpler test comes with it when the scene has a support plane: the *grasp centre*
(:data:`GRASP_CENTRE_PALM`, under the proximal phalanges) may lie at most a margin (1 cm by
default) above the highest observed point, measured along the plane's normal. A hand whose
grasp centre is well above the object's top closes its fingers over the top edge only.

:func:`check_closing` applies both to the collision-free grasps of a ranked batch
(:class:`ClosingRule`, from the manifest's ``ranking.closing``), and :func:`preferred_order`
moves the grasps that pass ahead of those that do not, keeping the score order within each
group.

Everything is one batched call of :func:`~service.pipeline.collision.check_collisions` with
the moving finger links only (N grasps x S steps placements of 15 shapes).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from service.errors import InvalidInput
from service.hand.joints import FINGERS, JOINT_NAMES_15, UPPER_15, check_joint_limits
from service.hand.kinematics import collision_shape_poses
from service.hand.shapes import CollisionShape
from service.hand.urdf import collision_shapes
from service.pipeline.collision import CLOUD_PART, CollisionScene, check_collisions
from service.typed import BoolArray, Float64Array
from service.validation import as_finite_array

GRASP_CENTRE_PALM: Float64Array = np.array([0.065, -0.005, -0.02])
"""[m] in ``palm_link``: the heuristic sampler's grasp point (``GRASP_OFFSET_M``, 6.5 cm along
the fingers, under the proximal phalanges of the middle fingers) 2 cm below the palm plane,
where the closing fingers hold an object."""

CLOSING_STEPS_RAD: tuple[float, ...] = tuple(round(0.1 * i, 1) for i in range(1, 17))
"""Flexion [rad] added to every proximal and medial joint at each step of the sweep: 0.1 to
1.6 rad. The lift test closes at 2.5 rad/s for at most 0.8 s (2 rad), and every flexion joint
of the hand reaches its upper limit within 1.49 rad of its lower one."""

_MOVING_LINKS = ("proximal", "medial", "distal")
_FLEXION_COLUMNS = np.array(
    [i for i, name in enumerate(JOINT_NAMES_15) if name.split("_")[1] in ("1", "2")]
)


def _finger_of_link() -> dict[str, int]:
    """Link name -> finger index, for the links that move when the finger flexes."""
    return {
        f"{finger}_{link}_link": i for i, finger in enumerate(FINGERS) for link in _MOVING_LINKS
    }


_FINGER_OF_LINK = _finger_of_link()


@lru_cache(maxsize=1)
def _finger_shapes() -> tuple[tuple[CollisionShape, ...], np.ndarray]:
    """The collision shapes on the moving finger links, and their columns among the hand's."""
    every = collision_shapes()
    columns = np.array([i for i, shape in enumerate(every) if shape.link in _FINGER_OF_LINK])
    return tuple(every[i] for i in columns), columns


@dataclass(frozen=True, eq=False)
class ClosingContacts:
    """Where each finger of ``N`` grasps meets the observed cloud while closing.

    Attributes:
        closure_rad: (N, 5) float [rad], fingers in :data:`service.hand.FINGERS` order: the
            flexion added to the pre-shape when the finger first touches the cloud; ``inf``
            where it closes to its limit (or through the sweep) without touching.
    """

    closure_rad: Float64Array = field(repr=False)

    @property
    def touching(self) -> BoolArray:
        """(N, 5) bool: the finger touches the cloud somewhere in the sweep."""
        touching: BoolArray = np.isfinite(self.closure_rad)
        return touching


def closing_joints(joints15: Float64Array, steps_rad: tuple[float, ...]) -> Float64Array:
    """(S, N, 15) joints: every flexion joint advanced by each step, clipped at its limit."""
    closed = np.repeat(joints15[None], len(steps_rad), axis=0)
    flexion = closed[:, :, _FLEXION_COLUMNS] + np.asarray(steps_rad)[:, None, None]
    closed[:, :, _FLEXION_COLUMNS] = np.minimum(flexion, UPPER_15[_FLEXION_COLUMNS])
    return closed


def closing_contacts(
    palm_poses: object,
    joints15: object,
    scene: CollisionScene,
    *,
    steps_rad: tuple[float, ...] = CLOSING_STEPS_RAD,
) -> ClosingContacts:
    """Sweep the fingers of ``N`` grasps closed and record where each first touches the cloud.

    Arguments:
        palm_poses: (N, 4, 4) float, ``palm_link`` poses in the scene's frame [m].
        joints15: (N, 15) float [rad], the pre-shapes in the hand model's joint order.
        scene: The request's collision scene; only its cloud counts (a finger meeting the
            table or a box is not holding the object). Without a cloud no finger touches.
        steps_rad: Increasing flexion steps [rad], all > 0.

    Raises:
        InvalidInput: Bad poses, joints or steps, naming the argument.
    """
    steps = as_finite_array(steps_rad, name="steps_rad", shape=(None,))
    if len(steps) == 0 or steps[0] <= 0.0 or np.any(np.diff(steps) <= 0.0):
        raise InvalidInput("steps_rad: must be increasing angles > 0", field="steps_rad")
    palms = as_finite_array(palm_poses, name="palm_poses", shape=(None, 4, 4))
    joints = check_joint_limits(
        as_finite_array(joints15, name="joints15", shape=(len(palms), 15)), name="joints15"
    )
    count = len(palms)
    closure = np.full((count, len(FINGERS)), np.inf)
    if count == 0 or scene.cloud is None:
        return ClosingContacts(closure_rad=closure)
    closed = closing_joints(joints, tuple(float(s) for s in steps)).reshape(-1, 15)
    shapes, columns = _finger_shapes()
    poses = collision_shape_poses(np.tile(palms, (len(steps), 1, 1)), closed)[:, columns]
    # Only the moving finger links are checked (15 of the hand's 23 shapes): the palm and the
    # finger bases do not move while closing, and the collision check already cleared them.
    result = check_collisions(shapes, poses, scene, report_links=True)
    # Placements are step-major: placement p is grasp p % N at step p // N. Walking the steps
    # backwards leaves each finger's earliest touching step in ``closure``.
    for placement in range(len(closed) - 1, -1, -1):
        grasp, step = placement % count, placement // count
        for link, part in result.contacts[placement]:
            if part == CLOUD_PART:
                closure[grasp, _FINGER_OF_LINK[link]] = steps[step]
    return ClosingContacts(closure_rad=closure)


@dataclass(frozen=True)
class ClosingRule:
    """What a grasp must show to be preferred (the manifest's ``ranking.closing``).

    Attributes:
        min_fingers: Fewest fingers whose closing touches the observed cloud.
        reach_margin_m: [m] how far the grasp centre may lie above the highest observed
            point (along the support plane's normal); None = no reach test. Without a
            support plane in the scene the reach test is skipped.
    """

    min_fingers: int = 4
    reach_margin_m: float | None = 0.01

    def __post_init__(self) -> None:
        if isinstance(self.min_fingers, bool) or not 0 <= int(self.min_fingers) <= len(FINGERS):
            raise InvalidInput(
                f"min_fingers: must be 0..{len(FINGERS)}, got {self.min_fingers!r}",
                field="min_fingers",
            )
        if self.reach_margin_m is not None and not np.isfinite(self.reach_margin_m):
            raise InvalidInput("reach_margin_m: must be finite or None", field="reach_margin_m")

    def passes(self, fingers: object, above_top_m: object) -> BoolArray:
        """(K,) bool: grasps with ``fingers`` (K,) touching fingers and the grasp centre
        ``above_top_m`` (K,) [m] above the observed top (NaN or None = unknown: the reach
        test is skipped, not failed) that meet the rule."""
        ok: BoolArray = np.asarray(fingers, dtype=int) >= self.min_fingers
        if self.reach_margin_m is not None:
            above = np.array(
                [np.nan if a is None else a for a in np.asarray(above_top_m, dtype=object)],
                dtype=float,
            )
            ok &= ~(above > self.reach_margin_m)
        return ok


@dataclass(frozen=True, eq=False)
class ClosingCheck:
    """The closing check of ``K`` ranked grasps.

    Attributes:
        checked: (K,) bool, the grasp was checked (collision-free grasps only; one in
            collision cannot be executed, so it is neither checked nor preferred).
        touching: (K, 5) bool, fingers (:data:`service.hand.FINGERS` order) whose closing
            touches the cloud; all False where not checked.
        above_top_m: (K,) float [m], the grasp centre's height above the highest observed
            point along the support plane's normal (negative = below it); NaN where not
            checked or without a plane.
        passes: (K,) bool, checked and meeting the rule.
        rule: The rule applied.
        closure_rad: (K, 5) float [rad], each finger's flexion at first contact
            (:class:`ClosingContacts`); ``inf`` where it touches nothing or is not checked.
    """

    checked: BoolArray = field(repr=False)
    touching: BoolArray = field(repr=False)
    above_top_m: Float64Array = field(repr=False)
    passes: BoolArray = field(repr=False)
    rule: ClosingRule
    closure_rad: Float64Array = field(repr=False)

    def take(self, positions: np.ndarray) -> ClosingCheck:
        """The check of the grasps at ``positions``, in that order."""
        return ClosingCheck(
            checked=self.checked[positions],
            touching=self.touching[positions],
            above_top_m=self.above_top_m[positions],
            passes=self.passes[positions],
            rule=self.rule,
            closure_rad=self.closure_rad[positions],
        )

    def finger_names(self, i: int) -> tuple[str, ...]:
        """Names of the fingers of grasp ``i`` that touch the cloud."""
        return tuple(name for name, hit in zip(FINGERS, self.touching[i], strict=True) if hit)


def grasp_centres(rotations: Float64Array, translations: Float64Array) -> Float64Array:
    """(N, 3) [m]: :data:`GRASP_CENTRE_PALM` of N palm poses ((N, 3, 3) rotations, (N, 3)
    translations [m]), in the poses' frame."""
    centres: Float64Array = translations + rotations @ GRASP_CENTRE_PALM
    return centres


def check_closing(
    palm_poses: Float64Array,
    joints15: Float64Array,
    in_collision: BoolArray,
    scene: CollisionScene,
    rule: ClosingRule,
) -> ClosingCheck:
    """Apply ``rule`` to the collision-free ones of ``K`` grasps (all in the scene's frame).

    Arguments:
        palm_poses: (K, 4, 4) float, ``palm_link`` poses [m].
        joints15: (K, 15) float [rad], pre-shapes in the hand model's joint order.
        in_collision: (K,) bool, the collision check's verdicts.
        scene: The scene they were checked against (its cloud and support plane count).
        rule: What a preferred grasp must show.
    """
    count = len(palm_poses)
    checked = ~np.asarray(in_collision, dtype=bool)
    if scene.cloud is None:
        checked = np.zeros(count, dtype=bool)
    closure = np.full((count, len(FINGERS)), np.inf)
    above = np.full(count, np.nan)
    free = np.flatnonzero(checked)
    if len(free):
        closure[free] = closing_contacts(palm_poses[free], joints15[free], scene).closure_rad
        if scene.plane is not None and scene.cloud is not None:
            up = scene.plane.normal
            top = float(np.max(scene.cloud @ up))
            centres = grasp_centres(palm_poses[free, :3, :3], palm_poses[free, :3, 3])
            above[free] = centres @ up - top
    touching: BoolArray = np.isfinite(closure)
    # without a plane ``above`` is NaN: the reach test is skipped, not failed
    passes = checked & rule.passes(touching.sum(axis=1), above)
    return ClosingCheck(
        checked=checked,
        touching=touching,
        above_top_m=above,
        passes=passes,
        rule=rule,
        closure_rad=closure,
    )


def preferred_order(check: ClosingCheck) -> np.ndarray:
    """Positions of the grasps, those that pass first, each group in its given order."""
    order: np.ndarray = np.argsort(~check.passes, kind="stable")
    return order
