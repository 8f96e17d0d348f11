"""ModelManifest: the exported manifest validates; every violation names its key."""

from __future__ import annotations

import copy
import json

import pytest

from service.errors import InvalidInput
from service.runtime.manifest import (
    MANIFEST_FILE,
    SCHEMA_VERSION,
    ModelManifest,
    load_manifest,
    parse_manifest,
)
from tests.fixtures import CNF_NAME, LVM_NAME, TINY_BPS, TINY_LATENT


@pytest.fixture(scope="module")
def raw(tiny_store):
    return json.loads((tiny_store / LVM_NAME / "1" / MANIFEST_FILE).read_text())


def edited(raw, **changes):
    data = copy.deepcopy(raw)
    for dotted, value in changes.items():
        keys = dotted.split("__")
        target = data
        for key in keys[:-1]:
            target = target[int(key)] if isinstance(target, list) else target[key]
        last = int(keys[-1]) if isinstance(target, list) else keys[-1]
        if value is DELETE:
            del target[last]
        else:
            target[last] = value
    return data


DELETE = object()


def test_exported_lvm_manifest_validates(tiny_store):
    manifest = load_manifest(tiny_store / LVM_NAME / "1")
    assert isinstance(manifest, ModelManifest)
    assert manifest.schema_version == SCHEMA_VERSION
    assert manifest.kind == "lvm"
    assert manifest.has_evaluator
    assert manifest.bps.num_points == TINY_BPS
    assert manifest.graphs["prior_sample"].width("latent") == TINY_LATENT
    param = manifest.parameterisation()
    assert param.positional_encoding and param.flow_dim == 136
    assert manifest.graphs["grasp_sample"].width("grasp") == param.flow_dim
    assert len(manifest.joint_names) == 15
    assert manifest.uncertainty.placeholder and not manifest.uncertainty.object_calibrated
    assert 0.0 <= manifest.ranking.epsilon <= 1.0
    assert set(manifest.files) >= {g.file for g in manifest.graphs.values()} | {manifest.bps.file}


def test_exported_cnf_manifest_validates(tiny_store):
    manifest = load_manifest(tiny_store / CNF_NAME / "1")
    assert manifest.kind == "cnf"
    assert "prior_sample" not in manifest.graphs
    assert manifest.parameterisation().flow_dim == 22


def test_unknown_extra_keys_are_kept(raw):
    manifest = parse_manifest(edited(raw, future_block={"a": 1}))
    assert manifest.model_extra is not None
    assert manifest.model_extra["future_block"] == {"a": 1}


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        ({"schema_version": 2}, "schema_version"),
        ({"graphs__encoder": DELETE}, "graphs"),
        ({"graphs__encoder__file": "../encoder.onnx"}, "file"),
        ({"files__encoder.onnx": "xyz"}, "sha256"),
        ({"files__encoder.onnx": DELETE}, "encoder.onnx"),
        ({"bps__sha256": "0" * 64}, "bps"),
        ({"ranking__epsilon": 1.5}, "ranking.epsilon"),
        ({"sampling": {"grasp_temperature": 0.0}}, "sampling.grasp_temperature"),
        ({"sampling": {"prior_temperature": 3.0}}, "sampling.prior_temperature"),
        ({"model__type": "gan"}, "model.type"),
        ({"grasp_parameterisation": None}, "grasp_parameterisation"),
        ({"grasp_parameterisation__num_frequencies": 4}, "flow_dim"),
        ({"uncertainty__object_log_prob": [1.0, 2.0]}, "object_log_prob"),
        ({"uncertainty__percentiles": [5, 1]}, "percentiles"),
        ({"graphs__encoder__inputs__0__shape": ["rows", TINY_BPS]}, "dimension name"),
        ({"graphs__encoder__inputs__0__dtype": "float64"}, "dtype"),
        ({"hand": DELETE}, "hand"),
        ({"graphs__prior_sample__inputs__0__shape": ["context_batch", 9]}, "encoder.feature"),
    ],
)
def test_violations_name_the_key(raw, change, fragment):
    with pytest.raises(InvalidInput) as info:
        parse_manifest(edited(raw, **change))
    assert info.value.field == MANIFEST_FILE
    assert info.value.message.startswith(f"{MANIFEST_FILE}:")
    assert fragment in info.value.message


def test_calibration_block(raw):
    block = {
        "placeholder": False,
        "percentiles": [1, 50, 99],
        "object_log_prob": [-30.0, -10.0, 0.0],
        "view_log_prob": None,
        "ood_threshold_percentile": 10,
    }
    manifest = parse_manifest(edited(raw, uncertainty=block))
    assert manifest.uncertainty.object_calibrated
    assert manifest.uncertainty.ood_threshold_percentile == 10.0


def test_sampling_block_defaults_to_the_trained_distribution(raw):
    assert "sampling" not in raw  # the exporter writes none: older manifests read as 1.0
    default = parse_manifest(raw).sampling
    assert (default.prior_temperature, default.grasp_temperature) == (1.0, 1.0)
    assert default.is_default
    cooled = parse_manifest(edited(raw, sampling={"grasp_temperature": 0.5})).sampling
    assert (cooled.prior_temperature, cooled.grasp_temperature) == (1.0, 0.5)
    assert not cooled.is_default


