"""Procedural object sets for training and evaluation: train, similar and novel.

Every object is drawn from a *family* (box, cylinder, mug, torus, ...). A family is two
small functions: ``sample`` draws the family's parameters from a seeded generator, and
``build`` turns those parameters into a :class:`Shape` (a closed surface mesh for rendering
plus the convex pieces PyBullet collides with). The train families make the ``train`` and
``similar`` splits (``similar`` = new seeds, same distributions); the novel families are
never used for training and make the ``novel`` split, together with the real YCB objects of
``tests/testdata/ycb``, which the manifest references but never copies.

Frame and spawn rule (all families): metres; the origin is the centre of the axis-aligned
bounding box's footprint, and the lowest point is at z = 0, in the family's resting pose.
Spawned at the origin of a horizontal table (z = table height), an object rests stably
upright. Round families get a small flat facet at the bottom so that they do not roll.

Each object is written as ``<out_dir>/<split>/<object_id>/{model.urdf, visual.obj,
collision.obj}``, exactly the layout of the YCB test objects, so every tool treats them alike.
``collision.obj`` holds one ``o`` object per convex piece: PyBullet's ``loadURDF`` builds one
convex hull per OBJ object, so a concave shape (a mug) must be pre-split (measured:
``tests/data/test_objects.py::test_pybullet_keeps_the_mug_cavity``).
"""

from __future__ import annotations

import hashlib
import json
import os
import xml.etree.ElementTree as ElementTree
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import trimesh
from pydantic import BaseModel, ConfigDict

from service.errors import InvalidInput
from service.geometry.rotations import rpy_to_matrix
from service.typed import Float64Array, IntArray

SCHEMA_VERSION = 1
"""Version of the ``manifest.json`` layout; bumped on any incompatible change."""
GENERATOR_VERSION = 1
"""Bumped whenever a family's sampling or geometry changes, so old files are regenerated."""

Split = Literal["train", "similar", "novel"]
SPLITS: tuple[Split, ...] = ("train", "similar", "novel")
DEFAULT_COUNTS: Mapping[str, int] = {"train": 300, "similar": 60, "novel": 60}

FRICTION = 0.8
"""Lateral friction of every object, as on the hand and the YCB objects."""
DENSITY_RANGE = (150.0, 600.0)
"""[kg/m^3]; drawn uniformly per object (foam and cardboard to wood and full packages)."""
MASS_RANGE = (0.02, 0.6)
"""[kg]; the density is lowered or raised to stay inside what the hand can lift."""
LARGEST_EXTENT_RANGE = (0.04, 0.25)
"""[m]; every family's largest bounding-box extent lies inside this range."""
SMALLEST_EXTENT_RANGE = (0.015, 0.10)
"""[m]; the smallest extent, the width the hand closes around, lies inside this range."""
MAX_VISUAL_FACES = 2000
"""Keeps ray casting of partial views and simulation fast."""

_SECTIONS = 32  # angular resolution of round shapes: < 1 % radial error, few faces
Params = dict[str, float | int]
"""A family's parameters: lengths [m], exponents and counts; JSON-exact (rounded)."""


@dataclass(frozen=True)
class Shape:
    """An object's geometry in its resting frame (see the module docstring).

    Attributes:
        visual: Closed, consistently wound surface mesh [m]: every component is watertight.
            Composite families (mug, hammer) are a few closed parts that touch or overlap
            by a few millimetres.
        parts: Convex pieces whose union is the solid [m]; one piece for convex families.
    """

    visual: trimesh.Trimesh
    parts: tuple[trimesh.Trimesh, ...]


@dataclass(frozen=True)
class Family:
    """A procedural shape family.

    Attributes:
        name: Family name used in object ids and the manifest.
        role: ``"train"`` (train and similar splits) or ``"novel"`` (novel split only).
        sample: Draws parameters from a seeded generator.
        build: Builds the shape from parameters.
    """

    name: str
    role: Literal["train", "novel"]
    sample: Callable[[np.random.Generator], Params]
    build: Callable[[Params], Shape]


# --------------------------------------------------------------------------- mesh helpers


