"""The simulated grasp trial: place, close, squeeze, lift, hold (the lift test of method doc §10).

A trial executes one grasp, the pose of ``palm_link`` plus the 15-joint pre-shape
(``docs/hand-dlr-hit-ii.md``), on one object with a floating hand (no arm):

1. **Place.** The hand is teleported to the grasp: its base at ``T_world_palm @
   inv(T_base_palm)``, joints at the pre-shape (distal = medial), held there by a fixed
   constraint to the world (the controlled floating base). If any hand link then overlaps
   the object or the table by more than ``collision_tolerance_m`` the grasp is labelled
   ``"collision"`` (reason ``"initial_penetration"``) and not executed.
2. **Close.** Flexion joints (``<F>_1``, ``<F>_2``) are position-controlled toward their upper
   limits with the URDF's joint efforts as maximum torques (1.15 / 0.6 N m); each distal joint
   ``<F>_3`` is commanded to its medial joint's current angle (the 1:1 coupling, 0.35 N m);
   abduction ``<F>_0`` holds its pre-shape value. Closing ends when every flexion joint has
   stalled (on the object or at its limit) or after ``close_time_s``. If no hand link
   touches the object then, the trial stops: ``"failure"``, ``"no_contact_after_close"``.
3. **Squeeze.** The hand rests for ``squeeze_time_s`` while the fingers keep their commands.
4. **Lift.** The base target rises ``lift_height_m`` along world +z over ``lift_time_s``
   (smooth-step profile: zero velocity at both ends), the fingers keep squeezing.
5. **Hold** for ``hold_time_s``. **Success** when the object rose at least
   ``success_height_m`` and still touches the hand; otherwise ``"failure"`` with reason
   ``"lost_contact"`` (object no longer touches the hand; a trial stops early once contact is
   lost for ``lost_contact_time_s`` during lift or hold) or ``"slipped_during_lift"``
   (still touching, but it did not rise enough).

The scene (:func:`run_trials`)
------------------------------
World frame: z up. With ``table=True`` a plane z = 0 is the table and the object is
**placed on it**: the given ``object_pose`` sets the object's orientation and x, y, its
height is shifted so that its collision geometry's lowest point touches z = 0; it then
settles under gravity for ``settle_time_s`` (hand parked far away). With ``table=False``
there is no table, the object floats at exactly ``object_pose`` and gravity is **off** until
the lift starts (it is switched on once the fingers have closed), so that closing does
not need the object to be supported.

Contacts: lateral friction ``friction`` (0.8) on hand, object and table; torsional friction
``spinning_friction_m`` on the hand links and the object (see :class:`TrialSettings`); no
rolling friction.

Grasps are given in the **object frame**: the frame of the object's URDF base link (or of
the bare mesh's vertices) at the start of each trial, i.e. its pose after spawning and
settling (:func:`rest_pose` returns it, so clouds can be rendered in the same place). The
world pose of a grasp is ``T_world_object @ T_object_palm``.

Every grasp runs in a world in the same condition: the first in the world just built and
settled, each later one in a world built and settled again (:meth:`TrialWorld.run`). The
same grasp thus gives the same result whatever ran before it. PyBullet's ``saveState`` /
``restoreState`` is not enough for that: with objects of several convex pieces (the novel
families, mugs, the YCB hammer) a grasp simulated after another one in a restored world
could get another label, even when the one before was only placed and refused for
penetration (bullet3 issue #4387; measured on benchmark scenes, docs/evaluation.md "The
same grasp after another one"). A rebuild costs 60-90 ms against 0.2-0.6 s per executed
grasp. The data generator, which runs 1,200 mostly refused grasps per object, opts out
(``isolate_grasps=False``): there a rebuild would cost more than the grasps (about 75 ms
against the 15-18 ms a grasp costs on average in docs/data.md; an estimate, not run).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from service.errors import InvalidInput
from service.geometry.grasps import GraspBatch
from service.hand.joints import JOINT_NAMES_15, JOINT_NAMES_20, expand_15_to_20
from service.hand.kinematics import palm_to_base
from service.sim.pybullet_world import PybulletWorld, pybullet
from service.typed import Float64Array
from service.validation import as_finite_array

TrialLabel = Literal["success", "failure", "collision"]
FailureReason = Literal[
    "initial_penetration",
    "no_contact_after_close",
    "slipped_during_lift",
    "lost_contact",
    "timeout",
]

_PARK_HEIGHT_M = 10.0
"""Where the hand waits while the object settles: far above anything in the scene."""

_STALL_MIN_TIME_S = 0.05
"""Closing is not declared stalled before this [s]: the fingers first have to accelerate."""


class TrialSettings(BaseModel):
    """Physics and protocol settings of a grasp trial (immutable).

    Time step and solver iterations were chosen by running the same 432 palm-down grasps of a
    6 cm cube under several settings against a 1/1000 s, 100-iteration reference: 1/480 s
    and 1/240 s with 50 iterations agreed on 99.7 % / 99.3 % of the labels; 1/240 s with 20
    or 10 iterations and 1/120 s with 50 lost every successful grasp (the squeezed object
    slips); 100 iterations at 1/240 s cost twice as much for the same labels. So: 1/240 s,
    50 iterations.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    time_step: float = Field(default=1.0 / 240.0, gt=0.0, le=0.02)
    """Fixed simulation step [s]. 1/240 s is PyBullet's default and the coarsest step at which
    the 1-2 cm finger links held a squeezed object without jitter in our checks."""
    solver_iterations: int = Field(default=50, ge=1, le=1000)
    """Constraint-solver iterations per step (PyBullet's default is 50)."""
    table: bool = True
    """True: object rests on a table (plane z = 0), gravity always on. False: object floats
    in free space, gravity off until the lift starts."""
    friction: float = Field(default=0.8, ge=0.0)
    """Lateral friction of the hand, the object and the table (0.8 as in the original)."""
    mesh_mass_kg: float = Field(default=0.1, gt=0.0)
    """Mass [kg] of an object given as a bare mesh (URDFs carry their own)."""
    gravity: float = Field(default=9.81, ge=0.0)
    """Gravitational acceleration [m/s^2]."""
    settle_time_s: float = Field(default=0.25, ge=0.0)
    """Time [s] the object rests on the table before the state is saved (table only)."""
    collision_tolerance_m: float = Field(default=0.001, ge=0.0)
    """Overlap [m] between hand and object or table tolerated after placing; deeper is a
    ``"collision"``."""
    close_speed: float = Field(default=2.5, gt=0.0)
    """Speed [rad/s] at which the flexion targets move from the pre-shape to the upper
    limits (the hand's velocity limit is 3.14 rad/s); a free finger closes fully in about
    0.6 s."""
    close_time_s: float = Field(default=0.8, gt=0.0)
    """Longest closing phase [s]."""
    stall_velocity: float = Field(default=0.05, gt=0.0)
    """Flexion joints slower than this [rad/s] count as stalled."""
    stall_time_s: float = Field(default=0.05, ge=0.0)
    """All flexion joints must be stalled for this long [s] to end closing early."""
    squeeze_time_s: float = Field(default=0.1, ge=0.0)
    """Time [s] the closed fingers keep squeezing (same targets and torque limits as while
    closing) with the hand at rest before the lift starts, so that the grip has settled when
    the object is accelerated."""
    spinning_friction_m: float = Field(default=0.003, ge=0.0)
    """Torsional ("spinning") friction [m] of the hand and object links: the friction torque
    about a contact normal per newton of normal force; 0 turns it off (Bullet's default).
    Bullet's contacts are points, which resist no torsion about their normal, so a grasped
    object pivots freely about a fingertip; a real (soft) finger pad touches over a patch of
    radius a, which gives 2/3 * mu * a for uniform pressure: 0.003 m for mu = 0.8 and
    a of about 5-6 mm. Lateral friction stays ``friction``; rolling friction stays 0."""
    lift_height_m: float = Field(default=0.20, gt=0.0)
    """Height [m] the hand rises (0.20 m in the protocol)."""
    lift_time_s: float = Field(default=0.5, gt=0.0)
    """Duration [s] of the lift (smooth-step: peak speed 1.5 * height / time)."""
    success_height_m: float = Field(default=0.15, gt=0.0)
    """Minimum rise [m] of the object for success (0.20 - 0.05 tolerance)."""
    hold_time_s: float = Field(default=0.3, ge=0.0)
    """Time [s] the lifted object must stay in the hand."""
    lost_contact_time_s: float = Field(default=0.1, gt=0.0)
    """A trial stops early once the object has not touched the hand for this long [s]
    during lift or hold."""
    position_gain: float = Field(default=0.3, gt=0.0, le=1.0)
    """PyBullet position gain of the finger motors."""
    base_max_force_n: float = Field(default=500.0, gt=0.0)
    """Maximum force [N] of the constraint that carries the hand."""
    control_every: int = Field(default=2, ge=1)
    """Steps between finger-command updates and contact checks."""
    max_wall_s: float = Field(default=10.0, gt=0.0)
    """Wall-clock limit [s] per trial; beyond it the trial is a ``"failure"`` with reason
    ``"timeout"``."""

    @model_validator(mode="after")
    def _heights_consistent(self) -> TrialSettings:
        if self.success_height_m > self.lift_height_m:
            raise ValueError("success_height_m must not exceed lift_height_m")
        return self


