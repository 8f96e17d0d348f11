"""View ranking: a learned order of the collision-free grasps of one view.

The evaluator scores a grasp from the cloud's BPS code and the palm pose; it does not see
how the fingers would close on the observed points, and among the samples of one view it
finds the lifting ones poorly (``docs/evaluation.md``, "Is it the ranking?"). The view ranker
is a small network (an exported graph, ``view_ranker``) over per-grasp features that are
all computed from the request itself:

- the closing check's closure angle and contact of each finger, and the grasp centre's
  height above the observed top (:mod:`service.pipeline.closing`);
- how much of the observed cloud lies in the region the closing fingers sweep, and where
  (in ``palm_link``);
- the approach direction against the support plane's normal and the viewing ray, the finger
  direction against the normal, the grasp centre's horizontal offset from the cloud's
  centroid and its height within the cloud's height range;
- the evaluator's logit, and the evaluator logit and Grasp Flow log-density as z-scores
  over the view's checked grasps (a view-relative rank signal), and the closing rule's
  verdict;
- in feature sets 2 and 3 (:data:`LOCAL_FEATURES`): the open hand's clearance to the observed
  cloud and how the cloud fills a 3 x 3 x 3 grid of the grasp region (finer than the region's
  mean point);
- in feature set 3 (:data:`BACKOFF_FEATURES`): how far the back-off moved the grasp
  (:mod:`service.pipeline.backoff`; its evaluator score is the unmoved sample's).

Feature sets are versioned (:data:`FEATURE_SETS`): a ranker's manifest lists the names it
was fitted on, and the server computes whichever known set that is.

It was fitted on labelled samples of *train* objects only (``service.training.view_ranker``)
with a within-view softmax loss: what counts is which grasp of a view comes first. The
checked grasps are served in its order, ahead of the others (which are in collision).

Frames: the grasps, the cloud and the support plane in one frame (the request frame); the
camera at its origin (the request's points are in the camera optical frame).
"""

from __future__ import annotations

import numpy as np

from service.hand.kinematics import APPROACH_AXIS, collision_shape_poses
from service.hand.urdf import collision_shapes
from service.pipeline.closing import GRASP_CENTRE_PALM, ClosingCheck, grasp_centres
from service.pipeline.collision import CollisionScene, check_collisions
from service.typed import Float32Array, Float64Array

VIEW_RANKER_GRAPH = "view_ranker"
"""Name of the graph (features (batch, F) float32 -> score (batch,) float32)."""

REGION_LOW: Float64Array = np.array([0.0, -0.06, -0.09])
REGION_HIGH: Float64Array = np.array([0.15, 0.06, 0.0])
"""[m] in ``palm_link``: the box the closing fingers sweep (0 to 15 cm along the fingers,
6 cm to either side, up to 9 cm out on the palm's inner side)."""

NEAR_CENTRE_M = 0.025
"""[m] radius around :data:`GRASP_CENTRE_PALM` for the ``near_centre`` share."""

UNTOUCHED_CLOSURE_RAD = 2.0
"""[rad] closure angle reported for a finger that touches nothing (beyond the 1.6 rad sweep)."""

GEOMETRY_FEATURES: tuple[str, ...] = (
    *(f"closure_{finger}" for finger in range(5)),
    *(f"touch_{finger}" for finger in range(5)),
    "above_top",
    "in_region",
    "near_centre",
    "region_x",
    "region_y",
    "region_z",
    "approach_up",
    "approach_view",
    "fingers_up",
    "centre_offset",
    "centre_height",
)
SCORE_FEATURES: tuple[str, ...] = (
    "evaluator_logit",
    "evaluator_logit_z",
    "grasp_ll_z",
    "closing_rule",
)
CLEARANCE_CAP_M = 0.1
"""[m] clearances above this are reported as this (the distance query stays local)."""

GRID_CELLS = 3
"""Cells per axis of the grasp region's occupancy grid (:data:`REGION_LOW` to
:data:`REGION_HIGH`)."""

LOCAL_FEATURES: tuple[str, ...] = (
    "clearance",
    "log_clearance",
    *(
        f"cell_{i}{j}{k}"
        for i in range(GRID_CELLS)
        for j in range(GRID_CELLS)
        for k in range(GRID_CELLS)
    ),
)
BACKOFF_FEATURES: tuple[str, ...] = ("backoff_m",)
"""[m] the grasp's back-off (0 for a grasp served where the model put it)."""

FEATURE_SETS: dict[int, tuple[str, ...]] = {
    1: GEOMETRY_FEATURES + SCORE_FEATURES,
    2: GEOMETRY_FEATURES + SCORE_FEATURES + LOCAL_FEATURES,
    3: GEOMETRY_FEATURES + SCORE_FEATURES + LOCAL_FEATURES + BACKOFF_FEATURES,
}
"""The view ranker's inputs by feature-set version, in column order (a manifest's
``ranking.view_ranker.features`` must equal one of them). Set 1 is lvm/9's and cVAE/4's,
set 2 lvm/11's and cVAE/6's, set 3 adds the back-off."""