def _closed_mesh(vertices: Float64Array, faces: IntArray) -> trimesh.Trimesh:
    """A mesh from consistently wound faces, flipped if needed so normals point outwards."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _ring(radius: float, z: float, sections: int, phase: float = 0.0) -> Float64Array:
    """(sections, 3) points of a horizontal circle of ``radius`` [m] at height ``z`` [m]."""
    angles = phase + 2.0 * np.pi * np.arange(sections) / sections
    return np.column_stack([radius * np.cos(angles), radius * np.sin(angles), np.full(sections, z)])


def _loft(
    rings: Float64Array,
    *,
    first: Float64Array | None = None,
    last: Float64Array | None = None,
    closed: bool = False,
) -> trimesh.Trimesh:
    """Skin consecutive rings into a closed surface.

    Arguments:
        rings: (M, N, 3) [m]; ring ``i`` point ``j`` joins ring ``i + 1`` point ``j``.
        first, last: (3,) [m] pole points capping the first and last ring with a fan.
        closed: Join the last ring back to the first (a torus) instead of capping.
    """
    count, sections, _ = rings.shape
    j = np.arange(sections)
    jn = (j + 1) % sections
    vertices = [rings.reshape(-1, 3)]
    faces = []
    for i in range(count if closed else count - 1):
        a, b = i * sections, ((i + 1) % count) * sections
        faces += [np.column_stack([a + j, a + jn, b + jn]), np.column_stack([a + j, b + jn, b + j])]
    if first is not None:
        pole = np.full(sections, count * sections)
        faces.append(np.column_stack([pole, jn, j]))
        vertices.append(first.reshape(1, 3))
    if last is not None:
        pole = np.full(sections, count * sections + (first is not None))
        end = (count - 1) * sections
        faces.append(np.column_stack([end + j, end + jn, pole]))
        vertices.append(last.reshape(1, 3))
    return _closed_mesh(np.vstack(vertices), np.vstack(faces))


def _revolve(
    profile: Float64Array, sections: int = _SECTIONS, phase: float = 0.0
) -> trimesh.Trimesh:
    """Solid of revolution about z of a (K, 2) profile of (radius, z) [m].

    The first and last profile points lie on the axis (radius 0) and become the poles.
    ``sections`` = 3 .. 8 with a square profile gives a prism.
    """
    rings = np.stack([_ring(r, z, sections, phase) for r, z in profile[1:-1]])
    first = np.array([0.0, 0.0, profile[0, 1]])
    last = np.array([0.0, 0.0, profile[-1, 1]])
    return _loft(rings, first=first, last=last)


def _tube_rings(
    path: Float64Array, radius: float, binormal: Float64Array, sides: int, closed: bool
) -> Float64Array:
    """(P, sides, 3) circles of ``radius`` [m] around a planar (P, 3) ``path`` [m].

    ``binormal`` is the path plane's normal; each circle is perpendicular to the path.
    """
    if closed:
        tangent = np.roll(path, -1, axis=0) - np.roll(path, 1, axis=0)
    else:
        tangent = np.gradient(path, axis=0)
    normal = np.cross(tangent, binormal)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    # half a step of phase puts a flat facet, not an edge, at the bottom of lying tubes
    angles = 2.0 * np.pi * (np.arange(sides) + 0.5) / sides
    return (
        path[:, None, :]
        + radius * np.cos(angles)[None, :, None] * normal[:, None, :]
        + radius * np.sin(angles)[None, :, None] * binormal[None, None, :]
    )


def _hull(points: Float64Array) -> trimesh.Trimesh:
    """The convex hull of (N, 3) points [m] as a closed mesh."""
    hull: trimesh.Trimesh = trimesh.convex.convex_hull(
        np.asarray(points, dtype=np.float64).reshape(-1, 3)
    )
    return hull


def _ring_hulls(rings: Float64Array, per_part: int, closed: bool) -> tuple[trimesh.Trimesh, ...]:
    """Convex pieces of a tube: hulls of ``per_part + 1`` consecutive (M, N, 3) rings."""
    count = len(rings)
    stops = count if closed else count - 1
    parts = []
    for start in range(0, stops, per_part):
        index = np.arange(start, min(start + per_part, stops) + 1) % count
        parts.append(_hull(rings[index]))
    return tuple(parts)


def _box(lower: Sequence[float], upper: Sequence[float]) -> trimesh.Trimesh:
    """An axis-aligned box from its ``lower`` to its ``upper`` corner [m]."""
    box: trimesh.Trimesh = trimesh.creation.box(bounds=np.array([lower, upper], dtype=np.float64))
    return box


def _concatenate(meshes: Sequence[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Closed meshes as one mesh of several closed parts; vertices are not merged across parts."""
    offsets = np.cumsum([0] + [len(mesh.vertices) for mesh in meshes[:-1]])
    vertices = np.vstack([mesh.vertices for mesh in meshes])
    faces = np.vstack([mesh.faces + offset for mesh, offset in zip(meshes, offsets, strict=True)])
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False)


def _triangulate(polygon: Float64Array) -> IntArray:
    """Ear-clipping triangulation of a simple counter-clockwise (K, 2) polygon -> (K-2, 3)."""
    remaining = list(range(len(polygon)))
    triangles = []
    while len(remaining) > 3:
        for k in range(len(remaining)):
            a, b, c = remaining[k - 1], remaining[k], remaining[(k + 1) % len(remaining)]
            if _is_ear(polygon, a, b, c, remaining):
                triangles.append((a, b, c))
                remaining.pop(k)
                break
        else:
            raise AssertionError("polygon is not simple and counter-clockwise")
    triangles.append((remaining[0], remaining[1], remaining[2]))
    return np.array(triangles, dtype=np.int64)


def _cross2(o: Float64Array, a: Float64Array, b: Float64Array) -> float:
    """z of (a - o) x (b - o): positive when o, a, b turn counter-clockwise."""
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _is_ear(polygon: Float64Array, a: int, b: int, c: int, remaining: list[int]) -> bool:
    """Whether triangle a-b-c is convex at b and holds no other vertex (boundary included)."""
    pa, pb, pc = polygon[a], polygon[b], polygon[c]
    if _cross2(pa, pb, pc) <= 0.0:
        return False
    for other in remaining:
        if other in (a, b, c):
            continue
        p = polygon[other]
        # touching points are rejected too, so that no vertex lies on a diagonal
        if min(_cross2(pa, pb, p), _cross2(pb, pc, p), _cross2(pc, pa, p)) >= 0.0:
            return False
    return True


def _extrude(polygon: Float64Array, height: float) -> trimesh.Trimesh:
    """A prism [m]: the counter-clockwise (K, 2) ``polygon`` from z = 0 to ``height``."""
    count = len(polygon)
    cap = _triangulate(polygon)
    vertices = np.vstack(
        [
            np.column_stack([polygon, np.zeros(count)]),
            np.column_stack([polygon, np.full(count, height)]),
        ]
    )
    k = np.arange(count)
    kn = (k + 1) % count
    sides = np.vstack(
        [np.column_stack([k, kn, kn + count]), np.column_stack([k, kn + count, k + count])]
    )
    return _closed_mesh(vertices, np.vstack([cap[:, ::-1], cap + count, sides]))


def _superellipsoid(
    a: float, b: float, c: float, e1: float, e2: float, rings: int = 16
) -> trimesh.Trimesh:
    """Superellipsoid with semi-axes a, b, c [m] and exponents e1 (vertical), e2 (around).

    e = 1 is round, e -> 0 square, e = 2 a diamond; e <= 2 keeps it convex. The bottom pole
    is moved up into its first ring, a flat facet of about 1/10 of the width to stand on.
    """
    eta = np.linspace(-np.pi / 2, np.pi / 2, rings + 1)[1:-1]
    omega = 2.0 * np.pi * np.arange(_SECTIONS) / _SECTIONS

    def signed_power(x: Float64Array, exponent: float) -> Float64Array:
        return np.sign(x) * np.abs(x) ** exponent

    ce, se = signed_power(np.cos(eta), e1), signed_power(np.sin(eta), e1)
    cw, sw = signed_power(np.cos(omega), e2), signed_power(np.sin(omega), e2)
    grid = np.stack(
        [
            a * ce[:, None] * cw[None, :],
            b * ce[:, None] * sw[None, :],
            np.broadcast_to(c * se[:, None], (len(eta), _SECTIONS)),
        ],
        axis=-1,
    )
    bottom = np.array([0.0, 0.0, grid[0, 0, 2]])
    return _loft(grid, first=bottom, last=np.array([0.0, 0.0, c]))