class TrialResult(BaseModel):
    """Outcome of one grasp trial."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    label: TrialLabel
    """``"success"`` (lifted), ``"failure"`` (executed, not lifted) or ``"collision"`` (the
    placed hand overlapped the object or table; not executed)."""
    lift_height_m: float
    """Rise [m] of the object's origin from the trial start to its end (0 for collisions)."""
    contact_links: list[str] = Field(default_factory=list)
    """Hand links touching the object at the end of the trial (sorted)."""
    failure_reason: FailureReason | None = None
    """Why a trial is not a success; ``None`` for successes."""
    sim_time_s: float = 0.0
    """Simulated time [s] of the trial."""
    wall_time_s: float = 0.0
    """Wall-clock time [s] of the trial."""


@dataclass(frozen=True)
class _Controls:
    """Positions (into the world's hand joints) of each joint group, per finger."""

    abduction: list[int]
    proximal: list[int]
    medial: list[int]
    distal: list[int]


def _controls(world: PybulletWorld) -> _Controls:
    joints = world.hand_joints
    assert joints is not None
    fingers = [name.rsplit("_", 1)[0] for name in JOINT_NAMES_15[::3]]
    return _Controls(*(joints.positions_of([f"{f}_{i}" for f in fingers]) for i in range(4)))


