"""Model configurations: typed, validated, loaded from JSON or TOML files.

One pydantic model per model kind, discriminated by ``kind`` (``lvm``, ``cnf``, ``cvae``,
``evaluator``). The files live in ``configs/models/``; ``*_paper.json`` reproduce the reference
sizes (ffhflow-method.md sections 4-7), ``*_cpu.json`` the CPU default of section 13. Unknown
keys are rejected so that a typo fails at load time, not after a day of training.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from service.hand.joints import JOINT_NAMES_15
from service.pipeline.decoding import (
    JOINT_PAD,
    NUM_FREQUENCIES,
    TRANSLATION_MAX,
    TRANSLATION_MIN,
    GraspParameterisation,
)


class _Config(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FlowConfig(_Config):
    """A conditional Glow (section 4.4)."""

    num_blocks: int = Field(8, ge=1)
    """Glow blocks (ActNorm, 1x1 mixing, affine coupling)."""
    width: int = Field(512, ge=1)
    """Hidden width of each coupling's residual network."""
    num_residual_blocks: int = Field(4, ge=0)
    """Context-gated residual blocks per coupling network."""
    scale_offset: float = 2.0
    """Coupling scale = sigmoid(raw + scale_offset): about 0.88 at initialisation."""
    mixing_seed: int = 0
    """Seed of the QR initialisation of the first 1x1 mixing (block k uses seed + k)."""


class ExtractorConfig(_Config):
    """The BPS feature extractor ResNet_3layer (section 4.1)."""

    bps_size: int = Field(4096, ge=1)
    """Number of basis points (the input length)."""
    hidden: int = Field(512, ge=1)
    """Output width of the first two residual blocks."""
    inner: int = Field(256, ge=1)
    """Hidden width inside every residual block."""
    feature_dim: int = Field(128, ge=1)
    """Output feature size."""
    dropout: float = Field(0.3, ge=0.0, lt=1.0)


class PosteriorConfig(_Config):
    """q(z | x, g): ResNet_3layer on [feature, 22-d grasp] then mean and log-variance heads."""

    hidden: int = Field(512, ge=1)
    inner: int = Field(256, ge=1)
    out: int = Field(128, ge=1)
    dropout: float = Field(0.3, ge=0.0, lt=1.0)


class RepresentationConfig(_Config):
    """The grasp parameterisation of section 2 (see :mod:`service.pipeline.decoding`)."""

    translation_min: float = TRANSLATION_MIN
    translation_max: float = TRANSLATION_MAX
    num_frequencies: int = Field(NUM_FREQUENCIES, ge=1)
    joint_pad: int = Field(JOINT_PAD, ge=0)
    joint_names: tuple[str, ...] = JOINT_NAMES_15

    def parameterisation(self, *, positional_encoding: bool) -> GraspParameterisation:
        """The numpy-side description the manifest and the server use."""
        return GraspParameterisation(
            translation_min=self.translation_min,
            translation_max=self.translation_max,
            joint_names=self.joint_names,
            positional_encoding=positional_encoding,
            num_frequencies=self.num_frequencies,
            joint_pad=self.joint_pad,
        )


class KLScheduleConfig(_Config):
    """beta(step) = start + step (end - start) / steps, held at ``end`` afterwards (section 5)."""

    start: float = 1e-7
    end: float = 0.1
    steps: int = Field(200_000, ge=1)


class OptimizerConfig(_Config):
    """What the trainer should use (recorded here so that it travels with the model)."""

    name: Literal["adamw", "adam"] = "adamw"
    lr: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 5e-4
    batch_size: int = 64
    steps: int = 200_000
    # Stability (the 2026-12 lvm run diverged at step ~4,500 without these): the global
    # gradient norm is clipped to this value (None: no clipping) ...
    grad_clip_norm: float | None = Field(None, gt=0.0)
    # ... and the learning rate follows a linear warm-up over ``warmup_steps`` then, with
    # ``schedule="cosine"``, decays to ``lr * min_lr_ratio`` at ``steps``. The evaluator keeps
    # its plateau schedule (``constant`` here).
    schedule: Literal["constant", "cosine"] = "constant"
    warmup_steps: int = Field(0, ge=0)
    min_lr_ratio: float = Field(0.05, ge=0.0, le=1.0)


