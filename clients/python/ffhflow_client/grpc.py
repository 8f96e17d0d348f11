"""gRPC client: :class:`GrpcGraspClient`, the methods of the REST client over ``ffhflow.v1``.

Needs the ``grpc`` extra (``pip install "ffhflow-client[grpc]"``). The stubs are generated
from this package's copy of the service's ``grasp.proto`` (``_generated/``). Answers are
converted to the REST JSON shape and parsed by the same functions, so both transports give
identical result objects. Errors map from the status code and the trailing metadata
``code`` / ``field`` / ``x-request-id``; UNAVAILABLE, and RESOURCE_EXHAUSTED with code
``overloaded`` or ``queue_full``, are retried (honouring ``retry-after``).
"""

from __future__ import annotations

import base64
import math
import time
from collections.abc import Callable, Mapping, Sequence
from types import TracebackType
from typing import Any, Self, TypeVar, Unpack

import numpy.typing as npt

try:
    import grpc
    from google.protobuf import json_format
    from google.protobuf.struct_pb2 import Struct
except ImportError as error:  # pragma: no cover - exercised without the extra only
    raise ImportError(
        'ffhflow_client.grpc needs the grpc extra: pip install "ffhflow-client[grpc]"'
    ) from error

from ffhflow_client._common import (
    DEFAULT_MAX_MESSAGE_BYTES,
    DEFAULT_TIMEOUT,
    NOT_GIVEN,
    CallOptions,
    EvaluateOptions,
    GenerateOptions,
    GraspLike,
    RetryPolicy,
    Scene,
    SubmitOptions,
    Timeout,
    TimeoutArg,
    ValidationSpec,
    build_evaluate,
    build_generate,
    build_submit,
    check_options,
    check_request_id,
    parse_retry_after,
    resolve_timeout,
)
from ffhflow_client._generated.ffhflow.v1 import grasp_pb2 as pb
from ffhflow_client._generated.ffhflow.v1 import grasp_pb2_grpc as pb_grpc
from ffhflow_client.errors import (
    HTTP_STATUS_BY_GRPC,
    ConnectionFailed,
    GraspClientError,
    InvalidResponse,
    RequestTimeout,
    ValidationFailed,
    WaitTimeout,
    error_for,
)
from ffhflow_client.types import (
    EvaluateResult,
    GenerateResult,
    Health,
    ModelInfo,
    ObjectRef,
    ValidationJob,
    parse_evaluate,
    parse_generate,
    parse_job,
    parse_model,
)

T = TypeVar("T")
DEFAULT_TARGET = "localhost:8001"
_HEALTH_CHECK = "/grpc.health.v1.Health/Check"
_SERVING = 1


# --- requests -------------------------------------------------------------------------------


def _scene(scene: Scene | None) -> pb.Scene | None:
    if scene is None:
        return None
    wire = scene.to_wire()
    message = pb.Scene(use_cloud=scene.use_cloud)
    if "support_plane" in wire:
        plane = wire["support_plane"]
        message.support_plane.CopyFrom(
            pb.SupportPlane(point=plane["point"], normal=plane["normal"])
        )
    for box in scene.boxes:
        message.boxes.append(
            pb.ObstacleBox(
                name=box.name, half_extents=list(box.half_extents), pose=list(box.pose or ())
            )
        )
    return message


def _object(data: Mapping[str, Any]) -> pb.ObjectRef:
    message = pb.ObjectRef(
        registered_id=data.get("registered_id") or "",
        urdf_text=data.get("urdf_text") or "",
        mesh_format=data.get("mesh_format") or "",
    )
    if data.get("mesh_bytes"):
        message.mesh_bytes = base64.b64decode(data["mesh_bytes"])
    for name, value in (data.get("assets") or {}).items():
        message.assets[name] = base64.b64decode(value)
    if "require_watertight" in data:
        message.require_watertight = bool(data["require_watertight"])
    return message