class _Trial:
    """One grasp executed in a prepared world; :meth:`run` returns the result."""

    def __init__(self, world: PybulletWorld, settings: TrialSettings, controls: _Controls) -> None:
        self.world = world
        self.settings = settings
        self.controls = controls
        assert world.hand is not None and world.hand_joints is not None
        assert world.object is not None
        self.hand = world.hand
        self.hand_joints = world.hand_joints
        self.object = world.object
        self.steps = 0
        self.started = time.perf_counter()

    # -- helpers -----------------------------------------------------------------------------

    @property
    def sim_time(self) -> float:
        return self.steps * self.settings.time_step

    def _timed_out(self) -> bool:
        return time.perf_counter() - self.started > self.settings.max_wall_s

    def _steps_for(self, seconds: float) -> int:
        return max(1, math.ceil(seconds / self.settings.time_step))

    def _step(self, count: int) -> None:
        self.world.step(count)
        self.steps += count

    def _object_z(self) -> float:
        return float(self.world.body_pose(self.object)[2, 3])

    def _result(self, label: TrialLabel, rise: float, reason: FailureReason | None) -> TrialResult:
        links = sorted(self.world.hand_contact_links(self.object)) if self.steps else []
        return TrialResult(
            label=label,
            lift_height_m=rise,
            contact_links=links,
            failure_reason=reason,
            sim_time_s=self.sim_time,
            wall_time_s=time.perf_counter() - self.started,
        )

    def _command_fingers(self, hold: Float64Array) -> None:
        """Flexion toward the upper limits, distal = current medial, abduction held.

        Closing starts at step 0; the flexion targets move from the pre-shape at
        ``close_speed`` (evaluated at the end of the coming control period) and stop at the
        upper limits, where a blocked finger squeezes with its full effort.
        """
        c, joints = self.controls, self.hand_joints
        elapsed = (self.steps + self.settings.control_every) * self.settings.time_step
        positions, _ = self.world.joint_states()
        flex = c.proximal + c.medial
        ramp = np.minimum(joints.upper[flex], hold[flex] + self.settings.close_speed * elapsed)
        self.world.command_joints(
            flex + c.distal + c.abduction,
            np.concatenate(
                [
                    ramp,
                    np.minimum(positions[c.medial], joints.upper[c.distal]),
                    hold[c.abduction],
                ]
            ),
            joints.efforts[flex + c.distal + c.abduction],
            position_gain=self.settings.position_gain,
        )

    # -- phases ------------------------------------------------------------------------------

    def _place(self, base_pose: Float64Array, preshape20: Float64Array) -> bool:
        """Teleport the hand; True when it starts without penetration."""
        world, s = self.world, self.settings
        world.place_hand(base_pose, preshape20)
        every = list(range(len(preshape20)))
        world.command_joints(
            every, preshape20, self.hand_joints.efforts, position_gain=s.position_gain
        )
        world.update_contacts()
        obstacles = [self.object] + ([world.table] if world.table is not None else [])
        margin = s.collision_tolerance_m + 0.01
        depths = [world.min_distance(self.hand, body, margin) for body in obstacles]
        return min(depths) >= -s.collision_tolerance_m

    def _close(self, preshape20: Float64Array) -> None:
        s, c = self.settings, self.controls
        flex = c.proximal + c.medial
        still_needed = self._steps_for(s.stall_time_s)
        min_steps = self._steps_for(_STALL_MIN_TIME_S)
        max_steps = self._steps_for(s.close_time_s)
        still = 0
        while self.steps < max_steps and not self._timed_out():
            self._command_fingers(preshape20)
            self._step(s.control_every)
            _, velocities = self.world.joint_states()
            slow = bool(np.all(np.abs(velocities[flex]) < s.stall_velocity))
            still = still + s.control_every if slow else 0
            if self.steps >= min_steps and still >= still_needed:
                break

    def _squeeze(self, preshape20: Float64Array) -> None:
        """Keep the fingers squeezing, hand at rest, for ``squeeze_time_s``."""
        s = self.settings
        if s.squeeze_time_s <= 0.0:
            return
        end = self.steps + self._steps_for(s.squeeze_time_s)
        while self.steps < end and not self._timed_out():
            self._command_fingers(preshape20)
            self._step(s.control_every)

    def _lift_and_hold(self, base_pose: Float64Array, preshape20: Float64Array) -> bool:
        """Raise the hand and hold; False if contact was lost for too long (early stop)."""
        s, world = self.settings, self.world
        if not s.table:
            world.set_gravity(True)
        lift_steps = self._steps_for(s.lift_time_s)
        total = lift_steps + self._steps_for(s.hold_time_s)
        lost_allowed = self._steps_for(s.lost_contact_time_s)
        lost, done = 0, 0
        target = base_pose.copy()
        while done < total:
            fraction = min(1.0, (done + s.control_every) / lift_steps)
            target[2, 3] = base_pose[2, 3] + s.lift_height_m * _smoothstep(fraction)
            world.move_hand(target)
            self._command_fingers(preshape20)
            self._step(s.control_every)
            done += s.control_every
            touching = bool(world.hand_contact_links(self.object))
            lost = 0 if touching else lost + s.control_every
            if lost >= lost_allowed or self._timed_out():
                return False
        return True

    def run(self, palm_pose: Float64Array, preshape20: Float64Array) -> TrialResult:
        """Execute the grasp with world palm pose ``palm_pose`` and pre-shape ``preshape20``."""
        s = self.settings
        base_pose = palm_pose @ np.linalg.inv(palm_to_base())
        if not self._place(base_pose, preshape20):
            return self._result("collision", 0.0, "initial_penetration")
        start_z = self._object_z()
        self._close(preshape20)
        if self._timed_out():
            return self._result("failure", self._object_z() - start_z, "timeout")
        self._step(1)  # contacts of the final closed configuration
        if not self.world.hand_contact_links(self.object):
            return self._result("failure", self._object_z() - start_z, "no_contact_after_close")
        self._squeeze(preshape20)
        kept = self._lift_and_hold(base_pose, preshape20)
        rise = self._object_z() - start_z
        if self._timed_out():
            return self._result("failure", rise, "timeout")
        if not kept or not self.world.hand_contact_links(self.object):
            return self._result("failure", rise, "lost_contact")
        if rise < s.success_height_m:
            return self._result("failure", rise, "slipped_during_lift")
        return self._result("success", rise, None)


