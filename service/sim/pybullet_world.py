"""A small wrapper around one PyBullet DIRECT client: hand, object, table, poses, stepping.

The only module importing :mod:`pybullet` (with the other ``service/sim`` files). PyBullet is
imported on first use; without the ``sim`` extra :class:`~service.errors.DependencyMissing`
is raised, naming the extra.

Frames and poses
----------------
Every pose given to or returned by :class:`PybulletWorld` is a (4, 4) homogeneous transform
in the **world frame** (z up; the table, when present, is the plane z = 0) of the body's
*URDF link frame*. PyBullet itself positions a body's base by its centre-of-mass (inertial)
frame; the wrapper converts, so callers never see inertial frames.

The hand is our DLR-HIT Hand II URDF (:func:`service.hand.urdf.write_urdf`, written once per
process into a cache folder keyed by the URDF's hash). It floats: a fixed constraint holds its
base to a target pose in the world, which :meth:`PybulletWorld.move_hand` moves; this is the
"controlled floating base" of a hand without an arm. Self-collision within the hand is off
(PyBullet's default without ``URDF_USE_SELF_COLLISION``): fingers do not collide with each
other or the palm, only with the object and the table.
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from service.errors import DependencyMissing, InvalidInput
from service.hand.urdf import BASE_LINK, urdf_string, write_urdf
from service.typed import Float64Array

MESH_SUFFIXES = (".obj", ".stl")
"""File types loaded as a bare mesh (a single rigid body) rather than through a URDF."""


@functools.cache
def pybullet() -> Any:
    """The :mod:`pybullet` module, imported on first use.

    Raises:
        DependencyMissing: PyBullet is not installed (``pip install ffhflow-service[sim]``).
    """
    try:
        import pybullet as bullet
    except ImportError as error:  # pragma: no cover - exercised only without the extra
        raise DependencyMissing(
            "simulation needs pybullet: install ffhflow-service[sim]"
        ) from error
    return bullet


@functools.cache
def hand_urdf_path() -> Path:
    """Path of the hand URDF, written once per process (and reused across processes).

    The file name carries a hash of the URDF text, so a changed hand model never reuses a
    stale file; the write goes through a temporary name and an atomic rename, so parallel
    workers cannot read a half-written file.
    """
    text = urdf_string()
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / "ffhflow-sim"
    target = folder / f"dlr_hit_hand_ii-{digest}.urdf"
    if not target.is_file():
        scratch = write_urdf(folder / f".{target.name}.{os.getpid()}.tmp")
        os.replace(scratch, target)
    return target


def pose_to_pq(pose: Float64Array) -> tuple[list[float], list[float]]:
    """(4, 4) transform -> PyBullet position [m] and quaternion (x, y, z, w)."""
    quaternion = Rotation.from_matrix(pose[:3, :3]).as_quat()
    return pose[:3, 3].tolist(), quaternion.tolist()


def pq_to_pose(position: Sequence[float], quaternion: Sequence[float]) -> Float64Array:
    """PyBullet position [m] and quaternion (x, y, z, w) -> (4, 4) transform."""
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(np.asarray(quaternion, dtype=np.float64)).as_matrix()
    pose[:3, 3] = position
    return pose


@dataclass(frozen=True)
class HandJoints:
    """The hand's revolute joints as PyBullet sees them.

    Attributes:
        names: Joint names, e.g. ``"Index_1"``, in PyBullet joint-index order.
        indices: PyBullet joint indices, same order.
        lower: (J,) float [rad], lower limits from the URDF.
        upper: (J,) float [rad], upper limits from the URDF.
        efforts: (J,) float [N m], effort limits from the URDF (the motors' maximum forces).
        link_names: Name of every link by PyBullet link index; index -1 (the base) is at key
            -1.
    """

    names: tuple[str, ...]
    indices: tuple[int, ...]
    lower: Float64Array
    upper: Float64Array
    efforts: Float64Array
    link_names: dict[int, str]

    def positions_of(self, names: Sequence[str]) -> list[int]:
        """Positions (into ``names`` / ``indices``) of the given joint names."""
        lookup = {name: i for i, name in enumerate(self.names)}
        missing = [name for name in names if name not in lookup]
        if missing:
            raise InvalidInput(f"joint names not in the hand URDF: {missing}", field="names")
        return [lookup[name] for name in names]


class PybulletWorld:
    """One PyBullet DIRECT client with (at most) one hand, one object and a table.

    Use as a context manager, or call :meth:`close`. Not thread-safe; one world per process
    or thread.

    Arguments:
        time_step: Fixed simulation step [s].
        solver_iterations: Constraint-solver iterations per step.
        gravity: Gravitational acceleration [m/s^2], along world -z.
    """

    def __init__(self, *, time_step: float, solver_iterations: int, gravity: float = 9.81) -> None:
        bullet = pybullet()
        self._p = bullet
        self.client: int = bullet.connect(bullet.DIRECT)
        self.gravity = float(gravity)
        bullet.setPhysicsEngineParameter(
            fixedTimeStep=float(time_step),
            numSolverIterations=int(solver_iterations),
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            physicsClientId=self.client,
        )
        self.set_gravity(True)
        self.hand: int | None = None
        self.hand_joints: HandJoints | None = None
        self.object: int | None = None
        self.table: int | None = None
        self._constraint: int | None = None
        self._max_base_force = 0.0
        self._inertial: dict[int, Float64Array] = {}

    # -- lifecycle ---------------------------------------------------------------------------

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if self.client >= 0:
            self._p.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> PybulletWorld:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    # -- building the scene ------------------------------------------------------------------

    def set_gravity(self, enabled: bool) -> None:
        """Turn gravity (along world -z) on or off for every body."""
        g = -self.gravity if enabled else 0.0
        self._p.setGravity(0.0, 0.0, g, physicsClientId=self.client)

    def add_table(self, *, friction: float) -> int:
        """Add a static infinite plane z = 0 with the given lateral friction; returns its id."""
        p = self._p
        shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.client)
        self.table = int(p.createMultiBody(0.0, shape, physicsClientId=self.client))
        p.changeDynamics(self.table, -1, lateralFriction=friction, physicsClientId=self.client)
        self._remember_inertial(self.table)
        return self.table

    def load_hand(self, *, friction: float, max_base_force: float) -> int:
        """Load the floating hand, parked far above the scene, held by a fixed constraint.

        Arguments:
            friction: Lateral friction of every hand link.
            max_base_force: Maximum force [N] the base constraint may exert.

        Returns:
            The hand's body id.
        """
        p = self._p
        parked = np.eye(4)
        parked[2, 3] = 10.0
        hand = int(
            p.loadURDF(
                str(hand_urdf_path()),
                useFixedBase=False,
                # Keep the URDF's inertias (PyBullet would recompute them from the boxes).
                flags=p.URDF_USE_INERTIA_FROM_FILE,
                physicsClientId=self.client,
            )
        )
        self.hand = hand
        self._remember_inertial(hand)
        self.hand_joints = self._read_joints(hand)
        for link in (-1, *range(p.getNumJoints(hand, physicsClientId=self.client))):
            p.changeDynamics(hand, link, lateralFriction=friction, physicsClientId=self.client)
        for index in range(p.getNumJoints(hand, physicsClientId=self.client)):
            # Bullet applies URDF joint damping explicitly: with these 15-25 g links it is
            # stable only below ~1e-4 s steps and otherwise blows up (joints hit 100 rad/s
            # within 0.1 s at 1/240 s). The position motors' velocity term damps implicitly.
            p.changeDynamics(hand, index, jointDamping=0.0, physicsClientId=self.client)
        position, quaternion = pose_to_pq(self._to_inertial(hand, parked))
        self._constraint = int(
            p.createConstraint(
                hand,
                -1,
                -1,
                -1,
                p.JOINT_FIXED,
                [0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0],
                position,
                childFrameOrientation=quaternion,
                physicsClientId=self.client,
            )
        )
        self._max_base_force = float(max_base_force)
        self.place_hand(parked, np.zeros(len(self.hand_joints.names)))
        return hand

    def load_object(
        self, path: Path, pose: Float64Array, *, friction: float, mesh_mass: float
    ) -> int:
        """Load the object to grasp at ``pose`` (world pose of its URDF / mesh frame).

        Arguments:
            path: A folder holding ``model.urdf``, a ``.urdf`` file, or a bare mesh
                (``.obj`` / ``.stl``, metres). A URDF's own mass and inertia are used; a bare
                mesh becomes one rigid body of ``mesh_mass`` with its centre of mass at the
                mesh's volume centroid (bounding-box centre if it is not watertight).
            pose: (4, 4) float, world pose of the object frame [m].
            friction: Lateral friction of the object (overrides the URDF's).
            mesh_mass: Mass [kg] given to a bare mesh.

        Returns:
            The object's body id.
        """
        p = self._p
        resolved = resolve_object_path(path)
        if resolved.suffix.lower() == ".urdf":
            body = int(p.loadURDF(str(resolved), useFixedBase=False, physicsClientId=self.client))
        else:
            body = self._load_mesh(resolved, mesh_mass)
        self.object = body
        self._remember_inertial(body)
        p.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=self.client)
        self.set_body_pose(body, pose)
        return body

    def _load_mesh(self, path: Path, mass: float) -> int:
        """A single rigid body from a mesh file, centre of mass at the volume centroid."""
        import trimesh  # local: only bare meshes need it

        p = self._p
        mesh: Any = trimesh.load(path, force="mesh")
        com = mesh.center_mass if mesh.is_watertight else mesh.bounds.mean(axis=0)
        shape = p.createCollisionShape(p.GEOM_MESH, fileName=str(path), physicsClientId=self.client)
        return int(
            p.createMultiBody(
                baseMass=float(mass),
                baseCollisionShapeIndex=shape,
                baseInertialFramePosition=[float(c) for c in com],
                physicsClientId=self.client,
            )
        )

    def _read_joints(self, hand: int) -> HandJoints:
        p = self._p
        names, indices, lower, upper, efforts = [], [], [], [], []
        link_names = {-1: BASE_LINK}
        for index in range(p.getNumJoints(hand, physicsClientId=self.client)):
            info = p.getJointInfo(hand, index, physicsClientId=self.client)
            link_names[index] = info[12].decode("utf-8")
            if info[2] != p.JOINT_REVOLUTE:
                continue
            names.append(info[1].decode("utf-8"))
            indices.append(index)
            lower.append(info[8])
            upper.append(info[9])
            efforts.append(info[10])
        return HandJoints(
            names=tuple(names),
            indices=tuple(indices),
            lower=np.asarray(lower, dtype=np.float64),
            upper=np.asarray(upper, dtype=np.float64),
            efforts=np.asarray(efforts, dtype=np.float64),
            link_names=link_names,
        )

    # -- inertial <-> link frames ------------------------------------------------------------

    def _remember_inertial(self, body: int) -> None:
        """Store the base's inertial frame in its link frame (PyBullet places bases by it)."""
        info = self._p.getDynamicsInfo(body, -1, physicsClientId=self.client)
        self._inertial[body] = pq_to_pose(info[3], info[4])

    def _to_inertial(self, body: int, link_pose: Float64Array) -> Float64Array:
        return link_pose @ self._inertial[body]

    # -- poses and state ---------------------------------------------------------------------

    def body_pose(self, body: int) -> Float64Array:
        """(4, 4) float, world pose of ``body``'s base link frame [m]."""
        position, quaternion = self._p.getBasePositionAndOrientation(
            body, physicsClientId=self.client
        )
        inertial = pq_to_pose(position, quaternion)
        return inertial @ np.linalg.inv(self._inertial[body])

    def set_body_pose(self, body: int, pose: Float64Array) -> None:
        """Teleport ``body``'s base link frame to ``pose`` (world) and zero its velocity."""
        position, quaternion = pose_to_pq(self._to_inertial(body, pose))
        p = self._p
        p.resetBasePositionAndOrientation(body, position, quaternion, physicsClientId=self.client)
        p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=self.client)

    def body_aabb(self, body: int) -> tuple[Float64Array, Float64Array]:
        """World axis-aligned bounding box (lower, upper) of ``body``'s base collision shape."""
        lower, upper = self._p.getAABB(body, -1, physicsClientId=self.client)
        return np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)

    def place_hand(self, base_pose: Float64Array, joints: Float64Array) -> None:
        """Teleport the hand: base link frame to ``base_pose``, joints to ``joints``.

        Arguments:
            base_pose: (4, 4) float, world pose of ``base_link`` [m].
            joints: (J,) float [rad], in :attr:`HandJoints.names` order.
        """
        hand, info = self._require_hand()
        p = self._p
        self.set_body_pose(hand, base_pose)
        for index, value in zip(info.indices, joints, strict=True):
            p.resetJointState(hand, index, float(value), 0.0, physicsClientId=self.client)
        self.move_hand(base_pose)

    def move_hand(self, base_pose: Float64Array) -> None:
        """Set the target of the base constraint: the world pose of ``base_link``."""
        hand, _ = self._require_hand()
        position, quaternion = pose_to_pq(self._to_inertial(hand, base_pose))
        self._p.changeConstraint(
            self._constraint,
            jointChildPivot=position,
            jointChildFrameOrientation=quaternion,
            maxForce=self._max_base_force,
            physicsClientId=self.client,
        )

    def command_joints(
        self,
        positions: Sequence[int],
        targets: Float64Array,
        forces: Float64Array,
        *,
        position_gain: float,
    ) -> None:
        """Position-control the hand joints at ``positions`` toward ``targets``.

        Arguments:
            positions: Positions into :attr:`HandJoints.indices` of the joints to command.
            targets: (K,) float [rad], target angles.
            forces: (K,) float [N m], maximum motor torques.
            position_gain: PyBullet's position gain (fraction of the error removed per step).
        """
        hand, info = self._require_hand()
        self._p.setJointMotorControlArray(
            hand,
            [info.indices[i] for i in positions],
            self._p.POSITION_CONTROL,
            targetPositions=[float(t) for t in targets],
            targetVelocities=[0.0] * len(positions),
            forces=[float(f) for f in forces],
            positionGains=[position_gain] * len(positions),
            velocityGains=[1.0] * len(positions),
            physicsClientId=self.client,
        )

    def joint_states(self) -> tuple[Float64Array, Float64Array]:
        """(J,) positions [rad] and (J,) velocities [rad/s] of the hand's revolute joints."""
        hand, info = self._require_hand()
        states = self._p.getJointStates(hand, info.indices, physicsClientId=self.client)
        positions = np.array([s[0] for s in states], dtype=np.float64)
        velocities = np.array([s[1] for s in states], dtype=np.float64)
        return positions, velocities

    def step(self, count: int = 1) -> None:
        """Advance the simulation by ``count`` fixed steps."""
        step = self._p.stepSimulation
        for _ in range(count):
            step(physicsClientId=self.client)

    def save_state(self) -> int:
        """Snapshot every body's state in memory; returns the snapshot id."""
        return int(self._p.saveState(physicsClientId=self.client))

    def restore_state(self, state: int) -> None:
        """Restore a :meth:`save_state` snapshot (constraints and motors are not restored, nor
        every solver cache: with composite collision shapes a restored world can simulate
        differently from a fresh one, so :class:`~service.sim.trial.TrialWorld` rebuilds)."""
        self._p.restoreState(stateId=state, physicsClientId=self.client)

    # -- contacts ----------------------------------------------------------------------------

    def update_contacts(self) -> None:
        """Recompute contacts for the current poses without stepping (after a teleport)."""
        self._p.performCollisionDetection(physicsClientId=self.client)

    def hand_contact_links(self, body: int) -> set[str]:
        """Names of the hand links currently touching ``body`` (after the last step)."""
        hand, info = self._require_hand()
        contacts = self._p.getContactPoints(hand, body, physicsClientId=self.client)
        return {info.link_names[c[3]] for c in contacts}

    def min_distance(self, body_a: int, body_b: int, max_distance: float) -> float:
        """Smallest signed distance [m] between two bodies (negative: overlap depth).

        Only pairs closer than ``max_distance`` are searched; returns ``max_distance`` when
        there is none. Uses the contacts of the last collision detection or step.
        """
        points = self._p.getClosestPoints(body_a, body_b, max_distance, physicsClientId=self.client)
        return float(min((c[8] for c in points), default=max_distance))

    def _require_hand(self) -> tuple[int, HandJoints]:
        if self.hand is None or self.hand_joints is None:
            raise RuntimeError("load_hand() must be called first")
        return self.hand, self.hand_joints


def resolve_object_path(path: Path) -> Path:
    """The file to load for ``path``: ``model.urdf`` in a folder, or the file itself.

    Raises:
        InvalidInput: Nothing loadable at ``path`` (naming ``object_path``).
    """
    candidate = Path(path)
    if candidate.is_dir():
        candidate = candidate / "model.urdf"
    suffix = candidate.suffix.lower()
    if not candidate.is_file() or suffix not in (".urdf", *MESH_SUFFIXES):
        raise InvalidInput(
            f"object_path: expected a folder with model.urdf, a .urdf or a mesh "
            f"({', '.join(MESH_SUFFIXES)}), got {str(path)!r}",
            field="object_path",
        )
    return candidate