def _struct(values: Mapping[str, Any]) -> Struct | None:
    if not values:
        return None
    message = Struct()
    message.update(dict(values))
    return message


def _flat(matrix: Any) -> list[float]:
    if matrix is None:
        return []
    return [float(v) for row in matrix for v in row]


def _grasp_in(data: Mapping[str, Any]) -> pb.GraspIn:
    pose = data["palm_pose"]
    return pb.GraspIn(
        position=pose.get("position") or [],
        quaternion_xyzw=pose.get("quaternion_xyzw") or [],
        matrix=_flat(pose.get("matrix")),
        joint_positions=data["joint_positions"],
        joint_names=data.get("joint_names") or [],
    )


def _validation(spec: ValidationSpec) -> pb.ValidationOptions:
    message = pb.ValidationOptions(
        object=_object(spec.object),
        object_from_frame=list(spec.object_from_frame or ()),
        top_k=spec.top_k or 0,
        job_id=spec.job_id or "",
        object_pose=list(spec.object_pose or ()),
    )
    if spec.timeout_s is not None:
        message.timeout_s = spec.timeout_s
    settings = _struct(spec.settings)
    if settings is not None:
        message.settings.CopyFrom(settings)
    return message


# --- answers (to the REST JSON shape) ------------------------------------------------------


def _to_dict(message: Any) -> dict[str, Any]:
    return json_format.MessageToDict(
        message, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
    )


def _collision(message: pb.Grasp | pb.EvaluatedGrasp) -> dict[str, Any] | None:
    if not message.HasField("collision"):
        return None
    c = message.collision
    return {
        "in_collision": c.in_collision,
        "links": list(c.links),
        "contacts": [{"link": x.link, "other": x.other} for x in c.contacts],
        "backoff_m": c.backoff_m,
    }


def _closing(message: pb.Grasp | pb.EvaluatedGrasp) -> dict[str, Any] | None:
    if not message.HasField("closing"):
        return None
    c = message.closing
    above = c.grasp_centre_above_top_m
    return {
        "checked": c.checked,
        "fingers": list(c.fingers),
        "grasp_centre_above_top_m": above if math.isfinite(above) else None,
        "preferred": c.preferred,
    }


def _object_out(message: pb.ObjectUncertainty) -> dict[str, Any]:
    percentile = message.ood_percentile
    shape = message.HasField("shape_distance_m"), message.HasField("shape_percentile")
    return {
        "prior_log_likelihood": message.prior_log_likelihood,
        "ood_percentile": percentile if math.isfinite(percentile) else None,
        "out_of_distribution": message.out_of_distribution,
        # unset: no shape bank; ood_source empty: a server that does not say
        "shape_distance_m": message.shape_distance_m if shape[0] else None,
        "shape_percentile": message.shape_percentile if shape[1] else None,
        "ood_source": message.ood_source or None,
    }


def generate_dict(reply: pb.GenerateResponse) -> dict[str, Any]:
    """A ``GenerateResponse`` in the REST JSON shape."""
    names = list(reply.hand.joint_names)
    grasps = []
    for g in reply.grasps:
        pose = g.palm_pose
        grasps.append(
            {
                "id": g.id,
                "rank": g.rank,
                "palm_pose": {
                    "position": list(pose.position),
                    "quaternion_xyzw": list(pose.quaternion_xyzw),
                    "frame_id": pose.frame_id,
                },
                "joint_names": names,
                "joint_positions": list(g.joint_positions),
                "joint_positions_20": list(g.joint_positions_20) or None,
                "scores": {
                    "evaluator_success_prob": g.scores.evaluator_success_prob,
                    "grasp_log_likelihood": g.scores.grasp_log_likelihood,
                    "view_certainty": g.scores.view_certainty,
                    "score": g.scores.score,
                    "view_rank": g.scores.view_rank if g.scores.HasField("view_rank") else None,
                },
                "collision": _collision(g),
                "closing": _closing(g),
            }
        )
    return {
        "request_id": reply.request_id,
        "model": {"name": reply.model.name, "version": reply.model.version},
        "frame_id": reply.frame_id,
        "hand": {
            "name": reply.hand.name,
            "grasp_frame": reply.hand.grasp_frame,
            "joint_names": names,
            "joint_names_20": list(reply.hand.joint_names_20) or None,
        },
        "epsilon": reply.epsilon,
        "object": _object_out(reply.object),
        "timings": dict(reply.timings_ms),
        "grasps": grasps,
        "validation_job_id": reply.validation_job_id or None,
    }


