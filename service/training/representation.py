"""Grasp <-> flow-vector encoding in torch, the twin of :mod:`service.pipeline.decoding`.

Same layout and constants (ffhflow-method.md section 2): the 22-d vector [Euler sxyz in
[0, 1] (3), min-max translations (3), 15 joints [rad], zero pad] and its 136-d positional
encoding. ``tests/pipeline/test_decoding.py`` checks that both implementations agree.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from service.pipeline.decoding import POSE_DIM, GraspParameterisation


def vector_from_pose(
    euler: Tensor, translations: Tensor, joints: Tensor, param: GraspParameterisation
) -> Tensor:
    """Euler angles (B, 3) [rad], translations (B, 3) [m], joints (B, 15) [rad] -> (B, 22).

    Joints must already be in ``param.joint_names`` order.
    """
    span = param.translation_max - param.translation_min
    pad = joints.new_zeros(joints.shape[0], param.joint_pad)
    return torch.cat(
        [
            (euler + math.pi) / (2.0 * math.pi),
            (translations - param.translation_min) / span,
            joints,
            pad,
        ],
        dim=1,
    )


def positional_encoding(values: Tensor, num_frequencies: int) -> Tensor:
    """(B, K) -> (B, 2 F K): per value the interleaved ``sin(2 pi 2^i x), cos(2 pi 2^i x)``."""
    frequencies = 2.0 ** torch.arange(num_frequencies, dtype=values.dtype, device=values.device)
    phases = 2.0 * math.pi * values[:, :, None] * frequencies
    return torch.stack([torch.sin(phases), torch.cos(phases)], dim=-1).flatten(1)


def encode_vector(vector: Tensor, param: GraspParameterisation) -> Tensor:
    """(B, 22) vector -> (B, flow_dim): the positional encoding if ``param`` asks for it."""
    if not param.positional_encoding:
        return vector
    head = positional_encoding(vector[:, :POSE_DIM], param.num_frequencies)
    return torch.cat([head, vector[:, POSE_DIM:]], dim=1)


def decode_vector(samples: Tensor, param: GraspParameterisation) -> Tensor:
    """(B, flow_dim) flow samples -> (B, 22) vector, unwrapping by sign (section 14, #4)."""
    if not param.positional_encoding:
        return samples
    width = 2 * param.num_frequencies
    blocks = samples[:, : POSE_DIM * width].reshape(samples.shape[0], POSE_DIM, width)
    v = torch.atan2(blocks[:, :, 0], blocks[:, :, 1]) / (2.0 * math.pi)
    unit = torch.where(v < 0.0, v + 1.0, v)
    return torch.cat([unit, samples[:, POSE_DIM * width :]], dim=1)


def pose_from_vector(vector: Tensor, param: GraspParameterisation) -> tuple[Tensor, Tensor, Tensor]:
    """(B, 22) -> Euler angles (B, 3) [rad], translations (B, 3) [m], joints (B, 15) [rad]."""
    span = param.translation_max - param.translation_min
    euler = vector[:, :3] * (2.0 * math.pi) - math.pi
    translations = vector[:, 3:POSE_DIM] * span + param.translation_min
    joints = vector[:, POSE_DIM : POSE_DIM + len(param.joint_names)]
    return euler, translations, joints


def euler_sxyz_to_matrix(euler: Tensor) -> Tensor:
    """(B, 3) angles (a, b, c) [rad] -> (B, 3, 3) with R = Rz(c) Ry(b) Rx(a) (static xyz)."""
    ca, cb, cc = torch.cos(euler).unbind(1)
    sa, sb, sc = torch.sin(euler).unbind(1)
    rows = [
        cc * cb,
        cc * sb * sa - sc * ca,
        cc * sb * ca + sc * sa,
        sc * cb,
        sc * sb * sa + cc * ca,
        sc * sb * ca - cc * sa,
        -sb,
        cb * sa,
        cb * ca,
    ]
    return torch.stack(rows, dim=1).reshape(-1, 3, 3)


def rot6d_to_matrix(rot6d: Tensor, eps: float = 1e-8) -> Tensor:
    """(B, 6) first and second column -> (B, 3, 3) by Gram-Schmidt (Zhou et al. 2019).

    Same convention as :func:`service.geometry.rotations.rot6d_to_matrix`.
    """
    a, b = rot6d[:, :3], rot6d[:, 3:]
    x = a / a.norm(dim=1, keepdim=True).clamp_min(eps)
    b_perp = b - (x * b).sum(dim=1, keepdim=True) * x
    y = b_perp / b_perp.norm(dim=1, keepdim=True).clamp_min(eps)
    return torch.stack([x, y, _cross(x, y)], dim=2)


def _cross(a: Tensor, b: Tensor) -> Tensor:
    """Row-wise cross product written out (``linalg.cross`` does not export to ONNX)."""
    a0, a1, a2 = a.unbind(1)
    b0, b1, b2 = b.unbind(1)
    return torch.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], dim=1)


def matrix_to_rot6d(rotations: Tensor) -> Tensor:
    """(B, 3, 3) -> (B, 6): first column then second column."""
    return torch.cat([rotations[:, :, 0], rotations[:, :, 1]], dim=1)
