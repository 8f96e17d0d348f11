"""Conditional Glow in plain torch: ActNorm, LU 1x1 mixing, affine coupling, Gaussian bases.

Conventions (ffhflow-method.md section 4.4):

- ``forward(x, context) -> (u, log_det)`` is the **density** direction, data -> base, with
  ``log_det = log |det du/dx|`` of shape (B,);
- ``inverse(u, context) -> (x, log_det)`` is the **sampling** direction, with
  ``log_det = log |det dx/du|``.

Every layer is shape-static (no boolean indexing, no data-dependent shapes) so that it traces
to ONNX. Randomness only enters through explicit noise tensors: :meth:`ConditionalGlow.
sample_from_noise` is what the export wrappers call. The LU mixing solves triangular systems in
the sampling direction; :meth:`ConditionalGlow.folded` replaces it by plain matrices W and
W^-1 for export (ONNX has no triangular solve).

References:
    Kingma and Dhariwal, "Glow: Generative Flow with Invertible 1x1 Convolutions", NeurIPS
    2018. Feng et al., "FFHFlow", CoRL 2025, section 4.
"""

from __future__ import annotations

import copy
import math
from typing import Literal, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from service.training.config import FlowConfig

LOG_2PI = math.log(2.0 * math.pi)
ACTNORM_EPS = 1e-6
"""Added to the batch std at ActNorm initialisation (as normflows does)."""


class ActNorm(nn.Module):
    """Per-dimension affine map ``u = x exp(log_scale) + shift``, data-initialised.

    The first forward (density) call in training mode sets shift and scale so that the batch
    has zero mean and unit variance per dimension; ``initialized`` is a buffer, so it is saved
    and loaded with the weights. In eval mode an uninitialised layer is the identity.
    """

    initialized: Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.shift = nn.Parameter(torch.zeros(dim))
        self.log_scale = nn.Parameter(torch.zeros(dim))
        self.register_buffer("initialized", torch.tensor(False))

    @torch.no_grad()
    def initialize(self, x: Tensor) -> None:
        """Set shift and scale from the batch ``x`` (B, D)."""
        std = x.std(dim=0, unbiased=False)
        self.log_scale.copy_(-torch.log(std + ACTNORM_EPS))
        self.shift.copy_(-x.mean(dim=0) * torch.exp(self.log_scale))
        self.initialized.fill_(True)

    def forward(self, x: Tensor, context: Tensor | None = None) -> tuple[Tensor, Tensor]:
        if self.training and not bool(self.initialized):
            self.initialize(x)
        u = x * torch.exp(self.log_scale) + self.shift
        return u, self.log_scale.sum().expand(x.shape[0])

    def inverse(self, u: Tensor, context: Tensor | None = None) -> tuple[Tensor, Tensor]:
        x = (u - self.shift) * torch.exp(-self.log_scale)
        return x, (-self.log_scale.sum()).expand(u.shape[0])


