"""The protocol-neutral data plane: one object both transports call (engineering guide, 2).

It owns model lookup, readiness, request ids, authentication, admission (a bounded number of
requests in flight), request validation at the boundary, metrics and the thread pool that
runs the synchronous pipeline off the event loop (guidelines 10-12). REST routes and the gRPC
servicer only parse, call one coroutine here, and encode; both therefore return the same
grasps for the same request and seed.

Everything here speaks domain types (``service.types``) and raises ``service.errors``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import math
import re
import threading
import time
import uuid
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextvars import ContextVar
from dataclasses import dataclass, field, replace
from typing import Any, Protocol, TypeVar

import numpy as np
from pydantic import ValidationError

from service.config import ServiceSettings
from service.errors import (
    DependencyMissing,
    GraspServiceError,
    InvalidInput,
    InvalidPointCloud,
    JobNotFound,
    ModelNotFound,
    ModelNotReady,
    Overloaded,
    PayloadTooLarge,
    Unauthorized,
)
from service.geometry.clouds import voxel_downsample
from service.geometry.grasps import GraspBatch
from service.geometry.rotations import check_transform, quaternion_to_matrix
from service.hand.joints import JOINT_NAMES_15, expand_15_to_20, reorder_joints
from service.protocol.metrics import ServiceMetrics
from service.sim.messages import (
    JOB_ID_PATTERN,
    GraspSet,
    ObjectRef,
    SimJob,
    SimResult,
    error_from_validation,
)
from service.typed import Float32Array, Float64Array
from service.types import (
    EvaluateRequest,
    EvaluateResult,
    GenerateRequest,
    GenerateResult,
    GraspPipelineProtocol,
    ModelInfo,
    ModelRegistryProtocol,
    SceneSpec,
)
from service.validation import as_finite_array

LOG = logging.getLogger("service.protocol")

REQUEST_ID: ContextVar[str] = ContextVar("ffhflow_request_id", default="-")
"""The request id of the request being served (read by the JSON log formatter)."""

REQUEST_ID_PATTERN = re.compile(r"^[A-Za-z0-9._:\-]{1,128}$")
"""Client-supplied request ids we echo; anything else is replaced by a fresh id."""

MAX_SEED = 2**63 - 1
"""Largest accepted ``seed`` (fits numpy's and protobuf's 64-bit integers)."""

SERVER_NAME = "ffhflow-service"
"""Server name reported by ``GET /v2`` (OIP server metadata)."""

INPUT_FRAME = (
    "points in a camera optical frame (x right, y down, z forward) named by frame_id; "
    "the server centres the cloud and restores the centroid"
)
"""The frame convention the models were trained in (serving conventions section 8)."""

SCORE_DEFINITIONS: dict[str, str] = {
    "evaluator_success_prob": "evaluator p(success) in [0, 1]; higher is better",
    "grasp_log_likelihood": "Grasp Flow log-density; higher = less view uncertainty",
    "view_certainty": "min-max of grasp_log_likelihood over the request's samples, [0, 1]",
    "score": "epsilon * evaluator_success_prob + (1 - epsilon) * view_certainty; ranks grasps",
    "view_rank": "view ranker score; higher = served first among the collision-free grasps; "
    "null without a view ranker",
}
"""What each score means (all higher-is-better), reported with every model."""

_READINESS_PROBE_JOB = "ffhflow-readiness-probe"

T = TypeVar("T")

JobStatus = SimResult
"""A validation job's state as read back by id (``service.sim.messages.SimResult``)."""


class SimClientProtocol(Protocol):
    """What the data plane needs of ``service.sim.client.SimQueueClient`` (synchronous)."""

    def submit(self, job: SimJob) -> SimResult: ...

    def status(self, job_id: str) -> SimResult: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class Limits:
    """Request limits in force (reported by ``GET /v1/models``)."""

    max_points: int
    max_samples: int
    default_num_samples: int
    default_top_k: int
    max_request_bytes: int
    max_grasps_evaluate: int


@dataclass
class Call:
    """One request being served: identity, admission and the labels of its metrics.

    Transports get it from :meth:`DataPlane.call` and pass it to the operation.
    """

    endpoint: str
    protocol: str
    request_id: str
    started: float = field(default_factory=time.perf_counter)
    model: str = ""
    version: str = ""
    status: int = 200
    queue_ms: float = 0.0


