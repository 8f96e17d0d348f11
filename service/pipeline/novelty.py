"""Shape novelty: how far a request's BPS code lies from every training view's.

The Prior Flow's log p(z | x) does not tell novel shapes from familiar ones in our models: it
measures how *spread* the conditional latent distribution is, and on the novel families it is
sharper, not broader (docs/evaluation.md, "Object uncertainty": AUROC 0.16 for lvm/9, where
0.5 is chance). A shape bank answers the question the object uncertainty asks directly: is
there a training view whose BPS code is close to this one?

- **The bank** (``shape_bank.npz``, built by ``ffhflow shape-bank``,
  :mod:`service.training.shape_bank`): the BPS codes of partial views of the *train* objects,
  rendered like a request (settled on the table, a random camera), projected on their first
  D principal components (``mean`` (M,), ``components`` (M, D) orthonormal columns, ``codes``
  (V, D); all float32 and plain arrays, read without pickle). D = 64 keeps 99.7 % of the
  codes' variance and the same separation as the full codes (the benchmark's record).
- **The distance** of a request: the Euclidean distance from its projected code to the
  nearest bank code, divided by sqrt(M): the root mean square over the M basis points of the
  difference in nearest-point distance [m] (``shape_distance_m``). Nearest neighbour, not a
  Gaussian or k > 1: chosen by leave-one-family-out validation on the train views alone.
- **The calibration**: the distances of the train views themselves, each to the nearest view
  of *another* object (leave one object out), at the manifest's percentiles: a fresh object
  of a familiar family lands where they do. ``shape_percentile`` is where a request falls
  among them (100 = farther than all); above ``ood_threshold_percentile`` (default 95, about
  5 % of familiar objects flagged) the object is out of distribution.

Cost: one (M,) x (M, D) product and one (V, D) distance scan, 0.2 ms per request at p50
(docs/benchmarks.md, "The shape bank").
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field

import numpy as np

from service.errors import GraspServiceError, InvalidInput
from service.pipeline.uncertainty import Calibration
from service.typed import Float32Array, Float64Array

BANK_ARRAYS = ("mean", "components", "codes")
"""The arrays of a ``shape_bank.npz`` file."""
DEFAULT_OOD_PERCENTILE = 95.0
"""Above this percentile of familiar views a shape is flagged novel (our choice)."""


def squared_distances(
    query: np.ndarray, codes: np.ndarray, code_norms: np.ndarray | None = None
) -> np.ndarray:
    """(Q, V) squared Euclidean distances between the rows of ``query`` and ``codes``
    (``code_norms``: the codes' squared norms, when already known), clipped at 0 against
    rounding. Brute force: in 64 or 4,096 dimensions a KD-tree is no faster."""
    norms = np.einsum("ij,ij->i", codes, codes) if code_norms is None else code_norms
    squared = np.einsum("ij,ij->i", query, query)[:, None] + norms[None, :] - 2.0 * query @ codes.T
    return np.asarray(np.maximum(squared, 0.0))


@dataclass(frozen=True)
class ShapeNovelty:
    """One request's shape novelty.

    Attributes:
        distance_m: RMS difference [m] of the BPS code to the nearest training view's.
        percentile: Where the distance falls among familiar views [0, 100] (higher = more
            novel).
        out_of_distribution: True above the bank's threshold percentile.
    """

    distance_m: float
    percentile: float
    out_of_distribution: bool


@dataclass(frozen=True)
class ShapeBank:
    """Projected BPS codes of training views with their calibration (module docstring).

    Attributes:
        mean: (M,) float32 mean code [m].
        components: (M, D) float32 principal directions, orthonormal columns.
        codes: (V, D) float32 projected training views.
        calibration: Distances [m] of familiar views at their percentiles.
        ood_threshold_percentile: Above it a shape is out of distribution.
    """

    mean: Float32Array = field(repr=False)
    components: Float32Array = field(repr=False)
    codes: Float32Array = field(repr=False)
    calibration: Calibration
    ood_threshold_percentile: float = DEFAULT_OOD_PERCENTILE
    _code_norms: Float32Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        m, d = self.components.shape if self.components.ndim == 2 else (0, 0)
        if self.mean.shape != (m,) or self.codes.ndim != 2 or self.codes.shape[1] != d:
            raise InvalidInput(
                "shape_bank: expected mean (M,), components (M, D) and codes (V, D), got "
                f"{self.mean.shape}, {self.components.shape}, {self.codes.shape}",
                field="shape_bank",
            )
        if len(self.codes) == 0 or d == 0:
            raise InvalidInput("shape_bank: holds no code", field="shape_bank")
        for name in BANK_ARRAYS:
            if not np.all(np.isfinite(getattr(self, name))):
                raise InvalidInput(f"shape_bank.{name}: non-finite values", field="shape_bank")
        if not 0.0 <= self.ood_threshold_percentile <= 100.0:
            raise InvalidInput(
                "shape_bank.ood_threshold_percentile: must lie in [0, 100]", field="shape_bank"
            )
        object.__setattr__(self, "_code_norms", np.einsum("ij,ij->i", self.codes, self.codes))

    @property
    def num_points(self) -> int:
        """M, the BPS size the bank was built for."""
        return int(self.mean.shape[0])

    @classmethod
    def from_bytes(
        cls, content: bytes, calibration: Calibration, *, ood_threshold_percentile: float
    ) -> ShapeBank:
        """Read a ``shape_bank.npz`` file's bytes (no pickle).

        Raises:
            InvalidInput: Not such a file, or arrays of the wrong shapes.
        """
        try:
            with np.load(io.BytesIO(content), allow_pickle=False) as arrays:
                values = {name: np.asarray(arrays[name], dtype=np.float32) for name in BANK_ARRAYS}
        except (KeyError, ValueError, OSError) as error:
            raise InvalidInput(
                f"shape_bank: not a shape bank with arrays {list(BANK_ARRAYS)} ({error})",
                field="shape_bank",
            ) from error
        return cls(
            **values, calibration=calibration, ood_threshold_percentile=ood_threshold_percentile
        )

    def project(self, bps: Float32Array) -> Float32Array:
        """(N, M) BPS codes [m] -> (N, D) projected codes."""
        codes = np.asarray(bps, dtype=np.float32).reshape(-1, self.num_points)
        return np.asarray((codes - self.mean) @ self.components, dtype=np.float32)

    def distances(self, bps: Float32Array) -> Float64Array:
        """(N,) RMS distances [m] of (N, M) BPS codes to their nearest bank code."""
        squared = squared_distances(self.project(bps), self.codes, self._code_norms)
        nearest = squared.min(axis=1).astype(np.float64)
        return np.asarray(np.sqrt(nearest / self.num_points), dtype=np.float64)

    def novelty(self, bps: Float32Array) -> ShapeNovelty:
        """The novelty of one (1, M) BPS code.

        Raises:
            GraspServiceError: A non-finite distance (a fault of the bank or the encoder).
        """
        distance = float(self.distances(bps)[0])
        if not math.isfinite(distance):
            raise GraspServiceError("shape bank: non-finite distance")
        percentile = self.calibration.percentile(distance)
        return ShapeNovelty(
            distance_m=distance,
            percentile=percentile,
            out_of_distribution=bool(percentile > self.ood_threshold_percentile),
        )
