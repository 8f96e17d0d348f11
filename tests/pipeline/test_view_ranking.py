"""The view ranker's features and order (service.pipeline.view_ranking), on a known scene."""

from __future__ import annotations

import numpy as np
import pytest

from service.hand.kinematics import collision_shape_poses
from service.hand.urdf import collision_shapes
from service.pipeline.closing import GRASP_CENTRE_PALM, ClosingRule, check_closing
from service.pipeline.collision import CollisionScene, SupportPlane, check_collisions
from service.pipeline.view_ranking import (
    CLEARANCE_CAP_M,
    FEATURE_NAMES,
    FEATURE_SETS,
    GEOMETRY_FEATURES,
    GRID_CELLS,
    LOCAL_FEATURES,
    NEAR_CENTRE_M,
    REGION_HIGH,
    REGION_LOW,
    UNTOUCHED_CLOSURE_RAD,
    check_view_features,
    feature_set,
    geometry_features,
    local_features,
    ranked_order,
    view_features,
)

TABLE_Y = 0.6
"""[m] the table plane in the camera frame: y = 0.6 (optical y points down)."""


def _box_cloud() -> np.ndarray:
    """Points on the faces of a 6 x 8 x 6 cm box standing on the table, 0.5 m ahead."""
    rng = np.random.default_rng(0)
    low, high = np.array([-0.03, TABLE_Y - 0.08, 0.47]), np.array([0.03, TABLE_Y, 0.53])
    points = rng.uniform(low, high, size=(3000, 3))
    axis = rng.integers(0, 3, size=len(points))
    side = rng.integers(0, 2, size=len(points))
    points[np.arange(len(points)), axis] = np.where(side, high[axis], low[axis])
    return points


def _scene() -> CollisionScene:
    up = np.array([0.0, -1.0, 0.0])
    return CollisionScene(cloud=_box_cloud(), plane=SupportPlane(normal=up, offset=-TABLE_Y))


def _top_down(height_above_top: float) -> np.ndarray:
    """A palm pose whose approach axis (palm_link -z) points down the table's normal, with
    the grasp centre over the box's centre, ``height_above_top`` above its top face."""
    rotation = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    # palm -z -> camera +y (down); palm +x -> camera +x
    assert np.allclose(rotation @ np.array([0.0, 0.0, -1.0]), [0.0, 1.0, 0.0])
    centre = np.array([0.0, TABLE_Y - 0.08 - height_above_top, 0.5])
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = centre - rotation @ GRASP_CENTRE_PALM
    return pose


