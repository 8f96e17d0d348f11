"""ffhflow calibrate: percentiles from in-distribution views through the served pipeline,
written into a manifest the runtime loads and uses for the OOD flag."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.errors import InvalidInput
from service.evaluation import calibration as cal
from tests.fixtures import CNF_NAME, LVM_NAME, copy_store, sphere_cloud

pytest.importorskip("onnxruntime")

SAMPLE = Path(__file__).resolve().parents[1] / "testdata" / "sample_dataset"


def test_curve_is_the_percentiles_and_never_decreases():
    values = np.arange(101, dtype=float)
    assert cal.curve(values, (0, 50, 100)) == [0.0, 50.0, 100.0]
    assert cal.curve(np.array([np.nan, 2.0, -np.inf, 4.0]), (0, 100)) == [2.0, 4.0]
    with pytest.raises(InvalidInput):
        cal.curve(np.array([np.nan]))


def test_calibrate_writes_a_block_the_server_uses(tiny_store, tmp_path, capsys):
    from service.cli import main
    from service.runtime.model_store import ModelStore
    from service.types import GenerateRequest

    store = copy_store(tiny_store, tmp_path / "store")
    argv = ["calibrate", "--model-store", str(store), "--data", str(SAMPLE), "--views", "2"]
    assert main([*argv, "--model", LVM_NAME, "--samples", "30"]) == 0
    block = json.loads(capsys.readouterr().out)
    manifest = json.loads((store / LVM_NAME / "1" / "manifest.json").read_text())
    assert manifest["uncertainty"] == block
    assert block["placeholder"] is False and block["calibrated_on"]["split"] == "similar"
    assert block["calibrated_on"]["views"] == 2  # the sample has one similar object, 2 views
    assert len(block["object_log_prob"]) == len(cal.PERCENTILES)
    assert block["object_log_prob"] == sorted(block["object_log_prob"])

    loaded = ModelStore(store)
    loaded.load()
    assert loaded.ready, loaded.models()
    _, pipeline = loaded.get(LVM_NAME, None)
    result = pipeline.generate(
        GenerateRequest(points=sphere_cloud(1000), frame_id="camera", num_samples=20, seed=0)
    )
    assert 0.0 <= result.object.ood_percentile <= 100.0
    info = next(m for m in loaded.models() if m.name == LVM_NAME)
    assert info.calibration is not None and not info.calibration.placeholder
    assert list(info.calibration.object_log_prob) == block["object_log_prob"]

    # ... and /v1/models publishes it (the SDK's uncertainty picture reads it from there).
    from tests.protocol.conftest import make_settings, start_service

    with start_service(make_settings(model_store=store, default_model=LVM_NAME)) as running:
        with running.http() as client:
            models = {m["name"]: m for m in client.get("/v1/models").json()["models"]}
    assert models[LVM_NAME]["calibration"]["object_log_prob"] == block["object_log_prob"]
    assert models[CNF_NAME]["calibration"]["placeholder"] is True
    # The other model was left as it was.
    other = json.loads((store / CNF_NAME / "1" / "manifest.json").read_text())
    assert other["uncertainty"].get("placeholder", True) is True


def test_calibrate_keeps_a_shape_bank(tiny_store, tmp_path, capsys):
    from service.cli import main
    from service.runtime.manifest import load_manifest
    from tests.fixtures import add_shape_bank_version

    store = copy_store(tiny_store, tmp_path / "store")
    banked = add_shape_bank_version(store / LVM_NAME / "1", store / LVM_NAME / "3")
    before = load_manifest(banked).uncertainty.shape_bank
    argv = ["calibrate", "--model-store", str(store), "--data", str(SAMPLE), "--views", "2"]
    assert main([*argv, "--model", LVM_NAME, "--samples", "30"]) == 0  # latest: version 3
    after = load_manifest(banked).uncertainty
    assert after.object_calibrated and after.shape_bank == before and before is not None


def test_calibrate_refuses_bad_input(tiny_store, tmp_path, capsys):
    from service.cli import main

    store = copy_store(tiny_store, tmp_path / "store")
    base = ["calibrate", "--model-store", str(store), "--data", str(SAMPLE)]
    assert main([*base, "--model", "missing"]) == 2
    assert main([*base, "--model", LVM_NAME, "--split", "nowhere"]) == 2
    assert "split" in capsys.readouterr().err
    assert main([*base, "--model", LVM_NAME, "--views", "0"]) == 2
