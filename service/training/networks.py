"""Feed-forward networks: the BPS extractor, the posterior, the cVAE and the evaluator.

All are built from FFHNet's residual block (ffhflow-method.md section 4.1). The evaluator
also has a serving form, :class:`SplitEvaluator`, that computes the BPS part of every layer
reading the input once per cloud (section 7); a parity test guards it.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from service.training.config import (
    CVAEConfig,
    EvaluatorConfig,
    ExtractorConfig,
    PosteriorConfig,
)

NEGATIVE_SLOPE = 0.2
POSE_FEATURES = 12
JOINT_FEATURES = 15
"""Evaluator grasp input: rotation row-major (9) + translation [m] (3)."""
CVAE_GRASP_FEATURES = 9 + 3 + 15
"""cVAE encoder grasp input: rotation (9), translation (3), joints (15)."""
CVAE_OUTPUTS = (15, 6, 3)
"""cVAE decoder heads: joints [rad], 6-D rotation, translation [m]."""


def _lrelu(x: Tensor) -> Tensor:
    return F.leaky_relu(x, NEGATIVE_SLOPE)


class ResBlock(nn.Module):
    """Linear(in->inner), BN, LeakyReLU, Linear(inner->out), BN; projecting skip; LeakyReLU."""

    def __init__(self, in_dim: int, out_dim: int, inner: int = 256) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_dim, inner)
        self.bn1 = nn.BatchNorm1d(inner)
        self.fc2 = nn.Linear(inner, out_dim)
        self.bn2 = nn.BatchNorm1d(out_dim)
        self.skip = nn.Linear(in_dim, out_dim) if in_dim != out_dim else None

    def forward(self, x: Tensor) -> Tensor:
        h = self.bn2(self.fc2(_lrelu(self.bn1(self.fc1(x)))))
        skip = x if self.skip is None else _lrelu(self.skip(x))
        return _lrelu(h + skip)


class ResNet3Layer(nn.Module):
    """FFHFlow's ``ResNet_3layer``: BN(x) = X0 -> RB -> RB([X, X0]) -> RB([X, X0]).

    Arguments:
        in_dim: Input width (4096 for the BPS).
        hidden: Width of the first two blocks' outputs.
        out_dim: Output width.
        inner: Width inside each block.
        dropout: After the first two blocks.
    """

    def __init__(
        self, in_dim: int, hidden: int, out_dim: int, *, inner: int, dropout: float
    ) -> None:
        super().__init__()
        self.bn0 = nn.BatchNorm1d(in_dim)
        self.block1 = ResBlock(in_dim, hidden, inner)
        self.block2 = ResBlock(hidden + in_dim, hidden, inner)
        self.block3 = ResBlock(hidden + in_dim, out_dim, inner)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        x0 = self.bn0(x)
        h = self.dropout(self.block1(x0))
        h = self.dropout(self.block2(torch.cat([h, x0], dim=1)))
        out: Tensor = self.block3(torch.cat([h, x0], dim=1))
        return out


def make_extractor(config: ExtractorConfig) -> ResNet3Layer:
    """The BPS feature extractor f_phi: (B, bps_size) -> (B, feature_dim) (section 4.1)."""
    return ResNet3Layer(
        config.bps_size,
        config.hidden,
        config.feature_dim,
        inner=config.inner,
        dropout=config.dropout,
    )


class Posterior(nn.Module):
    """q(z | x, g): a diagonal Gaussian from [feature, 22-d grasp vector] (section 4.5)."""

    def __init__(
        self, feature_dim: int, grasp_dim: int, latent_dim: int, config: PosteriorConfig
    ) -> None:
        super().__init__()
        self.body = ResNet3Layer(
            feature_dim + grasp_dim,
            config.hidden,
            config.out,
            inner=config.inner,
            dropout=config.dropout,
        )
        self.mean = nn.Linear(config.out, latent_dim)
        self.log_var = nn.Linear(config.out, latent_dim)

    def forward(self, feature: Tensor, grasp: Tensor) -> tuple[Tensor, Tensor]:
        """Mean and log-variance, each (B, latent_dim)."""
        h = self.body(torch.cat([feature, grasp], dim=1))
        return self.mean(h), self.log_var(h)


class CVAEEncoder(nn.Module):
    """FFHNet encoder: BN([bps, R, t, joints]) -> RB -> RB([X, X0]) -> mean, log-variance."""

    def __init__(self, config: CVAEConfig) -> None:
        super().__init__()
        in_dim = config.bps_size + CVAE_GRASP_FEATURES
        self.bn0 = nn.BatchNorm1d(in_dim)
        self.block1 = ResBlock(in_dim, config.hidden, config.inner)
        self.block2 = ResBlock(config.hidden + in_dim, config.hidden, config.inner)
        self.mean = nn.Linear(config.hidden, config.latent_dim)
        self.log_var = nn.Linear(config.hidden, config.latent_dim)

    def forward(self, bps: Tensor, grasp: Tensor) -> tuple[Tensor, Tensor]:
        x0 = self.bn0(torch.cat([bps, grasp], dim=1))
        h = self.block1(x0)
        h = self.block2(torch.cat([h, x0], dim=1))
        return self.mean(h), self.log_var(h)


class CVAEDecoder(nn.Module):
    """FFHNet decoder: [z, BN(bps)] -> RB -> RB([X, z, BN(bps)]) -> joints, rot6d, t."""

    def __init__(self, config: CVAEConfig) -> None:
        super().__init__()
        in_dim = config.latent_dim + config.bps_size
        self.bn_bps = nn.BatchNorm1d(config.bps_size)
        self.block1 = ResBlock(in_dim, config.hidden, config.inner)
        self.block2 = ResBlock(config.hidden + in_dim, config.hidden, config.inner)
        self.head = nn.Linear(config.hidden, sum(CVAE_OUTPUTS))

    def forward(self, z: Tensor, bps: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Joints (B, 15) [rad], 6-D rotation (B, 6), translation (B, 3) [m]."""
        x0 = torch.cat([z, self.bn_bps(bps)], dim=1)
        h = self.block1(x0)
        h = self.block2(torch.cat([h, x0], dim=1))
        joints, rot6d, translation = self.head(h).split(list(CVAE_OUTPUTS), dim=1)
        return joints, rot6d, translation


