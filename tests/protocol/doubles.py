"""TEST DOUBLES for the protocol tests: a numpy pipeline and a static registry.

Neither is a model: :class:`DeterministicPipeline` draws plausible grasps with seeded numpy
math (palms on a sphere around the cloud's centroid, facing it; joints inside the hand's
limits) and validates its inputs like the real pipeline (``service.validation``). It lets the
lifecycle and overload tests use a pipeline whose ``generate`` sleeps for as long as they
need, which the real runtime cannot be made to do. Used only under ``tests/``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from service.errors import ModelNotFound, ModelNotReady
from service.geometry.grasps import GraspBatch
from service.geometry.rotations import check_transform
from service.hand.joints import JOINT_NAMES_15, LOWER_15, UPPER_15
from service.types import (
    CollisionFlags,
    EvaluateRequest,
    EvaluateResult,
    GenerateRequest,
    GenerateResult,
    GraspPipelineProtocol,
    GraspScores,
    ModelInfo,
    ObjectUncertainty,
    SceneSpec,
)
from service.validation import as_points

DOUBLE_MODEL = "ffhflow-double"


def _look_at(approach: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations whose z axis is ``approach`` (unit, (N, 3))."""
    z = approach / np.linalg.norm(approach, axis=1, keepdims=True)
    helper = np.where(np.abs(z[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)


def _collisions(
    scene: SceneSpec | None, positions: np.ndarray, points: np.ndarray
) -> CollisionFlags | None:
    if scene is None:
        return None
    contacts: list[tuple[tuple[str, str], ...]] = []
    for position in positions:
        hits: list[tuple[str, str]] = []
        if scene.support_plane_point is not None and scene.support_plane_normal is not None:
            height = float(np.dot(position - scene.support_plane_point, scene.support_plane_normal))
            if height < 0.02:
                hits.append(("palm_link", "support_plane"))
        for box in scene.boxes:
            local = np.linalg.inv(box.pose) @ np.append(position, 1.0)
            if np.all(np.abs(local[:3]) <= box.half_extents + 0.01):
                hits.append(("palm_link", box.name))
        if scene.use_cloud and np.min(np.linalg.norm(points - position, axis=1)) < 0.005:
            hits.append(("palm_link", "cloud"))
        contacts.append(tuple(hits))
    return CollisionFlags(
        in_collision=np.array([bool(c) for c in contacts], dtype=bool), contacts=tuple(contacts)
    )


class DeterministicPipeline(GraspPipelineProtocol):
    """TEST DOUBLE of ``GraspPipelineProtocol``: seeded numpy grasps, no model.

    Arguments:
        name: Model name reported in results.
        version: Model version.
        epsilon: Default ranking weight.
        delay_s: Seconds ``generate`` / ``evaluate`` sleep first (overload and drain tests).
    """

    def __init__(
        self,
        name: str = DOUBLE_MODEL,
        version: str = "1",
        *,
        epsilon: float = 0.5,
        delay_s: float = 0.0,
    ) -> None:
        self.name, self.version, self.epsilon, self.delay_s = name, version, epsilon, delay_s
        self.calls = 0

    def _object(self, points: np.ndarray) -> ObjectUncertainty:
        spread = float(np.mean(np.linalg.norm(points - points.mean(axis=0), axis=1)))
        log_likelihood = -100.0 * abs(spread - 0.04)
        return ObjectUncertainty(
            prior_log_likelihood=log_likelihood,
            ood_percentile=float(np.clip(100.0 + log_likelihood * 10.0, 0.0, 100.0)),
            out_of_distribution=log_likelihood < -5.0,
        )

    def generate(self, request: GenerateRequest) -> GenerateResult:
        self.calls += 1
        if self.delay_s:
            time.sleep(self.delay_s)
        started = time.perf_counter()
        points = as_points(request.points)
        rng = np.random.default_rng(request.seed)
        n = request.num_samples
        centroid = points.mean(axis=0)
        directions = rng.standard_normal((n, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        radius = float(np.max(np.linalg.norm(points - centroid, axis=1))) + 0.08
        positions = centroid + radius * directions
        rotations = _look_at(-directions)
        joints = LOWER_15 + (UPPER_15 - LOWER_15) * rng.uniform(0.1, 0.4, size=(n, 15))
        success = 1.0 / (1.0 + np.exp(-rng.normal(size=n)))
        log_likelihood = rng.normal(-5.0, 2.0, size=n)
        span = float(log_likelihood.max() - log_likelihood.min())
        view = (log_likelihood - log_likelihood.min()) / span if span > 0 else np.ones(n)
        epsilon = self.epsilon if request.epsilon is None else request.epsilon
        score = epsilon * success + (1.0 - epsilon) * view
        order = np.argsort(-score, kind="stable")
        if not request.collision_free_only:
            order = order[: request.top_k]
        collision = _collisions(request.scene, positions[order], points)
        if request.collision_free_only and collision is not None:
            keep = np.flatnonzero(~collision.in_collision)[: request.top_k]
            order = order[keep]
            collision = CollisionFlags(
                in_collision=collision.in_collision[keep],
                contacts=tuple(collision.contacts[i] for i in keep),
            )
        grasps = GraspBatch(rotations[order], positions[order], joints[order], request.frame_id)
        if request.target_from_sensor is not None:
            assert request.target_frame_id is not None
            grasps = grasps.transformed(
                check_transform(request.target_from_sensor, name="T_target_from_sensor"),
                frame_id=request.target_frame_id,
            )
        elapsed = (time.perf_counter() - started) * 1000.0
        return GenerateResult(
            model=self.name,
            version=self.version,
            epsilon=epsilon,
            grasps=grasps,
            scores=GraspScores(
                evaluator_success_prob=success[order],
                grasp_log_likelihood=log_likelihood[order],
                view_certainty=view[order],
                score=score[order],
            ),
            collision=collision,
            object=self._object(points),
            timings_ms={"bps": elapsed / 3, "grasp_flow": elapsed / 3, "rank": elapsed / 3},
        )

    def evaluate(self, request: EvaluateRequest) -> EvaluateResult:
        self.calls += 1
        if self.delay_s:
            time.sleep(self.delay_s)
        points = as_points(request.points)
        distance = np.linalg.norm(request.grasps.translations - points.mean(axis=0), axis=1)
        return EvaluateResult(
            model=self.name,
            version=self.version,
            evaluator_success_prob=np.exp(-distance),
            grasp_log_likelihood=-distance * 10.0,
            collision=_collisions(request.scene, request.grasps.translations, points),
            object=self._object(points),
            timings_ms={"evaluate": 0.1},
        )


@dataclass
class _Entry:
    info: ModelInfo
    pipeline: GraspPipelineProtocol


class StaticRegistry:
    """TEST DOUBLE of ``ModelRegistryProtocol``: fixed pipelines, optional slow load.

    Arguments:
        pipelines: The served pipelines (the first is the default model).
        load_delay_s: Seconds ``load()`` takes (readiness tests).
    """

    def __init__(
        self, pipelines: list[DeterministicPipeline], *, load_delay_s: float = 0.0
    ) -> None:
        self._entries = {
            (p.name, p.version): _Entry(
                ModelInfo(
                    name=p.name,
                    version=p.version,
                    kind="test-double",
                    ready=False,
                    hand="dlr-hit-ii",
                    grasp_frame="palm_link",
                    joint_names=JOINT_NAMES_15,
                    epsilon=p.epsilon,
                    max_samples=1000,
                ),
                p,
            )
            for p in pipelines
        }
        self._default = pipelines[0].name
        self._loaded = False
        self.load_delay_s = load_delay_s

    def load(self) -> None:
        time.sleep(self.load_delay_s)
        self._loaded = True

    @property
    def ready(self) -> bool:
        return self._loaded

    def models(self) -> list[ModelInfo]:
        return [self._info(e) for e in self._entries.values()]

    def _info(self, entry: _Entry) -> ModelInfo:
        info = entry.info
        return ModelInfo(**{**info.__dict__, "ready": self._loaded})

    def get(self, name: str | None, version: str | None) -> tuple[ModelInfo, GraspPipelineProtocol]:
        wanted = name or self._default
        versions = sorted((v for n, v in self._entries if n == wanted), key=int)
        if not versions:
            raise ModelNotFound(f"model: no model named {wanted!r}", field="model")
        chosen = version or versions[-1]
        if chosen not in versions:
            raise ModelNotFound(f"version: {wanted!r} has no version {chosen!r}", field="version")
        entry = self._entries[(wanted, chosen)]
        if not self._loaded:
            raise ModelNotReady("model store: not loaded yet", field="model")
        return self._info(entry), entry.pipeline