class LULinear(nn.Module):
    """Invertible linear map ``u = W x`` with ``W = P L U`` (Glow's LU 1x1 mixing).

    P is a fixed permutation, L unit lower triangular, U upper triangular with diagonal
    ``sign * exp(log_abs_diag)``; L and U are stored as full masked matrices. Initialised from
    the QR decomposition of a Gaussian matrix drawn with ``seed``, so W starts orthogonal.
    """

    permutation: Tensor
    sign_diag: Tensor
    lower_mask: Tensor
    upper_mask: Tensor
    identity: Tensor

    def __init__(self, dim: int, *, seed: int = 0) -> None:
        super().__init__()
        generator = torch.Generator().manual_seed(seed)
        q, _ = torch.linalg.qr(torch.randn(dim, dim, generator=generator, dtype=torch.float64))
        p, lower, upper = torch.linalg.lu(q)
        diag = torch.diagonal(upper)
        self.register_buffer("permutation", p.float())
        self.register_buffer("sign_diag", torch.sign(diag).float())
        self.register_buffer("lower_mask", torch.tril(torch.ones(dim, dim), -1))
        self.register_buffer("upper_mask", torch.triu(torch.ones(dim, dim), 1))
        self.register_buffer("identity", torch.eye(dim))
        self.lower = nn.Parameter(torch.tril(lower, -1).float())
        self.upper = nn.Parameter(torch.triu(upper, 1).float())
        self.log_abs_diag = nn.Parameter(torch.log(torch.abs(diag)).float())

    def _lower(self) -> Tensor:
        return self.lower * self.lower_mask + self.identity

    def _upper(self) -> Tensor:
        return self.upper * self.upper_mask + torch.diag(
            self.sign_diag * torch.exp(self.log_abs_diag)
        )

    def weight(self) -> Tensor:
        """The (D, D) matrix W = P L U."""
        return self.permutation @ self._lower() @ self._upper()

    def forward(self, x: Tensor, context: Tensor | None = None) -> tuple[Tensor, Tensor]:
        log_det = self.log_abs_diag.sum().expand(x.shape[0])
        return x @ self.weight().T, log_det

    def inverse(self, u: Tensor, context: Tensor | None = None) -> tuple[Tensor, Tensor]:
        # x = U^-1 L^-1 P^T u, column-wise: two triangular solves instead of an inverse.
        rhs = self.permutation.T @ u.T
        y = torch.linalg.solve_triangular(self._lower(), rhs, upper=False, unitriangular=True)
        x = torch.linalg.solve_triangular(self._upper(), y, upper=True)
        return x.T, (-self.log_abs_diag.sum()).expand(u.shape[0])

    @torch.no_grad()
    def folded(self) -> FixedLinear:
        """The same map as plain W and W^-1 (computed in float64), for export."""
        weight = self.weight().double()
        return FixedLinear(weight, torch.linalg.inv(weight), self.log_abs_diag.sum().double())


class FixedLinear(nn.Module):
    """``u = W x`` with W, W^-1 and log|det W| as buffers: the export form of :class:`LULinear`."""

    weight: Tensor
    weight_inverse: Tensor
    log_abs_det: Tensor

    def __init__(self, weight: Tensor, weight_inverse: Tensor, log_abs_det: Tensor) -> None:
        super().__init__()
        self.register_buffer("weight", weight.float())
        self.register_buffer("weight_inverse", weight_inverse.float())
        self.register_buffer("log_abs_det", log_abs_det.float().reshape(()))

    def forward(self, x: Tensor, context: Tensor | None = None) -> tuple[Tensor, Tensor]:
        return x @ self.weight.T, self.log_abs_det.expand(x.shape[0])

    def inverse(self, u: Tensor, context: Tensor | None = None) -> tuple[Tensor, Tensor]:
        return u @ self.weight_inverse.T, (-self.log_abs_det).expand(u.shape[0])


class ResidualBlock(nn.Module):
    """ReLU, Linear, ReLU, Linear (near zero), gated by sigmoid(Linear(context)), residual add."""

    def __init__(self, width: int, context_dim: int) -> None:
        super().__init__()
        self.linear0 = nn.Linear(width, width)
        self.linear1 = nn.Linear(width, width)
        self.gate = nn.Linear(context_dim, width)
        nn.init.uniform_(self.linear1.weight, -1e-3, 1e-3)
        nn.init.uniform_(self.linear1.bias, -1e-3, 1e-3)

    def forward(self, h: Tensor, context: Tensor) -> Tensor:
        t: Tensor = self.linear1(F.relu(self.linear0(F.relu(h))))
        return h + t * torch.sigmoid(self.gate(context))


class ResidualNet(nn.Module):
    """The coupling network: Linear([x, context]), residual blocks, zero-initialised output."""

    def __init__(
        self, in_dim: int, out_dim: int, context_dim: int, width: int, num_blocks: int
    ) -> None:
        super().__init__()
        self.initial = nn.Linear(in_dim + context_dim, width)
        self.blocks = nn.ModuleList(ResidualBlock(width, context_dim) for _ in range(num_blocks))
        self.final = nn.Linear(width, out_dim)
        # Zero output: every coupling starts as the same fixed scale and no shift.
        nn.init.zeros_(self.final.weight)
        nn.init.zeros_(self.final.bias)

    def forward(self, x: Tensor, context: Tensor) -> Tensor:
        h = self.initial(torch.cat([x, context], dim=1))
        for block in self.blocks:
            h = block(h, context)
        out: Tensor = self.final(h)
        return out