def test_geometry_features_of_a_top_down_grasp():
    scene = _scene()
    poses = np.stack([_top_down(0.0), _top_down(0.05)])
    closure = np.array([[0.3, np.inf, np.inf, 0.5, np.inf]] * 2)
    features = geometry_features(poses, closure, scene)
    assert features.shape == (2, len(GEOMETRY_FEATURES))
    column = {name: features[:, i] for i, name in enumerate(GEOMETRY_FEATURES)}
    assert np.array_equal(column["closure_0"], [0.3, 0.3])
    assert np.array_equal(column["closure_1"], [UNTOUCHED_CLOSURE_RAD] * 2)
    assert np.array_equal(column["touch_3"], [1.0, 1.0])
    assert np.array_equal(column["touch_4"], [0.0, 0.0])
    np.testing.assert_allclose(column["above_top"], [0.0, 0.05], atol=1e-9)
    np.testing.assert_allclose(column["approach_up"], [-1.0, -1.0], atol=1e-9)  # down
    np.testing.assert_allclose(column["fingers_up"], [0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(column["centre_offset"], [0.0, 0.0], atol=3e-3)
    # centred over the box: the top face lies in the swept region, and near the centre only
    # for the low grasp (its centre is on the top face; the high one's is 5 cm above it)
    assert np.all(column["in_region"] > 0.05)
    assert column["near_centre"][0] > 0.0 and column["near_centre"][1] == 0.0
    assert NEAR_CENTRE_M < 0.05
    # the centre's height within the cloud's height range: the top (1) and above it
    np.testing.assert_allclose(column["centre_height"], [1.0, 1.0 + 0.05 / 0.08], atol=1e-6)


def test_geometry_features_need_a_cloud():
    with pytest.raises(ValueError, match="cloud"):
        geometry_features(np.eye(4)[None], np.full((1, 5), np.inf), CollisionScene())


def test_view_features_add_view_relative_scores():
    geometry = np.zeros((3, len(GEOMETRY_FEATURES)))
    features = view_features(
        geometry,
        np.array([0.5, 0.9, 0.1]),
        np.array([1.0, 2.0, 3.0]),
        np.array([True, False, True]),
    )
    assert features.shape == (3, len(FEATURE_NAMES)) and features.dtype == np.float32
    column = {name: features[:, i] for i, name in enumerate(FEATURE_NAMES)}
    np.testing.assert_allclose(
        column["evaluator_logit"], [0.0, np.log(9.0), -np.log(9.0)], rtol=1e-5
    )
    np.testing.assert_allclose(column["evaluator_logit_z"].mean(), 0.0, atol=1e-6)
    np.testing.assert_allclose(column["grasp_ll_z"], [-1.2247, 0.0, 1.2247], atol=1e-3)
    assert np.array_equal(column["closing_rule"], [1.0, 0.0, 1.0])


def test_check_view_features_take_the_checked_grasps_of_a_closing_check():
    scene = _scene()
    poses = np.stack([_top_down(0.0), _top_down(0.05), _top_down(0.0)])
    joints = np.zeros((3, 15))
    check = check_closing(poses, joints, np.array([False, False, True]), scene, ClosingRule(0))
    prob, log_pg = np.array([0.2, 0.4, 0.6]), np.array([0.0, 1.0, 2.0])
    features = check_view_features(check, poses, joints, scene, prob, log_pg)
    assert features.shape == (2, len(FEATURE_NAMES))
    direct = geometry_features(poses[:2], check.closure_rad[:2], scene)
    np.testing.assert_allclose(features[:, : len(GEOMETRY_FEATURES)], direct, rtol=1e-6)
    second = check_view_features(check, poses, joints, scene, prob, log_pg, version=2)
    assert second.shape == (2, len(FEATURE_SETS[2]))
    np.testing.assert_array_equal(second[:, : len(FEATURE_NAMES)], features)
    np.testing.assert_allclose(
        second[:, len(FEATURE_NAMES) :], local_features(poses[:2], joints[:2], scene), rtol=1e-6
    )
    third = check_view_features(
        check, poses, joints, scene, prob, log_pg, version=3, backoff_m=np.array([0.01, 0, 0.02])
    )
    assert third.shape == (2, len(FEATURE_SETS[3]))
    np.testing.assert_array_equal(third[:, :-1], second)
    np.testing.assert_allclose(third[:, -1], [0.01, 0.0])  # the checked grasps' back-offs
    unmoved = check_view_features(check, poses, joints, scene, prob, log_pg, version=3)
    np.testing.assert_array_equal(unmoved[:, -1], [0.0, 0.0])  # no back-off: nothing moved
    with pytest.raises(ValueError, match="feature set"):
        check_view_features(check, poses, joints, scene, prob, log_pg, version=9)


def test_local_features_measure_the_clearance_and_fill_the_grid():
    scene = _scene()
    far = _top_down(0.0)
    far[:3, 3] += [0.0, -1.0, 0.0]  # 1 m above the table: nothing near
    poses = np.stack([_top_down(0.0), _top_down(0.03), far])
    joints = np.zeros((3, 15))
    local = local_features(poses, joints, scene)
    assert local.shape == (3, len(LOCAL_FEATURES)) == (3, 2 + GRID_CELLS**3)
    column = {name: local[:, i] for i, name in enumerate(LOCAL_FEATURES)}
    # the clearance is the collision check's distance to the cloud alone, capped
    shapes = collision_shape_poses(poses, joints)
    exact = check_collisions(
        collision_shapes(), shapes, scene.cloud_only(), report_links=False,
        compute_distance=True, distance_cap=CLEARANCE_CAP_M,
    ).min_distance  # fmt: skip
    np.testing.assert_allclose(column["clearance"], exact)
    assert column["clearance"][2] == CLEARANCE_CAP_M
    assert column["clearance"][1] > column["clearance"][0]  # the higher hand is further
    np.testing.assert_allclose(column["log_clearance"], np.log(np.maximum(exact, 0) + 1e-4))
    # the cells split the grasp region: their shares add up to the region's share
    grid = local[:, 2:]
    in_region = geometry_features(poses, np.full((3, 5), np.inf), scene)[
        :, GEOMETRY_FEATURES.index("in_region")
    ]
    np.testing.assert_allclose(grid.sum(axis=1), in_region, atol=1.0 / len(scene.cloud))
    assert grid[0].sum() > 0.05 and np.all(grid[2] == 0.0)
    # each cell's share, counted directly: the cloud in palm_link, binned (x, then y, then z)
    bounds = zip(REGION_LOW, REGION_HIGH, strict=True)
    edges = [np.linspace(low, high, GRID_CELLS + 1) for low, high in bounds]
    for pose, row in zip(poses, grid, strict=True):
        palm = (np.linalg.inv(pose) @ np.c_[scene.cloud, np.ones(len(scene.cloud))].T)[:3].T
        counts, _ = np.histogramdd(palm, bins=edges)
        np.testing.assert_allclose(row, counts.ravel() / len(scene.cloud), atol=1e-12)
    with pytest.raises(ValueError, match="cloud"):
        local_features(poses, joints, CollisionScene())


def test_feature_sets_are_versioned():
    assert feature_set(FEATURE_NAMES) == 1 and feature_set(list(FEATURE_SETS[2])) == 2
    assert feature_set(FEATURE_SETS[3]) == 3 and FEATURE_SETS[3][-1] == "backoff_m"
    assert FEATURE_SETS[2][: len(FEATURE_NAMES)] == FEATURE_NAMES
    assert FEATURE_SETS[3][: len(FEATURE_SETS[2])] == FEATURE_SETS[2]
    assert feature_set(FEATURE_NAMES[:-1]) is None


def test_ranked_order_puts_the_checked_grasps_first_by_score():
    checked = np.array([False, True, True, False, True])
    order = ranked_order(checked, np.array([0.1, 0.9, 0.1]))  # scores of positions 1, 2, 4
    assert order.tolist() == [2, 1, 4, 0, 3]  # ties keep their order; unchecked after
    assert ranked_order(np.zeros(3, bool), np.zeros(0)).tolist() == [0, 1, 2]