def _placed(visual: trimesh.Trimesh, parts: Sequence[trimesh.Trimesh]) -> Shape:
    """Move visual and parts together so the footprint is centred and the bottom is z = 0."""
    low, high = visual.bounds
    offset = -np.array([0.5 * (low[0] + high[0]), 0.5 * (low[1] + high[1]), low[2]])
    moved = [mesh.copy() for mesh in (visual, *parts)]
    for mesh in moved:
        mesh.apply_translation(offset)
    return Shape(visual=moved[0], parts=tuple(moved[1:]))


def _convex(mesh: trimesh.Trimesh) -> Shape:
    """A convex family's shape: the mesh is its own single collision piece."""
    return _placed(mesh, [mesh])


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    """A uniform draw rounded to 0.1 mm (or 1e-4), so parameters are exact in JSON."""
    return round(float(rng.uniform(low, high)), 4)


def _f(params: Params, key: str) -> float:
    """A float parameter."""
    return float(params[key])


# ------------------------------------------------------------------------ train families


def sample_box(rng: np.random.Generator) -> Params:
    """Box sides [m]: one graspable width, height at most 4x the base's smaller side."""
    x, y = _u(rng, 0.03, 0.10), _u(rng, 0.04, 0.16)
    return {"x": x, "y": y, "z": _u(rng, 0.03, min(0.22, 4.0 * min(x, y)))}


def build_box(params: Params) -> Shape:
    """Box lying on its x-y face."""
    return _convex(_box([0, 0, 0], [_f(params, "x"), _f(params, "y"), _f(params, "z")]))


def sample_cylinder(rng: np.random.Generator) -> Params:
    """Cylinder radius and height [m]; height at most 4 diameters."""
    radius = _u(rng, 0.015, 0.05)
    return {"radius": radius, "height": _u(rng, 0.04, min(0.22, 8.0 * radius))}


def build_cylinder(params: Params) -> Shape:
    """Upright cylinder on its flat end."""
    r, h = _f(params, "radius"), _f(params, "height")
    return _convex(_revolve(np.array([[0, 0], [r, 0], [r, h], [0, h]], dtype=np.float64)))


def sample_sphere(rng: np.random.Generator) -> Params:
    """Sphere radius [m]."""
    return {"radius": _u(rng, 0.02, 0.05)}


def build_sphere(params: Params) -> Shape:
    """Sphere with a small flat facet at the bottom."""
    r = _f(params, "radius")
    return _convex(_superellipsoid(r, r, r, 1.0, 1.0))


def sample_ellipsoid(rng: np.random.Generator) -> Params:
    """Semi-axes a >= b >= c [m]; c vertical, so it lies on its flattest side."""
    a = _u(rng, 0.025, 0.08)
    b = _u(rng, 0.015, min(a, 0.05))
    return {"a": a, "b": b, "c": _u(rng, 0.015, b)}


def build_ellipsoid(params: Params) -> Shape:
    """Ellipsoid lying on its shortest axis."""
    return _convex(_superellipsoid(_f(params, "a"), _f(params, "b"), _f(params, "c"), 1.0, 1.0))


def sample_capsule(rng: np.random.Generator) -> Params:
    """Capsule radius and straight length [m] (total length = length + 2 radius)."""
    return {"radius": _u(rng, 0.015, 0.04), "length": _u(rng, 0.02, 0.16)}


def build_capsule(params: Params) -> Shape:
    """Capsule lying along x (standing on a hemisphere would tip over)."""
    r, half = _f(params, "radius"), 0.5 * _f(params, "length")
    t = np.linspace(-np.pi / 2, np.pi / 2, 13)
    lower = np.column_stack([r * np.cos(t[:7]), -half + r * np.sin(t[:7])])
    upper = np.column_stack([r * np.cos(t[6:]), half + r * np.sin(t[6:])])
    profile = np.vstack([lower, upper])
    profile[[0, -1], 0] = 0.0
    # half a step of phase: a facet, not an edge, touches the table once lying
    mesh = _revolve(profile, phase=np.pi / _SECTIONS)
    # a quarter turn about y lays the z axis along x: (x, y, z) -> (z, y, -x)
    mesh.apply_transform(np.array([[0, 0, 1, 0], [0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1.0]]))
    return _convex(mesh)


def sample_superquadric(rng: np.random.Generator) -> Params:
    """Semi-axes [m] and exponents: e1 < 1 (flat-ish top and bottom), e2 round to square."""
    a = _u(rng, 0.02, 0.06)
    b = _u(rng, 0.015, 0.05)
    c = _u(rng, 0.02, min(0.08, 1.5 * min(a, b)))
    return {"a": a, "b": b, "c": c, "e1": _u(rng, 0.2, 0.8), "e2": _u(rng, 0.2, 1.5)}


def build_superquadric(params: Params) -> Shape:
    """Superellipsoid standing on its flat bottom."""
    a, b, c = _f(params, "a"), _f(params, "b"), _f(params, "c")
    return _convex(_superellipsoid(a, b, c, _f(params, "e1"), _f(params, "e2")))


def sample_frustum(rng: np.random.Generator) -> Params:
    """Cone frustum: bottom radius [m], top/bottom radius ratio, height [m]."""
    return {
        "radius": _u(rng, 0.02, 0.05),
        "top_ratio": _u(rng, 0.15, 0.9),
        "height": _u(rng, 0.04, 0.20),
    }


def build_frustum(params: Params) -> Shape:
    """Frustum standing on its wide end (ratio -> 0 is a blunt cone)."""
    r, h = _f(params, "radius"), _f(params, "height")
    top = r * _f(params, "top_ratio")
    return _convex(_revolve(np.array([[0, 0], [r, 0], [top, h], [0, h]], dtype=np.float64)))