@dataclass(frozen=True)
class ValidationSpec:
    """A request to lift-test grasps in simulation (through the sim job queue).

    Attributes:
        object: The object, in the wire form of ``service.sim.messages.ObjectRef``
            (``registered_id``, ``urdf_text`` + ``assets``, or ``mesh_bytes`` +
            ``mesh_format``).
        object_from_frame: (4, 4) pose of the grasps' frame in the object frame; None when
            the grasps are already in the object frame (``frame_id == "object"``).
        top_k: With generate: how many of the best grasps to validate (None = all returned).
        job_id: Client-chosen id (idempotent resubmission); None = a fresh id.
        object_pose: (4, 4) world pose of the object, None = identity.
        settings: Trial settings (checked by the worker).
        timeout_s: Per-job timeout [s]; None = the server's default.
    """

    object: Mapping[str, Any]
    object_from_frame: Float64Array | None = None
    top_k: int | None = None
    job_id: str | None = None
    object_pose: Float64Array | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)
    timeout_s: float | None = None


@dataclass(frozen=True)
class GenerateOutcome:
    """What generate returns to a transport: the result plus its bookkeeping."""

    request_id: str
    info: ModelInfo
    result: GenerateResult
    validation_job_id: str | None = None


@dataclass(frozen=True)
class GraspView:
    """Grasps laid out for encoding, the same for every transport.

    Attributes:
        ids: K ids, unique within the response (``g1`` is the best).
        positions: (K, 3) float [m], ``palm_link`` origins in ``frame_id``.
        quaternions_xyzw: (K, 4) float, ``palm_link`` orientations (ROS order, w >= 0).
        matrices: (K, 4, 4) float, the same poses.
        joints: (K, 15) float [rad] in :data:`JOINT_NAMES_15` order.
        joints_20: (K, 20) float [rad] in ``JOINT_NAMES_20`` order, when asked for.
        contacts: Per grasp, the (hand link, scene part) pairs that touch.
        links: Per grasp, the hand links in collision (sorted, unique).
    """

    frame_id: str
    ids: tuple[str, ...]
    positions: Float64Array
    quaternions_xyzw: Float64Array
    matrices: Float64Array
    joints: Float64Array
    joints_20: Float64Array | None
    contacts: tuple[tuple[tuple[str, str], ...], ...] | None
    links: tuple[tuple[str, ...], ...] | None


def grasp_view(
    grasps: GraspBatch,
    contacts: tuple[tuple[tuple[str, str], ...], ...] | None,
    *,
    expand_joints: bool = False,
) -> GraspView:
    """Lay ``grasps`` (and their contacts) out for a transport to encode."""
    joints = grasps.joints_in_order(JOINT_NAMES_15)
    links = None
    if contacts is not None:
        links = tuple(tuple(sorted({link for link, _ in pairs})) for pairs in contacts)
    return GraspView(
        frame_id=grasps.frame_id,
        ids=tuple(f"g{i + 1}" for i in range(len(grasps))),
        positions=grasps.translations,
        quaternions_xyzw=grasps.quaternions(order="xyzw") if len(grasps) else np.zeros((0, 4)),
        matrices=grasps.as_matrices(),
        joints=joints,
        joints_20=expand_15_to_20(joints) if expand_joints else None,
        contacts=contacts,
        links=links,
    )


@dataclass(frozen=True)
class GraspInput:
    """One caller-supplied grasp, as either transport parsed it.

    Attributes:
        matrix: (4, 4) palm pose, or None to use ``position`` + ``quaternion_xyzw``.
        position: (3,) [m].
        quaternion_xyzw: (4,) unit quaternion (x, y, z, w).
        joint_positions: 15 values [rad] in ``joint_names`` order.
        joint_names: Their names; None = :data:`JOINT_NAMES_15`.
    """

    matrix: object | None
    position: object | None
    quaternion_xyzw: object | None
    joint_positions: Sequence[float]
    joint_names: Sequence[str] | None = None


