"""Shared fixtures for the whole suite.

The eight YCB test objects are vendored under ``tests/testdata/ycb`` (CC BY 4.0, see its
README) so that a clean clone on a fresh machine has them; they are never used for training.
"""

from __future__ import annotations

from pathlib import Path

import pytest

TESTDATA = Path(__file__).parent / "testdata"
YCB_DIR = TESTDATA / "ycb"
YCB_OBJECTS = sorted(p.name for p in YCB_DIR.iterdir() if (p / "model.urdf").is_file())


@pytest.fixture(scope="session")
def ycb_dir() -> Path:
    """Folder holding one sub-folder (model.urdf, visual.obj, collision.obj) per YCB object."""
    return YCB_DIR