def sample_prism(rng: np.random.Generator) -> Params:
    """Regular prism: number of sides, circumradius [m], height [m]."""
    radius = _u(rng, 0.02, 0.05)
    return {
        "sides": int(rng.choice([3, 4, 5, 6, 8])),
        "radius": radius,
        "height": _u(rng, 0.04, min(0.20, 8.0 * radius)),
    }


def build_prism(params: Params) -> Shape:
    """Prism standing on a polygon face."""
    r, h = _f(params, "radius"), _f(params, "height")
    profile = np.array([[0, 0], [r, 0], [r, h], [0, h]], dtype=np.float64)
    return _convex(_revolve(profile, sections=int(params["sides"])))


def sample_bottle(rng: np.random.Generator) -> Params:
    """Bottle: body radius and height, shoulder height, neck radius and height [m]."""
    radius = _u(rng, 0.02, 0.045)
    return {
        "radius": radius,
        "body_height": _u(rng, 0.06, 0.15),
        "shoulder_height": _u(rng, 0.015, 0.05),
        "neck_radius": _u(rng, max(0.008, 0.3 * radius), 0.6 * radius),
        "neck_height": _u(rng, 0.015, 0.05),
    }


def _bottle_profile(params: Params) -> Float64Array:
    """(K, 2) outer (radius, z) profile [m], bottom to top, without the axis points."""
    r, rn = _f(params, "radius"), _f(params, "neck_radius")
    hb, hs, hn = _f(params, "body_height"), _f(params, "shoulder_height"), _f(params, "neck_height")
    bevel = 0.15 * r
    t = np.linspace(0.0, 1.0, 7)[1:]
    shoulder = np.column_stack([rn + (r - rn) * np.cos(0.5 * np.pi * t), hb + hs * t])
    neck = np.array([[rn, hb + hs + hn]])
    return np.vstack([[[r - bevel, 0.0], [r, bevel], [r, hb]], shoulder, neck])


def _revolution_parts(profile: Float64Array) -> tuple[trimesh.Trimesh, ...]:
    """Convex pieces of a solid of revolution with a (K, 2) z-increasing outer profile.

    The solid is convex wherever the radius is a concave function of z (its slope never
    increases), so the profile is cut where the slope increases: a bottle splits into
    body-with-shoulder and neck.
    """
    slopes = np.diff(profile[:, 0]) / np.diff(profile[:, 1])
    cuts = [0, *(int(k) + 1 for k in np.flatnonzero(np.diff(slopes) > 1e-9)), len(profile) - 1]
    return tuple(
        _hull(np.vstack([_ring(r, z, _SECTIONS) for r, z in profile[lo : hi + 1]]))
        for lo, hi in zip(cuts[:-1], cuts[1:], strict=True)
    )


def build_bottle(params: Params) -> Shape:
    """Upright bottle with a bevelled base, round shoulder and a cylindrical neck."""
    outer = _bottle_profile(params)
    profile = np.vstack([[[0.0, 0.0]], outer, [[0.0, outer[-1, 1]]]])
    return _placed(_revolve(profile), _revolution_parts(outer))


def sample_mug(rng: np.random.Generator) -> Params:
    """Mug: outer radius, height, wall and bottom thickness, handle tube radius and reach [m]."""
    height = _u(rng, 0.07, 0.12)
    return {
        "radius": _u(rng, 0.03, 0.05),
        "height": height,
        "wall": _u(rng, 0.004, 0.008),
        "bottom": _u(rng, 0.006, 0.012),
        "handle_radius": _u(rng, 0.004, 0.007),
        "handle_reach": _u(rng, 0.015, 0.03),
        "handle_half_height": _u(rng, 0.015, 0.4 * height),
    }


def _mug_handle_rings(params: Params) -> Float64Array:
    """(P, 12, 3) circles of the handle tube [m]: a half ellipse in the x-z plane.

    Its ends meet the wall horizontally at mid-wall, so the end caps stay hidden in the wall.
    """
    r, h, wall = _f(params, "radius"), _f(params, "height"), _f(params, "wall")
    tube = _f(params, "handle_radius")
    half_height = min(_f(params, "handle_half_height"), 0.5 * h - tube - 0.008)
    phi = np.linspace(-np.pi / 2, np.pi / 2, 17)
    path = np.column_stack(
        [
            r - 0.5 * wall + _f(params, "handle_reach") * np.cos(phi),
            np.zeros_like(phi),
            0.5 * h + half_height * np.sin(phi),
        ]
    )
    return _tube_rings(path, tube, np.array([0.0, 1.0, 0.0]), 12, closed=False)


def _mug_wall_parts(params: Params) -> list[trimesh.Trimesh]:
    """Convex pieces of the cup [m]: the bottom disc plus 16 wall sectors."""
    r, h = _f(params, "radius"), _f(params, "height")
    wall, bottom = _f(params, "wall"), _f(params, "bottom")
    parts = [_hull(np.vstack([_ring(r, 0.0, _SECTIONS), _ring(r, bottom, _SECTIONS)]))]
    angles = 2.0 * np.pi * np.arange(_SECTIONS + 1) / _SECTIONS
    for k in range(0, _SECTIONS, 2):
        sector = angles[k : k + 3]
        xy = np.vstack(
            [np.column_stack([rad * np.cos(sector), rad * np.sin(sector)]) for rad in (r, r - wall)]
        )
        parts.append(
            _hull(np.vstack([np.column_stack([xy, np.full(len(xy), z)]) for z in (bottom, h)]))
        )
    return parts


def build_mug(params: Params) -> Shape:
    """Upright open mug with a handle towards +x (concave: 25 convex pieces)."""
    r, h = _f(params, "radius"), _f(params, "height")
    wall, bottom = _f(params, "wall"), _f(params, "bottom")
    cup = _revolve(
        np.array(
            [[0, 0], [r, 0], [r, h], [r - wall, h], [r - wall, bottom], [0, bottom]],
            dtype=np.float64,
        )
    )
    rings = _mug_handle_rings(params)
    handle = _loft(rings, first=rings[0].mean(axis=0), last=rings[-1].mean(axis=0))
    visual = _concatenate([cup, handle])
    return _placed(visual, [*_mug_wall_parts(params), *_ring_hulls(rings, 2, closed=False)])


