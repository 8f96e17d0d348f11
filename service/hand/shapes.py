"""Collision-shape descriptions shared by the hand model, collision checking and simulation.

A :class:`CollisionShape` is a primitive rigidly attached to one hand link. Its *shape frame*
is placed in the link frame by ``origin`` (4x4). Conventions follow FCL and PyBullet so the
same numbers feed both without conversion:

- ``box``: centred on the shape frame's origin, ``half_extents`` along its x, y, z [m].
- ``capsule``: centred on the origin, axis along the shape frame's **z**; ``radius`` [m] and
  ``length`` [m] of the cylindrical part (total length = length + 2 * radius).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from service.typed import Float64Array

ShapeKind = Literal["box", "capsule"]


@dataclass(frozen=True)
class CollisionShape:
    """One primitive on one link.

    Attributes:
        name: Unique shape name, e.g. ``"Index_proximal_link"`` or ``"palm_box_0"``.
        link: Name of the link the shape is attached to.
        kind: ``"box"`` or ``"capsule"``.
        origin: (4, 4) float, pose of the shape frame in the link frame [m].
        half_extents: (3,) float [m], boxes only (zeros for capsules).
        radius: Capsule radius [m] (0 for boxes).
        length: Capsule cylinder length along shape z [m] (0 for boxes).
    """

    name: str
    link: str
    kind: ShapeKind
    origin: Float64Array = field(repr=False)
    half_extents: Float64Array = field(default_factory=lambda: np.zeros(3), repr=False)
    radius: float = 0.0
    length: float = 0.0

    @property
    def bounding_radius(self) -> float:
        """Radius [m] of a sphere about the shape frame's origin that encloses the shape."""
        if self.kind == "box":
            return float(np.linalg.norm(self.half_extents))
        return 0.5 * self.length + self.radius
