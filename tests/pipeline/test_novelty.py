"""The shape bank at serving time (service.pipeline.novelty): distances, calibration, the
pipeline's object uncertainty with and without a bank."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest

from service.errors import InvalidInput
from service.pipeline.novelty import ShapeBank
from service.pipeline.uncertainty import Calibration
from service.types import GenerateRequest
from tests.fixtures import LVM_NAME, add_shape_bank_version, box_cloud, copy_store, sphere_cloud

CURVE = Calibration((0.0, 50.0, 95.0, 100.0), (0.0, 0.01, 0.02, 0.04))


def _bank(codes: np.ndarray, width: int = 4) -> ShapeBank:
    """A bank in the full space (identity components): distances are plain RMS distances."""
    return ShapeBank(
        mean=np.zeros(width, np.float32),
        components=np.eye(width, dtype=np.float32),
        codes=np.asarray(codes, np.float32),
        calibration=CURVE,
    )


def test_distance_is_the_rms_difference_to_the_nearest_code() -> None:
    bank = _bank([[0.0, 0.0, 0.0, 0.0], [0.1, 0.1, 0.1, 0.1]])
    query = np.array([[0.08, 0.1, 0.1, 0.1], [0.0, 0.0, 0.0, 0.06]], np.float32)
    expected = [math.sqrt(0.02**2 / 4), math.sqrt(0.06**2 / 4)]
    np.testing.assert_allclose(bank.distances(query), expected, rtol=1e-5)


def test_projection_uses_the_mean_and_components() -> None:
    components = np.array([[1.0], [0.0], [0.0], [0.0]], np.float32)  # keeps x only
    bank = ShapeBank(
        mean=np.full(4, 0.05, np.float32),
        components=components,
        codes=np.array([[0.0]], np.float32),
        calibration=CURVE,
    )
    # y, z, w are projected away; x - mean = 0.02 -> RMS over the 4 basis points
    assert bank.distances(np.array([[0.07, 0.9, 0.9, 0.9]], np.float32))[0] == pytest.approx(
        0.02 / 2.0, rel=1e-5
    )


def test_novelty_percentile_and_flag_follow_the_curve() -> None:
    bank = _bank([[0.0, 0.0, 0.0, 0.0]])
    familiar = bank.novelty(np.full((1, 4), 0.01, np.float32))  # distance 0.01 -> 50th
    assert familiar.percentile == pytest.approx(50.0, abs=1e-3)
    assert not familiar.out_of_distribution
    novel = bank.novelty(np.full((1, 4), 0.03, np.float32))  # between 95th and 100th
    assert novel.percentile == pytest.approx(97.5, abs=1e-3)
    assert novel.out_of_distribution
    assert bank.novelty(np.ones((1, 4), np.float32)).percentile == 100.0


@pytest.mark.parametrize(
    ("mean", "components", "codes", "message"),
    [
        (np.zeros(3), np.eye(4), np.zeros((2, 4)), "expected mean"),
        (np.zeros(4), np.eye(4), np.zeros((2, 3)), "expected mean"),
        (np.zeros(4), np.eye(4), np.zeros((0, 4)), "holds no code"),
        (np.zeros(4), np.eye(4), np.full((2, 4), np.nan), "shape_bank.codes: non-finite"),
    ],
)
def test_malformed_banks_are_refused(mean, components, codes, message) -> None:
    with pytest.raises(InvalidInput, match=message) as raised:
        ShapeBank(
            mean=np.asarray(mean, np.float32),
            components=np.asarray(components, np.float32),
            codes=np.asarray(codes, np.float32),
            calibration=CURVE,
        )
    assert raised.value.field == "shape_bank"


def test_from_bytes_reads_npz_without_pickle_and_names_missing_arrays() -> None:
    buffer = io.BytesIO()
    np.savez(buffer, mean=np.zeros(4), components=np.eye(4), codes=np.ones((3, 4)))
    bank = ShapeBank.from_bytes(buffer.getvalue(), CURVE, ood_threshold_percentile=90.0)
    assert bank.codes.dtype == np.float32 and bank.ood_threshold_percentile == 90.0
    partial = io.BytesIO()
    np.savez(partial, mean=np.zeros(4), components=np.eye(4))
    with pytest.raises(InvalidInput, match="codes"):
        ShapeBank.from_bytes(partial.getvalue(), CURVE, ood_threshold_percentile=95.0)
    with pytest.raises(InvalidInput, match="not a shape bank"):
        ShapeBank.from_bytes(b"not a zip", CURVE, ood_threshold_percentile=95.0)


@pytest.fixture(scope="module")
def banked(tiny_store: Path, tmp_path_factory: pytest.TempPathFactory):
    """The tiny lvm's version 1 and version 3 (= 1 plus a shape bank of spheres), loaded."""
    pytest.importorskip("onnxruntime")
    from service.runtime.model_store import ModelStore

    store = copy_store(tiny_store, tmp_path_factory.mktemp("banked") / "store")
    add_shape_bank_version(store / LVM_NAME / "1", store / LVM_NAME / "3")
    registry = ModelStore(store, version_policy="all", max_samples=300)
    registry.load()
    assert registry.ready, registry.models()
    return registry


def _generate(pipeline, points: np.ndarray):
    return pipeline.generate(
        GenerateRequest(points=points, frame_id="camera", num_samples=20, top_k=5, seed=1)
    )


def test_pipeline_flags_novel_shapes_with_the_bank(banked) -> None:
    info, pipeline = banked.get(LVM_NAME, "3")
    assert info.shape_bank and info.calibration.shape_ood_threshold_percentile == 95.0
    familiar = _generate(pipeline, sphere_cloud(radius=0.045, seed=99)).object
    bar = _generate(pipeline, box_cloud((0.12, 0.01, 0.01))).object
    assert familiar.ood_source == bar.ood_source == "shape_bank"
    assert familiar.shape_distance_m < bar.shape_distance_m
    assert not familiar.out_of_distribution and familiar.shape_percentile < 95.0
    assert bar.out_of_distribution and bar.shape_percentile == 100.0
    # The Prior Flow's number is still reported beside it.
    assert math.isfinite(bar.prior_log_likelihood)


def test_bank_leaves_the_grasps_alone_and_is_timed(banked) -> None:
    points = sphere_cloud(radius=0.05, seed=5)
    with_bank = _generate(banked.get(LVM_NAME, "3")[1], points)
    without = _generate(banked.get(LVM_NAME, "1")[1], points)
    np.testing.assert_array_equal(with_bank.grasps.translations, without.grasps.translations)
    assert "novelty" in with_bank.timings_ms and "novelty" not in without.timings_ms
    assert math.isnan(without.object.shape_distance_m)
    assert without.object.ood_source in ("prior_flow", "none")
    assert not banked.get(LVM_NAME, "1")[0].shape_bank


def test_evaluate_reports_the_shape_novelty(banked) -> None:
    from service.types import EvaluateRequest

    pipeline = banked.get(LVM_NAME, "3")[1]
    bar = box_cloud((0.12, 0.01, 0.01))
    grasps = _generate(pipeline, bar).grasps
    result = pipeline.evaluate(EvaluateRequest(points=bar, grasps=grasps))
    assert result.object.ood_source == "shape_bank" and result.object.out_of_distribution