# ------------------------------------------------------------------------ novel families


def sample_torus(rng: np.random.Generator) -> Params:
    """Torus: ring radius (centre to tube axis) and tube radius [m]."""
    ring = _u(rng, 0.03, 0.07)
    return {"ring_radius": ring, "tube_radius": _u(rng, 0.01, min(0.02, 0.45 * ring))}


def build_torus(params: Params) -> Shape:
    """Torus lying flat (concave: 16 convex pieces around the ring)."""
    ring = _f(params, "ring_radius")
    path = _ring(ring, 0.0, _SECTIONS)
    rings = _tube_rings(path, _f(params, "tube_radius"), np.array([0.0, 0.0, 1.0]), 12, closed=True)
    return _placed(_loft(rings, closed=True), _ring_hulls(rings, 2, closed=True))


def sample_l_shape(rng: np.random.Generator) -> Params:
    """L: two arm lengths, arm width, thickness [m]."""
    return {
        "length_a": _u(rng, 0.07, 0.18),
        "length_b": _u(rng, 0.06, 0.14),
        "width": _u(rng, 0.025, 0.05),
        "thickness": _u(rng, 0.02, 0.05),
    }


def build_l_shape(params: Params) -> Shape:
    """L lying flat (concave: two boxes)."""
    la, lb, w, t = (_f(params, key) for key in ("length_a", "length_b", "width", "thickness"))
    polygon = np.array([[0, 0], [la, 0], [la, w], [w, w], [w, lb], [0, lb]], dtype=np.float64)
    return _placed(_extrude(polygon, t), [_box([0, 0, 0], [la, w, t]), _box([0, w, 0], [w, lb, t])])


def sample_t_shape(rng: np.random.Generator) -> Params:
    """T: bar length and width, stem length and width, thickness [m]."""
    return {
        "bar_length": _u(rng, 0.08, 0.20),
        "bar_width": _u(rng, 0.025, 0.05),
        "stem_length": _u(rng, 0.05, 0.14),
        "stem_width": _u(rng, 0.02, 0.045),
        "thickness": _u(rng, 0.02, 0.05),
    }


def build_t_shape(params: Params) -> Shape:
    """T lying flat, bar along x at the top, stem down -y (concave: two boxes)."""
    lb, wb = _f(params, "bar_length"), _f(params, "bar_width")
    ls, ws, t = _f(params, "stem_length"), _f(params, "stem_width"), _f(params, "thickness")
    xb, xs = 0.5 * lb, 0.5 * ws
    polygon = np.array(
        [[-xs, -ls], [xs, -ls], [xs, 0], [xb, 0], [xb, wb], [-xb, wb], [-xb, 0], [-xs, 0]],
        dtype=np.float64,
    )
    parts = [_box([-xb, 0, 0], [xb, wb, t]), _box([-xs, -ls, 0], [xs, 0, t])]
    return _placed(_extrude(polygon, t), parts)


def sample_cross(rng: np.random.Generator) -> Params:
    """Plus-shaped cross: two bar lengths, bar width, thickness [m]."""
    return {
        "length_x": _u(rng, 0.08, 0.20),
        "length_y": _u(rng, 0.08, 0.20),
        "width": _u(rng, 0.02, 0.045),
        "thickness": _u(rng, 0.02, 0.05),
    }


def build_cross(params: Params) -> Shape:
    """Cross lying flat (concave: one bar plus two half bars)."""
    hx, hy = 0.5 * _f(params, "length_x"), 0.5 * _f(params, "length_y")
    w, t = 0.5 * _f(params, "width"), _f(params, "thickness")
    quarter = [[hx, -w], [hx, w], [w, w]]  # one arm's end and inner corner, turned 4 times
    polygon = np.vstack(
        [
            np.array(quarter) @ np.array([[c, s], [-s, c]])
            for c, s in ((1, 0), (0, 1), (-1, 0), (0, -1))
        ]
    ).astype(np.float64)
    polygon[np.abs(polygon[:, 1]) > w + 1e-12, 1] *= hy / hx
    parts = [
        _box([-hx, -w, 0], [hx, w, t]),
        _box([-w, w, 0], [w, hy, t]),
        _box([-w, -hy, 0], [w, -w, t]),
    ]
    return _placed(_extrude(polygon, t), parts)


def sample_hammer(rng: np.random.Generator) -> Params:
    """Hammer: handle radius and length, head length (across), width and height [m]."""
    handle_radius = _u(rng, 0.01, 0.018)
    return {
        "handle_radius": handle_radius,
        "handle_length": _u(rng, 0.12, 0.19),
        "head_length": _u(rng, 0.06, 0.12),
        "head_width": _u(rng, 0.02, 0.04),
        "head_height": _u(rng, max(0.025, 2.0 * handle_radius), 0.045),
    }


def build_hammer(params: Params) -> Shape:
    """Hammer lying flat: a round handle along x touching a box head (two convex pieces).

    Handle and head share the table plane, so it lies still instead of tilting.
    """
    r, length = _f(params, "handle_radius"), _f(params, "handle_length")
    head_l, head_w, head_h = (_f(params, k) for k in ("head_length", "head_width", "head_height"))
    path = np.column_stack([np.linspace(0.0, length, 9), np.zeros(9), np.full(9, r)])
    rings = _tube_rings(path, r, np.array([0.0, 1.0, 0.0]), 16, closed=False)
    handle = _loft(rings, first=path[0], last=path[-1])
    head = _box([length, -0.5 * head_l, 0.0], [length + head_w, 0.5 * head_l, head_h])
    return _placed(_concatenate([handle, head]), [_hull(rings), head])


def _family(name: str, role: Literal["train", "novel"]) -> Family:
    """The family ``name`` from its module-level ``sample_<name>`` / ``build_<name>``."""
    return Family(name, role, globals()[f"sample_{name}"], globals()[f"build_{name}"])


