"""Fixtures of the pipeline tests: the tiny exported models, loaded once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.fixtures import CNF_NAME, LVM_NAME, shared_tiny_store


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Read-only model store with ffhflow-lvm/1 and ffhflow-cnf/1 (built once per session)."""
    return shared_tiny_store(tmp_path_factory)


@pytest.fixture(scope="session")
def registry(tiny_store: Path):
    """The loaded and warmed-up :class:`ModelStore` of the tiny store."""
    pytest.importorskip("onnxruntime")
    from service.runtime.model_store import ModelStore

    store = ModelStore(tiny_store, default_model=LVM_NAME, max_samples=300)
    store.load()
    assert store.ready, store.models()
    return store


@pytest.fixture(scope="session")
def lvm_pipeline(registry):
    """The tiny FFHFlow-lvm pipeline."""
    return registry.get(LVM_NAME, None)[1]


@pytest.fixture(scope="session")
def cnf_pipeline(registry):
    """The tiny FFHFlow-cnf pipeline."""
    return registry.get(CNF_NAME, None)[1]