def build_grasps(
    items: Sequence[GraspInput], *, frame_id: str, field: str = "grasps", limit: int = 1000
) -> GraspBatch:
    """Caller-supplied grasps as a :class:`GraspBatch` in ``frame_id``.

    Raises:
        InvalidInput: No grasps, too many, or a malformed pose or joint vector, naming
            ``<field>.<i>.<part>``.
    """
    if not items:
        raise InvalidInput(f"{field}: at least one grasp", field=field)
    if len(items) > limit:
        raise InvalidInput(f"{field}: at most {limit} grasps, got {len(items)}", field=field)
    _check_frame_id(frame_id, field="frame_id", required=True)
    transforms = np.zeros((len(items), 4, 4))
    joints = np.zeros((len(items), len(JOINT_NAMES_15)))
    for i, item in enumerate(items):
        where = f"{field}.{i}"
        if item.matrix is not None:
            transforms[i] = check_transform(
                as_finite_array(item.matrix, name=f"{where}.palm_pose.matrix", shape=(4, 4)),
                name=f"{where}.palm_pose.matrix",
            )
        elif item.position is not None and item.quaternion_xyzw is not None:
            position = as_finite_array(
                item.position, name=f"{where}.palm_pose.position", shape=(3,)
            )
            quaternion = as_finite_array(
                item.quaternion_xyzw, name=f"{where}.palm_pose.quaternion_xyzw", shape=(4,)
            )
            transforms[i, :3, :3] = quaternion_to_matrix(
                quaternion[None], order="xyzw", name=f"{where}.palm_pose.quaternion_xyzw"
            )[0]
            transforms[i, :3, 3] = position
            transforms[i, 3, 3] = 1.0
        else:
            raise InvalidInput(
                f"{where}.palm_pose: give matrix, or position and quaternion_xyzw",
                field=f"{where}.palm_pose",
            )
        names = tuple(item.joint_names) if item.joint_names else JOINT_NAMES_15
        if len(item.joint_positions) != len(names) or sorted(names) != sorted(JOINT_NAMES_15):
            raise InvalidInput(
                f"{where}.joint_positions: expected 15 values named by the hand's joints "
                f"{list(JOINT_NAMES_15)}",
                field=f"{where}.joint_positions",
            )
        joints[i] = reorder_joints(
            as_finite_array(
                item.joint_positions, name=f"{where}.joint_positions", shape=(len(names),)
            ),
            names,
            JOINT_NAMES_15,
            name=f"{where}.joint_positions",
        )
    return GraspBatch.from_matrices(transforms, joints, frame_id=frame_id)


def points_from_float32_bytes(data: bytes, *, field: str = "points") -> Float32Array:
    """Read a packed little-endian float32 (N, 3) cloud without copying element by element.

    Raises:
        InvalidPointCloud: Length not a multiple of 12 bytes (3 float32) or empty.
    """
    if len(data) % 12:
        raise InvalidPointCloud(
            f"{field}: {len(data)} bytes is not a multiple of 12 (x, y, z as float32 "
            "little-endian per point)",
            field=field,
        )
    if not data:
        raise InvalidPointCloud(f"{field}: the cloud is empty", field=field)
    points: Float32Array = np.frombuffer(data, dtype="<f4").reshape(-1, 3).astype(np.float32)
    return points


def check_points(value: object, *, field: str = "points") -> Float32Array:
    """Validate an (N, 3) finite, non-empty cloud and return it as float32 (vectorised).

    Raises:
        InvalidPointCloud: Not numeric, ragged, wrong width, empty or NaN / inf.
    """
    try:
        with np.errstate(over="ignore", invalid="ignore"):  # overflow -> inf, reported below
            array = np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError, OverflowError) as error:
        raise InvalidPointCloud(
            f"{field}: expected an (N, 3) array of numbers ({error})", field=field
        ) from error
    if array.ndim != 2 or array.shape[1] != 3:
        raise InvalidPointCloud(
            f"{field}: expected shape (N, 3) [m], got {array.shape}", field=field
        )
    if len(array) == 0:
        raise InvalidPointCloud(f"{field}: the cloud is empty", field=field)
    if not np.isfinite(array).all():
        raise InvalidPointCloud(
            f"{field}: contains NaN or inf (or a value beyond float32)", field=field
        )
    return array


def _check_frame_id(value: str | None, *, field: str, required: bool) -> None:
    if value is None or value == "":
        if required:
            raise InvalidInput(f"{field}: required (the frame the points are in)", field=field)
        return
    if len(value) > 256 or not value.isprintable():
        raise InvalidInput(f"{field}: at most 256 printable characters", field=field)


