"""Basis Point Set (BPS) encoding of point clouds.

Prokudin et al., "Efficient Learning on Point Clouds with Basis Point Sets", ICCV 2019. The
models read a fixed set of basis points uniform in a 0.2 m ball around the cloud's centroid;
the feature is each basis point's distance [m] to its nearest cloud point. A model is only
valid with the basis it was trained on, so the basis travels with the model as a ``.npy``
file whose sha256 is recorded in the model manifest.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from service.errors import InvalidInput, InvalidPointCloud
from service.typed import Float32Array, Float64Array
from service.validation import as_finite_array, as_points

DEFAULT_NUM_POINTS = 4096
DEFAULT_RADIUS = 0.2
"""[m]; matches the reference basis (ffhflow-method.md section 3)."""
DEFAULT_SEED = 20_250_701
MAX_NEAREST_DISTANCE = 0.1
"""[m]; if no basis point is closer than this to the cloud, the cloud is not centred (a check
the reference pipeline also makes)."""


def make_basis(
    num_points: int = DEFAULT_NUM_POINTS,
    *,
    radius: float = DEFAULT_RADIUS,
    seed: int = DEFAULT_SEED,
) -> Float32Array:
    """Draw ``num_points`` basis points uniformly in a ball of ``radius`` [m].

    Returns:
        (num_points, 3) float32 [m]. Deterministic for a given seed.

    Examples:
        >>> basis = make_basis(8, seed=0)
        >>> basis.shape, bool((np.linalg.norm(basis, axis=1) <= DEFAULT_RADIUS).all())
        ((8, 3), True)
    """
    if num_points < 1 or radius <= 0:
        raise InvalidInput("num_points and radius must be positive", field="num_points")
    rng = np.random.default_rng(seed)
    directions = rng.standard_normal((num_points, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    # Uniform in volume: radius scales with the cube root of a uniform variable.
    radii = radius * rng.uniform(0.0, 1.0, size=(num_points, 1)) ** (1.0 / 3.0)
    return (directions * radii).astype(np.float32)


def save_basis(basis: Float32Array, path: str | Path) -> str:
    """Write the basis as a plain ``.npy`` (no pickle) and return its sha256 hex digest."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, np.ascontiguousarray(basis, dtype=np.float32), allow_pickle=False)
    return sha256_file(path)


def load_basis(path: str | Path, *, expected_sha256: str | None = None) -> Float32Array:
    """Read a basis written by :func:`save_basis`, optionally checking its sha256.

    Raises:
        InvalidInput: Checksum mismatch or an array that is not (M, 3) finite.
    """
    path = Path(path)
    if expected_sha256 is not None and sha256_file(path) != expected_sha256:
        raise InvalidInput(f"basis file {path}: sha256 does not match", field="bps_basis")
    basis = np.load(path, allow_pickle=False)
    return as_finite_array(basis, name="bps_basis", shape=(None, 3)).astype(np.float32)


def sha256_file(path: str | Path) -> str:
    """sha256 hex digest of a file's bytes."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


@dataclass(frozen=True)
class BpsEncoder:
    """Encodes centred clouds against a fixed basis.

    Attributes:
        basis: (M, 3) float32 basis points [m] in the object-centroid frame.
    """

    basis: Float32Array = field(repr=False)
    voxel_size: float | None = None
    """[m]; when set, the cloud is reduced to one of its own points per voxel before encoding.
    The features then over-estimate the exact ones by at most ``voxel_size * sqrt(3)`` (the
    kept point shares a voxel with the true nearest one) and encoding gets much faster on
    dense clouds. ``None`` encodes exactly."""

    def __post_init__(self) -> None:
        basis = as_finite_array(self.basis, name="basis", shape=(None, 3)).astype(np.float32)
        object.__setattr__(self, "basis", basis)
        if self.voxel_size is not None and not self.voxel_size > 0:
            raise InvalidInput("voxel_size: must be positive or None", field="voxel_size")

    @property
    def size(self) -> int:
        """Number of basis points M (the feature length)."""
        return len(self.basis)

    def encode(self, points: object, *, name: str = "points") -> Float32Array:
        """BPS feature of one cloud already centred on its centroid.

        Arguments:
            points: (N, 3) [m] cloud in the object-centroid frame.
            name: Argument name for error messages.

        Returns:
            (M,) float32 distances [m] from each basis point to its nearest cloud point.

        Raises:
            InvalidPointCloud: Empty, non-finite or wrongly shaped cloud, or one so far from
                the origin that it cannot be centred (nearest distance > 0.1 m).
        """
        cloud = self.reduce(as_points(points, name=name))
        # Build the tree on the cloud, query the basis: one O(N log N) build and M queries.
        # balanced_tree=False builds ~2x faster on clouds of 10k-30k points at equal queries.
        tree = cKDTree(cloud, balanced_tree=False, compact_nodes=False)
        distances, _ = tree.query(self.basis, k=1)
        if distances.min() > MAX_NEAREST_DISTANCE:
            raise InvalidPointCloud(
                f"{name}: no point within {MAX_NEAREST_DISTANCE} m of the basis; "
                "centre the cloud on its centroid first",
                field=name,
            )
        return np.asarray(distances, dtype=np.float32)

    def reduce(self, points: Float64Array) -> Float64Array:
        """(K, 3) subset of ``points``: the first point of each occupied voxel (all if exact)."""
        if self.voxel_size is None:
            return points
        cells = np.floor(points / self.voxel_size).astype(np.int64)
        cells -= cells.min(axis=0)
        # One int64 key per voxel (21 bits per axis is 2 km at 1 mm voxels).
        keys = (cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2]
        _, first = np.unique(keys, return_index=True)
        kept: Float64Array = points[np.sort(first)]
        return kept


def encode_brute_force(basis: Float64Array, points: Float64Array) -> Float64Array:
    """Reference O(M N) encoding by explicit distances (tests and benchmarks only)."""
    differences = basis[:, None, :].astype(np.float64) - points[None, :, :].astype(np.float64)
    distances: Float64Array = np.sqrt((differences**2).sum(axis=2)).min(axis=1)
    return distances
