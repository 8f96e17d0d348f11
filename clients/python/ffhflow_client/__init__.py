"""Python SDK of the FFHFlow grasp service (DLR-HIT Hand II).

>>> from ffhflow_client import GraspClient                      # doctest: +SKIP
>>> with GraspClient("http://localhost:8000") as client:        # doctest: +SKIP
...     result = client.generate(cloud, frame_id="camera", top_k=5, seed=0)
...     best = result.grasps[0]
...     best.matrix, best.quaternion_xyzw, best.joint_positions, best.scores.score

REST: :class:`GraspClient`, :class:`AsyncGraspClient` (``ffhflow_client.http``). gRPC:
``ffhflow_client.grpc.GrpcGraspClient`` (``grpc`` extra). Pictures:
``ffhflow_client.pictures`` (``pictures`` extra). Errors: ``ffhflow_client.errors``.
This package never imports torch, onnxruntime, fcl or the server package ``service``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ffhflow_client._common import NOT_GIVEN, RetryPolicy, Scene, SceneBox, Timeout
from ffhflow_client._common import validation_options as validation_options
from ffhflow_client.clouds import read_cloud
from ffhflow_client.errors import (
    APIError,
    ConnectionFailed,
    GraspClientError,
    InvalidPointCloud,
    InvalidRequest,
    ModelNotFound,
    ModelNotReady,
    Overloaded,
    QueueFull,
    RequestTimeout,
)
from ffhflow_client.http import AsyncGraspClient, GraspClient
from ffhflow_client.types import (
    EvaluateResult,
    GenerateResult,
    Grasp,
    GraspInput,
    Health,
    ModelInfo,
    ObjectRef,
    ValidationJob,
)

if TYPE_CHECKING:
    from ffhflow_client.grpc import GrpcGraspClient

__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    # The gRPC client needs the optional grpc extra: import it only when asked for.
    if name == "GrpcGraspClient":
        from ffhflow_client.grpc import GrpcGraspClient

        return GrpcGraspClient
    raise AttributeError(f"module 'ffhflow_client' has no attribute {name!r}")


__all__ = [
    "NOT_GIVEN",
    "APIError",
    "AsyncGraspClient",
    "ConnectionFailed",
    "EvaluateResult",
    "GenerateResult",
    "Grasp",
    "GraspClient",
    "GraspClientError",
    "GraspInput",
    "GrpcGraspClient",
    "Health",
    "InvalidPointCloud",
    "InvalidRequest",
    "ModelInfo",
    "ModelNotFound",
    "ModelNotReady",
    "ObjectRef",
    "Overloaded",
    "QueueFull",
    "RequestTimeout",
    "RetryPolicy",
    "Scene",
    "SceneBox",
    "Timeout",
    "ValidationJob",
    "read_cloud",
    "validation_options",
]
