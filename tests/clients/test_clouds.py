"""Every cloud file format the CLI reads gives back the same points."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ffhflow_client.clouds import CloudFormatError, read_cloud


def write_ply(path: Path, points: np.ndarray, fmt: str) -> Path:
    # extra properties (normals, colours) and a face element after the vertices
    header = (
        f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty double z\n"
        "property float nx\nproperty uchar red\nelement face 0\n"
        "property list uchar int vertex_indices\nend_header\n"
    )
    if fmt == "ascii":
        body = "".join(f"{x!r} {y!r} {z!r} 0.5 200\n" for x, y, z in points.astype(float).tolist())
        path.write_bytes(header.encode() + body.encode())
    else:
        dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f8"), ("nx", "<f4"), ("r", "u1")])
        table = np.zeros(len(points), dtype)
        table["x"], table["y"], table["z"] = points.T
        path.write_bytes(header.encode() + table.tobytes())
    return path


def write_pcd(path: Path, points: np.ndarray, data: str) -> Path:
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        "FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\n"
        f"DATA {data}\n"
    )
    table = np.concatenate([points, np.ones((len(points), 1), np.float32)], axis=1)
    if data == "ascii":
        body = "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in table)
        path.write_bytes(header.encode() + body.encode())
    else:
        path.write_bytes(header.encode() + table.astype("<f4").tobytes())
    return path


def write_cloud(folder: Path, kind: str, points: np.ndarray) -> Path:
    """A cloud file of ``kind`` (npy, ply-ascii, ply-binary, pcd-ascii, pcd-binary, xyz, f32)."""
    if kind == "npy":
        path = folder / "cloud.npy"
        np.save(path, points)
        return path
    if kind.startswith("ply"):
        fmt = "ascii" if kind == "ply-ascii" else "binary_little_endian"
        return write_ply(folder / f"{kind}.ply", points, fmt)
    if kind.startswith("pcd"):
        return write_pcd(folder / f"{kind}.pcd", points, kind.split("-")[1])
    if kind == "xyz":
        path = folder / "cloud.xyz"
        path.write_text(
            "# x y z r g b\n"
            + "".join(f"{x!r} {y!r} {z!r} 1 2 3\n" for x, y, z in points.astype(float).tolist())
        )
        return path
    if kind == "f32":
        path = folder / "cloud.f32"
        points.astype("<f4").tofile(path)
        return path
    raise ValueError(kind)


KINDS = ["npy", "ply-ascii", "ply-binary", "pcd-ascii", "pcd-binary", "xyz", "f32"]


@pytest.mark.parametrize("kind", KINDS)
def test_every_format_round_trips(tmp_path: Path, kind: str, cloud: np.ndarray) -> None:
    points = cloud[:257]
    read = read_cloud(write_cloud(tmp_path, kind, points))
    assert read.dtype == np.float32 and read.shape == (257, 3)
    np.testing.assert_array_equal(read, points)


def test_the_shipped_example_reads(cloud: np.ndarray) -> None:
    root = Path(__file__).resolve().parents[2]
    example = read_cloud(root / "docs/examples/mustard_bottle_camera.f32")
    assert example.shape == (2212, 3) and np.isfinite(example).all()


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("a.f32", b"\x00" * 13, "multiple of 12"),
        (
            "a.ply",
            b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\n"
            b"property float y\nproperty float z\nend_header\n",
            "not supported",
        ),
        (
            "a.ply",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
            "no x, y, z",
        ),
        (
            "a.pcd",
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 1\n"
            b"DATA binary_compressed\n",
            "not supported",
        ),
        ("a.obj", b"v 0 0 0\n", "unknown cloud format"),
        ("a.npy", b"not numpy", "not a readable .npy"),
    ],
)
def test_bad_files_say_why(tmp_path: Path, name: str, content: bytes, message: str) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(CloudFormatError, match=message):
        read_cloud(path)