class EvaluatorNet(nn.Module):
    """FFHNet evaluator: BN([bps, R, t]) = X0 -> RB -> RB([X, X0]) -> RB([X, X0]) -> logit."""

    def __init__(self, config: EvaluatorConfig) -> None:
        super().__init__()
        self.grasp_features = POSE_FEATURES + (JOINT_FEATURES if config.joints else 0)
        in_dim = config.bps_size + self.grasp_features
        self.bps_size = config.bps_size
        self.bn0 = nn.BatchNorm1d(in_dim)
        self.block1 = ResBlock(in_dim, config.hidden, config.inner)
        self.block2 = ResBlock(config.hidden + in_dim, config.hidden, config.inner)
        self.block3 = ResBlock(config.hidden + in_dim, config.hidden, config.inner)
        self.dropout = nn.Dropout(config.dropout)
        self.out = nn.Linear(config.hidden, 1)

    def forward(self, bps: Tensor, pose: Tensor) -> Tensor:
        """Success logit (B,) for BPS (B, M) and grasp rows (B, 12): pose, or (B, 27): pose
        then the 15 joints, when the config reads them."""
        x0 = self.bn0(torch.cat([bps, pose], dim=1))
        h = self.dropout(self.block1(x0))
        h = self.dropout(self.block2(torch.cat([h, x0], dim=1)))
        h = self.dropout(self.block3(torch.cat([h, x0], dim=1)))
        logit: Tensor = self.out(h).squeeze(1)
        return logit