def _check_scene(scene: SceneSpec) -> SceneSpec:
    point, normal = scene.support_plane_point, scene.support_plane_normal
    if (point is None) != (normal is None):
        raise InvalidInput(
            "scene.support_plane: needs both a point and a normal", field="scene.support_plane"
        )
    if point is not None and normal is not None:
        p = np.asarray(point, dtype=np.float64)
        n = np.asarray(normal, dtype=np.float64)
        if (
            p.shape != (3,)
            or n.shape != (3,)
            or not (np.isfinite(p).all() and np.isfinite(n).all())
        ):
            raise InvalidInput(
                "scene.support_plane: point and normal must be 3 finite numbers each",
                field="scene.support_plane",
            )
        norm = float(np.linalg.norm(n))
        if not norm > 1e-9:
            raise InvalidInput(
                "scene.support_plane.normal: must not be zero", field="scene.support_plane.normal"
            )
        scene = replace(scene, support_plane_point=p, support_plane_normal=n / norm)
    names = [box.name for box in scene.boxes]
    if len(set(names)) != len(names):
        raise InvalidInput("scene.boxes: box names must be unique", field="scene.boxes")
    for i, box in enumerate(scene.boxes):
        where = f"scene.boxes.{i}"
        if not box.name or len(box.name) > 128:
            raise InvalidInput(f"{where}.name: 1 to 128 characters", field=f"{where}.name")
        half = np.asarray(box.half_extents, dtype=np.float64)
        if half.shape != (3,) or not np.isfinite(half).all() or not (half > 0).all():
            raise InvalidInput(
                f"{where}.half_extents: 3 positive finite numbers [m]",
                field=f"{where}.half_extents",
            )
        check_transform(box.pose, name=f"{where}.pose")
    return scene


def _downsample_to(points: Float32Array, max_points: int) -> Float32Array:
    """Voxel-grid downsample until at most ``max_points`` remain (coarsening by 25 %)."""
    extent = float(np.max(np.ptp(points, axis=0)))
    voxel = max(extent / max(max_points, 1) ** (1.0 / 3.0), 1e-6)
    reduced: Float64Array = points.astype(np.float64)
    for _ in range(64):
        reduced = voxel_downsample(points, voxel)
        if len(reduced) <= max_points:
            break
        voxel *= 1.25
    return reduced.astype(np.float32)


def _version_key(version: str) -> tuple[int, int | str]:
    return (1, int(version)) if version.isdigit() else (0, version)


