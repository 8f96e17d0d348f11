"""Pictures: PNGs that show the hands, the colour legend and the uncertainty."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ffhflow_client import GraspClient
from ffhflow_client.types import Calibration, ModelInfo

from tests.protocol.conftest import Running

pytest.importorskip("matplotlib")

from ffhflow_client.pictures import draw_grasps, draw_object_uncertainty  # noqa: E402


def load(path: Path) -> np.ndarray:
    from matplotlib.image import imread

    image = np.asarray(imread(path))
    assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 500
    return image[..., :3]


def coloured_pixels(image: np.ndarray) -> int:
    """Pixels that are clearly neither grey nor white (the hands and the colour bar)."""
    spread = image.max(axis=2) - image.min(axis=2)
    return int((spread > 0.25).sum())


def test_draw_grasps_and_uncertainty(
    real_server: Running, cloud: np.ndarray, tmp_path: Path
) -> None:
    with GraspClient(real_server.http_url) as client:
        result = client.generate(cloud, frame_id="camera", num_samples=20, top_k=5, seed=3)
        info = client.get_model(result.model.name)
    path = draw_grasps(cloud, result, tmp_path / "grasps.png", top_k=5)
    image = load(path)
    assert coloured_pixels(image) > 5_000  # hands + colour bar, not just grey points
    few = load(draw_grasps(cloud, result.grasps[:1], tmp_path / "one.png", top_k=1))
    none = load(draw_grasps(cloud, (), tmp_path / "none.png"))
    assert coloured_pixels(few) > coloured_pixels(none)

    placeholder = load(draw_object_uncertainty(result, info, tmp_path / "unc.png"))
    assert coloured_pixels(placeholder) > 500  # the red "no calibration" note, the grasps
    calibrated = ModelInfo(
        **{
            **info.__dict__,
            "calibration": Calibration(
                percentiles=(1.0, 5.0, 25.0, 50.0, 75.0, 95.0, 99.0),
                object_log_likelihood=(-40.0, -30.0, -20.0, -15.0, -10.0, -5.0, 0.0),
            ),
        }
    )
    drawn = load(draw_object_uncertainty(result.object, calibrated, tmp_path / "cal.png"))
    assert not np.array_equal(drawn.shape, placeholder.shape) or not np.array_equal(
        drawn, placeholder
    )