FAMILIES: Mapping[str, Family] = {
    family.name: family
    for family in [
        *(
            _family(name, "train")
            for name in (
                "box",
                "cylinder",
                "sphere",
                "ellipsoid",
                "capsule",
                "superquadric",
                "frustum",
                "prism",
                "bottle",
                "mug",
            )
        ),
        *(_family(name, "novel") for name in ("torus", "l_shape", "t_shape", "cross", "hammer")),
    ]
}
"""Every family by name, train families first."""
TRAIN_FAMILIES: tuple[str, ...] = tuple(n for n, f in FAMILIES.items() if f.role == "train")
NOVEL_FAMILIES: tuple[str, ...] = tuple(n for n, f in FAMILIES.items() if f.role == "novel")
YCB_FAMILY = "ycb"


def _get_family(family: str, *, field: str = "family") -> Family:
    """The registered family or an error naming ``field``."""
    if family not in FAMILIES:
        raise InvalidInput(
            f"{field}: unknown family {family!r}; known: {', '.join(FAMILIES)}", field=field
        )
    return FAMILIES[family]


def sample_params(family: str, rng: np.random.Generator) -> Params:
    """Draw the parameters of one ``family`` instance from ``rng``.

    Raises:
        InvalidInput: ``family`` is not registered.
    """
    return _get_family(family).sample(rng)


def build_shape(family: str, params: Mapping[str, float | int]) -> Shape:
    """Build the :class:`Shape` of ``family`` from ``params`` (as stored in the manifest).

    Raises:
        InvalidInput: Unknown ``family`` or ``params`` missing a key.
    """
    spec = _get_family(family)
    try:
        return spec.build(dict(params))
    except KeyError as error:
        raise InvalidInput(
            f"params: missing {error} for family {family!r}", field="params"
        ) from error


# --------------------------------------------------------------------------- the manifest


class ObjectPaths(BaseModel):
    """The three files of an object; relative to the manifest's folder unless absolute."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    urdf: str
    visual: str
    collision: str


class ObjectSpec(BaseModel):
    """One manifest entry.

    Attributes:
        id: Unique object id, ``<split>_<family>_<index>`` for generated objects.
        split: ``train``, ``similar`` or ``novel``.
        family: Family name, ``ycb`` for the real objects.
        source: ``procedural`` (generated here) or ``ycb`` (referenced, never copied).
        seed: The object's own seed (its parameters are ``sample_params(family,
            numpy.random.default_rng(seed))``); ``None`` for YCB objects.
        params: Family parameters [m] as drawn; empty for YCB objects.
        extents: (3,) bounding-box size [m] in the link frame.
        mass: [kg].
        density: [kg/m^3] after clamping the mass; ``None`` for YCB objects.
        center_of_mass: (3,) [m] in the link frame (the URDF inertial origin).
        paths: The object's ``model.urdf``, ``visual.obj`` and ``collision.obj``.
        digest: sha256 of generator version, family, parameters and density; ``None`` for YCB.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    id: str
    split: Split
    family: str
    source: Literal["procedural", "ycb"]
    seed: int | None
    params: dict[str, float | int]
    extents: tuple[float, float, float]
    mass: float
    density: float | None
    center_of_mass: tuple[float, float, float]
    paths: ObjectPaths
    digest: str | None


class Manifest(BaseModel):
    """Every object of a set; written as ``<out_dir>/manifest.json``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    schema_version: int = SCHEMA_VERSION
    generator_version: int = GENERATOR_VERSION
    seed: int
    counts: dict[str, int]
    objects: tuple[ObjectSpec, ...]

    def in_split(self, split: str) -> tuple[ObjectSpec, ...]:
        """The objects of ``split``, in manifest order."""
        return tuple(spec for spec in self.objects if spec.split == split)


def object_path(root: str | os.PathLike[str], spec: ObjectSpec, kind: str) -> Path:
    """Absolute path of ``spec``'s ``kind`` file (urdf, visual, collision) under ``root``.

    ``root`` is the folder holding ``manifest.json``.
    """
    if kind not in ("urdf", "visual", "collision"):
        raise InvalidInput(f"kind: expected urdf, visual or collision, got {kind!r}", field="kind")
    path = Path(getattr(spec.paths, kind))
    return path if path.is_absolute() else Path(root) / path


def write_manifest(manifest: Manifest, path: str | os.PathLike[str]) -> None:
    """Write ``manifest`` as sorted, indented JSON (byte-identical for equal manifests)."""
    text = json.dumps(manifest.model_dump(mode="json"), indent=2, sort_keys=True) + "\n"
    _write_atomic(Path(path), text)


def load_manifest(path: str | os.PathLike[str]) -> Manifest:
    """Read and validate a ``manifest.json``.

    Raises:
        InvalidInput: Missing file, invalid JSON or an unsupported ``schema_version``.
    """
    file = Path(path)
    if not file.is_file():
        raise InvalidInput(f"path: no manifest at {file}", field="path")
    raw = json.loads(file.read_text())
    version = raw.get("schema_version") if isinstance(raw, dict) else None
    if version != SCHEMA_VERSION:
        raise InvalidInput(
            f"path: manifest schema_version {version!r}, this code reads {SCHEMA_VERSION}",
            field="path",
        )
    return Manifest.model_validate(raw)


# ------------------------------------------------------------------------------ writing


def _format(value: float) -> str:
    """A float for URDF text: 8 significant digits, stable across runs."""
    return f"{value:.8g}"


def _obj_text(meshes: Sequence[tuple[str, trimesh.Trimesh]]) -> str:
    """Wavefront OBJ text with one ``o`` object per named mesh; coordinates to 1 um."""
    lines = ["# ffhflow procedural object; metres"]
    offset = 1
    for name, mesh in meshes:
        lines.append(f"o {name}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(mesh.vertices)]
        lines += [f"f {a} {b} {c}" for a, b, c in np.asarray(mesh.faces) + offset]
        offset += len(mesh.vertices)
    return "\n".join(lines) + "\n"


def _urdf_text(
    name: str, digest: str, mass: float, com: Float64Array, inertia: Float64Array
) -> str:
    """The object's URDF: one link, inertia about the COM, friction as the YCB objects."""
    i = [_format(float(v)) for v in inertia[np.triu_indices(3)]]
    xyz = " ".join(_format(float(v)) for v in com)
    return f"""<?xml version="1.0" ?>
<!-- ffhflow procedural object, generator {GENERATOR_VERSION}, digest {digest} -->
<robot name="{name}">
  <link name="baseLink">
    <contact>
      <friction_anchor/>
      <lateral_friction value="{FRICTION}"/>
      <spinning_friction value="0.001"/>
      <rolling_friction value="0.001"/>
      <contact_cfm value="0.0"/>
      <contact_erp value="1.0"/>
    </contact>
    <inertial>
      <origin rpy="0 0 0" xyz="{xyz}"/>
      <mass value="{_format(mass)}"/>
      <inertia ixx="{i[0]}" ixy="{i[1]}" ixz="{i[2]}" iyy="{i[3]}" iyz="{i[4]}" izz="{i[5]}"/>
    </inertial>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry>
        <mesh filename="visual.obj" scale="1 1 1"/>
      </geometry>
      <material name="grey">
        <color rgba="0.8 0.8 0.8 1"/>
      </material>
    </visual>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry>
        <mesh filename="collision.obj" scale="1 1 1"/>
      </geometry>
    </collision>
  </link>
</robot>
"""


