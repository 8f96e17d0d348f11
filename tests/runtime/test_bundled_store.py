"""The model committed in model_store/ loads (checksums, warm-up) and answers.

This guards the bundled weights themselves: a truncated or re-exported file without an
updated manifest makes the server not-ready, and this test fails first.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.runtime.model_store import ModelStore
from service.types import GenerateRequest

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "docs" / "examples" / "mustard_bottle_camera.f32"


@pytest.fixture(scope="module")
def store() -> ModelStore:
    store = ModelStore(ROOT / "model_store")
    store.load()
    return store


def test_bundled_models_are_ready(store: ModelStore) -> None:
    assert store.ready, [m.error for m in store.models()]
    names = {(m.name, m.version) for m in store.models()}
    assert {("ffhflow-lvm", "13"), ("ffhflow-cnf", "1"), ("ffhnet-cvae", "8")} <= names
    assert store.default_name() == "ffhflow-lvm"


def test_bundled_flows_are_calibrated_and_the_files_small(store: ModelStore) -> None:
    for info in store.models():
        if info.kind != "ffhnet-cvae":  # the cVAE has no likelihood to calibrate
            assert info.calibration is not None and not info.calibration.placeholder, info.name
    for path in (ROOT / "model_store").rglob("*"):
        assert not path.is_file() or path.stat().st_size <= 50 * 2**20, path  # the store's limit


def test_the_default_lvm_samples_cold_and_serves_the_view_ranker(store: ModelStore) -> None:
    """lvm/13 is lvm/12's files with a back-off of colliding samples of at most 1 cm
    ("Back-off"); lvm/12 is lvm/11's files with the view ranker refitted as an average of
    five networks ("Five networks averaged"); lvm/11 is lvm/10's files with the view ranker
    refitted on feature set 2 ("The view ranker's second feature set"); lvm/10 is lvm/9's
    files plus a shape bank ("Object uncertainty"); lvm/9 is lvm/8's files plus a view ranker
    (docs/evaluation.md, "The view ranker"); lvm/8 is lvm/7's with the closing check in its
    served order ("The closing check"); lvm/7 is lvm/4's with the Grasp Flow's noise at
    temperature 0.5 ("Sampling temperature"); all stay in the store for rollback."""
    from service.pipeline.view_ranking import FEATURE_NAMES, FEATURE_SETS

    info, pipeline = store.get(None, None)
    assert (info.name, info.version) == ("ffhflow-lvm", "13")
    assert info.shape_bank and pipeline.shape_bank is not None
    backoff = pipeline.backoff_rule
    assert backoff is not None and (backoff.step_m, backoff.max_m) == (0.005, 0.01)
    assert (info.backoff_step_m, info.backoff_max_m) == (0.005, 0.01)
    ranker = pipeline.view_ranker
    assert ranker is not None and ranker.features == FEATURE_SETS[2] and info.view_ranker
    assert pipeline.feature_set == 2 and ranker.members == 5
    assert ranker.training["sets"] == ["train", "train_b"]  # fitted on train objects only
    from service.runtime.manifest import load_manifest

    earlier = load_manifest(ROOT / "model_store" / "ffhflow-lvm" / "10").ranking.view_ranker
    assert earlier is not None and earlier.features == FEATURE_NAMES  # set 1, still served
    cvae = store.get("ffhnet-cvae", None)[1]
    assert cvae.view_ranker is not None and cvae.feature_set == 2 and cvae.view_ranker.members == 5
    assert cvae.backoff_rule == backoff
    rule = pipeline.closing_rule
    assert rule is not None and (rule.min_fingers, rule.reach_margin_m) == (4, 0.01)
    assert pipeline.sampling.grasp_temperature == 0.5
    assert pipeline.sampling.prior_temperature == 1.0
    assert (info.grasp_temperature, info.prior_temperature) == (0.5, 1.0)  # what /v1/models says


def test_bundled_model_answers_the_readme_example(store: ModelStore) -> None:
    points = np.fromfile(EXAMPLE, dtype="<f4").reshape(-1, 3)
    info, pipeline = store.get(None, None)
    result = pipeline.generate(
        GenerateRequest(points=points, frame_id="camera", top_k=5, seed=0, num_samples=100)
    )
    assert result.model == info.name and len(result.grasps) == 5
    assert result.grasps.frame_id == "camera"
    assert np.all(np.isfinite(result.scores.score))
    assert np.all(np.diff(result.scores.score) <= 1e-12)  # best first
    # Palm positions lie near the object (the cloud is ~0.65 m in front of the camera).
    distance = np.linalg.norm(result.grasps.translations - points.mean(axis=0), axis=1)
    assert np.all(distance < 0.5)


def test_a_derived_version_matches_its_source() -> None:
    """``ffhflow-lvm/4`` is lvm/3 with a new evaluator (``export --generator-from``) and
    ``ffhflow-lvm/7`` is lvm/4 with sampling temperatures (``eval-sim temperature``) and
    ``ffhflow-lvm/8`` lvm/7 with a closing check (``eval-sim closing``) and ``ffhflow-lvm/9``
    lvm/8 with a view ranker (``ffhflow view-ranker``, an added graph) and ``ffhflow-lvm/10``
    lvm/9 with a shape bank (``ffhflow shape-bank``, an added file) and ``ffhflow-lvm/11``
    lvm/10 with its ranker refitted (a replaced graph), and ``ffhflow-lvm/12`` lvm/11 with
    it refitted again (five networks averaged), and ``ffhflow-lvm/13`` lvm/12 with a back-off
    (``eval-sim backoff``, a manifest block): each
    manifest names its source by the source manifest's sha256, and every file it did not
    replace is the source's."""
    import hashlib
    import json

    derived = 0
    for manifest_path in sorted((ROOT / "model_store").glob("*/*/manifest.json")):
        manifest = json.loads(manifest_path.read_text())
        source = manifest.get("derived_from")
        if source is None:
            continue
        derived += 1
        source_dir = ROOT / "model_store" / source["version"]
        source_bytes = (source_dir / "manifest.json").read_bytes()
        assert hashlib.sha256(source_bytes).hexdigest() == source["manifest_sha256"]
        source_files = json.loads(source_bytes)["files"]
        replaced = {manifest["graphs"][name]["file"] for name in source["replaced"]}
        added = {  # an added graph by its name (view_ranker), any other file by its own
            manifest["graphs"][name]["file"] if name in manifest["graphs"] else name
            for name in source.get("added", [])
        }
        assert set(manifest["files"]) == set(source_files) | added
        if not replaced and not added:  # only manifest blocks changed (eval-sim temperature)
            assert source["changed"] and manifest["files"] == source_files
        for name, digest in manifest["files"].items():
            if name not in added:
                assert (digest == source_files[name]) == (name not in replaced), name
    assert derived >= 3


