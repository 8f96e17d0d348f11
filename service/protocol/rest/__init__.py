"""The REST transport (FastAPI): parse -> data plane -> encode. Never imports ``grpc``."""

from service.protocol.rest.app import create_app

__all__ = ["create_app"]
