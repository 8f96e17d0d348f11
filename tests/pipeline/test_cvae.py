"""The cVAE baseline (FFHNet) through the same pipeline the server runs.

It has no likelihood: grasps come ranked by the evaluator alone, and the scores it cannot give
(log-likelihood, view certainty, object uncertainty) are NaN, never made up.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.geometry.grasps import GraspBatch
from service.geometry.rotations import rpy_to_matrix
from service.pipeline import decoding
from service.types import EvaluateRequest, GenerateRequest, SceneSpec
from tests.fixtures import CVAE_NAME, sphere_cloud, tiny_model_store


@pytest.fixture(scope="module")
def cvae_pipeline(tmp_path_factory):
    pytest.importorskip("onnxruntime")
    from service.runtime.model_store import ModelStore

    root = tiny_model_store(tmp_path_factory.mktemp("cvae_store"), kinds=("cvae",), steps=3)
    store = ModelStore(root, default_model=CVAE_NAME, max_samples=300)
    store.load()
    assert store.ready, store.models()
    return store.get(CVAE_NAME, None)[1]


def test_generate_ranks_by_the_evaluator_and_reports_no_likelihood(cvae_pipeline):
    points = sphere_cloud(800, radius=0.05, centre=(0.02, -0.01, 0.6), seed=1)
    scene = SceneSpec(
        support_plane_point=np.array([0.0, 0.06, 0.6]),
        support_plane_normal=np.array([0.0, -1.0, 0.0]),
    )
    result = cvae_pipeline.generate(
        GenerateRequest(
            points=points, frame_id="camera", num_samples=50, top_k=10, seed=3, scene=scene
        )
    )
    assert len(result.grasps) == 10 and result.grasps.frame_id == "camera"
    assert result.epsilon == 1.0
    probability = result.scores.evaluator_success_prob
    assert np.all((probability >= 0) & (probability <= 1))
    assert np.all(np.diff(probability) <= 1e-12), "not in evaluator order"
    np.testing.assert_allclose(result.scores.score, probability)
    assert np.isnan(result.scores.grasp_log_likelihood).all()
    assert np.isnan(result.scores.view_certainty).all()
    assert math.isnan(result.object.prior_log_likelihood)
    assert not result.object.out_of_distribution
    assert {"bps", "cvae", "decode", "evaluate", "rank", "collision"} <= set(result.timings_ms)
    assert "encoder" not in result.timings_ms and "prior_flow" not in result.timings_ms
    assert result.collision is not None and len(result.collision.in_collision) == 10
    again = cvae_pipeline.generate(
        GenerateRequest(points=points, frame_id="camera", num_samples=50, top_k=10, seed=3)
    )
    np.testing.assert_array_equal(again.grasps.translations, result.grasps.translations)


def test_evaluate_gives_the_evaluator_and_nan_densities(cvae_pipeline):
    points = sphere_cloud(500, radius=0.04, centre=(0.0, 0.0, 0.5), seed=2)
    generated = cvae_pipeline.generate(
        GenerateRequest(points=points, frame_id="camera", num_samples=20, top_k=5, seed=0)
    )
    result = cvae_pipeline.evaluate(EvaluateRequest(points=points, grasps=generated.grasps))
    np.testing.assert_allclose(
        result.evaluator_success_prob, generated.scores.evaluator_success_prob, atol=1e-6
    )
    assert np.isnan(result.grasp_log_likelihood).all()


def test_decoded_rotations_are_projected_onto_so3_and_bad_rows_dropped():
    rng = np.random.default_rng(0)
    exact = np.stack([rpy_to_matrix(*rng.uniform(-3, 3, 3)) for _ in range(6)])
    noisy = (exact + 3e-6 * rng.standard_normal(exact.shape)).astype(np.float32)
    translations = rng.uniform(-0.1, 0.1, (6, 3))
    joints = np.full((6, 15), 0.2)
    translations[4, 1] = np.nan
    grasps = decoding.decode_cvae(noisy, translations, joints, frame_id="object_centroid")
    assert isinstance(grasps, GraspBatch) and len(grasps) == 5
    kept = exact[[0, 1, 2, 3, 5]]
    np.testing.assert_allclose(grasps.rotations, kept, atol=1e-5)
    identity = np.einsum("nij,nkj->nik", grasps.rotations, grasps.rotations)
    np.testing.assert_allclose(identity, np.broadcast_to(np.eye(3), identity.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(grasps.rotations), 1.0, atol=1e-12)