def evaluate_dict(reply: pb.EvaluateResponse) -> dict[str, Any]:
    """An ``EvaluateResponse`` in the REST JSON shape."""
    return {
        "request_id": reply.request_id,
        "model": {"name": reply.model.name, "version": reply.model.version},
        "frame_id": reply.frame_id,
        "object": _object_out(reply.object),
        "timings": dict(reply.timings_ms),
        "results": [
            {
                "index": r.index,
                "scores": {
                    "evaluator_success_prob": r.evaluator_success_prob,
                    "grasp_log_likelihood": r.grasp_log_likelihood,
                },
                "collision": _collision(r),
                "closing": _closing(r),
            }
            for r in reply.results
        ],
    }


def job_dict(reply: pb.ValidationJob) -> dict[str, Any]:
    """A ``ValidationJob`` in the REST JSON shape."""
    data = _to_dict(reply)
    data["error"] = (
        None
        if not reply.HasField("error")
        else {
            "code": reply.error.code,
            "message": reply.error.message,
            "field": reply.error.field or None,
        }
    )
    return data


def model_dict(message: pb.ModelInfo) -> dict[str, Any]:
    """A ``ModelInfo`` in the REST JSON shape."""
    data = _to_dict(message)
    data["limits"] = {k: int(v) for k, v in data.get("limits", {}).items()} or None
    return data


def _health_status(payload: bytes) -> int:
    """The ``status`` enum (field 1, varint) of a ``grpc.health.v1.HealthCheckResponse``."""
    if len(payload) >= 2 and payload[0] == 0x08:
        return payload[1]
    return 0


def _health_request(service: str) -> bytes:
    encoded = service.encode()
    if not encoded:
        return b""
    if len(encoded) > 127:
        raise ValueError("service: at most 127 bytes")
    return b"\x0a" + bytes([len(encoded)]) + encoded


# --- errors -------------------------------------------------------------------------------


def error_from_rpc(error: grpc.RpcError, request_id: str) -> GraspClientError:
    """Our exception for a failed RPC (status + trailing ``code``, ``field``, ids)."""
    call: Any = error
    status = call.code() if hasattr(call, "code") else grpc.StatusCode.UNKNOWN
    details = (call.details() if hasattr(call, "details") else None) or str(status)
    meta: dict[str, str] = {}
    trailing = call.trailing_metadata() if hasattr(call, "trailing_metadata") else None
    for key, value in trailing or ():
        meta[key] = value if isinstance(value, str) else value.decode(errors="replace")
    code = meta.get("code")
    name = status.name
    echoed = meta.get("x-request-id") or request_id
    if code is None:
        # Not an answer of our servicer: the channel's own failure.
        if status == grpc.StatusCode.UNAVAILABLE:
            return ConnectionFailed(details, request_id=echoed, grpc_status=name)
        if status == grpc.StatusCode.DEADLINE_EXCEEDED:
            return RequestTimeout(details, request_id=echoed, grpc_status=name)
    http_status = HTTP_STATUS_BY_GRPC.get(name, 500)
    if code in ("overloaded", "model_not_ready"):
        http_status = 503
    elif code == "queue_full":
        http_status = 429
    return error_for(
        code=code or ("unavailable" if status == grpc.StatusCode.UNAVAILABLE else None),
        status=http_status,
        message=details,
        field=meta.get("field") or None,
        request_id=echoed,
        grpc_status=name,
        retry_after_s=parse_retry_after(meta.get("retry-after")),
    )


