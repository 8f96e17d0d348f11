"""``ServiceSettings``: every knob of the grasp server, read once from the environment.

Built in the composition root (``service/server.py``) or passed to
``create_app(settings=...)``; never at import and never in the hot path (engineering guide,
guideline 5). Every field reads ``FFHFLOW_<NAME>`` (e.g. ``FFHFLOW_MAX_IN_FLIGHT=8``); list
fields take JSON (``'["a", "b"]'``) or comma-separated text (``a,b``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

MIB = 1024 * 1024


class ServiceSettings(BaseSettings):
    """Settings of one server process (REST and gRPC share them)."""

    model_config = SettingsConfigDict(
        env_prefix="FFHFLOW_", extra="ignore", frozen=True, validate_default=True
    )

    # --- where to listen -------------------------------------------------------------
    host: str = "0.0.0.0"
    """Address both servers bind to."""
    http_port: int = Field(default=8000, ge=0, le=65535)
    """REST port (OpenAPI at ``/docs``, metrics at ``/metrics``); 0 = any free port."""
    grpc_port: int | None = Field(default=8001, ge=0, le=65535)
    """gRPC port (``ffhflow.v1.GraspService``, health, reflection); 0 = any free port,
    unset (``FFHFLOW_GRPC_PORT=``) = no gRPC server."""

    # --- models ----------------------------------------------------------------------
    model_store: Path = Path("model_store")
    """Root of ``<model>/<version>/`` folders (serving conventions section 7)."""
    default_model: str | None = None
    """Model used when a request names none; None = the store's default."""
    model_versions: Literal["latest", "all"] = "latest"
    """Which versions of each model are served: the highest only, or every valid one (a
    request then picks one by ``model.version``; the default is still the highest)."""

    # --- limits (serving conventions section 3) ----------------------------------------
    max_request_bytes: int = Field(default=64 * MIB, ge=1024)
    """Largest HTTP body and gRPC message, received or sent [B]; larger -> 413 /
    RESOURCE_EXHAUSTED."""
    max_points: int = Field(default=100_000, ge=1)
    """Most points per cloud; more -> 413 unless the request sets ``downsample``."""
    max_samples: int = Field(default=1000, ge=1)
    """Largest ``num_samples``."""
    default_num_samples: int = Field(default=100, ge=1)
    """``num_samples`` when a request gives none."""
    default_top_k: int = Field(default=20, ge=1)
    """``top_k`` when a request gives none (capped at ``num_samples``)."""
    max_grasps_evaluate: int = Field(default=1000, ge=1)
    """Most grasps in one evaluate request."""

    # --- concurrency (serving conventions section 6) -----------------------------------
    worker_threads: int = Field(default=2, ge=1, le=256)
    """Size of the thread pool that runs pipeline stages off the event loop."""
    max_in_flight: int = Field(default=4, ge=1)
    """Requests admitted at once (REST and gRPC together); beyond it 503 / RESOURCE_EXHAUSTED
    ``overloaded`` with ``Retry-After``, instead of an unbounded queue."""
    retry_after_s: int = Field(default=1, ge=0)
    """``Retry-After`` sent with 503 / 429 [s]."""
    intra_op_threads: int = Field(default=1, ge=0)
    """onnxruntime intra-op threads per session (0 = onnxruntime's default). Keep
    ``worker_threads * intra_op_threads <= cores``."""
    inter_op_threads: int = Field(default=1, ge=0)
    """onnxruntime inter-op threads per session (0 = onnxruntime's default)."""

    # --- lifecycle ---------------------------------------------------------------------
    drain_timeout_s: float = Field(default=30.0, ge=0.0, le=600.0)
    """After SIGTERM: how long in-flight requests may take before the servers stop [s]."""

    # --- security ------------------------------------------------------------------------
    api_keys: Annotated[tuple[SecretStr, ...], NoDecode] = ()
    """Bearer tokens accepted on every route but health (REST ``Authorization: Bearer``,
    gRPC ``authorization`` metadata); empty = no authentication."""

    # --- simulation validation (optional) ---------------------------------------------
    sim_queue_url: str | None = None
    """Sim job queue (``sqlite:///...`` or ``redis://...``, see ``docs/sim-queue.md``);
    unset = ``/v1/validations`` answers 501 ``not_installed``."""
    sim_queue_name: str = "ffhflow_sim"
    """Queue name shared with the workers."""
    sim_required: bool = False
    """Readiness also requires the sim queue to answer."""
    validation_timeout_s: float = Field(default=300.0, gt=0.0, le=3600.0)
    """Per-job timeout of validation jobs whose request sets none [s]."""

    # --- logging ------------------------------------------------------------------------
    log_level: Literal["debug", "info", "warning", "error"] = "info"
    """Level of the JSON logs on stderr."""
    log_json: bool = True
    """One JSON object per log line (False: plain text, for a terminal)."""

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value: object) -> object:
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                return tuple(json.loads(text))
            return tuple(part.strip() for part in text.split(",") if part.strip())
        return value

    @field_validator("api_keys")
    @classmethod
    def _keys_not_trivial(cls, keys: tuple[SecretStr, ...]) -> tuple[SecretStr, ...]:
        for key in keys:
            if len(key.get_secret_value()) < 8:
                raise ValueError("every API key needs at least 8 characters")
        return keys

    @field_validator("grpc_port", "default_model", "sim_queue_url", mode="before")
    @classmethod
    def _empty_is_none(cls, value: object) -> object:
        return None if value == "" else value

    @model_validator(mode="after")
    def _consistent(self) -> ServiceSettings:
        if self.default_num_samples > self.max_samples:
            raise ValueError("default_num_samples must not exceed max_samples")
        if self.sim_required and self.sim_queue_url is None:
            raise ValueError("sim_required needs sim_queue_url")
        if self.grpc_port is not None and self.grpc_port != 0 and self.grpc_port == self.http_port:
            raise ValueError("http_port and grpc_port must differ")
        return self
