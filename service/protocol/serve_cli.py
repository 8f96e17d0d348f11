"""``ffhflow serve``: the REST + gRPC grasp server (settings from ``FFHFLOW_*``, flags win).

Registered in ``service/cli.py`` as ``"serve": ("service.protocol.serve_cli", ...)``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from pydantic import ValidationError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of ``ffhflow serve``; unset flags keep the environment's (or default) value."""
    parser.add_argument("--host", help="bind address (FFHFLOW_HOST, default 0.0.0.0)")
    parser.add_argument(
        "--port", type=int, dest="http_port", help="REST port (FFHFLOW_HTTP_PORT, default 8000)"
    )
    parser.add_argument("--grpc-port", type=int, help="gRPC port (FFHFLOW_GRPC_PORT, default 8001)")
    parser.add_argument("--no-grpc", action="store_true", help="serve REST only")
    parser.add_argument(
        "--model-store",
        type=Path,
        help="model store root with <model>/<version>/ (FFHFLOW_MODEL_STORE, default model_store)",
    )


def settings_from_args(args: argparse.Namespace) -> Any:
    """``ServiceSettings`` from the environment, overridden by the given flags."""
    from service.config import ServiceSettings

    overrides: dict[str, Any] = {
        key: getattr(args, key)
        for key in ("host", "http_port", "grpc_port", "model_store")
        if getattr(args, key, None) is not None
    }
    if getattr(args, "no_grpc", False):
        overrides["grpc_port"] = None
    return ServiceSettings(**overrides)


def run(args: argparse.Namespace) -> int:
    """Start the server; returns the process exit code (2 for invalid settings)."""
    try:
        settings = settings_from_args(args)
    except ValidationError as error:
        sys.stderr.write(f"ffhflow serve: invalid settings:\n{error}\n")
        return 2
    from service.server import serve

    return serve(settings)