class GrpcGraspClient:
    """Synchronous gRPC client of ``ffhflow.v1.GraspService`` (the REST client's methods).

    Arguments:
        target: ``host:port`` of the gRPC server (default ``localhost:8001``).
        api_key: Sent as metadata ``authorization: Bearer <key>``.
        timeout: Per-call deadline = ``connect + read`` of the :class:`Timeout`.
        retry: Backoff policy (UNAVAILABLE, ``overloaded``, ``queue_full`` are retried).
        max_retries: Shortcut to override ``retry.max_retries``.
        max_message_bytes: Send / receive limit; set it to the server's
            ``max_request_bytes`` (64 MiB by default; gRPC's own default is 4 MB).
        secure: Use TLS with the system roots (``grpc.ssl_channel_credentials()``).
        metadata: Extra metadata on every call.
    """

    def __init__(
        self,
        target: str = DEFAULT_TARGET,
        *,
        api_key: str | None = None,
        timeout: Timeout | float | None = DEFAULT_TIMEOUT,
        retry: RetryPolicy | None = None,
        max_retries: int | None = None,
        max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
        secure: bool = False,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        self.target = target
        self.api_key = api_key
        self.timeout = resolve_timeout(timeout, Timeout())
        policy = retry or RetryPolicy()
        if max_retries is not None:
            policy = RetryPolicy(
                max_retries, policy.initial_backoff_s, policy.max_backoff_s, policy.jitter
            )
        self.retry = policy
        self.metadata = dict(metadata or {})
        options = [
            ("grpc.max_send_message_length", max_message_bytes),
            ("grpc.max_receive_message_length", max_message_bytes),
            # Retries are ours (with Retry-After); keep the channel's transparent ones only.
            ("grpc.enable_retries", 0),
        ]
        if secure:
            self._channel = grpc.secure_channel(target, grpc.ssl_channel_credentials(), options)
        else:
            self._channel = grpc.insecure_channel(target, options=options)
        self._stub = pb_grpc.GraspServiceStub(self._channel)  # type: ignore[no-untyped-call]
        self._health = self._channel.unary_unary(
            _HEALTH_CHECK, request_serializer=None, response_deserializer=None
        )

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- plumbing -------------------------------------------------------------------------

    def _call(
        self,
        method: Callable[..., Any],
        request: Any,
        options: CallOptions,
        convert: Callable[[Any, str], T],
        *,
        request_id: str | None = None,
    ) -> T:
        rid = request_id or check_request_id(options.get("request_id"))
        timeout_arg: TimeoutArg = options.get("timeout", NOT_GIVEN)
        deadline = resolve_timeout(timeout_arg, self.timeout).total
        retries = options.get("max_retries")
        max_retries = self.retry.max_retries if retries is None else retries
        metadata = [*self.metadata.items(), *(options.get("extra_headers") or {}).items()]
        metadata.append(("x-request-id", rid))
        if self.api_key:
            metadata.append(("authorization", f"Bearer {self.api_key}"))
        attempt = 0
        while True:
            try:
                reply = method(request, timeout=deadline, metadata=tuple(metadata))
            except grpc.RpcError as error:
                failure = error_from_rpc(error, rid)
                failure.__cause__ = error
            else:
                try:
                    return convert(reply, rid)
                except (KeyError, TypeError, ValueError) as error:
                    raise InvalidResponse(f"unexpected answer ({error!r})", request_id=rid) from (
                        error
                    )
            if not failure.retryable or attempt >= max_retries:
                raise failure
            time.sleep(self.retry.delay(attempt, failure.retry_after_s))
            attempt += 1

    # -- API ------------------------------------------------------------------------------

    def generate(
        self, points: npt.ArrayLike, *, frame_id: str, **options: Unpack[GenerateOptions]
    ) -> GenerateResult:
        """See :meth:`ffhflow_client.GraspClient.generate` (``transport`` is ignored)."""
        spec = build_generate(points, frame_id, options)
        request = pb.GenerateRequest(
            request_id=spec.request_id,
            points=spec.points.tobytes(),
            frame_id=spec.frame_id,
            target_from_sensor=list(spec.T_target_from_sensor or ()),
            target_frame_id=spec.target_frame_id or "",
            expand_joints=spec.expand_joints,
            include_matrix=spec.include_matrix,
            downsample=spec.downsample,
            collision_free_only=spec.collision_free_only,
            model=pb.ModelRef(name=spec.model.name or "", version=spec.model.version or ""),
        )
        for key in ("num_samples", "top_k", "epsilon", "seed"):
            value = getattr(spec, key)
            if value is not None:
                setattr(request, key, value)
        scene = _scene(spec.scene)
        if scene is not None:
            request.scene.CopyFrom(scene)
        if spec.validation is not None:
            request.validation.CopyFrom(_validation(spec.validation))
        return self._call(
            self._stub.Generate,
            request,
            options,
            lambda reply, _: parse_generate(generate_dict(reply)),
            request_id=spec.request_id,
        )

    def evaluate(
        self,
        points: npt.ArrayLike,
        grasps: Sequence[GraspLike],
        *,
        frame_id: str,
        **options: Unpack[EvaluateOptions],
    ) -> EvaluateResult:
        """See :meth:`ffhflow_client.GraspClient.evaluate`."""
        spec = build_evaluate(points, grasps, frame_id, options)
        request = pb.EvaluateRequest(
            request_id=spec.request_id,
            points=spec.points.tobytes(),
            frame_id=spec.frame_id,
            grasps=[_grasp_in(g) for g in spec.grasps],
            model=pb.ModelRef(name=spec.model.name or "", version=spec.model.version or ""),
        )
        scene = _scene(spec.scene)
        if scene is not None:
            request.scene.CopyFrom(scene)
        return self._call(
            self._stub.Evaluate,
            request,
            options,
            lambda reply, _: parse_evaluate(evaluate_dict(reply)),
            request_id=spec.request_id,
        )

    def submit_validation(
        self,
        grasps: Sequence[GraspLike],
        *,
        object: ObjectRef | str | Mapping[str, Any],  # noqa: A002 - the API's field name
        **options: Unpack[SubmitOptions],
    ) -> ValidationJob:
        """See :meth:`ffhflow_client.GraspClient.submit_validation`."""
        spec = build_submit(grasps, object, options)
        request = pb.SubmitValidationRequest(
            job_id=spec.job_id or "",
            object=_object(spec.object),
            frame_id=spec.frame_id,
            object_from_frame=list(spec.object_from_frame or ()),
            grasps=[_grasp_in(g) for g in spec.grasps],
            object_pose=list(spec.object_pose or ()),
        )
        settings = _struct(spec.settings)
        if settings is not None:
            request.settings.CopyFrom(settings)
        if spec.timeout_s is not None:
            request.timeout_s = spec.timeout_s
        return self._call(
            self._stub.SubmitValidation,
            request,
            options,
            lambda reply, rid: parse_job(job_dict(reply), rid),
            request_id=spec.request_id,
        )

    def get_validation(self, job_id: str, **options: Unpack[CallOptions]) -> ValidationJob:
        """See :meth:`ffhflow_client.GraspClient.get_validation`."""
        check_options(options, CallOptions, "get_validation")
        return self._call(
            self._stub.GetValidation,
            pb.GetValidationRequest(job_id=job_id),
            options,
            lambda reply, rid: parse_job(job_dict(reply), rid),
        )

    def wait_validation(
        self,
        job_id: str,
        *,
        timeout_s: float = 300.0,
        poll_s: float = 0.5,
        raise_on_failure: bool = True,
        **options: Unpack[CallOptions],
    ) -> ValidationJob:
        """See :meth:`ffhflow_client.GraspClient.wait_validation`."""
        check_options(options, CallOptions, "wait_validation")
        deadline = time.monotonic() + timeout_s
        while True:
            job = self.get_validation(job_id, **options)
            if job.done:
                if job.state == "failed" and raise_on_failure:
                    error = job.error
                    raise ValidationFailed(
                        f"validation job {job.job_id} failed"
                        + (f": {error.code}: {error.message}" if error else ""),
                        field=None if error is None else error.field,
                        request_id=job.request_id,
                    )
                return job
            if time.monotonic() >= deadline:
                raise WaitTimeout(
                    f"validation job {job_id} still {job.state} after {timeout_s:g} s",
                    request_id=job.request_id,
                )
            time.sleep(poll_s)

    def list_models(self, **options: Unpack[CallOptions]) -> tuple[ModelInfo, ...]:
        """See :meth:`ffhflow_client.GraspClient.list_models`."""
        check_options(options, CallOptions, "list_models")
        return self._call(
            self._stub.ListModels,
            pb.ListModelsRequest(),
            options,
            lambda reply, _: tuple(parse_model(model_dict(m)) for m in reply.models),
        )

    def get_model(
        self, name: str, version: str | None = None, **options: Unpack[CallOptions]
    ) -> ModelInfo:
        """One model version (latest unless ``version``), from ``ListModels``.

        Raises:
            ModelNotFound: No such model or version is served.
        """
        check_options(options, CallOptions, "get_model")
        models = [m for m in self.list_models(**options) if m.name == name]
        if version is not None:
            chosen = [m for m in models if m.version == version]
        else:
            chosen = sorted(models, key=lambda m: int(m.version) if m.version.isdigit() else -1)
        if not chosen:
            what = name if version is None else f"{name} version {version}"
            raise error_for(
                code="model_not_found",
                status=404,
                message=f"model {what} is not served",
                field="model",
                grpc_status="NOT_FOUND",
            )
        info = chosen[-1]
        versions = tuple(m.version for m in models)
        return ModelInfo(**{**info.__dict__, "versions": versions})

    def _check_health(self, service: str, options: CallOptions) -> bool:
        return self._call(
            self._health,
            _health_request(service),
            options,
            lambda reply, _: _health_status(bytes(reply)) == _SERVING,
        )

    def live(self, **options: Unpack[CallOptions]) -> bool:
        """Whether the server answers the gRPC health service at all."""
        check_options(options, CallOptions, "live")
        try:
            self._check_health("", {**options, "max_retries": options.get("max_retries", 0)})
        except ConnectionFailed:
            return False
        return True

    def ready(self, **options: Unpack[CallOptions]) -> bool:
        """``grpc.health.v1.Health/Check`` of the whole server is SERVING."""
        check_options(options, CallOptions, "ready")
        return self._check_health("", options)

    def health(self, **options: Unpack[CallOptions]) -> Health:
        """Liveness and readiness together."""
        check_options(options, CallOptions, "health")
        live = self.live(**options)
        return Health(live=live, ready=live and self.ready(**options))

    def wait_until_ready(self, timeout_s: float = 60.0, *, poll_s: float = 0.2) -> None:
        """Poll the health service until SERVING."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if self.ready(max_retries=0):
                    return
            except (ConnectionFailed, RequestTimeout):
                pass
            if time.monotonic() >= deadline:
                raise WaitTimeout(f"{self.target} not ready after {timeout_s:g} s")
            time.sleep(poll_s)


GraspClient = GrpcGraspClient
"""The same class under the name the REST module uses (``ffhflow_client.grpc.GraspClient``)."""

__all__ = ["DEFAULT_TARGET", "GraspClient", "GrpcGraspClient", "error_from_rpc"]
