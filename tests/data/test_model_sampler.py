"""On-policy datagen: grasps sampled by the bundled lvm through the serving pipeline.

A tiny object set (2 train objects, 1 similar) x 2 views x 20 samples per view; the stored
grasps must be exactly the pipeline's collision-free samples of each view mapped into the
object frame, deterministic, pinned to the model's manifest, and every one simulated.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from service.data import datagen
from service.data.datagen import GRASPS_FILE, LABELS, load_dataset, load_object_grasps, load_view
from service.data.model_sampler import (
    ModelSamplerSettings,
    manifest_sha256,
    model_sampler_settings,
    sample_model_grasps,
    view_seeds,
)
from service.errors import InvalidInput
from service.evaluation.methods import load_pipeline
from service.geometry.rotations import invert_transform
from service.types import GenerateRequest
from tests.data.test_datagen import assert_same_arrays, run_cli

pytest.importorskip("pybullet")
pytest.importorskip("onnxruntime")
pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[2]
STORE = ROOT / "model_store"
MODEL = "ffhflow-lvm"
SAMPLES = 20
ON_POLICY = [
    "--views", "2", "--splits", "train", "similar", "--sampler-model", MODEL,
    "--model-store", STORE, "--samples-per-view", str(SAMPLES),
]  # fmt: skip


@pytest.fixture(scope="module")
def on_policy(objects: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("on_policy")
    code, _, stderr = run_cli("datagen", "--objects", objects, "--out", out, *ON_POLICY)
    assert code == 0, stderr
    return out


def test_settings_pin_the_model(on_policy: Path) -> None:
    info = load_dataset(on_policy)
    sampler = info.settings.sampler
    assert sampler is not None and sampler.model == MODEL
    latest = max(
        (p for p in (STORE / MODEL).iterdir() if p.name.isdigit()), key=lambda p: int(p.name)
    )
    assert sampler.version == latest.name
    assert sampler.manifest_sha256 == manifest_sha256(latest)
    assert sampler.samples_per_view == SAMPLES
    assert len(info.objects) == 3


def test_stored_grasps_are_the_pipelines_collision_free_samples(on_policy: Path) -> None:
    info = load_dataset(on_policy)
    sampler = info.settings.sampler
    assert sampler is not None
    pipeline = load_pipeline(Path(sampler.model_dir))
    total = 0
    for obj in info.objects:
        record = json.loads((on_policy / obj.path / datagen.DONE_FILE).read_text())
        assert record["requested_grasps"] == 2 * SAMPLES
        seeds = datagen.object_seeds(info.settings.seed, obj.id, 2)
        expected = []
        for k, view_seed in enumerate(view_seeds(seeds.grasps, 2)):
            view = load_view(on_policy, obj.id, k)
            result = pipeline.generate(
                GenerateRequest(
                    points=view.points_camera,
                    frame_id="camera",
                    num_samples=SAMPLES,
                    top_k=SAMPLES,
                    seed=view_seed,
                    scene=view.camera_scene(),
                )
            )
            assert result.collision is not None
            free = ~np.asarray(result.collision.in_collision)
            T_object_camera = invert_transform(view.T_camera_object)
            expected.append(result.grasps[np.flatnonzero(free)].as_matrices())
            expected[-1] = T_object_camera @ expected[-1]
        stored = load_object_grasps(on_policy, obj.id)
        # float32 points are stored, so the recomputation sees the very same cloud
        np.testing.assert_allclose(stored.grasps.as_matrices(), np.concatenate(expected), atol=1e-9)
        assert stored.grasps.frame_id == "object"
        assert set(np.asarray(stored.label).tolist()) <= set(range(len(LABELS)))
        total += len(stored.grasps)
    assert 0 < total <= 3 * 2 * SAMPLES


def test_same_seed_gives_identical_data_with_two_processes(
    objects: Path, on_policy: Path, tmp_path: Path
) -> None:
    code, _, stderr = run_cli(
        "datagen", "--objects", objects, "--out", tmp_path, *ON_POLICY, "--workers", "2"
    )
    assert code == 0, stderr
    assert_same_arrays(on_policy, tmp_path)


def test_digest_pins_the_model_not_its_location() -> None:
    base = ModelSamplerSettings(model=MODEL, version="3", manifest_sha256="a" * 64)
    moved = base.model_copy(update={"model_dir": "/elsewhere/ffhflow-lvm/3"})
    other = base.model_copy(update={"manifest_sha256": "b" * 64})
    digest = lambda s: datagen.make_settings(sampler=s).digest()  # noqa: E731
    assert digest(base) == digest(moved)
    assert digest(base) != digest(other) != digest(None)


def test_heuristic_datasets_keep_their_digest() -> None:
    # dataset-v1 (docs/data.md) was made before the sampler field; resuming it must work
    digest = datagen.make_settings(views=20, grasps=100).digest()
    assert digest == "f3135667e027abce9519f7bfca5bd0f04161db956635cd3dca052d8ffaf2b18f"


def test_another_model_version_is_refused(on_policy: Path, tmp_path: Path) -> None:
    info = load_dataset(on_policy)
    assert info.settings.sampler is not None
    copy = tmp_path / MODEL / "1"
    shutil.copytree(info.settings.sampler.model_dir, copy)
    manifest = copy / "manifest.json"
    manifest.write_text(manifest.read_text() + "\n")
    moved = info.settings.sampler.model_copy(update={"model_dir": str(copy)})
    view = load_view(on_policy, info.objects[0].id, 0)
    with pytest.raises(InvalidInput) as caught:
        sample_model_grasps([view], moved, seed=0)
    assert caught.value.field == "sampler_model" and "another model version" in str(caught.value)


def test_unknown_model_and_bad_sample_count_are_rejected(objects: Path, tmp_path: Path) -> None:
    code, _, stderr = run_cli(
        "datagen", "--objects", objects, "--out", tmp_path, "--sampler-model", "no-such-model"
    )
    assert code == 2 and "sampler_model" in stderr
    with pytest.raises(InvalidInput) as caught:
        model_sampler_settings(STORE, MODEL, samples_per_view=0)
    assert caught.value.field == "samples_per_view"
    with pytest.raises(InvalidInput, match="no version '999'") as caught:
        model_sampler_settings(STORE, f"{MODEL}@999")
    assert caught.value.field == "sampler_model"


def test_a_pinned_version_is_the_same_setting_as_the_latest() -> None:
    latest = model_sampler_settings(STORE, MODEL)
    pinned = model_sampler_settings(STORE, f"{MODEL}@{latest.version}")
    assert pinned == latest  # so a dataset made with NAME resumes with NAME@VERSION


def test_grasps_file_layout_matches_the_heuristic_datasets(on_policy: Path) -> None:
    obj = load_dataset(on_policy).objects[0]
    with np.load(on_policy / obj.path / GRASPS_FILE) as data:
        keys = set(data.files)
    sample = ROOT / "tests" / "testdata" / "sample_dataset"
    first = load_dataset(sample).objects[0]
    with np.load(sample / first.path / GRASPS_FILE) as data:
        assert keys == set(data.files)