def _write_atomic(path: Path, text: str) -> None:
    """Write via a temporary file and rename, so an interrupted run leaves no half file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(text)
    os.replace(temporary, path)


def _digest(family: str, params: Params, density: float) -> str:
    """sha256 over everything that determines an object's files."""
    payload = {
        "generator": GENERATOR_VERSION,
        "family": family,
        "params": params,
        "density": density,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _object_seed(seed: int, split: Split, family: str, index: int) -> int:
    """A seed per object from the set's seed, so each object is reproducible on its own."""
    key = (SPLITS.index(split), zlib.crc32(family.encode()), index)
    return int(np.random.SeedSequence(seed, spawn_key=key).generate_state(1, np.uint64)[0])


@dataclass(frozen=True)
class GeneratedObject:
    """An object's manifest entry and the texts of its three files.

    Attributes:
        spec: The manifest entry.
        files: File text by kind: ``urdf``, ``visual``, ``collision``.
    """

    spec: ObjectSpec
    files: Mapping[str, str]


def make_object(split: Split, family: str, index: int, seed: int) -> GeneratedObject:
    """Sample, build and describe object ``index`` of ``family`` in ``split``."""
    object_seed = _object_seed(seed, split, family, index)
    rng = np.random.default_rng(object_seed)
    params = sample_params(family, rng)
    shape = build_shape(family, params)
    volume = float(shape.visual.volume)
    mass = float(np.clip(rng.uniform(*DENSITY_RANGE) * volume, *MASS_RANGE))
    mass = round(mass, 6)
    density = round(mass / volume, 3)
    object_id = f"{split}_{family}_{index:04d}"
    digest = _digest(family, params, density)
    com = np.asarray(shape.visual.center_mass, dtype=np.float64).round(6) + 0.0  # no -0.0
    inertia = np.asarray(shape.visual.moment_inertia, dtype=np.float64) * (mass / volume)
    extents = np.asarray(shape.visual.extents, dtype=np.float64).round(6)
    folder = f"{split}/{object_id}"
    spec = ObjectSpec(
        id=object_id,
        split=split,
        family=family,
        source="procedural",
        seed=object_seed,
        params=params,
        extents=(float(extents[0]), float(extents[1]), float(extents[2])),
        mass=mass,
        density=density,
        center_of_mass=(float(com[0]), float(com[1]), float(com[2])),
        paths=ObjectPaths(
            urdf=f"{folder}/model.urdf",
            visual=f"{folder}/visual.obj",
            collision=f"{folder}/collision.obj",
        ),
        digest=digest,
    )
    files = {
        "visual": _obj_text([("visual", shape.visual)]),
        "collision": _obj_text([(f"convex_{k}", part) for k, part in enumerate(shape.parts)]),
        "urdf": _urdf_text(object_id, digest, mass, com, inertia),
    }
    return GeneratedObject(spec=spec, files=files)


def _is_current(root: Path, spec: ObjectSpec) -> bool:
    """Whether ``spec``'s files exist and its URDF carries the same digest."""
    urdf = object_path(root, spec, "urdf")
    if not (urdf.is_file() and object_path(root, spec, "visual").is_file()):
        return False
    if not object_path(root, spec, "collision").is_file():
        return False
    return f"digest {spec.digest} " in urdf.read_text()


def _write_object(root: Path, generated: GeneratedObject) -> bool:
    """Write the object's files unless current ones exist; True when written.

    The URDF goes last: its digest marks the object complete for a resumed run.
    """
    if _is_current(root, generated.spec):
        return False
    for kind in ("visual", "collision", "urdf"):
        _write_atomic(object_path(root, generated.spec, kind), generated.files[kind])
    return True


# -------------------------------------------------------------------------- YCB objects


def _obj_vertices(path: Path) -> Float64Array:
    """(N, 3) vertex positions of an OBJ file; enough for extents, far cheaper than loading."""
    rows = [line.split()[1:4] for line in path.read_text().splitlines() if line.startswith("v ")]
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def _floats(text: str | None, count: int) -> list[float]:
    """``count`` floats from a space-separated URDF attribute (zeros when absent)."""
    values = [float(v) for v in (text or "").split()]
    return values if len(values) == count else [0.0] * count


def ycb_spec(folder: str | os.PathLike[str]) -> ObjectSpec:
    """A novel-split manifest entry for a YCB object folder (model.urdf, visual, collision).

    Extents come from ``visual.obj`` turned by the URDF's visual origin; mass and centre of
    mass from the URDF. Paths are absolute: the files are referenced, not copied.

    Raises:
        InvalidInput: ``folder`` lacks one of the three files or the URDF has no mass.
    """
    root = Path(folder).resolve()
    files = {kind: root / name for kind, name in _FILE_NAMES.items()}
    missing = [str(path) for path in files.values() if not path.is_file()]
    if missing:
        raise InvalidInput(f"folder: missing {', '.join(missing)}", field="folder")
    link = ElementTree.parse(files["urdf"]).getroot().find("link")
    mass = link.find("inertial/mass") if link is not None else None
    if link is None or mass is None:
        raise InvalidInput(f"folder: {files['urdf']} has no link mass", field="folder")
    origin = link.find("visual/origin")
    rotation = rpy_to_matrix(*_floats(origin.get("rpy") if origin is not None else None, 3))
    turned = _obj_vertices(files["visual"]) @ rotation.T
    extents = (turned.max(axis=0) - turned.min(axis=0)).round(6)
    com_origin = link.find("inertial/origin")
    com = _floats(com_origin.get("xyz") if com_origin is not None else None, 3)
    return ObjectSpec(
        id=root.name,
        split="novel",
        family=YCB_FAMILY,
        source="ycb",
        seed=None,
        params={},
        extents=(float(extents[0]), float(extents[1]), float(extents[2])),
        mass=float(mass.get("value", "nan")),
        density=None,
        center_of_mass=(com[0], com[1], com[2]),
        paths=ObjectPaths(**{kind: str(path) for kind, path in files.items()}),
        digest=None,
    )


_FILE_NAMES = {"urdf": "model.urdf", "visual": "visual.obj", "collision": "collision.obj"}


# ---------------------------------------------------------------------- the whole set


def _check_counts(counts: Mapping[str, int]) -> dict[str, int]:
    """Validated per-split counts (missing splits count 0)."""
    unknown = set(counts) - set(SPLITS)
    if unknown:
        raise InvalidInput(
            f"counts: unknown split(s) {sorted(unknown)}; expected {', '.join(SPLITS)}",
            field="counts",
        )
    checked: dict[str, int] = {}
    for split in SPLITS:
        value = counts.get(split, 0)
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
            raise InvalidInput(
                f"counts: {split} must be a non-negative integer, got {value!r}", field="counts"
            )
        checked[split] = int(value)
    return checked


def _check_families(families: Mapping[str, Sequence[str]] | None) -> dict[str, tuple[str, ...]]:
    """Validated families per split; novel families never train, train families never novel."""
    chosen: dict[str, tuple[str, ...]] = {
        "train": TRAIN_FAMILIES,
        "similar": TRAIN_FAMILIES,
        "novel": NOVEL_FAMILIES,
    }
    for split, names in (families or {}).items():
        if split not in SPLITS:
            raise InvalidInput(f"families: unknown split {split!r}", field="families")
        want: Literal["train", "novel"] = "novel" if split == "novel" else "train"
        for name in names:
            if _get_family(name, field="families").role != want:
                raise InvalidInput(
                    f"families: {name!r} is a {FAMILIES[name].role} family, not allowed in {split}",
                    field="families",
                )
        if not names:
            raise InvalidInput(f"families: no families for split {split!r}", field="families")
        chosen[split] = tuple(names)
    return chosen


def plan_objects(
    counts: Mapping[str, int], families: Mapping[str, Sequence[str]]
) -> list[tuple[Split, str, int]]:
    """(split, family, index) of every object: each split's families in turn, round robin."""
    plan = []
    for split in SPLITS:
        names = families[split]
        for k in range(counts.get(split, 0)):
            plan.append((split, names[k % len(names)], k // len(names)))
    return plan


def generate_object_set(
    out_dir: str | os.PathLike[str],
    *,
    counts: Mapping[str, int] = DEFAULT_COUNTS,
    seed: int = 0,
    families: Mapping[str, Sequence[str]] | None = None,
    ycb_dir: str | os.PathLike[str] | None = None,
) -> Manifest:
    """Generate (or complete) an object set and write its ``manifest.json``.

    Arguments:
        out_dir: Folder receiving ``<split>/<object_id>/{model.urdf, visual.obj,
            collision.obj}`` and ``manifest.json``.
        counts: Generated objects per split (``train``, ``similar``, ``novel``); each split's
            families take turns, so the counts per family differ by at most one.
        seed: Set seed (>= 0); the same seed gives byte-identical files.
        families: Optional families per split (default: the train families for ``train``
            and ``similar``, the novel families for ``novel``).
        ycb_dir: Optional folder of YCB object folders, referenced as extra novel objects.

    Returns:
        The manifest, also written to ``<out_dir>/manifest.json``. Objects whose files exist
        with the same digest are not rewritten, so an interrupted run resumes.

    Raises:
        InvalidInput: Negative or non-integer counts, unknown splits or families, a novel
            family in train/similar (or the reverse), a negative seed, a missing ``ycb_dir``.
    """
    checked = _check_counts(counts)
    chosen = _check_families(families)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InvalidInput(f"seed: must be a non-negative integer, got {seed!r}", field="seed")
    if ycb_dir is not None and not Path(ycb_dir).is_dir():
        raise InvalidInput(f"ycb_dir: not a folder: {ycb_dir}", field="ycb_dir")
    root = Path(out_dir)
    specs = []
    for split, family, index in plan_objects(checked, chosen):
        generated = make_object(split, family, index, seed)
        _write_object(root, generated)
        specs.append(generated.spec)
    if ycb_dir is not None:
        folders = sorted(p for p in Path(ycb_dir).iterdir() if (p / "model.urdf").is_file())
        specs += [ycb_spec(folder) for folder in folders]
    manifest = Manifest(seed=seed, counts=dict(checked), objects=tuple(specs))
    write_manifest(manifest, root / "manifest.json")
    return manifest


__all__ = [
    "DEFAULT_COUNTS",
    "FAMILIES",
    "NOVEL_FAMILIES",
    "SCHEMA_VERSION",
    "SPLITS",
    "TRAIN_FAMILIES",
    "Family",
    "GeneratedObject",
    "Manifest",
    "ObjectPaths",
    "ObjectSpec",
    "Shape",
    "build_shape",
    "generate_object_set",
    "load_manifest",
    "make_object",
    "object_path",
    "plan_objects",
    "sample_params",
    "write_manifest",
    "ycb_spec",
]