class _SplitLinear(nn.Module):
    """A Linear over [X, bps, pose] split by column blocks (X may be absent)."""

    def __init__(self, linear: nn.Linear, x_dim: int, bps_dim: int) -> None:
        super().__init__()
        weight = linear.weight.detach()
        self.x_dim = x_dim
        self.w_x = nn.Parameter(weight[:, :x_dim].clone(), requires_grad=False)
        self.w_bps = nn.Parameter(weight[:, x_dim : x_dim + bps_dim].clone(), requires_grad=False)
        self.w_pose = nn.Parameter(weight[:, x_dim + bps_dim :].clone(), requires_grad=False)
        self.bias = nn.Parameter(linear.bias.detach().clone(), requires_grad=False)

    def cloud(self, bps: Tensor) -> Tensor:
        """The cloud-only term (C, out), bias included: computed once per cloud."""
        return bps @ self.w_bps.T + self.bias

    def grasp(self, x: Tensor | None, pose: Tensor) -> Tensor:
        """The per-grasp term (N, out)."""
        out = pose @ self.w_pose.T
        return out if x is None else out + x @ self.w_x.T


class _SplitResBlock(nn.Module):
    """A :class:`ResBlock` reading [X, X0] with its input layers split (eval mode only)."""

    def __init__(self, block: ResBlock, x_dim: int, bps_dim: int) -> None:
        super().__init__()
        if block.skip is None:
            raise ValueError("the split evaluator needs projecting skips (in_dim != out_dim)")
        self.fc1 = _SplitLinear(block.fc1, x_dim, bps_dim)
        self.skip = _SplitLinear(block.skip, x_dim, bps_dim)
        self.bn1, self.fc2, self.bn2 = block.bn1, block.fc2, block.bn2

    def forward(self, x: Tensor | None, bps: Tensor, pose: Tensor) -> Tensor:
        pre = self.fc1.cloud(bps) + self.fc1.grasp(x, pose)
        h = self.bn2(self.fc2(_lrelu(self.bn1(pre))))
        skip = _lrelu(self.skip.cloud(bps) + self.skip.grasp(x, pose))
        return _lrelu(h + skip)


class SplitEvaluator(nn.Module):
    """Serving form of a trained :class:`EvaluatorNet`: same outputs, cloud part once.

    In eval mode the input BN and every Linear reading X0 are affine, so their BPS columns can
    be applied to the (1, M) cloud once and broadcast over the N grasps (section 7): about
    1.2 M instead of 10.7 M multiply-adds per grasp at the paper size.
    """

    bps_scale: Tensor
    bps_shift: Tensor
    pose_scale: Tensor
    pose_shift: Tensor

    def __init__(self, net: EvaluatorNet) -> None:
        super().__init__()
        net = copy.deepcopy(net).eval()
        bn = net.bn0
        assert bn.running_var is not None and bn.running_mean is not None
        scale = bn.weight.detach() / torch.sqrt(bn.running_var + bn.eps)
        shift = bn.bias.detach() - bn.running_mean * scale
        m = net.bps_size
        self.register_buffer("bps_scale", scale[:m].clone())
        self.register_buffer("bps_shift", shift[:m].clone())
        self.register_buffer("pose_scale", scale[m:].clone())
        self.register_buffer("pose_shift", shift[m:].clone())
        hidden = net.block2.fc2.out_features
        self.block1 = _SplitResBlock(net.block1, 0, m)
        self.block2 = _SplitResBlock(net.block2, hidden, m)
        self.block3 = _SplitResBlock(net.block3, hidden, m)
        self.out = net.out
        self.eval()

    def forward(self, bps: Tensor, pose: Tensor) -> Tensor:
        """Logits (N,) for a cloud (1 or N, M) and grasp rows (N, 12 or 27)."""
        xb = bps * self.bps_scale + self.bps_shift
        xp = pose * self.pose_scale + self.pose_shift
        h = self.block1(None, xb, xp)
        h = self.block2(h, xb, xp)
        h = self.block3(h, xb, xp)
        logit: Tensor = self.out(h).squeeze(1)
        return logit
