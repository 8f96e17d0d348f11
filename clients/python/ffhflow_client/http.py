"""REST clients: :class:`GraspClient` (sync) and :class:`AsyncGraspClient` (asyncio), on httpx.

Both build every request with the same :class:`_RestCore` (the ``_prepare_*`` methods) and
differ only in how they send it and sleep between retries. Clouds travel as
``application/octet-stream`` (N x 3 float32 little-endian) with the other fields as query
parameters by default; ``transport="json"`` sends one JSON body instead.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Generic, Self, TypeVar, Unpack
from urllib.parse import quote

import httpx
import numpy as np
import numpy.typing as npt

from ffhflow_client._common import (
    DEFAULT_TIMEOUT,
    NOT_GIVEN,
    CallOptions,
    EvaluateOptions,
    GenerateOptions,
    GenerateSpec,
    GraspLike,
    RetryPolicy,
    SubmitOptions,
    Timeout,
    TimeoutArg,
    Transport,
    build_evaluate,
    build_generate,
    build_submit,
    check_options,
    check_request_id,
    parse_retry_after,
    resolve_timeout,
)
from ffhflow_client.errors import (
    ConnectionFailed,
    GraspClientError,
    InvalidPointCloud,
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
DEFAULT_URL = "http://localhost:8000"
USER_AGENT = "ffhflow-client/0.1.0"


@dataclass(frozen=True)
class _Prepared(Generic[T]):
    """One HTTP request, ready to send (and re-send on retry), plus how to read its answer."""

    method: str
    path: str
    request_id: str
    timeout: Timeout
    max_retries: int
    parse: Callable[[httpx.Response, str], T]
    params: Mapping[str, Any] | None = None
    content: bytes | None = None
    json_body: Any = None
    headers: Mapping[str, str] | None = None
    ok_statuses: frozenset[int] = frozenset()
    """Non-2xx statuses that are answers, not errors (e.g. 503 from /v2/health/ready)."""


def _json(response: httpx.Response, request_id: str) -> Any:
    try:
        return response.json()
    except ValueError as error:
        raise InvalidResponse(
            f"{response.request.url.path}: answer is not JSON ({error})",
            status=response.status_code,
            request_id=request_id,
        ) from error


def _parsed(
    function: Callable[[Any], T],
) -> Callable[[httpx.Response, str], T]:
    def parse(response: httpx.Response, request_id: str) -> T:
        data = _json(response, request_id)
        try:
            return function(data)
        except (KeyError, TypeError, ValueError) as error:
            raise InvalidResponse(
                f"{response.request.url.path}: unexpected answer ({error!r})",
                status=response.status_code,
                request_id=request_id,
            ) from error

    return parse


def error_from_response(response: httpx.Response, request_id: str) -> GraspClientError:
    """The exception of a non-2xx answer: ``{"error": {"code", "message", "field"}}`` on
    ``/v1``, ``{"error": "..."}`` on ``/v2``, anything else by status."""
    echoed = response.headers.get("x-request-id") or request_id
    retry_after = parse_retry_after(response.headers.get("retry-after"))
    code: str | None = None
    field: str | None = None
    message = response.reason_phrase or f"HTTP {response.status_code}"
    try:
        data = response.json()
    except ValueError:
        data = None
        if response.text:
            message = response.text.strip().splitlines()[0][:300]
    if isinstance(data, dict):
        error = data.get("error")
        if isinstance(error, dict):
            code = error.get("code")
            message = str(error.get("message", message))
            field = error.get("field")
        elif isinstance(error, str):
            message = error
        echoed = str(data.get("request_id") or echoed)
    return error_for(
        code=code,
        status=response.status_code,
        message=message,
        field=field,
        request_id=echoed,
        retry_after_s=retry_after,
    )


def _json_points(points: Any) -> list[list[float]]:
    """The cloud as JSON numbers; JSON has no NaN / inf, so those are refused here."""
    if not np.isfinite(points).all():
        raise InvalidPointCloud(
            "points: NaN or inf cannot travel as JSON (use the binary transport to let the "
            "server report them)",
            field="points",
            status=0,
        )
    values: list[list[float]] = points.astype(float).tolist()
    return values


def _job_with_id(data: Any, request_id: str) -> ValidationJob:
    return parse_job(data, request_id)


class _RestCore:
    """Configuration and request building shared by the sync and async REST clients."""

    def __init__(
        self,
        base_url: str,
        *,
        api_key: str | None,
        timeout: Timeout | float | None,
        retry: RetryPolicy | None,
        max_retries: int | None,
        headers: Mapping[str, str] | None,
        transport: Transport,
    ) -> None:
        self.base_url = base_url.rstrip("/")
        self.api_key = api_key
        self.timeout = resolve_timeout(timeout, Timeout())
        policy = retry or RetryPolicy()
        if max_retries is not None:
            policy = RetryPolicy(
                max_retries, policy.initial_backoff_s, policy.max_backoff_s, policy.jitter
            )
        self.retry = policy
        self.headers = dict(headers or {})
        self.transport: Transport = transport

    # -- shared plumbing -------------------------------------------------------------------

    def headers_for(self, prepared: _Prepared[Any]) -> dict[str, str]:
        headers = {"user-agent": USER_AGENT, **self.headers, "x-request-id": prepared.request_id}
        if self.api_key:
            headers["authorization"] = f"Bearer {self.api_key}"
        headers.update(prepared.headers or {})
        return headers

    @staticmethod
    def httpx_timeout(timeout: Timeout) -> httpx.Timeout:
        return httpx.Timeout(
            connect=timeout.connect, read=timeout.read, write=timeout.read, pool=timeout.connect
        )

    def _prepare(
        self,
        method: str,
        path: str,
        parse: Callable[[httpx.Response, str], T],
        options: CallOptions,
        *,
        request_id: str | None = None,
        **fields: Any,
    ) -> _Prepared[T]:
        timeout: TimeoutArg = options.get("timeout", NOT_GIVEN)
        retries = options.get("max_retries")
        headers = {**fields.pop("headers", {}), **(options.get("extra_headers") or {})}
        return _Prepared(
            method=method,
            path=path,
            request_id=request_id or check_request_id(options.get("request_id")),
            timeout=resolve_timeout(timeout, self.timeout),
            max_retries=self.retry.max_retries if retries is None else retries,
            parse=parse,
            headers=headers,
            **fields,
        )

    def finish(self, prepared: _Prepared[T], response: httpx.Response) -> T:
        """The parsed answer, or the mapped error."""
        if response.is_success or response.status_code in prepared.ok_statuses:
            return prepared.parse(response, prepared.request_id)
        raise error_from_response(response, prepared.request_id)

    @staticmethod
    def transport_error(error: httpx.HTTPError, prepared: _Prepared[Any]) -> GraspClientError:
        """Our exception for an httpx failure (no answer from the server)."""
        where = f"{prepared.method} {prepared.path}"
        if isinstance(error, httpx.ConnectTimeout):
            return ConnectionFailed(
                f"{where}: connect timed out ({error})", request_id=prepared.request_id
            )
        if isinstance(error, httpx.TimeoutException):
            return RequestTimeout(
                f"{where}: timed out waiting for the answer ({type(error).__name__})",
                request_id=prepared.request_id,
            )
        return ConnectionFailed(
            f"{where}: {type(error).__name__}: {error}", request_id=prepared.request_id
        )

    # -- request builders ------------------------------------------------------------------

    def prepare_generate(
        self, points: npt.ArrayLike, frame_id: str, options: GenerateOptions
    ) -> _Prepared[GenerateResult]:
        spec = build_generate(points, frame_id, options)
        transport = options.get("transport") or self.transport
        parse = _parsed(parse_generate)
        if transport == "json":
            return self._prepare(
                "POST",
                "/v1/grasps/generate",
                parse,
                options,
                request_id=spec.request_id,
                json_body=self._generate_json(spec),
            )
        if transport != "binary":
            raise ValueError(f"transport: 'binary' or 'json', not {transport!r}")
        return self._prepare(
            "POST",
            "/v1/grasps/generate",
            parse,
            options,
            request_id=spec.request_id,
            params=self._generate_query(spec),
            content=spec.points.tobytes(),
            headers={"content-type": "application/octet-stream"},
        )

    @staticmethod
    def _generate_query(spec: GenerateSpec) -> dict[str, Any]:
        params: dict[str, Any] = {
            k: (str(v).lower() if isinstance(v, bool) else v)
            for k, v in spec.scalar_fields().items()
        }
        if spec.T_target_from_sensor is not None:
            params["T_target_from_sensor"] = ",".join(repr(v) for v in spec.T_target_from_sensor)
        if spec.scene is not None:
            params["scene"] = json.dumps(spec.scene.to_wire())
        if spec.validation is not None:
            params["validation"] = json.dumps(spec.validation.to_wire())
        if spec.model.name:
            params["model"] = spec.model.name
        if spec.model.version:
            params["model_version"] = spec.model.version
        return params

    @staticmethod
    def _generate_json(spec: GenerateSpec) -> dict[str, Any]:
        body: dict[str, Any] = {
            "request_id": spec.request_id,
            "points": _json_points(spec.points),
            **spec.scalar_fields(),
        }
        if spec.T_target_from_sensor is not None:
            body["T_target_from_sensor"] = [
                list(spec.T_target_from_sensor[i : i + 4]) for i in range(0, 16, 4)
            ]
        if spec.scene is not None:
            body["scene"] = spec.scene.to_wire()
        if spec.validation is not None:
            body["validation"] = spec.validation.to_wire()
        if spec.model.name or spec.model.version:
            body["model"] = {"name": spec.model.name, "version": spec.model.version}
        return body

    def prepare_evaluate(
        self,
        points: npt.ArrayLike,
        grasps: Sequence[GraspLike],
        frame_id: str,
        options: EvaluateOptions,
    ) -> _Prepared[EvaluateResult]:
        spec = build_evaluate(points, grasps, frame_id, options)
        body: dict[str, Any] = {
            "request_id": spec.request_id,
            "points": _json_points(spec.points),
            "frame_id": spec.frame_id,
            "grasps": list(spec.grasps),
        }
        if spec.scene is not None:
            body["scene"] = spec.scene.to_wire()
        if spec.model.name or spec.model.version:
            body["model"] = {"name": spec.model.name, "version": spec.model.version}
        return self._prepare(
            "POST",
            "/v1/grasps/evaluate",
            _parsed(parse_evaluate),
            options,
            request_id=spec.request_id,
            json_body=body,
        )

    def prepare_submit(
        self,
        grasps: Sequence[GraspLike],
        obj: ObjectRef | str | Mapping[str, Any],
        options: SubmitOptions,
    ) -> _Prepared[ValidationJob]:
        spec = build_submit(grasps, obj, options)
        return self._prepare(
            "POST",
            "/v1/validations",
            lambda r, rid: _parsed(lambda d: _job_with_id(d, rid))(r, rid),
            options,
            request_id=spec.request_id,
            json_body=spec.json_body(),
        )

    def prepare_get_validation(self, job_id: str, options: CallOptions) -> _Prepared[ValidationJob]:
        check_options(options, CallOptions, "get_validation")
        return self._prepare(
            "GET",
            f"/v1/validations/{quote(job_id, safe='')}",
            lambda r, rid: _parsed(lambda d: _job_with_id(d, rid))(r, rid),
            options,
        )

    def prepare_list_models(self, options: CallOptions) -> _Prepared[tuple[ModelInfo, ...]]:
        check_options(options, CallOptions, "list_models")
        return self._prepare(
            "GET",
            "/v1/models",
            _parsed(lambda d: tuple(parse_model(m) for m in d["models"])),
            options,
        )

    def prepare_get_model(
        self, name: str, version: str | None, options: CallOptions
    ) -> _Prepared[ModelInfo]:
        check_options(options, CallOptions, "get_model")
        path = f"/v1/models/{quote(name, safe='')}"
        if version is not None:
            path += f"/versions/{quote(version, safe='')}"
        return self._prepare("GET", path, _parsed(parse_model), options)

    def prepare_live(self, options: CallOptions) -> _Prepared[bool]:
        check_options(options, CallOptions, "live")
        return self._prepare(
            "GET",
            "/v2/health/live",
            lambda r, rid: r.is_success and bool(_json(r, rid).get("live", True)),
            options,
        )

    def prepare_ready(self, options: CallOptions) -> _Prepared[tuple[bool, str | None]]:
        check_options(options, CallOptions, "ready")

        def parse(response: httpx.Response, request_id: str) -> tuple[bool, str | None]:
            try:
                data = response.json()
            except ValueError:
                data = {}
            ready = response.is_success and bool(data.get("ready", True))
            reason = data.get("reason") or data.get("error")
            return ready, None if ready else (str(reason) if reason else None)

        return self._prepare(
            "GET", "/v2/health/ready", parse, options, ok_statuses=frozenset({503})
        )


def _job_done(job: ValidationJob) -> ValidationJob:
    if job.state == "failed":
        error = job.error
        raise ValidationFailed(
            f"validation job {job.job_id} failed"
            + (f": {error.code}: {error.message}" if error else ""),
            code="validation_failed",
            field=None if error is None else error.field,
            request_id=job.request_id,
        )
    return job


class GraspClient:
    """Synchronous REST client of the grasp service.

    Arguments:
        base_url: e.g. ``http://localhost:8000``.
        api_key: Sent as ``Authorization: Bearer <key>`` when the server has keys.
        timeout: :class:`Timeout` (default connect 5 s, read 60 s), a number for both, or None.
        retry: Backoff policy (default: 2 retries, 0.5 s doubling to 8 s, 25 % jitter).
        max_retries: Shortcut to override ``retry.max_retries``.
        headers: Extra headers on every request.
        transport: ``"binary"`` (default) or ``"json"`` for generate's cloud.
        http_client: An ``httpx.Client`` to use (e.g. with a mock transport); not closed here.

    Every method also takes the :class:`~ffhflow_client._common.CallOptions`
    (``request_id``, ``timeout``, ``max_retries``, ``extra_headers``). An unknown keyword
    raises ``TypeError`` (with the closest valid name) before anything is sent.
    """

    def __init__(
        self,
        base_url: str = DEFAULT_URL,
        *,
        api_key: str | None = None,
        timeout: Timeout | float | None = DEFAULT_TIMEOUT,
        retry: RetryPolicy | None = None,
        max_retries: int | None = None,
        headers: Mapping[str, str] | None = None,
        transport: Transport = "binary",
        http_client: httpx.Client | None = None,
    ) -> None:
        self._core = _RestCore(
            base_url,
            api_key=api_key,
            timeout=timeout,
            retry=retry,
            max_retries=max_retries,
            headers=headers,
            transport=transport,
        )
        self._own = http_client is None
        self._http = http_client or httpx.Client(base_url=self._core.base_url)

    @property
    def base_url(self) -> str:
        return self._core.base_url

    def close(self) -> None:
        if self._own:
            self._http.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _send(self, prepared: _Prepared[T]) -> T:
        attempt = 0
        while True:
            try:
                response = self._http.request(
                    prepared.method,
                    self._core.base_url + prepared.path,
                    params=prepared.params,
                    content=prepared.content,
                    json=prepared.json_body,
                    headers=self._core.headers_for(prepared),
                    timeout=self._core.httpx_timeout(prepared.timeout),
                )
                return self._core.finish(prepared, response)
            except httpx.HTTPError as error:
                failure = self._core.transport_error(error, prepared)
                failure.__cause__ = error
            except GraspClientError as error:
                failure = error
            if not failure.retryable or attempt >= prepared.max_retries:
                raise failure
            time.sleep(self._core.retry.delay(attempt, failure.retry_after_s))
            attempt += 1

    def generate(
        self, points: npt.ArrayLike, *, frame_id: str, **options: Unpack[GenerateOptions]
    ) -> GenerateResult:
        """Ranked grasps for one segmented object's (N, 3) cloud [m] in ``frame_id``.

        ``options`` are those of :class:`GenerateOptions`, e.g. ``top_k``, ``seed``,
        ``scene`` and ``collision_free_only=True`` (with a ``scene``: only collision-free
        grasps, the best ``top_k`` of them, fewer or none when fewer are free).
        """
        return self._send(self._core.prepare_generate(points, frame_id, options))

    def evaluate(
        self,
        points: npt.ArrayLike,
        grasps: Sequence[GraspLike],
        *,
        frame_id: str,
        **options: Unpack[EvaluateOptions],
    ) -> EvaluateResult:
        """Scores, collision flags and closing checks of supplied grasps (request order)."""
        return self._send(self._core.prepare_evaluate(points, grasps, frame_id, options))

    def submit_validation(
        self,
        grasps: Sequence[GraspLike],
        *,
        object: ObjectRef | str | Mapping[str, Any],  # noqa: A002 - the API's field name
        **options: Unpack[SubmitOptions],
    ) -> ValidationJob:
        """Queue a PyBullet lift test of ``grasps`` (idempotent on ``job_id``)."""
        return self._send(self._core.prepare_submit(grasps, object, options))

    def get_validation(self, job_id: str, **options: Unpack[CallOptions]) -> ValidationJob:
        """A validation job's state and outcomes."""
        return self._send(self._core.prepare_get_validation(job_id, options))

    def wait_validation(
        self,
        job_id: str,
        *,
        timeout_s: float = 300.0,
        poll_s: float = 0.5,
        raise_on_failure: bool = True,
        **options: Unpack[CallOptions],
    ) -> ValidationJob:
        """Poll until the job succeeded (or failed: :class:`ValidationFailed`).

        Raises:
            WaitTimeout: Not done after ``timeout_s``.
        """
        check_options(options, CallOptions, "wait_validation")
        deadline = time.monotonic() + timeout_s
        while True:
            job = self.get_validation(job_id, **options)
            if job.done:
                return _job_done(job) if raise_on_failure else job
            if time.monotonic() >= deadline:
                raise WaitTimeout(
                    f"validation job {job_id} still {job.state} after {timeout_s:g} s",
                    request_id=job.request_id,
                )
            time.sleep(poll_s)

    def list_models(self, **options: Unpack[CallOptions]) -> tuple[ModelInfo, ...]:
        """Every model version the server loaded."""
        return self._send(self._core.prepare_list_models(options))

    def get_model(
        self, name: str, version: str | None = None, **options: Unpack[CallOptions]
    ) -> ModelInfo:
        """One model (latest version unless ``version``), with ``versions``."""
        return self._send(self._core.prepare_get_model(name, version, options))

    def live(self, **options: Unpack[CallOptions]) -> bool:
        """``/v2/health/live``."""
        return self._send(self._core.prepare_live(options))

    def ready(self, **options: Unpack[CallOptions]) -> bool:
        """``/v2/health/ready`` (strict: every model loaded and warmed up)."""
        return self._send(self._core.prepare_ready(options))[0]

    def health(self, **options: Unpack[CallOptions]) -> Health:
        """Liveness and readiness together."""
        check_options(options, CallOptions, "health")
        live = self.live(**options)
        ready, reason = self._send(self._core.prepare_ready(options))
        return Health(live=live, ready=ready, reason=reason)

    def wait_until_ready(self, timeout_s: float = 60.0, *, poll_s: float = 0.2) -> None:
        """Poll readiness until true (connection errors count as not ready yet)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if self.ready(max_retries=0):
                    return
            except (ConnectionFailed, RequestTimeout):
                pass
            if time.monotonic() >= deadline:
                raise WaitTimeout(f"{self.base_url} not ready after {timeout_s:g} s")
            time.sleep(poll_s)


class AsyncGraspClient:
    """Asyncio REST client: the methods of :class:`GraspClient`, as coroutines."""

    def __init__(
        self,
        base_url: str = DEFAULT_URL,
        *,
        api_key: str | None = None,
        timeout: Timeout | float | None = DEFAULT_TIMEOUT,
        retry: RetryPolicy | None = None,
        max_retries: int | None = None,
        headers: Mapping[str, str] | None = None,
        transport: Transport = "binary",
        http_client: httpx.AsyncClient | None = None,
    ) -> None:
        self._core = _RestCore(
            base_url,
            api_key=api_key,
            timeout=timeout,
            retry=retry,
            max_retries=max_retries,
            headers=headers,
            transport=transport,
        )
        self._own = http_client is None
        self._http = http_client or httpx.AsyncClient(base_url=self._core.base_url)

    @property
    def base_url(self) -> str:
        return self._core.base_url

    async def close(self) -> None:
        if self._own:
            await self._http.aclose()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def _send(self, prepared: _Prepared[T]) -> T:
        attempt = 0
        while True:
            try:
                response = await self._http.request(
                    prepared.method,
                    self._core.base_url + prepared.path,
                    params=prepared.params,
                    content=prepared.content,
                    json=prepared.json_body,
                    headers=self._core.headers_for(prepared),
                    timeout=self._core.httpx_timeout(prepared.timeout),
                )
                return self._core.finish(prepared, response)
            except httpx.HTTPError as error:
                failure = self._core.transport_error(error, prepared)
                failure.__cause__ = error
            except GraspClientError as error:
                failure = error
            if not failure.retryable or attempt >= prepared.max_retries:
                raise failure
            await asyncio.sleep(self._core.retry.delay(attempt, failure.retry_after_s))
            attempt += 1

    async def generate(
        self, points: npt.ArrayLike, *, frame_id: str, **options: Unpack[GenerateOptions]
    ) -> GenerateResult:
        """See :meth:`GraspClient.generate`."""
        return await self._send(self._core.prepare_generate(points, frame_id, options))

    async def evaluate(
        self,
        points: npt.ArrayLike,
        grasps: Sequence[GraspLike],
        *,
        frame_id: str,
        **options: Unpack[EvaluateOptions],
    ) -> EvaluateResult:
        """See :meth:`GraspClient.evaluate`."""
        return await self._send(self._core.prepare_evaluate(points, grasps, frame_id, options))

    async def submit_validation(
        self,
        grasps: Sequence[GraspLike],
        *,
        object: ObjectRef | str | Mapping[str, Any],  # noqa: A002 - the API's field name
        **options: Unpack[SubmitOptions],
    ) -> ValidationJob:
        """See :meth:`GraspClient.submit_validation`."""
        return await self._send(self._core.prepare_submit(grasps, object, options))

    async def get_validation(self, job_id: str, **options: Unpack[CallOptions]) -> ValidationJob:
        """See :meth:`GraspClient.get_validation`."""
        return await self._send(self._core.prepare_get_validation(job_id, options))

    async def wait_validation(
        self,
        job_id: str,
        *,
        timeout_s: float = 300.0,
        poll_s: float = 0.5,
        raise_on_failure: bool = True,
        **options: Unpack[CallOptions],
    ) -> ValidationJob:
        """See :meth:`GraspClient.wait_validation`."""
        check_options(options, CallOptions, "wait_validation")
        deadline = time.monotonic() + timeout_s
        while True:
            job = await self.get_validation(job_id, **options)
            if job.done:
                return _job_done(job) if raise_on_failure else job
            if time.monotonic() >= deadline:
                raise WaitTimeout(
                    f"validation job {job_id} still {job.state} after {timeout_s:g} s",
                    request_id=job.request_id,
                )
            await asyncio.sleep(poll_s)

    async def list_models(self, **options: Unpack[CallOptions]) -> tuple[ModelInfo, ...]:
        """See :meth:`GraspClient.list_models`."""
        return await self._send(self._core.prepare_list_models(options))

    async def get_model(
        self, name: str, version: str | None = None, **options: Unpack[CallOptions]
    ) -> ModelInfo:
        """See :meth:`GraspClient.get_model`."""
        return await self._send(self._core.prepare_get_model(name, version, options))

    async def live(self, **options: Unpack[CallOptions]) -> bool:
        """See :meth:`GraspClient.live`."""
        return await self._send(self._core.prepare_live(options))

    async def ready(self, **options: Unpack[CallOptions]) -> bool:
        """See :meth:`GraspClient.ready`."""
        return (await self._send(self._core.prepare_ready(options)))[0]

    async def health(self, **options: Unpack[CallOptions]) -> Health:
        """See :meth:`GraspClient.health`."""
        check_options(options, CallOptions, "health")
        live = await self.live(**options)
        ready, reason = await self._send(self._core.prepare_ready(options))
        return Health(live=live, ready=ready, reason=reason)

    async def wait_until_ready(self, timeout_s: float = 60.0, *, poll_s: float = 0.2) -> None:
        """See :meth:`GraspClient.wait_until_ready`."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if await self.ready(max_retries=0):
                    return
            except (ConnectionFailed, RequestTimeout):
                pass
            if time.monotonic() >= deadline:
                raise WaitTimeout(f"{self.base_url} not ready after {timeout_s:g} s")
            await asyncio.sleep(poll_s)


__all__ = ["DEFAULT_URL", "AsyncGraspClient", "GraspClient", "error_from_response"]