class AffineCoupling(nn.Module):
    """Channel-split affine coupling; z1 = first ceil(d/2) dims conditions z2.

    Sampling: ``z2 <- z2 / scale + shift`` with ``scale = sigmoid(raw + offset)``; shift from
    the even and raw from the odd outputs of the residual net on [z1, context].
    """

    def __init__(
        self, dim: int, context_dim: int, *, width: int, num_blocks: int, scale_offset: float
    ) -> None:
        super().__init__()
        if dim < 2:
            raise ValueError("coupling needs at least 2 dimensions")
        self.split = (dim + 1) // 2
        self.scale_offset = scale_offset
        self.net = ResidualNet(self.split, 2 * (dim - self.split), context_dim, width, num_blocks)

    def _shift_log_scale(self, z1: Tensor, context: Tensor) -> tuple[Tensor, Tensor]:
        out = self.net(z1, context)
        return out[:, 0::2], F.logsigmoid(out[:, 1::2] + self.scale_offset)

    def forward(self, x: Tensor, context: Tensor) -> tuple[Tensor, Tensor]:
        x1, x2 = x[:, : self.split], x[:, self.split :]
        shift, log_scale = self._shift_log_scale(x1, context)
        u2 = (x2 - shift) * torch.exp(log_scale)
        return torch.cat([x1, u2], dim=1), log_scale.sum(dim=1)

    def inverse(self, u: Tensor, context: Tensor) -> tuple[Tensor, Tensor]:
        u1, u2 = u[:, : self.split], u[:, self.split :]
        shift, log_scale = self._shift_log_scale(u1, context)
        x2 = u2 * torch.exp(-log_scale) + shift
        return torch.cat([u1, x2], dim=1), -log_scale.sum(dim=1)


class StandardNormal(nn.Module):
    """N(0, I) base that ignores the context (the Prior Flow's, section 4.2)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def log_prob(self, u: Tensor, context: Tensor | None = None) -> Tensor:
        return -0.5 * (u * u).sum(dim=1) - 0.5 * self.dim * LOG_2PI

    def from_noise(self, noise: Tensor, context: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Standard-normal ``noise`` (B, D) -> base sample and its log-density."""
        return noise, self.log_prob(noise)


class ConditionalDiagonalGaussian(nn.Module):
    """N(mean(c), diag(exp(log_std(c))^2)) with [mean, log_std] = Linear(context) (section 4.3).

    The linear map starts at zero, so the base starts as N(0, I).
    """

    def __init__(self, dim: int, context_dim: int) -> None:
        super().__init__()
        self.dim = dim
        self.linear = nn.Linear(context_dim, 2 * dim)
        nn.init.zeros_(self.linear.weight)
        nn.init.zeros_(self.linear.bias)

    def _mean_log_std(self, context: Tensor) -> tuple[Tensor, Tensor]:
        out = self.linear(context)
        return out[:, : self.dim], out[:, self.dim :]

    def log_prob(self, u: Tensor, context: Tensor | None = None) -> Tensor:
        assert context is not None, "conditional base needs a context"
        mean, log_std = self._mean_log_std(context)
        eps = (u - mean) * torch.exp(-log_std)
        return -0.5 * (eps * eps).sum(dim=1) - log_std.sum(dim=1) - 0.5 * self.dim * LOG_2PI

    def from_noise(self, noise: Tensor, context: Tensor | None = None) -> tuple[Tensor, Tensor]:
        assert context is not None, "conditional base needs a context"
        mean, log_std = self._mean_log_std(context)
        log_prob = -0.5 * (noise * noise).sum(dim=1) - log_std.sum(dim=1) - 0.5 * self.dim * LOG_2PI
        return mean + torch.exp(log_std) * noise, log_prob


