"""Grasp <-> flow-vector encoding in numpy: what the server decodes flow samples with.

The flow models work on a normalised grasp vector (ffhflow-method.md section 2):

- 3 Euler angles ``sxyz`` (:func:`service.geometry.rotations.matrix_to_euler_sxyz`), each
  mapped to ``(a + pi) / 2 pi`` in [0, 1];
- 3 translations [m] of ``palm_link`` in the object-centroid frame, min-max normalised with
  one range for all axes (the manifest's ``translation_min`` / ``translation_max``);
- the 15 joints in raw radians, in the manifest's ``joint_names`` order, plus one zero pad.

That is the 22-d *vector* (FFHFlow-cnf models it directly). FFHFlow-lvm models the 136-d
*positional encoding* of it: each of the 6 pose values x becomes the interleaved pairs
``sin(2 pi 2^i x), cos(2 pi 2^i x)``, i = 0..9, followed by the 16 joint values.

Decoding keeps only the lowest-frequency pair, ``v = atan2(sin, cos) / 2 pi`` in
(-0.5, 0.5], and unwraps it by sign (``v < 0 -> v + 1``) before inverting the [0, 1] map.
This is our correction of the reference unwrap (section 14, decision 4). The torch twin lives in
``service.training.representation``; a test checks that both agree.

Never imports torch: this module is on the serving path.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.errors import InvalidInput
from service.geometry import rotations as rot
from service.geometry.grasps import GraspBatch
from service.hand.joints import JOINT_NAMES_15
from service.typed import Float32Array, Float64Array
from service.validation import as_finite_array

TRANSLATION_MIN = -0.3150945039775345
"""[m]; the reference dataset's translation minimum (all axes), used until our data sets its own."""
TRANSLATION_MAX = 0.2628828995958964
"""[m]; the reference dataset's translation maximum (all axes)."""
NUM_FREQUENCIES = 10
"""Frequencies 2^0 .. 2^9 of the positional encoding."""
POSE_AND_JOINTS = 27
"""Width of the evaluator input of an evaluator that reads the joints (12 + 15)."""
POSE_DIM = 6
"""3 Euler angles + 3 translations."""
JOINT_PAD = 1
"""Zero pad after the 15 joints, so that the coupling split sees an even dimension."""


