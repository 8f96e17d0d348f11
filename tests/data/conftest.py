"""Fixtures of the data tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.data.objects import generate_object_set


@pytest.fixture(scope="module")
def objects(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny procedural object set: 2 train objects, 1 similar (seed 0)."""
    folder = tmp_path_factory.mktemp("objects")
    generate_object_set(folder, counts={"train": 2, "similar": 1, "novel": 0}, seed=0)
    return folder
