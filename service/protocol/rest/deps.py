"""FastAPI dependencies: the data plane, authentication and bounded body reading."""

from __future__ import annotations

from typing import Annotated, Literal, TypeVar

from fastapi import Depends, Request
from pydantic import BaseModel, ValidationError

from service.errors import InvalidInput, PayloadTooLarge, UnsupportedMediaType
from service.protocol.dataplane import DataPlane
from service.protocol.rest.errors import schema_error

M = TypeVar("M", bound=BaseModel)

BodyKind = Literal["json", "float32", "npy"]

_MEDIA_TYPES: dict[str, BodyKind] = {
    "application/json": "json",
    "application/octet-stream": "float32",
    "application/x-npy": "npy",
    "application/npy": "npy",
}


def get_dataplane(request: Request) -> DataPlane:
    """The data plane the app was created with."""
    dataplane: DataPlane = request.app.state.dataplane
    return dataplane


DataPlaneDep = Annotated[DataPlane, Depends(get_dataplane)]


def require_auth(request: Request, dataplane: DataPlaneDep) -> None:
    """Bearer-token check (every route but health)."""
    dataplane.authenticate(request.headers.get("authorization"))


AuthDep = Depends(require_auth)


def body_kind(request: Request, allowed: tuple[BodyKind, ...] = ("json",)) -> BodyKind:
    """The kind of body from ``Content-Type`` (no header = JSON).

    Raises:
        UnsupportedMediaType: A content type the endpoint does not read (415).
    """
    header = request.headers.get("content-type")
    media = (header or "application/json").split(";")[0].strip().lower()
    kind = _MEDIA_TYPES.get(media)
    if media.endswith("+json"):
        kind = "json"
    if kind is None or kind not in allowed:
        names = [name for name, k in _MEDIA_TYPES.items() if k in allowed]
        raise UnsupportedMediaType(
            f"content type {media!r} is not accepted here; use one of {names}",
            field="content-type",
        )
    return kind


async def read_body(request: Request, limit: int) -> bytes:
    """The request body, refused as soon as it exceeds ``limit`` bytes.

    Raises:
        PayloadTooLarge: Declared or actual length over ``limit`` (413).
        InvalidInput: A malformed ``Content-Length``.
    """
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            length = int(declared)
        except ValueError as error:
            raise InvalidInput("content-length: not an integer", field="content-length") from error
        if length > limit:
            raise PayloadTooLarge(
                f"body of {length} bytes exceeds the limit of {limit} bytes", field="body"
            )
    chunks: list[bytes] = []
    received = 0
    async for chunk in request.stream():
        received += len(chunk)
        if received > limit:
            raise PayloadTooLarge(f"body exceeds the limit of {limit} bytes", field="body")
        chunks.append(chunk)
    return b"".join(chunks)


def parse_json(model: type[M], body: bytes, *, prefix: str = "") -> M:
    """Validate a JSON body against ``model`` (422 on mismatch, 400 on malformed JSON)."""
    if not body.strip():
        raise InvalidInput("body: empty; expected a JSON object", field="body")
    try:
        return model.model_validate_json(body)
    except ValidationError as error:
        raise schema_error(list(error.errors()), prefix=prefix) from error
