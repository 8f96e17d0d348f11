"""numpy array aliases used across the package.

The aliases only carry dtype; shapes and units live in each docstring, e.g. ``(N, 3) float
[m]``. Following trimesh's ``typed.py``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.floating]
"""Any floating array; shape given where used."""

Float32Array = NDArray[np.float32]
Float64Array = NDArray[np.float64]
IntArray = NDArray[np.integer]
BoolArray = NDArray[np.bool_]