BaseKind = Literal["standard", "conditional"]
FlowLayer = ActNorm | LULinear | FixedLinear | AffineCoupling


class ConditionalGlow(nn.Module):
    """A stack of Glow blocks on R^dim conditioned on a context vector, with its base.

    In the density direction each block applies ActNorm, the 1x1 mixing, then the coupling;
    sampling runs the blocks backwards (coupling, mixing, ActNorm), as in section 4.4.

    Arguments:
        dim: Dimension of the modelled variable.
        context_dim: Dimension of the context (feature or latent).
        config: Block count and coupling-network sizes.
        base: ``"standard"`` N(0, I) or ``"conditional"`` diagonal Gaussian from the context.
    """

    def __init__(self, dim: int, context_dim: int, config: FlowConfig, base: BaseKind) -> None:
        super().__init__()
        self.dim = dim
        self.context_dim = context_dim
        layers: list[nn.Module] = []
        for k in range(config.num_blocks):
            layers.append(ActNorm(dim))
            layers.append(LULinear(dim, seed=config.mixing_seed + k))
            layers.append(
                AffineCoupling(
                    dim,
                    context_dim,
                    width=config.width,
                    num_blocks=config.num_residual_blocks,
                    scale_offset=config.scale_offset,
                )
            )
        self.layers = nn.ModuleList(layers)
        self.base: StandardNormal | ConditionalDiagonalGaussian = (
            StandardNormal(dim)
            if base == "standard"
            else ConditionalDiagonalGaussian(dim, context_dim)
        )

    def _flow_layers(self) -> list[FlowLayer]:
        return [cast(FlowLayer, layer) for layer in self.layers]

    def forward(self, x: Tensor, context: Tensor) -> tuple[Tensor, Tensor]:
        """Density direction: data (B, dim) -> base (B, dim) and log|det du/dx| (B,)."""
        log_det = x.new_zeros(x.shape[0])
        for layer in self.layers:
            x, layer_log_det = layer(x, context)
            log_det = log_det + layer_log_det
        return x, log_det

    def inverse(self, u: Tensor, context: Tensor) -> tuple[Tensor, Tensor]:
        """Sampling direction: base (B, dim) -> data (B, dim) and log|det dx/du| (B,)."""
        log_det = u.new_zeros(u.shape[0])
        for layer in reversed(self._flow_layers()):
            u, layer_log_det = layer.inverse(u, context)
            log_det = log_det + layer_log_det
        return u, log_det

    def log_prob(self, x: Tensor, context: Tensor) -> Tensor:
        """log p(x | context), (B,)."""
        u, log_det = self.forward(x, context)
        return self.base.log_prob(u, context) + log_det

    def sample_from_noise(self, noise: Tensor, context: Tensor) -> tuple[Tensor, Tensor]:
        """Standard-normal ``noise`` (B, dim) and ``context`` (B, C) -> samples, log-densities."""
        u, log_base = self.base.from_noise(noise, context)
        x, log_det = self.inverse(u, context)
        return x, log_base - log_det

    def sample(
        self, context: Tensor, *, generator: torch.Generator | None = None
    ) -> tuple[Tensor, Tensor]:
        """One sample per context row, with its log-density: (B, dim), (B,)."""
        noise = torch.randn(context.shape[0], self.dim, generator=generator, device=context.device)
        return self.sample_from_noise(noise.to(context.dtype), context)

    def folded(self) -> ConditionalGlow:
        """An eval-mode copy with every :class:`LULinear` replaced by :class:`FixedLinear`.

        Raises:
            ValueError: An ActNorm was never initialised (the model was never trained).
        """
        clone = copy.deepcopy(self).eval()
        for index, layer in enumerate(clone.layers):
            if isinstance(layer, ActNorm) and not bool(layer.initialized):
                raise ValueError("ActNorm not initialised: run one training batch first")
            if isinstance(layer, LULinear):
                clone.layers[index] = layer.folded()
        return clone