FEATURE_NAMES: tuple[str, ...] = FEATURE_SETS[1]
"""Feature set 1 (kept as the name older code and manifests use)."""


def feature_names(version: int) -> tuple[str, ...]:
    """The column names of feature set ``version``.

    Raises:
        ValueError: The server has no such feature set.
    """
    names = FEATURE_SETS.get(version)
    if names is None:
        raise ValueError(f"version: no feature set {version!r} (known: {sorted(FEATURE_SETS)})")
    return names


def feature_set(names: tuple[str, ...] | list[str]) -> int | None:
    """The version of the feature set ``names`` lists, or None when the server has none."""
    for version, known in FEATURE_SETS.items():
        if tuple(names) == known:
            return version
    return None


_UP_IN_CAMERA = np.array([0.0, -1.0, 0.0])


def _cloud_in_palms(
    cloud: Float64Array, rotations: Float64Array, translations: Float64Array
) -> list[Float64Array]:
    """The cloud (P, 3) in each of K palm frames, one (P, K) array per palm axis:
    R_k^T (p - t_k), as three matrix products (much faster than a (K, P, 3) batched product)."""
    palm_translations = np.einsum("kji,kj->ki", rotations, translations)  # R_k^T t_k, (K, 3)
    return [cloud @ rotations[:, :, i].T - palm_translations[:, i] for i in range(3)]


def geometry_features(
    palm_poses: Float64Array, closure_rad: Float64Array, scene: CollisionScene
) -> Float64Array:
    """(K, 21) :data:`GEOMETRY_FEATURES` of K grasps.

    Arguments:
        palm_poses: (K, 4, 4) ``palm_link`` poses [m] in the scene's frame.
        closure_rad: (K, 5) [rad] the closing check's closure at contact (inf = no touch).
        scene: The request's scene; needs a cloud. Without a support plane "up" is the
            camera's -y (the optical frame's up).
    """
    cloud = scene.cloud
    if cloud is None:
        raise ValueError("geometry_features needs a scene with a cloud")
    rotations, translations = palm_poses[:, :3, :3], palm_poses[:, :3, 3]
    touching = np.isfinite(closure_rad)
    closure = np.where(touching, closure_rad, UNTOUCHED_CLOSURE_RAD)
    up = _UP_IN_CAMERA if scene.plane is None else scene.plane.normal
    up = up / np.linalg.norm(up)
    heights = cloud @ up
    centres = grasp_centres(rotations, translations)
    above = centres @ up - heights.max()
    axes = _cloud_in_palms(cloud, rotations, translations)
    inside = np.ones(axes[0].shape, dtype=bool)
    for axis, low, high in zip(axes, REGION_LOW, REGION_HIGH, strict=True):
        inside &= (axis >= low) & (axis <= high)
    counts = inside.sum(axis=0)
    mean_inside = np.column_stack(
        [
            np.where(counts > 0, (axis * inside).sum(axis=0) / np.maximum(counts, 1), 0.0) - centre
            for axis, centre in zip(axes, GRASP_CENTRE_PALM, strict=True)
        ]
    )
    squared = sum(
        (axis - centre) ** 2 for axis, centre in zip(axes, GRASP_CENTRE_PALM, strict=True)
    )
    near = (np.asarray(squared) < NEAR_CENTRE_M**2).sum(axis=0)
    approach = rotations @ APPROACH_AXIS
    fingers = rotations[:, :, 0]
    centroid = cloud.mean(axis=0)
    view = centroid / np.linalg.norm(centroid)
    offset = centres - centroid
    horizontal = np.linalg.norm(offset - (offset @ up)[:, None] * up, axis=1)
    span = max(float(heights.max() - heights.min()), 1e-3)
    features: Float64Array = np.column_stack(
        [
            closure,
            touching.astype(float),
            above,
            counts / len(cloud),
            near / len(cloud),
            mean_inside,
            approach @ up,
            approach @ view,
            fingers @ up,
            horizontal,
            (centres @ up - heights.min()) / span,
        ]
    )
    return features