def _set_spinning_friction(world: PybulletWorld, value: float) -> None:
    """Torsional friction ``value`` [m] on every hand link and the object."""
    bullet = pybullet()
    assert world.hand is not None and world.object is not None
    links = range(-1, bullet.getNumJoints(world.hand, physicsClientId=world.client))
    for body, link in [(world.hand, link) for link in links] + [(world.object, -1)]:
        bullet.changeDynamics(body, link, spinningFriction=value, physicsClientId=world.client)


def _smoothstep(x: float) -> float:
    """3x^2 - 2x^3 on [0, 1]: zero slope at both ends."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def _validate_pose(value: object) -> Float64Array:
    pose = as_finite_array(value, name="object_pose", shape=(4, 4))
    rotation = pose[:3, :3]
    if (
        not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9)
        or not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6)
        or np.linalg.det(rotation) < 0.0
    ):
        raise InvalidInput("object_pose: not a rigid transform", field="object_pose")
    return pose


class TrialWorld:
    """A prepared world for one object: build once, run many grasps.

    :func:`run_trials` is the one-call interface; use this class directly to keep one world
    for several batches of the same object.

    Arguments:
        object_path: Object folder (``model.urdf``), ``.urdf`` file or bare mesh.
        settings: Trial settings.
        object_pose: (4, 4) float, requested world pose of the object frame (see the module
            docstring for how the table adjusts its height).
        isolate_grasps: True (default): every grasp in a freshly built world, its outcome
            independent of the grasps before it. False: the settled state restored before
            each grasp instead (``restoreState``, no rebuild): for the data generator's
            thousands of grasps per object, where a rebuild per grasp would cost about 5x
            the run time (estimated); with multi-piece objects an outcome can then depend
            on the grasps before it (module docstring).
    """

    def __init__(
        self,
        object_path: Path,
        settings: TrialSettings,
        *,
        object_pose: object,
        isolate_grasps: bool = True,
    ) -> None:
        self.isolate_grasps = isolate_grasps
        self._requested_pose = _validate_pose(object_pose)
        self._object_path = Path(object_path)
        self.settings = settings
        self.world = self._new_world()
        self._pristine = True  # no grasp has run in self.world yet
        self.object_pose: Float64Array = self._settled_pose
        """(4, 4) world pose of the object frame at the start of every trial."""

    def _new_world(self) -> PybulletWorld:
        """A world built and settled from scratch (sets the object's settled pose)."""
        settings = self.settings
        world = PybulletWorld(
            time_step=settings.time_step,
            solver_iterations=settings.solver_iterations,
            gravity=settings.gravity,
        )
        try:
            self._build(world, self._object_path, self._requested_pose)
        except BaseException:
            world.close()
            raise
        return world

    def _fresh(self) -> None:
        """Replace a used world by a new one (module docstring: why not restoreState)."""
        if self._pristine:
            return
        world = self._new_world()
        self.world.close()
        self.world = world
        if not np.array_equal(self._settled_pose, self.object_pose):
            raise RuntimeError("trial world: the object settled elsewhere when rebuilt")

    def _build(self, world: PybulletWorld, object_path: Path, pose: Float64Array) -> None:
        s = self.settings
        if s.table:
            world.add_table(friction=s.friction)
        world.load_hand(friction=s.friction, max_base_force=s.base_max_force_n)
        body = world.load_object(object_path, pose, friction=s.friction, mesh_mass=s.mesh_mass_kg)
        if s.spinning_friction_m > 0.0:
            _set_spinning_friction(world, s.spinning_friction_m)
        if s.table:
            self._rest_on_table(world, body, pose)
        else:
            world.set_gravity(False)
        self._controls = _controls(world)
        self._settled_pose: Float64Array = world.body_pose(body)
        self._state = world.save_state()

    def _rest_on_table(self, world: PybulletWorld, body: int, pose: Float64Array) -> None:
        assert world.table is not None
        world.update_contacts()
        gap = world.min_distance(body, world.table, 1.0)
        placed = pose.copy()
        placed[2, 3] -= gap
        world.set_body_pose(body, placed)
        world.step(self._settle_steps())

    def _settle_steps(self) -> int:
        return math.ceil(self.settings.settle_time_s / self.settings.time_step)

    def close(self) -> None:
        """Release the PyBullet client."""
        self.world.close()

    def __enter__(self) -> TrialWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(self, grasps: GraspBatch) -> list[TrialResult]:
        """Run every grasp of ``grasps`` (object frame) from the saved state, in order."""
        if not isinstance(grasps, GraspBatch):
            raise InvalidInput("grasps: must be a GraspBatch", field="grasps")
        palms = np.einsum("ij,njk->nik", self.object_pose, grasps.as_matrices())
        joints15 = grasps.joints_in_order(JOINT_NAMES_15)
        joints20 = expand_15_to_20(joints15).reshape(len(grasps), 20)
        assert self.world.hand_joints is not None
        order = [JOINT_NAMES_20.index(n) for n in self.world.hand_joints.names]
        results = []
        for palm, q20 in zip(palms, joints20[:, order], strict=True):
            if self.isolate_grasps:
                self._fresh()
            else:
                self.world.restore_state(self._state)
            self._pristine = False
            results.append(_Trial(self.world, self.settings, self._controls).run(palm, q20))
        return results


def rest_pose(
    object_path: Path, settings: TrialSettings, *, object_pose: object = None
) -> Float64Array:
    """(4, 4) world pose of the object frame at the start of a trial (after settling).

    Render clouds with the object at this pose so that the grasps' object frame and the
    cloud agree.
    """
    pose = np.eye(4) if object_pose is None else np.asarray(object_pose, dtype=np.float64)
    with TrialWorld(object_path, settings, object_pose=pose) as trial_world:
        return trial_world.object_pose.copy()


def run_trials(
    object_path: Path,
    grasps: GraspBatch,
    settings: TrialSettings | None = None,
    *,
    object_pose: object = None,
) -> list[TrialResult]:
    """Execute the lift test for every grasp on one object, in one PyBullet world.

    Arguments:
        object_path: Folder with ``model.urdf`` (the object-set layout), a ``.urdf`` file, or
            a bare ``.obj`` / ``.stl`` mesh [m].
        grasps: N grasps in the object frame (the frame of the object's URDF base link, or of
            the mesh's vertices, as spawned; see the module docstring).
        settings: Trial settings (defaults: :class:`TrialSettings`).
        object_pose: (4, 4) float, world pose requested for the object frame; identity when
            omitted. With a table its height is adjusted so the object rests on z = 0.

    Returns:
        N :class:`TrialResult`, in the order of ``grasps``.

    Raises:
        InvalidInput: A bad ``object_path``, ``grasps`` or ``object_pose``, naming it.
        DependencyMissing: PyBullet is not installed.
    """
    pose = np.eye(4) if object_pose is None else object_pose
    with TrialWorld(object_path, settings or TrialSettings(), object_pose=pose) as trial_world:
        return trial_world.run(grasps)