def test_not_a_mapping():
    with pytest.raises(InvalidInput, match="JSON object"):
        parse_manifest([1, 2])


def test_missing_and_unreadable_manifest(tmp_path):
    with pytest.raises(InvalidInput, match=f"{MANIFEST_FILE}: missing"):
        load_manifest(tmp_path)
    (tmp_path / MANIFEST_FILE).write_text("{not json")
    with pytest.raises(InvalidInput, match=f"{MANIFEST_FILE}: unreadable"):
        load_manifest(tmp_path)


def _with_view_ranker(raw, *, closing=True, width=25, graph="view_ranker"):
    """The tiny lvm's manifest with a view ranker graph and entry (file hash borrowed)."""
    data = copy.deepcopy(raw)
    data["files"]["view_ranker.onnx"] = "0" * 64
    data["graphs"]["view_ranker"] = {
        "file": "view_ranker.onnx",
        "description": "test",
        "inputs": [{"name": "features", "shape": ["batch", width], "dtype": "float32"}],
        "outputs": [{"name": "score", "shape": ["batch"], "dtype": "float32"}],
    }
    if closing:
        data["ranking"]["closing"] = {"min_fingers": 4, "reach_margin_m": 0.01}
    names = [f"f{i}" for i in range(25)]
    data["ranking"]["view_ranker"] = {
        "graph": graph, "features": names, "hidden": 8, "l2": 0.0, "steps": 1, "lr": 0.01,
        "seed": 0,
    }  # fmt: skip
    return data


def test_a_view_ranker_entry_is_checked_against_its_graph(raw):
    manifest = parse_manifest(_with_view_ranker(raw))
    assert manifest.ranking.view_ranker is not None
    assert manifest.ranking.view_ranker.features[0] == "f0"
    for data, fragment in (
        (_with_view_ranker(raw, closing=False), "needs ranking.closing"),
        (_with_view_ranker(raw, width=24), "differs from the graph's width"),
        (_with_view_ranker(raw, graph="missing"), "no graph 'missing'"),
    ):
        with pytest.raises(InvalidInput, match=fragment):
            parse_manifest(data)
    without_evaluator = _with_view_ranker(raw)
    del without_evaluator["graphs"]["evaluator"]
    with pytest.raises(InvalidInput, match="needs an evaluator"):
        parse_manifest(without_evaluator)


def _with_shape_bank(raw, *, listed=True, **entry):
    """The tiny lvm's manifest with an ``uncertainty.shape_bank`` entry (hash borrowed)."""
    data = copy.deepcopy(raw)
    if listed:
        data["files"]["shape_bank.npz"] = "0" * 64
    data.setdefault("uncertainty", {})["shape_bank"] = {
        "file": "shape_bank.npz", "dims": 8, "views": 24, "objects": 8,
        "percentiles": [0.0, 50.0, 100.0], "distance_m": [0.0, 0.001, 0.003], **entry,
    }  # fmt: skip
    return data


def test_a_shape_bank_entry_is_checked(raw):
    bank = parse_manifest(_with_shape_bank(raw)).uncertainty.shape_bank
    assert bank is not None and bank.ood_threshold_percentile == 95.0
    for data, fragment in (
        (_with_shape_bank(raw, listed=False), "shape_bank.npz has no sha256 in files"),
        (_with_shape_bank(raw, distance_m=[0.0, 0.003, 0.001]), "must be >= 0 and not decrease"),
        (_with_shape_bank(raw, distance_m=[0.0, 0.001]), "one value per percentile"),
        (_with_shape_bank(raw, percentiles=[0.0, 50.0, 50.0]), "increase strictly"),
        (_with_shape_bank(raw, ood_threshold_percentile=101.0), "ood_threshold_percentile"),
        (_with_shape_bank(raw, file="../escape.npz"), "file"),
    ):
        with pytest.raises(InvalidInput, match=fragment):
            parse_manifest(data)


def test_a_backoff_entry_is_checked(raw):
    assert parse_manifest(raw).ranking.backoff is None  # older manifests: no back-off
    data = copy.deepcopy(raw)
    data["ranking"]["backoff"] = {"step_m": 0.005, "max_m": 0.02}
    backoff = parse_manifest(data).ranking.backoff
    assert backoff is not None and (backoff.step_m, backoff.max_m) == (0.005, 0.02)
    for block, fragment in (
        ({"step_m": 0.03, "max_m": 0.02}, "larger than max_m"),
        ({"step_m": 0.0, "max_m": 0.02}, "step_m"),
        ({"step_m": 0.005, "max_m": 0.5}, "max_m"),
        ({"step_m": 0.005}, "max_m"),
    ):
        data["ranking"]["backoff"] = block
        with pytest.raises(InvalidInput, match=fragment):
            parse_manifest(data)