def local_features(
    palm_poses: Float64Array, joints: Float64Array, scene: CollisionScene
) -> Float64Array:
    """(K, 29) :data:`LOCAL_FEATURES` of K grasps.

    Arguments:
        palm_poses: (K, 4, 4) ``palm_link`` poses [m] in the scene's frame.
        joints: (K, 15) [rad] the grasps' pre-shape joint values (the hand as placed), in
            :data:`~service.hand.joints.JOINT_NAMES_15` order.
        scene: The request's scene; needs a cloud.

    Returns:
        Per grasp: the smallest distance [m] of the placed hand's collision shapes to the
        cloud (minus the cloud radius, capped at :data:`CLEARANCE_CAP_M`; the exact numpy
        distance of :func:`~service.pipeline.collision.check_collisions`, about 0.3 ms per
        grasp), its log, and the share of the cloud's points in each cell of the grasp
        region, cells ordered x (along the fingers), then y, then z (``palm_link``).
    """
    cloud = scene.cloud
    if cloud is None:
        raise ValueError("local_features needs a scene with a cloud")
    shape_poses = collision_shape_poses(palm_poses, joints)
    result = check_collisions(
        collision_shapes(), shape_poses, scene.cloud_only(), report_links=False,
        compute_distance=True, distance_cap=CLEARANCE_CAP_M,
    )  # fmt: skip
    assert result.min_distance is not None
    clearance = np.asarray(result.min_distance, dtype=np.float64)
    axes = _cloud_in_palms(cloud, palm_poses[:, :3, :3], palm_poses[:, :3, 3])
    cells = [
        np.floor((axis - low) / (high - low) * GRID_CELLS).astype(np.int64)
        for axis, low, high in zip(axes, REGION_LOW, REGION_HIGH, strict=True)
    ]  # (P, K) cell index per axis
    inside = np.all([(c >= 0) & (c < GRID_CELLS) for c in cells], axis=0)
    flat = (cells[0] * GRID_CELLS + cells[1]) * GRID_CELLS + cells[2]
    points, grasps = np.nonzero(inside)
    grid = np.zeros((len(palm_poses), GRID_CELLS**3))
    np.add.at(grid, (grasps, flat[points, grasps]), 1.0)
    features: Float64Array = np.column_stack(
        [clearance, np.log(np.maximum(clearance, 0.0) + 1e-4), grid / len(cloud)]
    )
    return features


def _z(values: Float64Array) -> Float64Array:
    z: Float64Array = (values - values.mean()) / (values.std() + 1e-6)
    return z


def view_features(
    geometry: Float64Array,
    evaluator_prob: Float64Array,
    grasp_log_prob: Float64Array,
    passes: np.ndarray,
    local: Float64Array | None = None,
    backoff_m: Float64Array | None = None,
) -> Float32Array:
    """(K, F) float32 features of one view's K checked grasps: feature set 1, set 2 with
    ``local``, set 3 with ``local`` and ``backoff_m``.

    Arguments:
        geometry: (K, 21) :func:`geometry_features`.
        evaluator_prob: (K,) the evaluator's p(success).
        grasp_log_prob: (K,) Grasp Flow log-density (z-scored over the K).
        passes: (K,) bool, the closing rule's verdict.
        local: (K, 29) :func:`local_features`, appended (feature set 2).
        backoff_m: (K,) [m] the grasps' back-offs, appended after ``local`` (feature set 3).
    """
    prob = np.clip(np.asarray(evaluator_prob, dtype=np.float64), 1e-4, 1.0 - 1e-4)
    logit = np.log(prob / (1.0 - prob))
    log_pg = np.nan_to_num(np.asarray(grasp_log_prob, dtype=np.float64), nan=0.0)
    columns = [geometry, logit, _z(logit), _z(log_pg), np.asarray(passes, dtype=np.float64)]
    if local is not None:
        columns.append(local)
    if backoff_m is not None:
        columns.append(np.asarray(backoff_m, dtype=np.float64))
    out: Float32Array = np.column_stack(columns).astype(np.float32)
    return out


def check_view_features(
    check: ClosingCheck,
    palm_poses: Float64Array,
    joints: Float64Array,
    scene: CollisionScene,
    evaluator_prob: Float64Array,
    grasp_log_prob: Float64Array,
    version: int = 1,
    backoff_m: Float64Array | None = None,
) -> Float32Array:
    """(C, F) features of feature set ``version`` of the C grasps the closing check checked
    (in their order); ``joints`` (K, 15) [rad], in ``JOINT_NAMES_15`` order, are read by sets 2
    and 3, ``backoff_m`` (K,) [m] by set 3 (None: nothing was backed off, all 0)."""
    feature_names(version)  # a known set
    rows = np.flatnonzero(check.checked)
    geometry = geometry_features(palm_poses[rows], check.closure_rad[rows], scene)
    local = local_features(palm_poses[rows], joints[rows], scene) if version >= 2 else None
    moved = None
    if version >= 3:
        moved = np.zeros(len(rows)) if backoff_m is None else np.asarray(backoff_m)[rows]
    return view_features(
        geometry, evaluator_prob[rows], grasp_log_prob[rows], check.passes[rows], local, moved
    )


def ranked_order(checked: np.ndarray, scores: Float64Array) -> np.ndarray:
    """Positions of K grasps: the checked ones by ``scores`` (C,), highest first (ties in
    their given order), then the others in their given order."""
    rows = np.flatnonzero(checked)
    first = rows[np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")]
    order: np.ndarray = np.concatenate([first, np.flatnonzero(~np.asarray(checked))])
    return order
