"""ModelStore: discovery, the latest policy, checksums, per-model errors naming the file."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

pytest.importorskip("onnxruntime")

from service.errors import ModelNotFound, ModelNotReady  # noqa: E402
from service.pipeline.pipeline import GraspPipeline  # noqa: E402
from service.runtime.model_store import ModelStore, numeric_versions  # noqa: E402
from service.types import GenerateRequest  # noqa: E402
from tests.fixtures import CNF_NAME, LVM_NAME, sphere_cloud  # noqa: E402


def loaded(root, **kwargs):
    store = ModelStore(root, **kwargs)
    store.load()
    return store


def info_of(store, name, version="1"):
    (info,) = [m for m in store.models() if (m.name, m.version) == (name, version)]
    return info


def test_loads_and_serves_every_model(tiny_store):
    store = loaded(tiny_store, default_model=LVM_NAME, max_samples=200)
    assert store.ready and store.errors == []
    infos = {m.name: m for m in store.models()}
    assert set(infos) == {LVM_NAME, CNF_NAME}
    lvm = infos[LVM_NAME]
    assert (lvm.version, lvm.kind, lvm.ready, lvm.error) == ("1", "ffhflow-lvm", True, None)
    assert lvm.hand == "dlr_hit_hand_ii" and lvm.grasp_frame == "palm_link"
    assert len(lvm.joint_names) == 15 and lvm.max_samples == 200
    assert 0.0 <= lvm.epsilon <= 1.0
    info, pipeline = store.get(None, None)
    assert info.name == LVM_NAME and isinstance(pipeline, GraspPipeline)
    assert store.get(CNF_NAME, "1")[0].kind == "ffhflow-cnf"
    result = pipeline.generate(
        GenerateRequest(points=sphere_cloud(), frame_id="camera", num_samples=10, top_k=3)
    )
    assert result.model == LVM_NAME and result.version == "1" and len(result.grasps) == 3


def test_default_model_is_ffhflow_lvm_then_the_first_name(tiny_store, tmp_path):
    store = loaded(tiny_store, warm_up=False)
    assert store.default_name() == LVM_NAME  # preferred although ffhflow-cnf sorts first
    assert store.get(None, None)[0].name == LVM_NAME
    without_lvm = tmp_path / "store"
    shutil.copytree(tiny_store / CNF_NAME, without_lvm / CNF_NAME)
    assert loaded(without_lvm, warm_up=False).default_name() == CNF_NAME
    assert loaded(tiny_store, default_model=CNF_NAME, warm_up=False).default_name() == CNF_NAME


def test_unknown_model_and_version_are_404(tiny_store):
    store = loaded(tiny_store, warm_up=False)
    with pytest.raises(ModelNotFound) as info:
        store.get("no-such-model", None)
    assert info.value.status == 404 and info.value.field == "model"
    for version in ("2", "01", "latest"):
        with pytest.raises(ModelNotFound) as info:
            store.get(LVM_NAME, version)
        assert info.value.field == "version"


def test_get_before_load_is_503(tiny_store):
    with pytest.raises(ModelNotReady) as info:
        ModelStore(tiny_store).get(None, None)
    assert info.value.status == 503


def test_discovery_and_latest_policy(store_copy):
    model_dir = store_copy / LVM_NAME
    shutil.copytree(model_dir / "1", model_dir / "10")
    shutil.copytree(model_dir / "1", model_dir / "2")
    shutil.copytree(model_dir / "1", model_dir / "03")  # leading zero: ignored
    shutil.copytree(model_dir / "1", model_dir / "draft")  # not numeric: ignored
    (model_dir / "11").write_text("a file, not a folder")
    assert numeric_versions(model_dir) == ["1", "2", "10"]

    latest = loaded(store_copy, warm_up=False)
    assert [(m.name, m.version) for m in latest.models()] == [(CNF_NAME, "1"), (LVM_NAME, "10")]
    assert latest.get(LVM_NAME, None)[0].version == "10"
    with pytest.raises(ModelNotFound, match="served"):
        latest.get(LVM_NAME, "2")

    every = loaded(store_copy, version_policy="all", warm_up=False)
    assert [m.version for m in every.models() if m.name == LVM_NAME] == ["1", "2", "10"]
    assert every.get(LVM_NAME, None)[0].version == "10"
    assert every.get(LVM_NAME, "2")[0].version == "2"
    assert every.ready


def test_corrupted_file_keeps_that_model_not_ready(store_copy):
    path = store_copy / LVM_NAME / "1" / "encoder.onnx"
    content = bytearray(path.read_bytes())
    content[len(content) // 2] ^= 0xFF
    path.write_bytes(bytes(content))
    store = loaded(store_copy)
    assert not store.ready
    info = info_of(store, LVM_NAME)
    assert not info.ready
    assert info.error is not None and info.error.startswith("encoder.onnx: sha256 mismatch")
    with pytest.raises(ModelNotReady) as raised:
        store.get(LVM_NAME, None)
    assert raised.value.status == 503 and "encoder.onnx" in raised.value.message
    assert info_of(store, CNF_NAME).ready  # the other model is unaffected
    assert store.get(CNF_NAME, None)[0].ready


def test_truncated_file_is_caught_before_any_session(store_copy):
    path = store_copy / LVM_NAME / "1" / "grasp_sample.onnx"
    path.write_bytes(path.read_bytes()[:100])
    info = info_of(loaded(store_copy), LVM_NAME)
    assert info.error is not None and info.error.startswith("grasp_sample.onnx: sha256")


def test_missing_file_names_the_file(store_copy):
    (store_copy / LVM_NAME / "1" / "evaluator.onnx").unlink()
    info = info_of(loaded(store_copy), LVM_NAME)
    assert info.error is not None and info.error.startswith("evaluator.onnx: missing")


def test_corrupt_basis_names_the_file(store_copy):
    path = store_copy / LVM_NAME / "1" / "bps_basis.npy"
    np.save(path, np.zeros((64, 3), dtype=np.float32))
    info = info_of(loaded(store_copy), LVM_NAME)
    assert info.error is not None and info.error.startswith("bps_basis.npy: sha256")


def test_missing_or_invalid_manifest_names_it(store_copy):
    (store_copy / LVM_NAME / "1" / "manifest.json").unlink()
    manifest_path = store_copy / CNF_NAME / "1" / "manifest.json"
    data = json.loads(manifest_path.read_text())
    data["schema_version"] = 99
    manifest_path.write_text(json.dumps(data))
    store = loaded(store_copy)
    assert not store.ready
    lvm, cnf = info_of(store, LVM_NAME), info_of(store, CNF_NAME)
    assert lvm.error is not None and lvm.error.startswith("manifest.json: missing")
    assert lvm.kind == "unknown" and not lvm.ready
    assert cnf.error is not None and cnf.error.startswith("manifest.json: schema_version")
    with pytest.raises(ModelNotReady):
        store.get(CNF_NAME, None)


def test_empty_or_absent_root_is_not_ready(tmp_path):
    empty = loaded(tmp_path)
    assert not empty.ready and empty.models() == []
    assert "no <model>/<numeric version>/ folder" in empty.errors[0]
    with pytest.raises(ModelNotFound):
        empty.get(None, None)
    absent = loaded(tmp_path / "nowhere")
    assert not absent.ready and "not a folder" in absent.errors[0]


def test_unknown_default_model_is_not_ready(tiny_store):
    store = loaded(tiny_store, default_model="missing", warm_up=False)
    assert not store.ready and "default_model" in store.errors[0]
    with pytest.raises(ModelNotFound):
        store.get(None, None)
