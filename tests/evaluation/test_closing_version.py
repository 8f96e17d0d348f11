"""``eval-sim closing``: a derived version whose served order has a closing check."""

from __future__ import annotations

import json

import pytest

from tests.fixtures import LVM_NAME, copy_store, derive_cli

pytest.importorskip("onnxruntime")


def _derive(store, *extra):
    return derive_cli("closing", store, *extra)


def test_derived_version_copies_the_files_and_carries_the_rule(tiny_store, tmp_path):
    from service.runtime.manifest import load_manifest
    from service.runtime.model_store import ModelStore

    store = copy_store(tiny_store, tmp_path / "store")
    assert _derive(store, "--to", "2", "--note", "test") == 0
    assert _derive(store, "--to", "3", "--min-fingers", "5", "--no-reach") == 0
    source = store / LVM_NAME / "1"
    for version, fingers, margin in (("2", 4, 0.01), ("3", 5, None)):
        derived = store / LVM_NAME / version
        manifest = load_manifest(derived)
        closing = manifest.ranking.closing
        assert closing is not None
        assert (closing.min_fingers, closing.reach_margin_m) == (fingers, margin)
        assert manifest.ranking.epsilon == load_manifest(source).ranking.epsilon
        for name in manifest.files:  # byte for byte
            assert (derived / name).read_bytes() == (source / name).read_bytes()
        raw = json.loads((derived / "manifest.json").read_text())
        assert raw["derived_from"]["changed"] == ["ranking.closing"]
    raw = json.loads((store / LVM_NAME / "2" / "manifest.json").read_text())
    assert raw["ranking"]["closing"]["tuned"] == {"note": "test"}
    registry = ModelStore(store, version_policy="all")
    registry.load()
    assert all(m.ready for m in registry.models()), registry.models()
    pipeline = registry.get(LVM_NAME, "3")[1]
    assert pipeline.closing_rule is not None and pipeline.closing_rule.min_fingers == 5
    assert registry.get(LVM_NAME, "1")[1].closing_rule is None


def test_derive_refusals_leave_nothing_behind(tiny_store, tmp_path, capsys):
    store = copy_store(tiny_store, tmp_path / "store")
    assert _derive(store, "--to", "1") == 2
    assert "immutable" in capsys.readouterr().err
    assert _derive(store, "--to", "2", "--min-fingers", "6") == 2
    assert "min_fingers" in capsys.readouterr().err
    assert _derive(store, "--to", "2", "--reach-margin", "0.5") == 2
    assert "reach_margin_m" in capsys.readouterr().err
    assert sorted(p.name for p in (store / LVM_NAME).iterdir()) == ["1"]


def test_the_bundled_default_serves_the_closing_check():
    from service.runtime.manifest import load_manifest

    manifest = load_manifest("model_store/ffhflow-lvm/8")
    closing = manifest.ranking.closing
    assert closing is not None and (closing.min_fingers, closing.reach_margin_m) == (4, 0.01)
    seven = load_manifest("model_store/ffhflow-lvm/7")
    assert seven.ranking.closing is None
    assert manifest.files == seven.files  # the same graphs, checksums included