class LVMConfig(_Config):
    """FFHFlow-lvm: Prior Flow p(z|x), Grasp Flow p(g|z), posterior q(z|x,g) (section 4)."""

    kind: Literal["lvm"] = "lvm"
    size: str = "paper"
    """Free-form size label recorded in the manifest (``paper``, ``cpu``, ``tiny``)."""
    extractor: ExtractorConfig = ExtractorConfig()
    latent_dim: int = Field(128, ge=2)
    prior_flow: FlowConfig = FlowConfig()
    grasp_flow: FlowConfig = FlowConfig()
    posterior: PosteriorConfig = PosteriorConfig()
    positional_encoding: bool = True
    representation: RepresentationConfig = RepresentationConfig()
    kl_schedule: KLScheduleConfig = KLScheduleConfig()
    optimizer: OptimizerConfig = OptimizerConfig()


class CNFConfig(_Config):
    """FFHFlow-cnf: one conditional Glow p(g | x) on the 22-d vector (section 6)."""

    kind: Literal["cnf"] = "cnf"
    size: str = "paper"
    extractor: ExtractorConfig = ExtractorConfig()
    flow: FlowConfig = FlowConfig()
    positional_encoding: bool = False
    representation: RepresentationConfig = RepresentationConfig()
    optimizer: OptimizerConfig = OptimizerConfig()


class CVAELossWeights(_Config):
    """FFHNet: 5e-3 KL + 100 L2(t) + 1 L2(R) + 10 L2(joints) (section 6)."""

    kl: float = 5e-3
    translation: float = 100.0
    rotation: float = 1.0
    joints: float = 10.0


class CVAEConfig(_Config):
    """The FFHNet cVAE baseline: 5-d latent, 6-D rotation output (section 6)."""

    kind: Literal["cvae"] = "cvae"
    size: str = "paper"
    bps_size: int = Field(4096, ge=1)
    hidden: int = Field(512, ge=1)
    inner: int = Field(256, ge=1)
    latent_dim: int = Field(5, ge=1)
    loss_weights: CVAELossWeights = CVAELossWeights()
    optimizer: OptimizerConfig = OptimizerConfig()


class HardNegativeConfig(_Config):
    """Hard negatives: a positive moved by exactly +-translation [m] per axis and
    +-rotation [rad] per Euler angle, random signs (section 7)."""

    translation: float = 0.03
    rotation: float = 0.6


class EvaluatorConfig(_Config):
    """FFHNet's evaluator f(g, x) on [BPS, R (9), t (3)] (section 7); with ``joints`` also the
    15 pre-shape joint values [rad] (the original ignores them; issue #4 asks to try)."""

    kind: Literal["evaluator"] = "evaluator"
    size: str = "paper"
    bps_size: int = Field(4096, ge=1)
    hidden: int = Field(512, ge=1)
    inner: int = Field(256, ge=1)
    dropout: float = Field(0.3, ge=0.0, lt=1.0)
    bce_weight: float = 10.0
    joints: bool = False
    hard_negatives: HardNegativeConfig = HardNegativeConfig()
    optimizer: OptimizerConfig = OptimizerConfig(name="adam", batch_size=5012, steps=0)


ModelConfig = Annotated[
    LVMConfig | CNFConfig | CVAEConfig | EvaluatorConfig, Field(discriminator="kind")
]
_ADAPTER: TypeAdapter[LVMConfig | CNFConfig | CVAEConfig | EvaluatorConfig] = TypeAdapter(
    ModelConfig
)


def parse_config(data: dict[str, Any]) -> LVMConfig | CNFConfig | CVAEConfig | EvaluatorConfig:
    """Validate a plain mapping (e.g. from a checkpoint) into the config of its ``kind``."""
    return _ADAPTER.validate_python(data)


def load_config(path: str | Path) -> LVMConfig | CNFConfig | CVAEConfig | EvaluatorConfig:
    """Read a ``.json`` or ``.toml`` model config.

    Raises:
        ValueError: Unknown suffix; pydantic's ``ValidationError`` (a ``ValueError``) for
            unknown keys, wrong types or an unknown ``kind``.
    """
    path = Path(path)
    if path.suffix == ".json":
        data = json.loads(path.read_text())
    elif path.suffix == ".toml":
        data = tomllib.loads(path.read_text())
    else:
        raise ValueError(f"{path}: config files are .json or .toml")
    return parse_config(data)


def config_to_dict(config: BaseModel) -> dict[str, Any]:
    """JSON-ready dict (tuples become lists) that :func:`parse_config` reads back."""
    data: dict[str, Any] = json.loads(config.model_dump_json())
    return data
