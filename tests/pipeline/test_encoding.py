"""Encoding stage: centring, BPS against the manifest basis, the encoder graph."""

from __future__ import annotations

import numpy as np
import pytest

from service.errors import GraspServiceError, InvalidPointCloud
from service.geometry.bps import BpsEncoder, encode_brute_force, make_basis
from service.pipeline.encoding import cloud_feature, encode_cloud
from tests.fixtures import sphere_cloud

ENCODER = BpsEncoder(make_basis(64, seed=5))


def test_centres_and_encodes():
    points = sphere_cloud(500, centre=(0.1, -0.2, 0.7))
    cloud = encode_cloud(points, ENCODER)
    np.testing.assert_allclose(cloud.centroid, points.astype(np.float64).mean(axis=0))
    np.testing.assert_allclose(cloud.points.mean(axis=0), 0.0, atol=1e-12)
    assert cloud.bps.shape == (1, 64) and cloud.bps.dtype == np.float32
    expected = encode_brute_force(ENCODER.basis, cloud.points)
    np.testing.assert_allclose(cloud.bps[0], expected, rtol=1e-6)
    np.testing.assert_allclose(cloud.T_request_centroid[:3, 3], cloud.centroid)
    np.testing.assert_array_equal(cloud.T_request_centroid[:3, :3], np.eye(3))


def test_translation_invariant():
    points = sphere_cloud(500).astype(np.float64)
    a = encode_cloud(points, ENCODER)
    b = encode_cloud(points + np.array([0.25, -0.5, 1.0]), ENCODER)
    np.testing.assert_allclose(a.bps, b.bps, atol=1e-6)


@pytest.mark.parametrize(
    "points",
    [np.zeros((0, 3)), np.full((10, 3), np.nan), np.zeros((10, 2)), "cloud"],
)
def test_bad_clouds_name_the_field(points):
    with pytest.raises(InvalidPointCloud) as info:
        encode_cloud(points, ENCODER, name="points")
    assert info.value.field == "points"


def test_feature_through_the_encoder_graph(lvm_pipeline):
    cloud = encode_cloud(sphere_cloud(), lvm_pipeline.encoder)
    feature = cloud_feature(lvm_pipeline.graphs, cloud.bps)
    assert feature.shape == (1, 8) and np.all(np.isfinite(feature))


class _NanEncoder:
    def run(self, name, feeds):
        return {"feature": np.full((1, 8), np.nan, dtype=np.float32)}

    def __contains__(self, name):
        return True


def test_non_finite_feature_is_a_model_fault():
    with pytest.raises(GraspServiceError) as info:
        cloud_feature(_NanEncoder(), np.zeros((1, 64), dtype=np.float32))
    assert info.value.status == 500
