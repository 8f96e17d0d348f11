"""The models: FFHFlow-lvm, FFHFlow-cnf, the FFHNet cVAE and the evaluator.

Each has ``losses(...) -> dict`` (the scalar to minimise is ``"loss"``) and ``sample(...)``;
checkpoints carry the config, the weights and the BPS basis the model was trained with
(:func:`save_checkpoint` / :func:`load_checkpoint`). No training loop lives here.

References:
    Feng et al., "FFHFlow", CoRL 2025, Eq. 3 and section 4.3; Mayer et al., "FFHNet",
    ICAR 2022. See ffhflow-method.md sections 4-7.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from service.pipeline.decoding import GraspParameterisation
from service.training import representation as rep
from service.training.config import (
    CNFConfig,
    CVAEConfig,
    EvaluatorConfig,
    HardNegativeConfig,
    KLScheduleConfig,
    LVMConfig,
    config_to_dict,
    parse_config,
)
from service.training.flows import ConditionalGlow
from service.training.networks import (
    CVAEDecoder,
    CVAEEncoder,
    EvaluatorNet,
    Posterior,
    SplitEvaluator,
    make_extractor,
)

CHECKPOINT_FORMAT = "ffhflow-checkpoint/1"
LOG_2PI = math.log(2.0 * math.pi)


def kl_weight(step: int, schedule: KLScheduleConfig) -> float:
    """beta(step): linear from ``start`` to ``end`` over ``steps``, then constant (section 5).

    Examples:
        >>> round(kl_weight(100_000, KLScheduleConfig()), 8)
        0.05000005
    """
    fraction = min(max(step, 0), schedule.steps) / schedule.steps
    return schedule.start + fraction * (schedule.end - schedule.start)


def _repeat_context(context: Tensor, num_samples: int) -> Tensor:
    """(C, D) -> (C * N, D), each row repeated N times consecutively."""
    return context.repeat_interleave(num_samples, dim=0)


def _noise(shape: tuple[int, ...], like: Tensor, generator: torch.Generator | None) -> Tensor:
    return torch.randn(shape, generator=generator, device=like.device).to(like.dtype)


@dataclass
class GraspSamples:
    """Samples for C clouds x N grasps; flow-space tensors and their log-densities.

    Attributes:
        vector: (C, N, 22) decoded grasp vectors (Euler and translation in [0, 1], joints, pad).
        flow: (C, N, flow_dim) the flow samples (136-d with positional encoding).
        log_prob_grasp: (C, N) log p(g | z) (lvm) or log p(g | x) (cnf), in flow space.
        latent: (C, N, latent_dim) the latents z (lvm only).
        log_prob_latent: (C, N) log p(z | x) (lvm only).
    """

    vector: Tensor
    flow: Tensor
    log_prob_grasp: Tensor
    latent: Tensor | None = None
    log_prob_latent: Tensor | None = None

    def poses(self, param: GraspParameterisation) -> tuple[Tensor, Tensor, Tensor]:
        """Euler angles (C, N, 3) [rad], translations (C, N, 3) [m], joints (C, N, 15)."""
        c, n, d = self.vector.shape
        euler, translations, joints = rep.pose_from_vector(self.vector.reshape(c * n, d), param)
        return euler.reshape(c, n, 3), translations.reshape(c, n, 3), joints.reshape(c, n, -1)


class FFHFlowLVM(nn.Module):
    """FFHFlow-lvm: p(g | x) = integral of p(g | z) p(z | x) dz, trained by a flow ELBO.

    Modules: ``extractor`` (BPS -> feature), ``prior_flow`` p(z | x) (N(0, I) base),
    ``grasp_flow`` p(g | z) (z-conditioned Gaussian base, positional encoding),
    ``posterior`` q(z | x, g) (training only).
    """

    def __init__(self, config: LVMConfig) -> None:
        super().__init__()
        self.config = config
        self.param = config.representation.parameterisation(
            positional_encoding=config.positional_encoding
        )
        feature_dim = config.extractor.feature_dim
        self.extractor = make_extractor(config.extractor)
        self.prior_flow = ConditionalGlow(
            config.latent_dim, feature_dim, config.prior_flow, base="standard"
        )
        self.grasp_flow = ConditionalGlow(
            self.param.flow_dim, config.latent_dim, config.grasp_flow, base="conditional"
        )
        self.posterior = Posterior(
            feature_dim, self.param.vector_dim, config.latent_dim, config.posterior
        )

    def losses(
        self, bps: Tensor, vector: Tensor, *, step: int, generator: torch.Generator | None = None
    ) -> dict[str, Tensor]:
        """Loss = beta (kl_nll - kl_ent) + grasp_nll for BPS (B, M) and vectors (B, 22).

        One posterior sample per example (section 5); ``vector`` from
        :func:`service.training.representation.vector_from_pose`.
        """
        feature = self.extractor(bps)
        mean, log_var = self.posterior(feature, vector)
        z = mean + torch.exp(0.5 * log_var) * _noise(tuple(mean.shape), mean, generator)
        grasp_nll = -self.grasp_flow.log_prob(rep.encode_vector(vector, self.param), z).mean()
        kl_nll = -self.prior_flow.log_prob(z, feature).mean()
        d = self.config.latent_dim
        kl_ent = 0.5 * (d * (1.0 + LOG_2PI) + log_var.sum(dim=1).mean())
        beta = kl_weight(step, self.config.kl_schedule)
        loss = beta * (kl_nll - kl_ent) + grasp_nll
        return {
            "loss": loss,
            "grasp_nll": grasp_nll.detach(),
            "kl_nll": kl_nll.detach(),
            "kl_ent": kl_ent.detach(),
            "beta": torch.tensor(beta),
        }

    def sample_from_noise(
        self, bps: Tensor, prior_noise: Tensor, grasp_noise: Tensor
    ) -> GraspSamples:
        """Deterministic sampling: BPS (C, M), noise (C, N, latent_dim) and (C, N, flow_dim)."""
        c, n, _ = prior_noise.shape
        feature = _repeat_context(self.extractor(bps), n)
        z, log_pz = self.prior_flow.sample_from_noise(prior_noise.reshape(c * n, -1), feature)
        g, log_pg = self.grasp_flow.sample_from_noise(grasp_noise.reshape(c * n, -1), z)
        vector = rep.decode_vector(g, self.param)
        return GraspSamples(
            vector=vector.reshape(c, n, -1),
            flow=g.reshape(c, n, -1),
            log_prob_grasp=log_pg.reshape(c, n),
            latent=z.reshape(c, n, -1),
            log_prob_latent=log_pz.reshape(c, n),
        )

    @torch.no_grad()
    def sample(
        self, bps: Tensor, num_samples: int, *, generator: torch.Generator | None = None
    ) -> GraspSamples:
        """N grasps per cloud (section 8): independent noise per grasp (section 14, #3).

        Switches to eval mode (BN running statistics, no dropout) and restores the mode.
        """
        was_training = self.training
        self.eval()
        try:
            c = bps.shape[0]
            prior_noise = _noise((c, num_samples, self.config.latent_dim), bps, generator)
            grasp_noise = _noise((c, num_samples, self.param.flow_dim), bps, generator)
            return self.sample_from_noise(bps, prior_noise, grasp_noise)
        finally:
            self.train(was_training)

    def log_prob_grasps(self, latent: Tensor, vector: Tensor) -> Tensor:
        """log p(g | z) (B,) in flow space for latents (B, L) and 22-d vectors (B, 22)."""
        return self.grasp_flow.log_prob(rep.encode_vector(vector, self.param), latent)


class FFHFlowCNF(nn.Module):
    """FFHFlow-cnf: one conditional Glow p(g | x) on the 22-d vector, NLL loss (section 6)."""

    def __init__(self, config: CNFConfig) -> None:
        super().__init__()
        self.config = config
        self.param = config.representation.parameterisation(
            positional_encoding=config.positional_encoding
        )
        self.extractor = make_extractor(config.extractor)
        self.flow = ConditionalGlow(
            self.param.flow_dim, config.extractor.feature_dim, config.flow, base="conditional"
        )

    def losses(self, bps: Tensor, vector: Tensor, *, step: int = 0) -> dict[str, Tensor]:
        """Loss = -mean log p(g | x) for BPS (B, M) and vectors (B, 22)."""
        feature = self.extractor(bps)
        nll = -self.flow.log_prob(rep.encode_vector(vector, self.param), feature).mean()
        return {"loss": nll, "grasp_nll": nll.detach()}

    def sample_from_noise(self, bps: Tensor, noise: Tensor) -> GraspSamples:
        """Deterministic sampling: BPS (C, M), noise (C, N, flow_dim)."""
        c, n, _ = noise.shape
        feature = _repeat_context(self.extractor(bps), n)
        g, log_pg = self.flow.sample_from_noise(noise.reshape(c * n, -1), feature)
        vector = rep.decode_vector(g, self.param)
        return GraspSamples(
            vector=vector.reshape(c, n, -1),
            flow=g.reshape(c, n, -1),
            log_prob_grasp=log_pg.reshape(c, n),
        )

    @torch.no_grad()
    def sample(
        self, bps: Tensor, num_samples: int, *, generator: torch.Generator | None = None
    ) -> GraspSamples:
        """N grasps per cloud, in eval mode."""
        was_training = self.training
        self.eval()
        try:
            noise = _noise((bps.shape[0], num_samples, self.param.flow_dim), bps, generator)
            return self.sample_from_noise(bps, noise)
        finally:
            self.train(was_training)


@dataclass
class PoseSamples:
    """cVAE samples for C clouds x N grasps: rotations (C, N, 3, 3), translations (C, N, 3)
    [m], joints (C, N, 15) [rad] in the config's joint order, latents (C, N, latent_dim)."""

    rotations: Tensor
    translations: Tensor
    joints: Tensor
    latent: Tensor = field(repr=False)


def grasp_features(rotations: Tensor, translations: Tensor) -> Tensor:
    """(B, 3, 3) and (B, 3) [m] -> (B, 12): rotation row-major, then translation."""
    return torch.cat([rotations.reshape(-1, 9), translations], dim=1)


class CVAE(nn.Module):
    """The FFHNet cVAE baseline (section 6): 5-d latent, 6-D rotation output."""

    def __init__(self, config: CVAEConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = CVAEEncoder(config)
        self.decoder = CVAEDecoder(config)

    def losses(
        self,
        bps: Tensor,
        rotations: Tensor,
        translations: Tensor,
        joints: Tensor,
        *,
        step: int = 0,
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        """5e-3 KL + 100 L2(t) + 1 L2(R) + 10 L2(joints), L2 = mean squared error."""
        grasp = torch.cat([grasp_features(rotations, translations), joints], dim=1)
        mean, log_var = self.encoder(bps, grasp)
        z = mean + torch.exp(0.5 * log_var) * _noise(tuple(mean.shape), mean, generator)
        pred_joints, rot6d, pred_t = self.decoder(z, bps)
        pred_r = rep.rot6d_to_matrix(rot6d)
        kl = -0.5 * (1.0 + log_var - mean.pow(2) - log_var.exp()).sum(dim=1).mean()
        l2_t = F.mse_loss(pred_t, translations)
        l2_r = F.mse_loss(pred_r, rotations)
        l2_j = F.mse_loss(pred_joints, joints)
        w = self.config.loss_weights
        loss = w.kl * kl + w.translation * l2_t + w.rotation * l2_r + w.joints * l2_j
        return {
            "loss": loss,
            "kl": kl.detach(),
            "l2_translation": l2_t.detach(),
            "l2_rotation": l2_r.detach(),
            "l2_joints": l2_j.detach(),
        }

    def sample_from_noise(self, bps: Tensor, noise: Tensor) -> PoseSamples:
        """BPS (C, M) and latents (C, N, latent_dim) -> decoded grasps."""
        c, n, _ = noise.shape
        z = noise.reshape(c * n, -1)
        joints, rot6d, translations = self.decoder(z, _repeat_context(bps, n))
        return PoseSamples(
            rotations=rep.rot6d_to_matrix(rot6d).reshape(c, n, 3, 3),
            translations=translations.reshape(c, n, 3),
            joints=joints.reshape(c, n, -1),
            latent=noise,
        )

    @torch.no_grad()
    def sample(
        self, bps: Tensor, num_samples: int, *, generator: torch.Generator | None = None
    ) -> PoseSamples:
        """z ~ N(0, I_5), N per cloud, in eval mode."""
        was_training = self.training
        self.eval()
        try:
            noise = _noise((bps.shape[0], num_samples, self.config.latent_dim), bps, generator)
            return self.sample_from_noise(bps, noise)
        finally:
            self.train(was_training)


class Evaluator(nn.Module):
    """f_psi(g, x): success probability from BPS and palm pose, no joints (section 7)."""

    def __init__(self, config: EvaluatorConfig) -> None:
        super().__init__()
        self.config = config
        self.net = EvaluatorNet(config)

    def losses(
        self, bps: Tensor, pose: Tensor, labels: Tensor, *, step: int = 0
    ) -> dict[str, Tensor]:
        """``bce_weight`` x binary cross-entropy for BPS (B, M), pose (B, 12), labels (B,)."""
        logits = self.net(bps, pose)
        bce = F.binary_cross_entropy_with_logits(logits, labels.to(logits.dtype))
        accuracy = ((logits > 0) == (labels > 0.5)).float().mean()
        return {"loss": self.config.bce_weight * bce, "bce": bce.detach(), "accuracy": accuracy}

    @torch.no_grad()
    def predict(self, bps: Tensor, pose: Tensor) -> Tensor:
        """p(success) (N,) for BPS (1 or N, M) and poses (N, 12), in eval mode."""
        was_training = self.training
        self.eval()
        try:
            return torch.sigmoid(self.net(bps.expand(pose.shape[0], -1), pose))
        finally:
            self.train(was_training)

    def split(self) -> SplitEvaluator:
        """The serving form: BPS part once per cloud (section 7)."""
        return SplitEvaluator(self.net)


def hard_negatives(
    euler: Tensor,
    translations: Tensor,
    config: HardNegativeConfig,
    *,
    generator: torch.Generator | None = None,
) -> tuple[Tensor, Tensor]:
    """Move positives by exactly +-``translation`` per axis and +-``rotation`` per Euler angle.

    Random independent signs (FFHNet ``hard_negative_from_positive``); label the results 0.

    Arguments:
        euler: (B, 3) sxyz angles [rad] of positive grasps.
        translations: (B, 3) [m].
    """

    def signs(like: Tensor) -> Tensor:
        bits = torch.randint(0, 2, tuple(like.shape), generator=generator, device=like.device)
        return (2 * bits - 1).to(like.dtype)

    return (
        euler + config.rotation * signs(euler),
        translations + config.translation * signs(translations),
    )


AnyModel = FFHFlowLVM | FFHFlowCNF | CVAE | Evaluator
AnyConfig = LVMConfig | CNFConfig | CVAEConfig | EvaluatorConfig


def build_model(config: AnyConfig) -> AnyModel:
    """The model of a config's ``kind``."""
    if isinstance(config, LVMConfig):
        return FFHFlowLVM(config)
    if isinstance(config, CNFConfig):
        return FFHFlowCNF(config)
    if isinstance(config, CVAEConfig):
        return CVAE(config)
    return Evaluator(config)


def bps_size(config: AnyConfig) -> int:
    """Number of basis points the model reads."""
    if isinstance(config, LVMConfig | CNFConfig):
        return config.extractor.bps_size
    return config.bps_size


def count_parameters(module: nn.Module) -> int:
    """Number of parameters (L and U of the LU mixing count as full matrices)."""
    return sum(p.numel() for p in module.parameters())


@dataclass
class Checkpoint:
    """A loaded checkpoint.

    Attributes:
        model: The model, in eval mode.
        basis: (M, 3) float32 BPS basis [m] the model was trained with.
        step: Training step of the weights.
        metadata: Free-form provenance: ``data_id``, ``data_commit``, ``code_commit``,
            ``bps_seed``, ``bps_radius`` ... (missing keys are reported as placeholders).
    """

    model: AnyModel
    basis: np.ndarray
    step: int
    metadata: dict[str, Any]


def save_checkpoint(
    path: str | Path,
    model: AnyModel,
    *,
    basis: np.ndarray,
    step: int = 0,
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Write config, weights, BPS basis, step and metadata to one ``torch.save`` file.

    Everything is plain tensors, strings and numbers, so it loads with ``weights_only=True``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    basis_array = np.ascontiguousarray(basis, dtype=np.float32)
    if basis_array.shape != (bps_size(model.config), 3):
        raise ValueError(
            f"basis shape {basis_array.shape} does not match bps_size {bps_size(model.config)}"
        )
    torch.save(
        {
            "format": CHECKPOINT_FORMAT,
            "config": json.dumps(config_to_dict(model.config)),
            "state_dict": model.state_dict(),
            "basis": torch.from_numpy(basis_array.copy()),
            "step": int(step),
            "metadata": json.dumps(metadata or {}),
        },
        path,
    )
    return path


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read a :func:`save_checkpoint` file (safe ``weights_only`` load); model in eval mode.

    Raises:
        ValueError: Not an ffhflow checkpoint, or an unknown format version.
    """
    data = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an {CHECKPOINT_FORMAT} checkpoint")
    config = parse_config(json.loads(data["config"]))
    model = build_model(config)
    model.load_state_dict(data["state_dict"])
    model.eval()
    return Checkpoint(
        model=model,
        basis=data["basis"].numpy().astype(np.float32),
        step=int(data["step"]),
        metadata=json.loads(data["metadata"]),
    )
