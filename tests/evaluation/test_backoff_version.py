"""``eval-sim backoff``: a derived version that backs colliding samples off, and the
benchmark running it (the recomputed Prior Flow values still find every moved grasp's
sample; the records carry each candidate's back-off)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.fixtures import LVM_NAME, copy_store, derive_cli

pytest.importorskip("onnxruntime")


def test_derived_version_copies_the_files_and_carries_the_rule(tiny_store, tmp_path, capsys):
    from service.runtime.manifest import load_manifest
    from service.runtime.model_store import ModelStore

    store = copy_store(tiny_store, tmp_path / "store")
    assert derive_cli("backoff", store, "--to", "2", "--note", "test") == 0
    assert derive_cli("backoff", store, "--to", "3", "--step", "0.01", "--max", "0.03") == 0
    source = store / LVM_NAME / "1"
    for version, step, most in (("2", 0.005, 0.02), ("3", 0.01, 0.03)):
        derived = store / LVM_NAME / version
        backoff = load_manifest(derived).ranking.backoff
        assert backoff is not None and (backoff.step_m, backoff.max_m) == (step, most)
        for name in load_manifest(derived).files:
            assert (derived / name).read_bytes() == (source / name).read_bytes()
    raw = json.loads((store / LVM_NAME / "2" / "manifest.json").read_text())
    assert raw["derived_from"]["changed"] == ["ranking.backoff"]
    assert raw["ranking"]["backoff"]["tuned"] == {"note": "test"}
    assert derive_cli("backoff", store, "--to", "4", "--step", "0.03", "--max", "0.02") == 2
    assert "larger than max_m" in capsys.readouterr().err
    assert not (store / LVM_NAME / "4").exists()
    registry = ModelStore(store, version_policy="all")
    registry.load()
    assert registry.get(LVM_NAME, "3")[1].backoff_rule.max_m == 0.03
    assert registry.get(LVM_NAME, "1")[1].backoff_rule is None


@pytest.mark.sim
def test_the_benchmark_runs_a_backing_off_version(tiny_store, object_folder, tmp_path):
    pytest.importorskip("pybullet")
    from service.evaluation.methods import load_method
    from service.evaluation.objects import resolve_objects
    from service.evaluation.runner import EvalSettings, run_benchmark
    from service.types import SceneSpec
    from tests.fixtures import sphere_cloud

    store = copy_store(tiny_store, tmp_path / "store")
    assert derive_cli("backoff", store, "--to", "2", "--max", "0.03") == 0
    plain, backing = load_method(f"{LVM_NAME}@1", store), load_method(f"{LVM_NAME}@2", store)
    cloud = sphere_cloud(800)
    scene = SceneSpec(
        support_plane_point=np.array([0.0, 0.045, 0.6]),
        support_plane_normal=np.array([0.0, -1.0, 0.0]),
    )
    before = plain.generate(cloud, scene, seed=5, num_samples=80)
    after = backing.generate(cloud, scene, seed=5, num_samples=80)
    assert before.backoff_m is None and after.backoff_m is not None
    moved = after.backoff_m > 0
    assert moved.any() and after.in_collision.sum() < before.in_collision.sum()
    # the same samples (no closing check: the same order), their latents found again
    np.testing.assert_array_equal(after.prior_log_prob, before.prior_log_prob)
    objects = resolve_objects(str(object_folder))[:1]
    report = run_benchmark(
        objects,
        [f"{LVM_NAME}@2"],
        model_store=store,
        out_dir=tmp_path / "run",
        settings=EvalSettings(trials=1, label_random=0),
        workers=1,
    )
    records = [r for r in report.results["records"] if r["status"] == "ok"]
    assert records
    candidates = records[0]["methods"][f"{LVM_NAME}@2"]["candidates"]
    assert len(candidates["backoff_m"]) == len(candidates["in_collision"])