@dataclass(frozen=True)
class GraspParameterisation:
    """How a grasp is written as a flow vector; travels in the manifest.

    Attributes:
        translation_min: [m], maps to 0.
        translation_max: [m], maps to 1.
        joint_names: The joints of the vector, in order (default the hand's 15).
        positional_encoding: True for the 136-d encoded space (lvm), False for the 22-d vector.
        num_frequencies: Frequencies of the positional encoding.
        joint_pad: Zero values after the joints.
        frame_id: The frame the encoded poses are in (the cloud's centroid, camera axes).
    """

    translation_min: float = TRANSLATION_MIN
    translation_max: float = TRANSLATION_MAX
    joint_names: tuple[str, ...] = JOINT_NAMES_15
    positional_encoding: bool = True
    num_frequencies: int = NUM_FREQUENCIES
    joint_pad: int = JOINT_PAD
    frame_id: str = "object_centroid"

    def __post_init__(self) -> None:
        if not self.translation_max > self.translation_min:
            raise InvalidInput("translation_max must exceed translation_min", field="translation")
        if sorted(self.joint_names) != sorted(JOINT_NAMES_15):
            raise InvalidInput("joint_names: must be the hand's 15 joints", field="joint_names")
        if self.num_frequencies < 1 or self.joint_pad < 0:
            raise InvalidInput("num_frequencies >= 1 and joint_pad >= 0", field="num_frequencies")
        object.__setattr__(self, "joint_names", tuple(self.joint_names))

    @property
    def vector_dim(self) -> int:
        """Length of the plain vector: 6 + joints + pad (22)."""
        return POSE_DIM + len(self.joint_names) + self.joint_pad

    @property
    def flow_dim(self) -> int:
        """Length of what the flow models: 136 with positional encoding, else 22."""
        if not self.positional_encoding:
            return self.vector_dim
        return POSE_DIM * 2 * self.num_frequencies + len(self.joint_names) + self.joint_pad

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description for the manifest."""
        return {
            "rotation": "euler_sxyz",
            "angle_normalisation": "(angle + pi) / (2 pi)",
            "translation_normalisation": "(t - min) / (max - min), one range for all axes",
            "translation_min": self.translation_min,
            "translation_max": self.translation_max,
            "joint_names": list(self.joint_names),
            "joint_units": "rad",
            "joint_pad": self.joint_pad,
            "positional_encoding": self.positional_encoding,
            "num_frequencies": self.num_frequencies,
            "encoding_layout": (
                "[euler 3 x (sin,cos) x F interleaved, translation 3 x (sin,cos) x F, joints, pad]"
                if self.positional_encoding
                else "[euler 3, translation 3, joints, pad]"
            ),
            "decode": "v = atan2(sin_0, cos_0) / 2 pi; v < 0 -> v + 1",
            "vector_dim": self.vector_dim,
            "flow_dim": self.flow_dim,
            "frame_id": self.frame_id,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> GraspParameterisation:
        """Inverse of :meth:`to_dict` (extra descriptive keys are ignored)."""
        return cls(
            translation_min=float(data["translation_min"]),
            translation_max=float(data["translation_max"]),
            joint_names=tuple(data["joint_names"]),
            positional_encoding=bool(data["positional_encoding"]),
            num_frequencies=int(data["num_frequencies"]),
            joint_pad=int(data["joint_pad"]),
            frame_id=str(data.get("frame_id", "object_centroid")),
        )


def normalise_pose(
    euler: Float64Array, translations: Float64Array, param: GraspParameterisation
) -> Float64Array:
    """(N, 3) angles [rad] and (N, 3) translations [m] -> (N, 6) values in [0, 1]."""
    span = param.translation_max - param.translation_min
    return np.concatenate(
        [(euler + np.pi) / (2.0 * np.pi), (translations - param.translation_min) / span], axis=1
    )


def positional_encoding(values: Float64Array, num_frequencies: int) -> Float64Array:
    """(N, K) -> (N, 2 F K): per value the interleaved ``sin(2 pi 2^i x), cos(2 pi 2^i x)``.

    Examples:
        >>> positional_encoding(np.array([[0.25]]), 2).round(6).tolist()
        [[1.0, 0.0, 0.0, -1.0]]
    """
    phases = 2.0 * np.pi * values[:, :, None] * (2.0 ** np.arange(num_frequencies))
    pairs = np.stack([np.sin(phases), np.cos(phases)], axis=-1)  # (N, K, F, 2)
    encoded: Float64Array = pairs.reshape(len(values), -1)
    return encoded


def encode_grasps(grasps: GraspBatch, param: GraspParameterisation) -> Float32Array:
    """Grasps in the centroid frame -> (N, flow_dim) float32 flow vectors.

    Arguments:
        grasps: Poses of ``palm_link`` in the object-centroid frame and the 15 joints.
        param: The model's parameterisation (from its manifest).

    Raises:
        InvalidInput: The batch is in another frame than ``param.frame_id``.
    """
    if grasps.frame_id != param.frame_id:
        raise InvalidInput(
            f"grasps: expected frame {param.frame_id!r}, got {grasps.frame_id!r}", field="grasps"
        )
    pose = normalise_pose(grasps.euler_sxyz(), grasps.translations, param)
    joints = grasps.joints_in_order(param.joint_names)
    tail = np.concatenate([joints, np.zeros((len(grasps), param.joint_pad))], axis=1)
    head = positional_encoding(pose, param.num_frequencies) if param.positional_encoding else pose
    return np.concatenate([head, tail], axis=1).astype(np.float32)


def unwrap_unit(sin: Float64Array, cos: Float64Array) -> Float64Array:
    """The [0, 1) value whose lowest-frequency pair is (sin, cos), unwrapped by sign.

    Examples:
        >>> unwrap_unit(np.sin(2 * np.pi * np.array([0.1, 0.9])),
        ...             np.cos(2 * np.pi * np.array([0.1, 0.9]))).round(6).tolist()
        [0.1, 0.9]
    """
    v = np.arctan2(sin, cos) / (2.0 * np.pi)
    unwrapped: Float64Array = np.where(v < 0.0, v + 1.0, v)
    return unwrapped


def decode_pose_values(samples: Float64Array, param: GraspParameterisation) -> Float64Array:
    """(N, flow_dim) -> (N, 6) normalised pose values (angles and translations)."""
    if not param.positional_encoding:
        pose: Float64Array = samples[:, :POSE_DIM]
        return pose
    width = 2 * param.num_frequencies
    blocks = samples[:, : POSE_DIM * width].reshape(len(samples), POSE_DIM, width)
    return unwrap_unit(blocks[:, :, 0], blocks[:, :, 1])


def decode_arrays(
    samples: object, param: GraspParameterisation
) -> tuple[Float64Array, Float64Array, Float64Array]:
    """(N, flow_dim) flow vectors -> Euler angles (N, 3) [rad], translations (N, 3) [m], joints.

    Joints are (N, 15) [rad] in ``param.joint_names`` order. Plain (22-d) vectors are inverted
    directly; angles outside [0, 1] stay valid angles (they are periodic).

    Raises:
        InvalidInput: Wrong width or non-finite values.
    """
    array = as_finite_array(samples, name="samples", shape=(None, param.flow_dim))
    pose = decode_pose_values(array, param)
    span = param.translation_max - param.translation_min
    euler = pose[:, :3] * (2.0 * np.pi) - np.pi
    translations = pose[:, 3:] * span + param.translation_min
    start = param.flow_dim - len(param.joint_names) - param.joint_pad
    joints = array[:, start : start + len(param.joint_names)]
    return euler, translations, joints


def decode_grasps(samples: object, param: GraspParameterisation) -> GraspBatch:
    """(N, flow_dim) flow samples -> a :class:`GraspBatch` in ``param.frame_id``.

    Joints are returned as sampled (no clipping to limits: the caller decides).
    """
    euler, translations, joints = decode_arrays(samples, param)
    return GraspBatch(
        rot.euler_sxyz_to_matrix(euler),
        translations,
        joints,
        param.frame_id,
        param.joint_names,
    )


def nearest_rotations(matrices: Float64Array) -> Float64Array:
    """(N, 3, 3) matrices -> the nearest proper rotations (SVD, det +1).

    The cVAE's Gram-Schmidt runs in float32 inside its graph, so its matrices are orthonormal
    only to ~1e-7, short of :class:`GraspBatch`'s 1e-6 check after a few transforms; the
    projection makes them exact (it moves a valid rotation by rounding error only).
    """
    u, _, vt = np.linalg.svd(matrices)
    sign = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= sign[:, None]
    return np.asarray(u @ vt, dtype=np.float64)


def decode_cvae(
    rotations: object, translations: object, joints: object, *, frame_id: str
) -> GraspBatch:
    """The cVAE graph's outputs -> a :class:`GraspBatch` in ``frame_id`` (the centroid frame),
    rows with any non-finite value dropped, rotations projected onto SO(3)."""
    r = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(joints, dtype=np.float64).reshape(len(r), -1)
    keep = np.isfinite(r).all(axis=(1, 2)) & np.isfinite(t).all(axis=1) & np.isfinite(q).all(axis=1)
    r, t, q = r[keep], t[keep], q[keep]
    return GraspBatch(nearest_rotations(r), t, q, frame_id, JOINT_NAMES_15)


def evaluator_pose(grasps: GraspBatch, *, with_joints: bool = False) -> Float32Array:
    """(N, 12) float32 evaluator input: rotation row-major (9) then translation [m] (3);
    with ``with_joints`` (N, 27): then the 15 joints [rad] in the hand's order.

    The original evaluator sees no joints (ffhflow-method.md section 7); an evaluator trained
    with ``joints`` (its graph's ``pose`` input is 27 wide) does. Poses in the centroid frame.
    """
    flat = grasps.rotations.reshape(len(grasps), 9)
    parts = [flat, grasps.translations]
    if with_joints:
        parts.append(grasps.joints_in_order(JOINT_NAMES_15))
    return np.concatenate(parts, axis=1).astype(np.float32)