class DataPlane:
    """Async handlers over a model registry, shared by the REST and gRPC servers.

    Arguments:
        settings: The server's settings (limits, concurrency, keys).
        registry: Every model version, with readiness (``service/runtime``).
        metrics: Where to record; a fresh :class:`ServiceMetrics` when None.
        sim_client: The sim job queue client; None = validations answer 501.
        executor: Pool for CPU work; a bounded pool of ``settings.worker_threads`` when None.
    """

    def __init__(
        self,
        *,
        settings: ServiceSettings,
        registry: ModelRegistryProtocol,
        metrics: ServiceMetrics | None = None,
        sim_client: SimClientProtocol | None = None,
        executor: ThreadPoolExecutor | None = None,
    ) -> None:
        self.settings = settings
        self.registry = registry
        self.metrics = metrics if metrics is not None else ServiceMetrics()
        self.sim_client = sim_client
        self._own_executor = executor is None
        self._executor = executor or ThreadPoolExecutor(
            max_workers=settings.worker_threads, thread_name_prefix="ffhflow-cpu"
        )
        self._keys = [key.get_secret_value().encode() for key in settings.api_keys]
        self._in_flight = 0
        self._busy = 0
        self._busy_lock = threading.Lock()
        self._draining = False
        self._loaded = False
        self.limits = Limits(
            max_points=settings.max_points,
            max_samples=settings.max_samples,
            default_num_samples=settings.default_num_samples,
            default_top_k=settings.default_top_k,
            max_request_bytes=settings.max_request_bytes,
            max_grasps_evaluate=settings.max_grasps_evaluate,
        )

    # --- identity, authentication --------------------------------------------------------

    @staticmethod
    def request_id(*candidates: str | None) -> str:
        """The first well-formed candidate (body field, then header), else a fresh id."""
        for candidate in candidates:
            if candidate and REQUEST_ID_PATTERN.match(candidate):
                return candidate
        return uuid.uuid4().hex

    @staticmethod
    def adopt_request_id(call: Call, candidate: str | None) -> None:
        """Switch ``call`` to a request id named in the request body, if well formed."""
        if candidate and REQUEST_ID_PATTERN.match(candidate):
            call.request_id = candidate
            REQUEST_ID.set(candidate)

    @property
    def auth_enabled(self) -> bool:
        """True when API keys are configured."""
        return bool(self._keys)

    def authenticate(self, authorization: str | None) -> None:
        """Check an ``Authorization: Bearer <key>`` value (no-op without configured keys).

        Raises:
            Unauthorized: Missing, malformed or unknown token.
        """
        if not self._keys:
            return
        if not authorization:
            raise Unauthorized("missing bearer token (Authorization: Bearer <key>)")
        scheme, _, token = authorization.strip().partition(" ")
        if scheme.lower() != "bearer" or not token.strip():
            raise Unauthorized("expected 'Authorization: Bearer <key>'")
        presented = token.strip().encode()
        # compare against every key so the time taken does not reveal which one is close
        matches = [hmac.compare_digest(presented, key) for key in self._keys]
        if not any(matches):
            raise Unauthorized("unknown bearer token")

    # --- lifecycle -----------------------------------------------------------------------

    @property
    def live(self) -> bool:
        """The process answers (always true while it runs)."""
        return True

    @property
    def draining(self) -> bool:
        """True after :meth:`begin_drain` (SIGTERM)."""
        return self._draining

    @property
    def in_flight(self) -> int:
        """Requests admitted and not finished."""
        return self._in_flight

    async def load_models(self) -> None:
        """Load and warm up every model in the pool; ready turns true afterwards."""
        started = time.perf_counter()
        try:
            await self._offload(self.registry.load)
        except Exception:
            LOG.exception("model registry failed to load")
        elapsed = time.perf_counter() - started
        for info in self.registry.models():
            self.metrics.model_ready.labels(info.name, info.version).set(1.0 if info.ready else 0.0)
            self.metrics.model_load_duration.labels(info.name, info.version).set(elapsed)
            if info.error:
                LOG.error("model %s/%s not ready: %s", info.name, info.version, info.error)
        self._loaded = True
        LOG.info("models loaded in %.2f s; ready=%s", elapsed, self.registry.ready)

    def begin_drain(self) -> None:
        """Report not-ready and refuse new work from now on (SIGTERM)."""
        if not self._draining:
            LOG.info("draining: %d request(s) in flight", self._in_flight)
        self._draining = True
        for info in self.registry.models():
            self.metrics.model_ready.labels(info.name, info.version).set(0.0)

    async def wait_idle(self, timeout_s: float) -> bool:
        """Wait until no request is in flight and the pool is idle; False on timeout."""
        deadline = time.monotonic() + timeout_s
        while self._in_flight or self._busy:
            if time.monotonic() >= deadline:
                return False
            await asyncio.sleep(0.02)
        return True

    def close(self) -> None:
        """Release the pool (if ours) and the sim client."""
        if self._own_executor:
            self._executor.shutdown(wait=False, cancel_futures=True)
        if self.sim_client is not None:
            with contextlib.suppress(Exception):
                self.sim_client.close()

    async def readiness(self) -> tuple[bool, str]:
        """Strict readiness: not draining, every model loaded, the sim queue if required."""
        if self._draining:
            return False, "draining: the server is shutting down"
        if not self.registry.ready:
            not_ready = [f"{m.name}/{m.version}" for m in self.registry.models() if not m.ready]
            return False, "models not ready: " + (", ".join(not_ready) or "loading")
        if self.settings.sim_required:
            if self.sim_client is None:
                return False, "sim queue required but not configured"
            try:
                await asyncio.wait_for(self._offload(self._probe_sim), timeout=2.0)
            except Exception as error:  # any failure of the queue means not ready
                return False, f"sim queue unreachable: {error}"
        return True, "ready"

    def _probe_sim(self) -> None:
        assert self.sim_client is not None
        with contextlib.suppress(JobNotFound):
            self.sim_client.status(_READINESS_PROBE_JOB)

    # --- admission and metrics -------------------------------------------------------------

    @contextlib.asynccontextmanager
    async def call(
        self, endpoint: str, protocol: str, request_id: str, *, admit: bool = True
    ) -> AsyncIterator[Call]:
        """Track one request: admission, in-flight gauge, duration and outcome metrics.

        Arguments:
            endpoint: e.g. ``"generate"`` (a label; never an id).
            protocol: ``"rest"`` or ``"grpc"``.
            request_id: From :meth:`request_id`.
            admit: Count against ``max_in_flight`` and refuse while draining.

        Raises:
            ModelNotReady: Draining (503).
            Overloaded: ``max_in_flight`` requests are already being served (503).
        """
        call = Call(endpoint=endpoint, protocol=protocol, request_id=request_id)
        token = REQUEST_ID.set(request_id)
        gauge = self.metrics.in_flight.labels(endpoint, protocol)
        admitted = False
        try:
            if admit:
                if self._draining:
                    raise ModelNotReady("the server is draining; retry on another replica")
                if self._in_flight >= self.settings.max_in_flight:
                    raise Overloaded(
                        f"{self._in_flight} requests in flight (limit "
                        f"{self.settings.max_in_flight}); retry after "
                        f"{self.settings.retry_after_s} s"
                    )
                self._in_flight += 1
                admitted = True
            gauge.inc()
            try:
                yield call
            finally:
                gauge.dec()
        except GraspServiceError as error:
            call.status = error.status
            raise
        except BaseException:
            call.status = 500
            raise
        finally:
            if admitted:
                self._in_flight -= 1
            elapsed = time.perf_counter() - call.started
            status = str(call.status)
            self.metrics.requests.labels(endpoint, protocol, status).inc()
            self.metrics.request_duration.labels(
                call.model or "none", call.version or "none", endpoint, protocol, status
            ).observe(elapsed)
            REQUEST_ID.reset(token)

    async def _offload(self, fn: Callable[[], T], call: Call | None = None) -> T:
        """Run ``fn`` in the bounded pool; records its queue time on ``call``."""
        submitted = time.perf_counter()

        def run() -> T:
            waited = time.perf_counter() - submitted
            with self._busy_lock:
                self._busy += 1
            try:
                if call is not None:
                    call.queue_ms = waited * 1000.0
                    self.metrics.queue_duration.labels(
                        call.model or "none", call.version or "none"
                    ).observe(waited)
                return fn()
            finally:
                with self._busy_lock:
                    self._busy -= 1

        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, run)

    # --- models -------------------------------------------------------------------------

    def list_models(self) -> list[ModelInfo]:
        """Every model version, sorted by name then version (newest last)."""
        return sorted(self.registry.models(), key=lambda m: (m.name, _version_key(m.version)))

    def model_versions(self, name: str) -> list[ModelInfo]:
        """Every version of ``name``, oldest first.

        Raises:
            ModelNotFound: No such model.
        """
        versions = [m for m in self.list_models() if m.name == name]
        if not versions:
            known = sorted({m.name for m in self.registry.models()})
            raise ModelNotFound(f"model {name!r} not found; known: {known}", field="model")
        return versions

    def model_info(self, name: str, version: str | None = None) -> ModelInfo:
        """One version of ``name`` (None = the latest), ready or not.

        Raises:
            ModelNotFound: No such model or version.
        """
        versions = self.model_versions(name)
        if version is None:
            return versions[-1]
        for info in versions:
            if info.version == version:
                return info
        raise ModelNotFound(
            f"model {name!r} has no version {version!r}; versions: {[m.version for m in versions]}",
            field="version",
        )

    def _lookup(
        self, call: Call, model: str | None, version: str | None
    ) -> tuple[ModelInfo, GraspPipelineProtocol]:
        name = model or self.settings.default_model
        info, pipeline = self.registry.get(name, version or None)
        call.model, call.version = info.name, info.version
        if not info.ready:
            raise ModelNotReady(f"model {info.name}/{info.version} is not ready", field="model")
        return info, pipeline

    # --- operations ---------------------------------------------------------------------

    def _check_generate(self, request: GenerateRequest) -> GenerateRequest:
        limits = self.limits
        _check_frame_id(request.frame_id, field="frame_id", required=True)
        if not 1 <= request.num_samples <= limits.max_samples:
            raise InvalidInput(
                f"num_samples: must be 1..{limits.max_samples}, got {request.num_samples}",
                field="num_samples",
            )
        if not 1 <= request.top_k <= request.num_samples:
            raise InvalidInput(
                f"top_k: must be 1..num_samples ({request.num_samples}), got {request.top_k}",
                field="top_k",
            )
        if request.epsilon is not None and not (
            np.isfinite(request.epsilon) and 0.0 <= request.epsilon <= 1.0
        ):
            raise InvalidInput(
                f"epsilon: must be in [0, 1], got {request.epsilon}", field="epsilon"
            )
        if request.seed is not None and not 0 <= request.seed <= MAX_SEED:
            raise InvalidInput(f"seed: must be 0..{MAX_SEED}", field="seed")
        if request.collision_free_only and request.scene is None:
            raise InvalidInput(
                "collision_free_only: needs a scene to check the grasps against (give scene, "
                "or drop collision_free_only)",
                field="collision_free_only",
            )
        changes: dict[str, Any] = {}
        if request.target_from_sensor is not None:
            changes["target_from_sensor"] = check_transform(
                request.target_from_sensor, name="T_target_from_sensor"
            )
            _check_frame_id(request.target_frame_id, field="target_frame_id", required=True)
        elif request.target_frame_id:
            raise InvalidInput(
                "target_frame_id: only with T_target_from_sensor", field="target_frame_id"
            )
        if request.scene is not None:
            changes["scene"] = _check_scene(request.scene)
        return replace(request, **changes) if changes else request

    def _check_cloud_size(self, points: Float32Array, downsample: bool) -> bool:
        """True when the cloud must be downsampled; raises when it is too large."""
        if len(points) <= self.limits.max_points:
            return False
        if not downsample:
            raise PayloadTooLarge(
                f"points: {len(points)} points, the limit is {self.limits.max_points} "
                "(set downsample=true for a voxel-grid reduction)",
                field="points",
            )
        return True

    async def generate(
        self,
        request: GenerateRequest,
        *,
        call: Call,
        downsample: bool = False,
        validation: ValidationSpec | None = None,
    ) -> GenerateOutcome:
        """Ranked grasps for one object, optionally queueing their lift test.

        Raises:
            InvalidInput: A malformed field (named in ``field``).
            PayloadTooLarge: Too many points without ``downsample``.
            ModelNotFound, ModelNotReady: Model lookup.
            DependencyMissing: ``validation`` without a configured sim queue.
        """
        points = check_points(request.points)
        request = self._check_generate(replace(request, points=points))
        needs_downsample = self._check_cloud_size(points, downsample)
        if validation is not None:
            self._require_sim()
            if validation.top_k is not None and not 1 <= validation.top_k <= request.top_k:
                raise InvalidInput(
                    f"validate.top_k: must be 1..top_k ({request.top_k})", field="validate.top_k"
                )
        info, pipeline = self._lookup(call, request.model, request.version)
        if request.num_samples > info.max_samples:
            raise InvalidInput(
                f"num_samples: model {info.name}/{info.version} allows at most {info.max_samples}",
                field="num_samples",
            )
        if needs_downsample:
            reduced = await self._offload(
                lambda: _downsample_to(points, self.limits.max_points), call
            )
            request = replace(request, points=reduced)
        final_request = request
        result: GenerateResult = await self._offload(lambda: pipeline.generate(final_request), call)
        timings = dict(result.timings_ms)
        timings["queue"] = call.queue_ms
        self.metrics.observe_stages(result.model, result.version, result.timings_ms)
        self.metrics.batch_size.labels(result.model, result.version).observe(request.num_samples)
        if math.isfinite(result.object.prior_log_likelihood):  # NaN: the cVAE has none
            self.metrics.object_log_likelihood.labels(result.model, result.version).observe(
                result.object.prior_log_likelihood
            )
        job_id: str | None = None
        # collision_free_only may leave no grasp: nothing to lift-test, so no job (not a 400)
        if validation is not None and len(result.grasps):
            top = validation.top_k or len(result.grasps)
            status = await self._submit(validation, result.grasps[slice(0, top)], call)
            job_id = status.job_id
        timings["total"] = (time.perf_counter() - call.started) * 1000.0
        return GenerateOutcome(
            request_id=call.request_id,
            info=info,
            result=replace(result, timings_ms=timings),
            validation_job_id=job_id,
        )

    async def evaluate(self, request: EvaluateRequest, *, call: Call) -> EvaluateResult:
        """Scores, collision flags and closing checks for supplied grasps, in the caller's
        order."""
        points = check_points(request.points)
        if len(points) > self.limits.max_points:
            raise PayloadTooLarge(
                f"points: {len(points)} points, the limit is {self.limits.max_points}",
                field="points",
            )
        if not 1 <= len(request.grasps) <= self.limits.max_grasps_evaluate:
            raise InvalidInput(
                f"grasps: 1..{self.limits.max_grasps_evaluate} grasps, got {len(request.grasps)}",
                field="grasps",
            )
        _check_frame_id(request.grasps.frame_id, field="frame_id", required=True)
        scene = _check_scene(request.scene) if request.scene is not None else None
        checked = replace(request, points=points, scene=scene)
        info, pipeline = self._lookup(call, request.model, request.version)
        result: EvaluateResult = await self._offload(lambda: pipeline.evaluate(checked), call)
        self.metrics.observe_stages(result.model, result.version, result.timings_ms)
        self.metrics.batch_size.labels(result.model, result.version).observe(len(request.grasps))
        timings = dict(result.timings_ms)
        timings["queue"] = call.queue_ms
        timings["total"] = (time.perf_counter() - call.started) * 1000.0
        return replace(result, timings_ms=timings)

    def _require_sim(self) -> SimClientProtocol:
        if self.sim_client is None:
            raise DependencyMissing(
                "simulation validation is not configured on this server "
                "(set FFHFLOW_SIM_QUEUE_URL and run `ffhflow sim-worker`)",
                field="validate",
            )
        return self.sim_client

    def _build_job(self, spec: ValidationSpec, grasps: GraspBatch) -> SimJob:
        if grasps.frame_id != "object":
            if spec.object_from_frame is None:
                raise InvalidInput(
                    f"object_from_frame: the grasps are in {grasps.frame_id!r}; give the (4, 4) "
                    "pose of that frame in the object frame (or send grasps in frame 'object')",
                    field="object_from_frame",
                )
            transform = check_transform(spec.object_from_frame, name="object_from_frame")
            grasps = grasps.transformed(transform, frame_id="object")
        if spec.job_id is not None and not re.fullmatch(JOB_ID_PATTERN, spec.job_id):
            raise InvalidInput(f"job_id: must match {JOB_ID_PATTERN}", field="job_id")
        try:
            object_ref = ObjectRef.model_validate(dict(spec.object))
        except ValidationError as error:
            raise error_from_validation(error, prefix="object") from error
        pose = None
        if spec.object_pose is not None:
            pose = check_transform(spec.object_pose, name="object_pose").tolist()
        try:
            return SimJob(
                job_id=spec.job_id or f"val-{uuid.uuid4().hex}",
                object=object_ref,
                grasps=GraspSet(
                    rotations=grasps.rotations.tolist(),
                    translations=grasps.translations.tolist(),
                    joints=grasps.joints_in_order(JOINT_NAMES_15).tolist(),
                    joint_names=list(JOINT_NAMES_15),
                ),
                object_pose=pose,
                settings=dict(spec.settings),
                timeout_s=spec.timeout_s or self.settings.validation_timeout_s,
            )
        except ValidationError as error:
            raise error_from_validation(error) from error

    async def _submit(self, spec: ValidationSpec, grasps: GraspBatch, call: Call) -> SimResult:
        client = self._require_sim()
        job = self._build_job(spec, grasps)
        return await self._offload(lambda: client.submit(job), call)

    async def submit_validation(
        self, spec: ValidationSpec, grasps: GraspBatch, *, call: Call
    ) -> SimResult:
        """Queue a lift test of ``grasps``; returns the job's status (idempotent on job_id).

        Raises:
            DependencyMissing: No sim queue configured (501).
            InvalidInput, PayloadTooLarge: A malformed job (named field).
            QueueFull: The queue is full (429).
        """
        self._require_sim()
        return await self._submit(spec, grasps, call)

    async def get_validation(self, job_id: str, *, call: Call) -> SimResult:
        """A validation job's state, and its per-grasp outcomes once it succeeded.

        Raises:
            DependencyMissing: No sim queue configured (501).
            JobNotFound: No such job (404).
        """
        client = self._require_sim()
        if not re.fullmatch(JOB_ID_PATTERN, job_id):
            raise JobNotFound(f"job {job_id!r} not found (ids match {JOB_ID_PATTERN})")
        return await self._offload(lambda: client.status(job_id), call)
