"""``eval-sim temperature``: a derived version with other sampling temperatures, same files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from service.evaluation.methods import load_method
from service.evaluation.runner import describe_methods
from service.types import SceneSpec
from tests.fixtures import LVM_NAME, copy_store, derive_cli, sphere_cloud

pytest.importorskip("onnxruntime")


def _derive(store, *extra):
    return derive_cli("temperature", store, *extra)


def test_derived_version_copies_the_files_and_samples_cooler(tiny_store, tmp_path):
    from service.runtime.manifest import load_manifest
    from service.runtime.model_store import ModelStore

    store = copy_store(tiny_store, tmp_path / "store")
    assert _derive(store, "--to", "2", "--grasp-temperature", "0.5", "--note", "test") == 0
    source, derived = store / LVM_NAME / "1", store / LVM_NAME / "2"
    manifest = load_manifest(derived)
    assert manifest.version == "2" and manifest.sampling.grasp_temperature == 0.5
    assert manifest.sampling.prior_temperature == 1.0
    for name in manifest.files:  # byte for byte
        assert (derived / name).read_bytes() == (source / name).read_bytes()
    raw = json.loads((derived / "manifest.json").read_text())
    assert raw["derived_from"]["version"] == f"{LVM_NAME}/1"
    assert raw["derived_from"]["changed"] == ["sampling"]
    assert raw["derived_from"]["replaced"] == []
    assert raw["sampling"]["tuned"] == {"note": "test"}
    registry = ModelStore(store, version_policy="all")
    registry.load()
    assert all(m.ready for m in registry.models()), registry.models()

    # Served through the benchmark's method (which recomputes each grasp's Prior Flow value
    # with the same stage functions, and raises if they disagree with the served samples).
    points = sphere_cloud()
    scene = SceneSpec()
    plain = load_method(f"{LVM_NAME}@1", store).generate(points, scene, seed=3, num_samples=40)
    cooled = load_method(f"{LVM_NAME}@2", store).generate(points, scene, seed=3, num_samples=40)
    assert not np.allclose(plain.grasps.translations, cooled.grasps.translations)
    assert np.isfinite(cooled.prior_log_prob).all()
    assert np.nanmean(cooled.grasp_log_prob) > np.nanmean(plain.grasp_log_prob)

    described = describe_methods([f"{LVM_NAME}@1", f"{LVM_NAME}@2"], store)
    assert "sampling" not in described[f"{LVM_NAME}@1"]  # older runs keep their digest
    assert described[f"{LVM_NAME}@2"]["sampling"]["grasp_temperature"] == 0.5


def test_derive_refusals_leave_nothing_behind(tiny_store, tmp_path, capsys):
    store = copy_store(tiny_store, tmp_path / "store")
    assert _derive(store, "--to", "1", "--grasp-temperature", "0.5") == 2
    assert "immutable" in capsys.readouterr().err
    assert _derive(store, "--to", "next", "--grasp-temperature", "0.5") == 2
    assert "numeric" in capsys.readouterr().err
    assert _derive(store, "--to", "3", "--grasp-temperature", "0") == 2
    assert "grasp_temperature" in capsys.readouterr().err
    assert sorted(p.name for p in (store / LVM_NAME).iterdir()) == ["1"]


class _Recorder:
    """A GraphRunner that records the feeds of every run (and runs the real graphs)."""

    def __init__(self, inner):
        self.inner, self.feeds = inner, {}

    def run(self, name, feeds):
        self.feeds[name] = {k: np.array(v) for k, v in feeds.items()}
        return self.inner.run(name, feeds)

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_the_cvae_latent_takes_the_prior_temperature(cvae_store, tmp_path):
    from service.cli import main
    from service.evaluation.methods import load_pipeline
    from service.pipeline.sampling import NoiseSource
    from service.types import GenerateRequest
    from tests.evaluation.conftest import CVAE_NAME

    store = copy_store(cvae_store, tmp_path / "store")
    args = ["eval-sim", "temperature", "--model", f"{CVAE_NAME}@1", "--model-store", str(store)]
    assert main([*args, "--to", "2", "--prior-temperature", "0.5"]) == 0
    request = GenerateRequest(points=sphere_cloud(), frame_id="camera", num_samples=30, seed=5)
    latents = {}
    for version in ("1", "2"):
        pipeline = load_pipeline(store / CVAE_NAME / version)
        recorder = _Recorder(pipeline.graphs)
        pipeline.graphs = recorder
        pipeline.generate(request)
        latents[version] = recorder.feeds["cvae_sample"]["noise"]
    expected = NoiseSource(5).prior(30, latents["1"].shape[1])
    np.testing.assert_array_equal(latents["1"], expected)
    np.testing.assert_array_equal(latents["2"], expected * np.float32(0.5))
