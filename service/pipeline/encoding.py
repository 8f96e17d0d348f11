"""Encoding stage: cloud -> centred cloud -> BPS distances -> network feature.

The cloud is moved into the object-centroid frame (a translation only, the camera axes are
kept: ffhflow-method.md sections 3 and 14 #8), encoded against the model's basis (the one in
its manifest, checked by sha256 at load), and the encoder graph turns the distances into the
feature that conditions the flows. The BPS distances are computed once per request and feed
both the encoder and the evaluator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from service.errors import GraspServiceError
from service.geometry.bps import BpsEncoder
from service.geometry.clouds import centre_cloud
from service.typed import Float32Array, Float64Array
from service.validation import as_points


class GraphRunner(Protocol):
    """Runs an exported graph by name (``service.runtime.onnx_runtime.OnnxGraphs``)."""

    def run(self, name: str, feeds: dict[str, np.ndarray]) -> dict[str, Float32Array]: ...

    def __contains__(self, name: object) -> bool: ...


@dataclass(frozen=True)
class EncodedCloud:
    """One cloud in the object-centroid frame and its BPS encoding.

    Attributes:
        points: (N, 3) float64 [m], the cloud minus its centroid.
        centroid: (3,) float64 [m], in the request frame.
        bps: (1, M) float32 [m], each basis point's distance to its nearest cloud point.
    """

    points: Float64Array = field(repr=False)
    centroid: Float64Array
    bps: Float32Array = field(repr=False)

    @property
    def T_request_centroid(self) -> Float64Array:  # noqa: N802 (frame-name convention)
        """(4, 4) pose of the centroid frame in the request frame (a translation)."""
        transform = np.eye(4)
        transform[:3, 3] = self.centroid
        return transform


def encode_cloud(points: object, encoder: BpsEncoder, *, name: str = "points") -> EncodedCloud:
    """Centre ``points`` on their centroid and BPS-encode them.

    Arguments:
        points: (N, 3) [m] in the request frame.
        encoder: The model's basis (and optional voxel reduction).
        name: Request field name for error messages.

    Raises:
        InvalidPointCloud: Empty, non-finite, wrongly shaped or uncentrable cloud.
    """
    centred, transform = centre_cloud(as_points(points, name=name))
    bps = encoder.encode(centred, name=name)
    return EncodedCloud(points=centred, centroid=transform[:3, 3].copy(), bps=bps[None, :])


def cloud_feature(graphs: GraphRunner, bps: Float32Array) -> Float32Array:
    """(1, M) BPS distances -> (1, F) feature through the ``encoder`` graph.

    Raises:
        GraspServiceError: The encoder returned non-finite values (a model fault, 500).
    """
    feature = graphs.run("encoder", {"bps": bps})["feature"]
    if not np.all(np.isfinite(feature)):
        raise GraspServiceError("encoder: the model returned a non-finite feature")
    return feature
