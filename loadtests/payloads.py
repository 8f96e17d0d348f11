"""Request payloads: the example mustard-bottle view resampled to any size, with a fixed seed.

The repository's example cloud (``docs/examples/mustard_bottle_camera.f32``, 2,212 points of
a partial view in a camera optical frame) is resampled with replacement to ``num_points``
and every point jittered by Gaussian noise (1 mm by default, about a depth camera's noise at
0.6 m), so a 20,000- or 100,000-point cloud keeps the real object's shape and extent, and
every run with the same seed sends the same bytes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

EXAMPLE_CLOUD = (
    Path(__file__).resolve().parents[1] / "docs" / "examples" / "mustard_bottle_camera.f32"
)
DEFAULT_POINTS = 20_000
LARGE_POINTS = 100_000
FRAME_ID = "camera"


def example_cloud(path: Path = EXAMPLE_CLOUD) -> np.ndarray:
    """The example view, (N, 3) float32 [m] in the camera optical frame."""
    return np.fromfile(path, dtype="<f4").reshape(-1, 3)


def make_cloud(
    num_points: int = DEFAULT_POINTS,
    *,
    seed: int = 0,
    jitter_m: float = 0.001,
    source: np.ndarray | None = None,
) -> np.ndarray:
    """``num_points`` points resampled from ``source`` (the example view) and jittered.

    Arguments:
        num_points: Points in the cloud (≥ 1).
        seed: Seed of the resampling and the noise.
        jitter_m: Standard deviation of the per-coordinate Gaussian noise [m].
        source: (M, 3) cloud to resample; None = :func:`example_cloud`.

    Returns:
        (num_points, 3) float32 [m], C-contiguous little-endian.
    """
    if num_points < 1:
        raise ValueError(f"num_points: {num_points} must be at least 1")
    base = example_cloud() if source is None else np.asarray(source, dtype=np.float64)
    rng = np.random.default_rng(seed)
    picked = base[rng.integers(0, len(base), size=num_points)]
    noisy = picked + rng.normal(0.0, jitter_m, size=picked.shape)
    return np.ascontiguousarray(noisy, dtype="<f4")


def cloud_bytes(cloud: np.ndarray) -> bytes:
    """The binary wire form: N×3 float32 little-endian, 12 bytes per point."""
    return np.ascontiguousarray(cloud, dtype="<f4").tobytes()
