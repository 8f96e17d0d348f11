"""Read point clouds from files: ``.npy``, ``.ply``, ``.pcd``, ``.xyz`` / ``.txt``, ``.f32``.

Every reader returns (N, 3) float32 points (x, y, z) and ignores other properties
(colours, normals, intensity). Formats:

- ``.npy``: an (N, 3) or (N, >3) real array (the first three columns), or a structured
  array with ``x``, ``y``, ``z`` fields;
- ``.ply``: ``format ascii 1.0`` or ``format binary_little_endian 1.0`` with a ``vertex``
  element holding ``x``, ``y``, ``z`` properties (any scalar types; other elements after the
  vertices are ignored);
- ``.pcd``: ``DATA ascii`` or ``DATA binary`` with ``FIELDS x y z ...`` (``binary_compressed``
  is refused with a clear message);
- ``.xyz`` / ``.txt``: whitespace- or comma-separated numbers, three or more per line (``#``
  comments allowed);
- ``.f32`` / ``.bin``: raw N x 3 float32 little-endian, the server's binary body.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

Points = npt.NDArray[np.float32]
SUFFIXES = (".npy", ".ply", ".pcd", ".xyz", ".txt", ".f32", ".bin")


class CloudFormatError(ValueError):
    """A cloud file could not be read (the message names the file and the reason)."""


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def _xyz_columns(names: list[str], path: Path) -> list[int]:
    try:
        return [names.index(axis) for axis in ("x", "y", "z")]
    except ValueError as error:
        raise CloudFormatError(f"{path}: no x, y, z fields (has {names})") from error


def _finish(points: npt.ArrayLike, path: Path) -> Points:
    array = np.asarray(points, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3:
        raise CloudFormatError(f"{path}: expected N x 3 points, got shape {array.shape}")
    return np.ascontiguousarray(array, dtype=np.float32)


def read_npy(path: Path) -> Points:
    try:
        array = np.load(path, allow_pickle=False)
    except (ValueError, OSError) as error:
        raise CloudFormatError(f"{path}: not a readable .npy file ({error})") from error
    if array.dtype.names:
        columns = _xyz_columns(list(array.dtype.names), path)
        names = array.dtype.names
        return _finish(np.stack([array[names[c]] for c in columns], axis=-1), path)
    if array.ndim != 2 or array.shape[1] < 3 or array.dtype.kind not in "fiu":
        raise CloudFormatError(f"{path}: expected an (N, 3) real array, got {array.shape}")
    return _finish(array[:, :3], path)


def _header(data: bytes, end_marker: str, path: Path) -> tuple[list[str], int]:
    """Header lines (decoded, stripped) and the byte offset where the body starts."""
    lines: list[str] = []
    offset = 0
    while True:
        newline = data.find(b"\n", offset)
        if newline < 0:
            raise CloudFormatError(f"{path}: header never ends (no {end_marker!r} line)")
        line = data[offset:newline].decode("ascii", errors="replace").strip()
        offset = newline + 1
        lines.append(line)
        if line.split(" ")[0] == end_marker:
            return lines, offset


def read_ply(path: Path) -> Points:
    data = path.read_bytes()
    if not data.startswith(b"ply"):
        raise CloudFormatError(f"{path}: not a PLY file (no 'ply' magic)")
    lines, offset = _header(data, "end_header", path)
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []
    for line in lines:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property":
            if not elements:
                raise CloudFormatError(f"{path}: property before any element")
            if parts[1] == "list":
                elements[-1][2].append((parts[-1], "list"))
            else:
                if parts[1] not in _PLY_TYPES:
                    raise CloudFormatError(f"{path}: unknown PLY type {parts[1]!r}")
                elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
    if not elements or elements[0][0] != "vertex":
        raise CloudFormatError(f"{path}: the first element must be 'vertex'")
    _, count, properties = elements[0]
    if any(kind == "list" for _, kind in properties):
        raise CloudFormatError(f"{path}: list properties on vertices are not supported")
    names = [name for name, _ in properties]
    columns = _xyz_columns(names, path)
    if fmt == "ascii":
        text = data[offset:].decode("ascii", errors="replace").split("\n")
        rows = [line.split() for line in text if line.strip()][:count]
        if len(rows) < count:
            raise CloudFormatError(f"{path}: {count} vertices declared, {len(rows)} found")
        try:
            table = np.array([[float(r[c]) for c in columns] for r in rows], dtype=np.float64)
        except (ValueError, IndexError) as error:
            raise CloudFormatError(f"{path}: bad vertex line ({error})") from error
        return _finish(table.reshape(-1, 3), path)
    if fmt == "binary_little_endian":
        dtype = np.dtype([(name, "<" + kind) for name, kind in properties])
        if len(data) - offset < count * dtype.itemsize:
            raise CloudFormatError(f"{path}: body shorter than {count} vertices")
        records: Any = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
        return _finish(np.stack([records[names[c]] for c in columns], axis=-1), path)
    raise CloudFormatError(
        f"{path}: PLY format {fmt!r} not supported (ascii or binary_little_endian)"
    )


def read_pcd(path: Path) -> Points:
    data = path.read_bytes()
    lines, offset = _header(data, "DATA", path)
    header: dict[str, list[str]] = {}
    for line in lines:
        if line and not line.startswith("#"):
            key, *values = line.split()
            header[key.upper()] = values
    names = header.get("FIELDS", [])
    sizes = [int(v) for v in header.get("SIZE", [])]
    types = header.get("TYPE", [])
    counts = [int(v) for v in header.get("COUNT", ["1"] * len(names))]
    points = int(header.get("POINTS", header.get("WIDTH", ["0"]))[0])
    mode = header.get("DATA", [""])[0].lower()
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise CloudFormatError(f"{path}: FIELDS, SIZE, TYPE and COUNT disagree")
    columns = _xyz_columns(names, path)
    if mode == "ascii":
        text = data[offset:].decode("ascii", errors="replace")
        rows = [line.split() for line in text.split("\n") if line.strip()][:points]
        starts = np.cumsum([0, *counts])[:-1]
        try:
            table = np.array(
                [[float(r[starts[c]]) for c in columns] for r in rows], dtype=np.float64
            )
        except (ValueError, IndexError) as error:
            raise CloudFormatError(f"{path}: bad point line ({error})") from error
        return _finish(table.reshape(-1, 3), path)
    if mode == "binary":
        fields = []
        for name, size, kind, count in zip(names, sizes, types, counts, strict=True):
            code = {"F": "f", "I": "i", "U": "u"}.get(kind.upper())
            if code is None:
                raise CloudFormatError(f"{path}: unknown PCD TYPE {kind!r}")
            fields.append((name, f"<{code}{size}", (count,) if count > 1 else ()))
        dtype = np.dtype(fields)
        if len(data) - offset < points * dtype.itemsize:
            raise CloudFormatError(f"{path}: body shorter than {points} points")
        records: Any = np.frombuffer(data, dtype=dtype, count=points, offset=offset)
        return _finish(np.stack([records[names[c]] for c in columns], axis=-1), path)
    raise CloudFormatError(f"{path}: PCD DATA {mode!r} not supported (ascii or binary)")


def read_xyz(path: Path) -> Points:
    text = path.read_text(errors="replace").replace(",", " ")
    try:
        table = np.loadtxt(io.StringIO(text), comments="#", ndmin=2, dtype=np.float64)
    except ValueError as error:
        raise CloudFormatError(f"{path}: not numbers, three per line ({error})") from error
    if table.shape[1] < 3:
        raise CloudFormatError(f"{path}: expected at least 3 numbers per line")
    return _finish(table[:, :3], path)


def read_f32(path: Path) -> Points:
    data = path.read_bytes()
    if len(data) % 12:
        raise CloudFormatError(
            f"{path}: {len(data)} bytes is not a multiple of 12 (N x 3 float32 little-endian)"
        )
    return _finish(np.frombuffer(data, dtype="<f4").reshape(-1, 3), path)


def read_cloud(path: str | Path) -> Points:
    """(N, 3) float32 points of a cloud file, by suffix (see the module docstring).

    Raises:
        CloudFormatError: Unknown suffix, unreadable or malformed file.
    """
    file = Path(path)
    if not file.is_file():
        raise CloudFormatError(f"{file}: no such file")
    suffix = file.suffix.lower()
    readers = {
        ".npy": read_npy,
        ".ply": read_ply,
        ".pcd": read_pcd,
        ".xyz": read_xyz,
        ".txt": read_xyz,
        ".f32": read_f32,
        ".bin": read_f32,
    }
    reader = readers.get(suffix)
    if reader is None:
        raise CloudFormatError(f"{file}: unknown cloud format {suffix!r} (one of {SUFFIXES})")
    return reader(file)
