"""GraspPipeline end to end on the tiny exported models and a rendered YCB partial view.

The tiny models are untrained, so these tests check plumbing, not grasp quality: shapes,
frames (a known transform moves poses exactly), seeded determinism, the ranking contract,
collision flags and request validation.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from service.errors import (
    InvalidInput,
    InvalidPointCloud,
    JointLimitError,
    PayloadTooLarge,
)
from service.geometry.grasps import GraspBatch
from service.geometry.rotations import rpy_to_matrix
from service.pipeline import decoding
from service.pipeline.encoding import encode_cloud
from service.pipeline.pipeline import GraspPipeline, PipelineSettings
from service.pipeline.uncertainty import ObjectUncertaintyEstimate
from service.types import (
    EvaluateRequest,
    GenerateRequest,
    ObstacleBoxSpec,
    SceneSpec,
)
from tests.fixtures import mustard_view, sphere_cloud

STAGES = {"bps", "encoder", "prior_flow", "grasp_flow", "decode", "evaluate", "rank", "transform"}


@pytest.fixture(scope="module")
def view(ycb_dir):
    """A rendered partial view of the YCB mustard bottle on a table, in the camera frame."""
    return mustard_view(ycb_dir)


def request(view, **changes):
    base = GenerateRequest(
        points=view["points"], frame_id="camera", num_samples=60, top_k=12, seed=11
    )
    return dataclasses.replace(base, **changes)


def test_generate_shapes_scores_and_timings(lvm_pipeline, view):
    result = lvm_pipeline.generate(request(view))
    assert (result.model, result.version) == ("ffhflow-lvm", "1")
    grasps = result.grasps
    assert isinstance(grasps, GraspBatch) and len(grasps) == 12
    assert grasps.frame_id == "camera"
    assert grasps.rotations.shape == (12, 3, 3) and grasps.joints.shape == (12, 15)
    assert grasps.joint_names == lvm_pipeline.param.joint_names
    scores = result.scores
    for values in (
        scores.evaluator_success_prob,
        scores.grasp_log_likelihood,
        scores.view_certainty,
        scores.score,
    ):
        assert values.shape == (12,) and values.dtype == np.float64 and np.all(np.isfinite(values))
    assert np.all((scores.evaluator_success_prob >= 0) & (scores.evaluator_success_prob <= 1))
    assert np.all((scores.view_certainty >= 0) & (scores.view_certainty <= 1))
    assert np.all(np.diff(scores.score) <= 0), "best first"
    np.testing.assert_allclose(
        scores.score,
        result.epsilon * scores.evaluator_success_prob
        + (1 - result.epsilon) * scores.view_certainty,
    )
    assert result.epsilon == lvm_pipeline.default_epsilon
    assert result.collision is None
    assert STAGES <= set(result.timings_ms) and "collision" not in result.timings_ms
    assert all(v >= 0 for v in result.timings_ms.values())
    assert isinstance(result.object, ObjectUncertaintyEstimate)
    assert math.isfinite(result.object.prior_log_likelihood)


def test_grasps_are_returned_around_the_object(lvm_pipeline, view):
    result = lvm_pipeline.generate(request(view, top_k=60))
    centroid = view["points"].astype(np.float64).mean(axis=0)
    offsets = result.grasps.translations - centroid
    # decoded translations lie in the parameterisation's range, relative to the centroid
    param = lvm_pipeline.param
    assert np.all(offsets >= param.translation_min - 1e-6)
    assert np.all(offsets <= param.translation_max + 1e-6)


def test_joints_are_clipped_to_the_hand_limits(lvm_pipeline, view):
    from service.hand.joints import check_joint_limits

    result = lvm_pipeline.generate(request(view, top_k=60))
    check_joint_limits(result.grasps.joints_in_order(lvm_pipeline.param.joint_names))


def test_seeded_requests_are_deterministic(lvm_pipeline, view):
    a = lvm_pipeline.generate(request(view))
    b = lvm_pipeline.generate(request(view))
    c = lvm_pipeline.generate(request(view, seed=12))
    np.testing.assert_array_equal(a.grasps.as_matrices(), b.grasps.as_matrices())
    np.testing.assert_array_equal(a.grasps.joints, b.grasps.joints)
    np.testing.assert_array_equal(a.scores.score, b.scores.score)
    assert a.object.prior_log_likelihood == b.object.prior_log_likelihood
    assert not np.array_equal(a.grasps.translations, c.grasps.translations)
    unseeded = [lvm_pipeline.generate(request(view, seed=None)) for _ in range(2)]
    assert not np.array_equal(unseeded[0].grasps.translations, unseeded[1].grasps.translations)


def test_target_from_sensor_moves_poses_exactly(lvm_pipeline, view):
    T_target_sensor = np.eye(4)
    T_target_sensor[:3, :3] = rpy_to_matrix(0.3, -1.1, 2.0)
    T_target_sensor[:3, 3] = [0.4, -0.2, 0.9]
    in_sensor = lvm_pipeline.generate(request(view))
    in_target = lvm_pipeline.generate(
        request(view, target_from_sensor=T_target_sensor, target_frame_id="world")
    )
    assert in_target.grasps.frame_id == "world"
    expected = np.einsum("ij,njk->nik", T_target_sensor, in_sensor.grasps.as_matrices())
    np.testing.assert_allclose(in_target.grasps.as_matrices(), expected, atol=1e-12)
    np.testing.assert_array_equal(in_target.grasps.joints, in_sensor.grasps.joints)
    np.testing.assert_array_equal(in_target.scores.score, in_sensor.scores.score)


def test_request_frame_is_the_centroid_frame_plus_the_centroid(lvm_pipeline, view):
    """Re-encoding the returned grasps in the centroid frame gives the flow's own samples
    back: the decode -> request-frame path adds exactly the centroid."""
    result = lvm_pipeline.generate(request(view, top_k=5))
    centroid = encode_cloud(view["points"], lvm_pipeline.encoder).centroid
    shift = np.eye(4)
    shift[:3, 3] = -centroid
    centred = result.grasps.transformed(shift, frame_id=lvm_pipeline.param.frame_id)
    # the evaluator sees the centroid-frame pose; scoring the returned grasps reproduces it
    pose = decoding.evaluator_pose(centred)
    bps = encode_cloud(view["points"], lvm_pipeline.encoder).bps
    probability = lvm_pipeline.graphs.run("evaluator", {"bps": bps, "pose": pose})["probability"]
    np.testing.assert_allclose(probability, result.scores.evaluator_success_prob, atol=1e-6)


def test_translating_the_cloud_translates_the_grasps(lvm_pipeline):
    points = sphere_cloud(4000, centre=(0.0, 0.0, 0.5)).astype(np.float64)
    offset = np.array([0.125, -0.25, 0.5])  # exactly representable
    base = lvm_pipeline.generate(
        GenerateRequest(points=points, frame_id="camera", num_samples=30, top_k=30, seed=5)
    )
    moved = lvm_pipeline.generate(
        GenerateRequest(points=points + offset, frame_id="camera", num_samples=30, top_k=30, seed=5)
    )
    np.testing.assert_allclose(
        moved.grasps.translations, base.grasps.translations + offset, atol=1e-5
    )
    np.testing.assert_allclose(moved.grasps.rotations, base.grasps.rotations, atol=1e-5)


def test_ranking_follows_epsilon(lvm_pipeline, view):
    only_evaluator = lvm_pipeline.generate(request(view, epsilon=1.0, top_k=60))
    assert only_evaluator.epsilon == 1.0
    assert np.all(np.diff(only_evaluator.scores.evaluator_success_prob) <= 0)
    only_view = lvm_pipeline.generate(request(view, epsilon=0.0, top_k=60))
    assert np.all(np.diff(only_view.scores.grasp_log_likelihood) <= 0)
    assert only_view.scores.view_certainty[0] == 1.0
    assert only_view.scores.view_certainty[-1] == 0.0
    # the same 60 samples either way, only in another order
    np.testing.assert_allclose(
        np.sort(only_view.scores.grasp_log_likelihood),
        np.sort(only_evaluator.scores.grasp_log_likelihood),
    )


@pytest.mark.parametrize("top_k", [1, 7, 60])
def test_top_k_is_a_prefix_of_the_full_ranking(lvm_pipeline, view, top_k):
    full = lvm_pipeline.generate(request(view, top_k=60))
    part = lvm_pipeline.generate(request(view, top_k=top_k))
    assert len(part.grasps) == top_k
    np.testing.assert_array_equal(part.scores.score, full.scores.score[:top_k])
    np.testing.assert_array_equal(part.grasps.translations, full.grasps.translations[:top_k])


def test_single_sample(lvm_pipeline, view):
    result = lvm_pipeline.generate(request(view, num_samples=1, top_k=1))
    assert len(result.grasps) == 1 and result.scores.view_certainty.tolist() == [0.5]


def test_collision_flags_with_a_scene(lvm_pipeline, view):
    point, normal = view["table"]
    scene = SceneSpec(
        support_plane_point=point,
        support_plane_normal=normal,
        boxes=(ObstacleBoxSpec("wall", np.array([0.05, 0.05, 0.05]), np.eye(4)),),
        use_cloud=True,
    )
    result = lvm_pipeline.generate(request(view, scene=scene, top_k=20))
    flags = result.collision
    assert flags is not None and flags.in_collision.shape == (20,)
    assert flags.in_collision.dtype == np.bool_ and len(flags.contacts) == 20
    for hit, contacts in zip(flags.in_collision, flags.contacts, strict=True):
        assert hit == bool(contacts)
        for link, part in contacts:
            assert isinstance(link, str) and part in {"plane", "cloud", "wall"}
    assert "collision" in result.timings_ms
    # collision flags do not depend on the response frame
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    moved = lvm_pipeline.generate(
        request(view, scene=scene, top_k=20, target_from_sensor=T, target_frame_id="world")
    )
    assert moved.collision is not None
    np.testing.assert_array_equal(moved.collision.in_collision, flags.in_collision)


def test_an_enclosing_box_collides_with_everything(lvm_pipeline, view):
    centroid = view["points"].astype(np.float64).mean(axis=0)
    pose = np.eye(4)
    pose[:3, 3] = centroid
    scene = SceneSpec(
        boxes=(ObstacleBoxSpec("crate", np.array([1.0, 1.0, 1.0]), pose),), use_cloud=False
    )
    result = lvm_pipeline.generate(request(view, scene=scene, top_k=10))
    assert result.collision is not None and result.collision.in_collision.all()
    assert all({part for _, part in c} == {"crate"} for c in result.collision.contacts)


def test_a_plane_below_everything_collides_with_nothing(lvm_pipeline, view):
    scene = SceneSpec(
        support_plane_point=np.array([0.0, 0.0, -5.0]),
        support_plane_normal=np.array([0.0, 0.0, 1.0]),
        use_cloud=False,
    )
    result = lvm_pipeline.generate(request(view, scene=scene, top_k=10))
    assert result.collision is not None and not result.collision.in_collision.any()


@pytest.mark.parametrize("use_cloud", [False, True])
def test_collision_free_only_returns_the_first_free_grasps_of_the_ranking(
    lvm_pipeline, view, use_cloud
):
    # the untrained tiny model puts about half its samples through the table and nearly
    # all of them into the cloud: more than 12 free grasps without the cloud, fewer with it
    point, normal = view["table"]
    scene = SceneSpec(support_plane_point=point, support_plane_normal=normal, use_cloud=use_cloud)
    full = lvm_pipeline.generate(request(view, scene=scene, top_k=60))
    assert full.collision is not None
    free = np.flatnonzero(~full.collision.in_collision)
    # the scene must matter: some, not all, samples are free and the plain top 12 has a hit
    assert 0 < len(free) < 60 and full.collision.in_collision[:12].any()
    result = lvm_pipeline.generate(request(view, scene=scene, collision_free_only=True))
    expected = free[:12]
    assert len(result.grasps) == len(expected) <= 12
    assert result.grasps.frame_id == "camera"
    assert result.collision is not None and not result.collision.in_collision.any()
    assert result.collision.contacts == ((),) * len(expected)
    assert np.all(np.diff(result.scores.score) <= 0)
    # scores are those over all 60 samples: only the selection changes
    for name in ("score", "view_certainty", "grasp_log_likelihood", "evaluator_success_prob"):
        np.testing.assert_array_equal(
            getattr(result.scores, name), getattr(full.scores, name)[expected]
        )
    np.testing.assert_array_equal(result.grasps.translations, full.grasps.translations[expected])
    np.testing.assert_array_equal(result.grasps.joints, full.grasps.joints[expected])
    assert "collision" in result.timings_ms
    # checked in the request frame: a target frame moves the poses, not the selection
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    moved = lvm_pipeline.generate(
        request(
            view,
            scene=scene,
            collision_free_only=True,
            target_from_sensor=T,
            target_frame_id="world",
        )
    )
    np.testing.assert_array_equal(moved.scores.score, result.scores.score)
    np.testing.assert_allclose(moved.grasps.translations, result.grasps.translations + T[:3, 3])


def test_collision_free_only_may_return_fewer_or_no_grasps(lvm_pipeline, view):
    centroid = view["points"].astype(np.float64).mean(axis=0)
    pose = np.eye(4)
    pose[:3, 3] = centroid
    crate = SceneSpec(
        boxes=(ObstacleBoxSpec("crate", np.array([1.0, 1.0, 1.0]), pose),), use_cloud=False
    )
    none = lvm_pipeline.generate(request(view, scene=crate, collision_free_only=True))
    assert len(none.grasps) == 0 and none.grasps.frame_id == "camera"
    assert none.collision is not None and none.collision.in_collision.shape == (0,)
    assert none.scores.score.shape == (0,)
    assert math.isfinite(none.object.prior_log_likelihood)
    # nothing collides: the same answer as without the option
    below = SceneSpec(
        support_plane_point=np.array([0.0, 0.0, -5.0]),
        support_plane_normal=np.array([0.0, 0.0, 1.0]),
        use_cloud=False,
    )
    plain = lvm_pipeline.generate(request(view, scene=below))
    free = lvm_pipeline.generate(request(view, scene=below, collision_free_only=True))
    np.testing.assert_array_equal(free.scores.score, plain.scores.score)
    np.testing.assert_array_equal(free.grasps.translations, plain.grasps.translations)


def test_cnf_variant(cnf_pipeline, view):
    result = cnf_pipeline.generate(request(view))
    assert len(result.grasps) == 12 and result.grasps.frame_id == "camera"
    assert "prior_flow" not in result.timings_ms and "grasp_flow" in result.timings_ms
    assert math.isfinite(result.object.prior_log_likelihood)
    evaluated = cnf_pipeline.evaluate(EvaluateRequest(points=view["points"], grasps=result.grasps))
    # log p(g | x) of the returned (re-encoded: canonical angles, clipped joints, zero pad)
    # grasps, so not bit-equal to the raw samples' density
    assert evaluated.grasp_log_likelihood.shape == (12,)
    assert np.all(np.isfinite(evaluated.grasp_log_likelihood))
    assert {"bps", "encoder", "grasp_flow", "evaluate"} <= set(evaluated.timings_ms)
    np.testing.assert_allclose(
        evaluated.evaluator_success_prob, result.scores.evaluator_success_prob, atol=1e-6
    )


# ---------------------------------------------------------------------- evaluate


def test_evaluate_scores_supplied_grasps(lvm_pipeline, view):
    generated = lvm_pipeline.generate(request(view, top_k=8))
    point, normal = view["table"]
    scene = SceneSpec(support_plane_point=point, support_plane_normal=normal)
    result = lvm_pipeline.evaluate(
        EvaluateRequest(points=view["points"], grasps=generated.grasps, scene=scene)
    )
    assert (result.model, result.version) == ("ffhflow-lvm", "1")
    np.testing.assert_allclose(
        result.evaluator_success_prob, generated.scores.evaluator_success_prob, atol=1e-6
    )
    assert result.grasp_log_likelihood.shape == (8,)
    assert np.all(np.isfinite(result.grasp_log_likelihood))
    assert result.collision is not None and result.collision.in_collision.shape == (8,)
    assert {"bps", "encoder", "prior_flow", "grasp_flow", "evaluate", "collision"} <= set(
        result.timings_ms
    )
    again = lvm_pipeline.evaluate(EvaluateRequest(points=view["points"], grasps=generated.grasps))
    np.testing.assert_array_equal(again.grasp_log_likelihood, result.grasp_log_likelihood)
    assert again.collision is None


def test_evaluate_max_over_latents_bounds_the_marginal(lvm_pipeline, view):
    grasps = lvm_pipeline.generate(request(view, top_k=8)).grasps
    marginal = GraspPipeline(
        lvm_pipeline.manifest,
        lvm_pipeline.graphs,
        basis=lvm_pipeline.encoder.basis,
        settings=PipelineSettings(evaluate_reduction="logmeanexp"),
    )
    best = lvm_pipeline.evaluate(EvaluateRequest(points=view["points"], grasps=grasps))
    mean = marginal.evaluate(EvaluateRequest(points=view["points"], grasps=grasps))
    assert np.all(mean.grasp_log_likelihood <= best.grasp_log_likelihood + 1e-9)


def test_evaluate_rejects_joints_outside_the_limits(lvm_pipeline, view):
    grasps = lvm_pipeline.generate(request(view, top_k=2)).grasps
    bad = GraspBatch(
        grasps.rotations, grasps.translations, grasps.joints + 10.0, "camera", grasps.joint_names
    )
    with pytest.raises(JointLimitError) as info:
        lvm_pipeline.evaluate(EvaluateRequest(points=view["points"], grasps=bad))
    assert info.value.field == "grasps.joints"


# ---------------------------------------------------------------------- uncertainty


def calibrated(pipeline, values, threshold=5.0):
    block = pipeline.manifest.uncertainty.model_copy(
        update={
            "placeholder": False,
            "percentiles": (1.0, 50.0, 99.0),
            "object_log_prob": tuple(values),
            "ood_threshold_percentile": threshold,
        }
    )
    manifest = pipeline.manifest.model_copy(update={"uncertainty": block})
    return GraspPipeline(manifest, pipeline.graphs, basis=pipeline.encoder.basis)


def test_uncalibrated_object_uncertainty_is_flagged(lvm_pipeline, view):
    result = lvm_pipeline.generate(request(view))
    assert isinstance(result.object, ObjectUncertaintyEstimate)
    assert not result.object.calibrated
    assert math.isnan(result.object.ood_percentile) and not result.object.out_of_distribution


def test_calibrated_object_uncertainty(lvm_pipeline, view):
    value = lvm_pipeline.generate(request(view)).object.prior_log_likelihood
    familiar = calibrated(lvm_pipeline, [value - 20, value - 10, value + 10]).generate(
        request(view)
    )
    assert familiar.object.calibrated and familiar.object.prior_log_likelihood == value
    assert 50.0 < familiar.object.ood_percentile < 99.0
    assert not familiar.object.out_of_distribution
    strange = calibrated(lvm_pipeline, [value + 1, value + 2, value + 3]).generate(request(view))
    assert strange.object.ood_percentile == 0.0 and strange.object.out_of_distribution


# ---------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("changes", "error", "field"),
    [
        ({"points": np.full((100, 3), np.nan, dtype=np.float32)}, InvalidPointCloud, "points"),
        ({"points": np.zeros((100, 2), dtype=np.float32)}, InvalidPointCloud, "points"),
        ({"points": np.zeros((3, 3), dtype=np.float32)}, InvalidPointCloud, "points"),
        ({"points": np.zeros((100_001, 3), dtype=np.float32)}, PayloadTooLarge, "points"),
        ({"frame_id": ""}, InvalidInput, "frame_id"),
        ({"num_samples": 0}, InvalidInput, "num_samples"),
        ({"num_samples": 301}, InvalidInput, "num_samples"),
        ({"num_samples": 10.0}, InvalidInput, "num_samples"),
        ({"top_k": 0}, InvalidInput, "top_k"),
        ({"top_k": 61}, InvalidInput, "top_k"),
        ({"epsilon": 1.5}, InvalidInput, "epsilon"),
        ({"epsilon": float("nan")}, InvalidInput, "epsilon"),
        ({"seed": -1}, InvalidInput, "seed"),
        (
            {"target_from_sensor": 2 * np.eye(4), "target_frame_id": "w"},
            InvalidInput,
            "target_from_sensor",
        ),
        ({"target_from_sensor": np.eye(4)}, InvalidInput, "target_frame_id"),
        ({"target_frame_id": "world"}, InvalidInput, "target_frame_id"),
        (
            {"scene": SceneSpec(support_plane_point=np.zeros(3))},
            InvalidInput,
            "scene.support_plane_normal",
        ),
        (
            {"scene": SceneSpec(support_plane_point=np.zeros(3), support_plane_normal=np.zeros(3))},
            InvalidInput,
            "scene.support_plane_normal",
        ),
        (
            {
                "scene": SceneSpec(
                    boxes=(ObstacleBoxSpec("b", np.array([1.0, -1.0, 1.0]), np.eye(4)),)
                )
            },
            InvalidInput,
            "scene.boxes[0]",
        ),
        ({"scene": "table"}, InvalidInput, "scene"),
        ({"collision_free_only": True}, InvalidInput, "collision_free_only"),
        ({"collision_free_only": "yes", "scene": SceneSpec()}, InvalidInput, "collision_free_only"),
    ],
)
def test_bad_requests_name_the_field(lvm_pipeline, view, changes, error, field):
    with pytest.raises(error) as info:
        lvm_pipeline.generate(request(view, **changes))
    assert info.value.field == field
    assert field.split(".")[0] in info.value.message


def test_uncentrable_cloud_is_rejected(lvm_pipeline):
    # all points on a 10 m line: no basis point within 0.1 m of the centred cloud
    points = np.zeros((200, 3), dtype=np.float32)
    points[:100, 0], points[100:, 0] = -5.0, 5.0
    with pytest.raises(InvalidPointCloud) as info:
        lvm_pipeline.generate(
            GenerateRequest(points=points, frame_id="camera", num_samples=5, top_k=1)
        )
    assert info.value.field == "points"


def test_bad_evaluate_requests(lvm_pipeline, view):
    grasps = lvm_pipeline.generate(request(view, top_k=2)).grasps
    with pytest.raises(InvalidInput) as info:
        lvm_pipeline.evaluate(EvaluateRequest(points=view["points"], grasps="grasps"))
    assert info.value.field == "grasps"
    with pytest.raises(InvalidPointCloud) as info:
        lvm_pipeline.evaluate(EvaluateRequest(points=np.zeros((2, 3)), grasps=grasps))
    assert info.value.field == "points"
    with pytest.raises(InvalidInput) as info:
        lvm_pipeline.evaluate(EvaluateRequest(points=view["points"], grasps=grasps[[]]))
    assert info.value.field == "grasps"


def test_concurrent_requests_match_sequential_ones(lvm_pipeline, view):
    """The data plane runs pipelines from a thread pool: results must not interfere."""
    from concurrent.futures import ThreadPoolExecutor

    seeds = [1, 2, 3, 4, 1, 2]
    sequential = [lvm_pipeline.generate(request(view, seed=s)).scores.score for s in seeds]
    with ThreadPoolExecutor(max_workers=3) as pool:
        parallel = list(
            pool.map(lambda s: lvm_pipeline.generate(request(view, seed=s)).scores.score, seeds)
        )
    for a, b in zip(sequential, parallel, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.fixture(scope="module")
def closing_pipelines(tiny_store, tmp_path_factory):
    """The tiny lvm as version 1 and as version 2 = its files with a closing check (at least
    one finger, no reach test), derived the way ``eval-sim closing`` derives them."""
    from service.runtime.model_store import ModelStore
    from tests.fixtures import LVM_NAME, add_closing_version, copy_store

    store = copy_store(tiny_store, tmp_path_factory.mktemp("closing") / "store")
    add_closing_version(store)
    registry = ModelStore(store, version_policy="all", max_samples=300)
    registry.load()
    return registry.get(LVM_NAME, "1")[1], registry.get(LVM_NAME, "2")[1]


def test_the_closing_check_reorders_the_checked_grasps_and_reports_them(closing_pipelines, view):
    from service.pipeline.closing import check_closing
    from service.pipeline.pipeline import collision_scene

    plain, closing = closing_pipelines
    point, normal = view["table"]
    scene = SceneSpec(support_plane_point=point, support_plane_normal=normal, use_cloud=True)
    ask = request(view, scene=scene, num_samples=200, top_k=200)
    before, after = plain.generate(ask), closing.generate(ask)
    assert before.closing is None and "closing" not in before.timings_ms
    check = after.closing
    assert check is not None and "closing" in after.timings_ms
    assert after.collision is not None and before.collision is not None
    # the same grasps, reordered: passing ones first, the score order kept within each group
    permutation = [
        int(np.flatnonzero(np.all(before.grasps.translations == t, axis=1))[0])
        for t in after.grasps.translations
    ]
    assert sorted(permutation) == list(range(len(before.grasps)))
    assert np.array_equal(after.collision.in_collision, before.collision.in_collision[permutation])
    passes = check.passes
    assert 0 < passes.sum() < len(passes), "the tiny model should give both kinds"
    assert not np.any(np.diff(passes.astype(int)) > 0)
    for group in (passes, ~passes):
        assert np.all(np.diff(after.scores.score[group]) <= 0)
    assert np.array_equal(check.checked, ~after.collision.in_collision)
    # what it reports is the check of the grasps it returns, in the request frame
    again = check_closing(
        after.grasps.as_matrices(),
        after.grasps.joints,
        after.collision.in_collision,
        collision_scene(scene, view["points"].astype(np.float64)),
        closing.closing_rule,
    )
    assert np.array_equal(again.touching, check.touching)
    # no cloud in the scene: nothing to check, the score order
    no_cloud = SceneSpec(support_plane_point=point, support_plane_normal=normal, use_cloud=False)
    plain_order = closing.generate(request(view, scene=no_cloud, num_samples=200, top_k=200))
    assert plain_order.closing is None
    assert np.all(np.diff(plain_order.scores.score) <= 0)


def test_evaluate_reports_the_closing_check_in_the_callers_order(closing_pipelines, view):
    plain, closing = closing_pipelines
    point, normal = view["table"]
    scene = SceneSpec(support_plane_point=point, support_plane_normal=normal, use_cloud=True)
    generated = closing.generate(request(view, scene=scene, num_samples=200, top_k=200))
    check = generated.closing
    assert check is not None and 0 < check.passes.sum() < len(check.passes)
    # reversed, the passing grasps (generate's first) come last: a reordering evaluate would
    # bring them back to the front
    order = np.arange(len(generated.grasps))[::-1]
    ask = EvaluateRequest(points=view["points"], grasps=generated.grasps[order], scene=scene)
    result = closing.evaluate(ask)
    got = result.closing
    assert got is not None and "closing" in result.timings_ms
    k = len(order)
    assert got.checked.shape == got.passes.shape == got.above_top_m.shape == (k,)
    assert got.touching.shape == (k, 5) and got.touching.dtype == bool
    assert got.rule == closing.closing_rule
    assert np.any(np.diff(got.passes.astype(int)) > 0), "the caller's order, not passes first"
    # the same check generate reported for the same grasps, in the order they were sent
    expected = check.take(order)
    for name in ("checked", "touching", "passes"):
        np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), err_msg=name)
    np.testing.assert_array_equal(np.isnan(got.above_top_m), ~got.checked)  # NaN: unchecked
    np.testing.assert_allclose(got.above_top_m, expected.above_top_m, rtol=0, atol=1e-12)
    assert result.collision is not None
    np.testing.assert_array_equal(got.checked, ~result.collision.in_collision)
    np.testing.assert_allclose(
        result.evaluator_success_prob, generated.scores.evaluator_success_prob[order], atol=1e-6
    )
    # nothing to report: no rule, no scene, or a scene without the cloud
    no_cloud = SceneSpec(support_plane_point=point, support_plane_normal=normal, use_cloud=False)
    for pipeline, spec in ((plain, scene), (closing, None), (closing, no_cloud)):
        other = pipeline.evaluate(dataclasses.replace(ask, scene=spec))
        assert other.closing is None and "closing" not in other.timings_ms


# ---------------------------------------------------------------------- back-off


def with_backoff(pipeline, step=0.005, most=0.03):
    from service.runtime.manifest import BackoffEntry

    ranking = pipeline.manifest.ranking.model_copy(
        update={"backoff": BackoffEntry(step_m=step, max_m=most)}
    )
    manifest = pipeline.manifest.model_copy(update={"ranking": ranking})
    return GraspPipeline(manifest, pipeline.graphs, basis=pipeline.encoder.basis)


def table_and_cloud(view):
    point, normal = view["table"]
    return SceneSpec(support_plane_point=point, support_plane_normal=normal, use_cloud=True)


def test_backoff_moves_only_colliding_grasps_along_their_approach_axis(lvm_pipeline, view):
    backing = with_backoff(lvm_pipeline)
    ask = request(view, scene=table_and_cloud(view), num_samples=80, top_k=80)
    plain, moved = lvm_pipeline.generate(ask), backing.generate(ask)
    assert plain.collision is not None and plain.collision.backoff_m is None
    assert moved.collision is not None and moved.collision.backoff_m is not None
    distance = moved.collision.backoff_m
    freed = distance > 0
    assert freed.any() and (~freed).any(), "the tiny model should give both kinds"
    # the same samples in the same order (no closing check): only the freed ones moved
    assert plain.collision.in_collision[freed].all()
    assert not moved.collision.in_collision[freed].any()
    assert all(moved.collision.contacts[i] == () for i in np.flatnonzero(freed))
    np.testing.assert_array_equal(
        moved.collision.in_collision[~freed], plain.collision.in_collision[~freed]
    )
    np.testing.assert_array_equal(moved.grasps.rotations, plain.grasps.rotations)
    np.testing.assert_array_equal(moved.grasps.joints, plain.grasps.joints)
    expected = plain.grasps.translations + distance[:, None] * plain.grasps.rotations[:, :, 2]
    np.testing.assert_allclose(moved.grasps.translations, expected, atol=1e-12)
    steps = distance[freed] / 0.005
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)
    assert distance.max() <= 0.03 + 1e-12
    # and the moved grasps are free in a fresh check of the served poses
    from service.pipeline.pipeline import check_collisions, collision_scene

    scene = collision_scene(ask.scene, np.asarray(view["points"], dtype=np.float64))
    again = check_collisions(moved.grasps, scene, report_links=False)
    np.testing.assert_array_equal(again.in_collision, moved.collision.in_collision)


def test_backoff_gives_collision_free_only_more_grasps(lvm_pipeline, view):
    backing = with_backoff(lvm_pipeline)
    ask = request(
        view, scene=table_and_cloud(view), num_samples=80, top_k=80, collision_free_only=True
    )
    plain, moved = lvm_pipeline.generate(ask), backing.generate(ask)
    assert moved.collision is not None and moved.collision.backoff_m is not None
    assert len(moved.grasps) > len(plain.grasps)
    assert not moved.collision.in_collision.any()
    assert (moved.collision.backoff_m > 0).any()


def test_backoff_needs_a_scene_and_leaves_evaluate_alone(lvm_pipeline, view):
    backing = with_backoff(lvm_pipeline)
    no_scene = backing.generate(request(view))
    np.testing.assert_array_equal(
        no_scene.grasps.translations, lvm_pipeline.generate(request(view)).grasps.translations
    )
    grasps = lvm_pipeline.generate(request(view, top_k=5)).grasps
    asked = EvaluateRequest(points=view["points"], grasps=grasps, scene=table_and_cloud(view))
    mine, theirs = backing.evaluate(asked), lvm_pipeline.evaluate(asked)
    assert mine.collision is not None and theirs.collision is not None
    np.testing.assert_array_equal(mine.collision.in_collision, theirs.collision.in_collision)
    assert mine.collision.backoff_m is None
