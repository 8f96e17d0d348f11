"""Unknown per-call keywords: ``TypeError`` with a suggestion, before anything is sent.

The clients point at an address where nothing listens, with ``max_retries=0``: a call that
got as far as the network would raise ``ConnectionFailed`` (or, for gRPC ``live``, return
False), so a ``TypeError`` proves the check runs first. The REST client also counts the
requests its ``httpx.Client`` sends.
"""

from __future__ import annotations

import asyncio
import re
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from ffhflow_client import AsyncGraspClient, GraspClient
from ffhflow_client import errors as E
from ffhflow_client._common import (
    CallOptions,
    EvaluateOptions,
    GenerateOptions,
    SubmitOptions,
    check_options,
    option_keys,
)
from ffhflow_client.grpc import GrpcGraspClient

NOWHERE_HTTP = "http://127.0.0.1:9"
NOWHERE_GRPC = "127.0.0.1:9"
CLOUD = np.zeros((4, 3), dtype=np.float32)

# method, positional arguments, required keywords, the misspelt option, the suggestion
CALLS: list[tuple[str, tuple[Any, ...], dict[str, Any], str, str]] = [
    ("generate", (CLOUD,), {"frame_id": "camera"}, "version", "model_version"),
    ("evaluate", (CLOUD, []), {"frame_id": "camera"}, "model_versoin", "model_version"),
    ("submit_validation", ([],), {"object": "YcbMustardBottle"}, "job", "job_id"),
    ("get_validation", ("job-1",), {}, "timeout_s", "timeout"),
    ("wait_validation", ("job-1",), {}, "retries", "max_retries"),
    ("list_models", (), {}, "request", "request_id"),
    ("get_model", ("ffhflow-lvm",), {}, "headers", "extra_headers"),
    ("live", (), {}, "timout", "timeout"),
    ("ready", (), {}, "max_retry", "max_retries"),
    ("health", (), {}, "requestid", "request_id"),
]
IDS = [call[0] for call in CALLS]


def expected(method: str, key: str, suggestion: str) -> str:
    return re.escape(
        f"{method}() got an unexpected keyword argument {key!r} (did you mean {suggestion!r}?)"
    )


class Sent:
    """Records the HTTP requests an ``httpx`` client sends."""

    def __init__(self) -> None:
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> None:
        self.requests.append(request)

    async def hook(self, request: httpx.Request) -> None:
        self.requests.append(request)


@pytest.fixture()
def sent() -> Sent:
    return Sent()


@pytest.fixture()
def rest(sent: Sent) -> Iterator[GraspClient]:
    http = httpx.Client(event_hooks={"request": [sent]})
    with GraspClient(NOWHERE_HTTP, max_retries=0, timeout=2.0, http_client=http) as client:
        yield client
    http.close()


@pytest.fixture()
def grpc_client() -> Iterator[GrpcGraspClient]:
    with GrpcGraspClient(NOWHERE_GRPC, max_retries=0, timeout=2.0) as client:
        yield client


@pytest.mark.parametrize(("method", "args", "required", "key", "suggestion"), CALLS, ids=IDS)
def test_rest_unknown_option_raises_type_error_and_sends_nothing(
    rest: GraspClient,
    sent: Sent,
    method: str,
    args: tuple[Any, ...],
    required: dict[str, Any],
    key: str,
    suggestion: str,
) -> None:
    with pytest.raises(TypeError, match=expected(method, key, suggestion)):
        getattr(rest, method)(*args, **required, **{key: 1})
    assert sent.requests == []


@pytest.mark.parametrize(("method", "args", "required", "key", "suggestion"), CALLS, ids=IDS)
def test_async_rest_unknown_option_raises_type_error_and_sends_nothing(
    method: str,
    args: tuple[Any, ...],
    required: dict[str, Any],
    key: str,
    suggestion: str,
) -> None:
    sent = Sent()

    async def run() -> None:
        http = httpx.AsyncClient(event_hooks={"request": [sent.hook]})
        async with AsyncGraspClient(NOWHERE_HTTP, max_retries=0, http_client=http) as client:
            await getattr(client, method)(*args, **required, **{key: 1})
        await http.aclose()

    with pytest.raises(TypeError, match=expected(method, key, suggestion)):
        asyncio.run(run())
    assert sent.requests == []


@pytest.mark.parametrize(("method", "args", "required", "key", "suggestion"), CALLS, ids=IDS)
def test_grpc_unknown_option_raises_type_error_before_any_rpc(
    grpc_client: GrpcGraspClient,
    method: str,
    args: tuple[Any, ...],
    required: dict[str, Any],
    key: str,
    suggestion: str,
) -> None:
    with pytest.raises(TypeError, match=expected(method, key, suggestion)):
        getattr(grpc_client, method)(*args, **required, **{key: 1})


def test_the_addresses_are_unreachable_and_known_options_pass(
    rest: GraspClient, sent: Sent, grpc_client: GrpcGraspClient
) -> None:
    """The control: valid options get as far as the network (and fail there)."""
    options: dict[str, Any] = {
        "model": "ffhflow-lvm",
        "model_version": "3",
        "request_id": "robot-1",
        "timeout": 2.0,
        "max_retries": 0,
        "extra_headers": {"x-robot": "arm-1"},
        "top_k": 2,
    }
    with pytest.raises(E.ConnectionFailed):
        rest.generate(CLOUD, frame_id="camera", transport="json", **options)
    with pytest.raises(E.ConnectionFailed):
        rest.get_validation("job-1", request_id="robot-2")
    assert len(sent.requests) == 2
    # transport is a REST option; gRPC's generate accepts and ignores it, as before
    with pytest.raises(E.ConnectionFailed):
        grpc_client.generate(CLOUD, frame_id="camera", transport="json", **options)
    with pytest.raises(E.ConnectionFailed):
        grpc_client.list_models(max_retries=0)
    assert grpc_client.live() is False


def test_every_unknown_keyword_is_named() -> None:
    with pytest.raises(TypeError) as error:
        check_options(
            {"top_k": 1, "version": "3", "topk": 2, "zzz": 0}, GenerateOptions, "generate"
        )
    assert str(error.value) == (
        "generate() got unexpected keyword arguments 'version' (did you mean "
        "'model_version'?), 'topk' (did you mean 'top_k'?), 'zzz'"
    )


def test_allowed_keys_include_the_inherited_call_options() -> None:
    call = option_keys(CallOptions)
    assert call == {"request_id", "timeout", "max_retries", "extra_headers"}
    for options_type in (GenerateOptions, EvaluateOptions, SubmitOptions):
        assert call < option_keys(options_type)
    assert {"model_version", "transport", "validation"} <= option_keys(GenerateOptions)
    check_options({"request_id": "a", "frame_id": "object"}, SubmitOptions, "submit_validation")
    with pytest.raises(TypeError, match=r"evaluate\(\) .* 'top_k'$"):
        check_options({"top_k": 3}, EvaluateOptions, "evaluate")