def test_the_bundled_shape_bank_flags_a_hammer_and_not_a_tennis_ball(store: ModelStore) -> None:
    """The bank of lvm/10 and cVAE/5 (the same file, and the same in their successors) on
    two benchmark scenes of real YCB
    objects: the hammer is unlike every train family, the tennis ball is a sphere
    (docs/evaluation.md, "Object uncertainty": flagged in 20 of 20 and 0 of 20 trials)."""
    from service.evaluation.scene import scene_cloud, trial_seeds

    lvm = ROOT / "model_store" / "ffhflow-lvm" / "10" / "shape_bank.npz"
    cvae = ROOT / "model_store" / "ffhnet-cvae" / "5" / "shape_bank.npz"
    assert lvm.read_bytes() == cvae.read_bytes()
    later_versions = (
        "ffhflow-lvm/11", "ffhflow-lvm/12", "ffhflow-lvm/13", "ffhnet-cvae/6", "ffhnet-cvae/7",
        "ffhnet-cvae/8",
    )  # fmt: skip
    for later in (ROOT / "model_store" / version for version in later_versions):
        assert (later / "shape_bank.npz").read_bytes() == lvm.read_bytes()
    from tests.conftest import YCB_DIR as ycb

    flags = {}
    for name in ("YcbHammer", "YcbTennisBall"):
        points = scene_cloud(ycb / name / "model.urdf", trial_seeds(0, name, 0))
        assert points is not None
        for model in ("ffhflow-lvm", "ffhnet-cvae"):
            result = store.get(model, None)[1].generate(
                GenerateRequest(points=points, frame_id="camera", top_k=1, seed=0)
            )
            assert result.object.ood_source == "shape_bank"
            flags[name, model] = (result.object.out_of_distribution, result.object.shape_percentile)
    assert flags["YcbHammer", "ffhflow-lvm"][0] and flags["YcbHammer", "ffhnet-cvae"][0]
    assert not flags["YcbTennisBall", "ffhflow-lvm"][0]
    assert flags["YcbTennisBall", "ffhflow-lvm"] == flags["YcbTennisBall", "ffhnet-cvae"]
