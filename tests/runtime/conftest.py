"""Fixtures of the runtime tests: the session's tiny exported model store."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.fixtures import copy_store, shared_tiny_store


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Read-only model store with ffhflow-lvm/1 and ffhflow-cnf/1 (built once per session)."""
    return shared_tiny_store(tmp_path_factory)


@pytest.fixture()
def store_copy(tiny_store: Path, tmp_path: Path) -> Path:
    """A writable copy of the tiny store."""
    return copy_store(tiny_store, tmp_path / "model_store")
