"""OnnxGraphs: sessions from checked bytes, manifest-checked feeds, broadcast contexts."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("onnxruntime")

from service.errors import InvalidInput  # noqa: E402
from service.runtime.manifest import load_manifest  # noqa: E402
from service.runtime.onnx_runtime import (  # noqa: E402
    GraphLoadError,
    OnnxGraphs,
    check_feeds,
    onnxruntime_version,
)
from tests.fixtures import CNF_NAME, LVM_NAME, TINY_BPS, TINY_LATENT  # noqa: E402


@pytest.fixture(scope="module")
def lvm(tiny_store):
    directory = tiny_store / LVM_NAME / "1"
    return OnnxGraphs(directory, load_manifest(directory), intra_op_threads=1, inter_op_threads=1)


def bps(rows: int = 1) -> np.ndarray:
    return np.full((rows, TINY_BPS), 0.08, dtype=np.float32)


def test_loads_every_graph(lvm):
    assert set(lvm.names) == {
        "encoder",
        "prior_sample",
        "grasp_sample",
        "grasp_log_prob",
        "evaluator",
    }
    assert "encoder" in lvm and "cvae_sample" not in lvm
    assert onnxruntime_version().count(".") >= 1


def test_run_returns_outputs_by_name(lvm):
    out = lvm.run("encoder", {"bps": bps()})
    assert list(out) == ["feature"]
    assert out["feature"].shape == (1, 8) and out["feature"].dtype == np.float32


def test_context_batch_broadcasts(lvm):
    feature = lvm.run("encoder", {"bps": bps()})["feature"]
    noise = np.random.default_rng(0).standard_normal((5, TINY_LATENT), dtype=np.float32)
    one = lvm.run("prior_sample", {"context": feature, "noise": noise})
    many = lvm.run("prior_sample", {"context": np.repeat(feature, 5, axis=0), "noise": noise})
    np.testing.assert_allclose(one["latent"], many["latent"], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(one["log_prob"], many["log_prob"], rtol=1e-6, atol=1e-5)
    assert one["latent"].shape == (5, TINY_LATENT) and one["log_prob"].shape == (5,)


def test_density_matches_sampling_log_prob(lvm):
    rng = np.random.default_rng(1)
    latents = rng.standard_normal((4, TINY_LATENT), dtype=np.float32)
    noise = rng.standard_normal((4, 136), dtype=np.float32)
    sample = lvm.run("grasp_sample", {"context": latents, "noise": noise})
    density = lvm.run("grasp_log_prob", {"context": latents, "grasp": sample["grasp"]})
    np.testing.assert_allclose(density["log_prob"], sample["log_prob"], rtol=1e-4, atol=1e-2)


@pytest.mark.parametrize(
    ("feeds", "field"),
    [
        ({"bps": np.zeros((1, TINY_BPS))}, "encoder.bps"),  # float64
        ({"bps": np.zeros((1, TINY_BPS + 1), dtype=np.float32)}, "encoder.bps"),
        ({"bps": np.zeros((TINY_BPS,), dtype=np.float32)}, "encoder.bps"),
        ({"bps": [[0.1] * TINY_BPS]}, "encoder.bps"),
        ({"points": np.zeros((1, TINY_BPS), dtype=np.float32)}, "encoder"),
        ({}, "encoder"),
    ],
)
def test_bad_feeds_name_the_input(lvm, feeds, field):
    with pytest.raises(InvalidInput) as info:
        lvm.run("encoder", feeds)
    assert info.value.field == field


def test_context_rows_must_be_one_or_the_batch(lvm):
    spec = lvm.spec("prior_sample")
    feeds = {
        "context": np.zeros((3, 8), dtype=np.float32),
        "noise": np.zeros((5, TINY_LATENT), dtype=np.float32),
    }
    with pytest.raises(InvalidInput) as info:
        check_feeds("prior_sample", spec, feeds)
    assert info.value.field == "prior_sample.context"


def test_batch_must_agree_across_inputs(lvm):
    spec = lvm.spec("evaluator")
    # ``pose`` is the only batch input of the evaluator; use the density graph instead
    density = lvm.spec("grasp_log_prob")
    feeds = {
        "context": np.zeros((2, TINY_LATENT), dtype=np.float32),
        "grasp": np.zeros((3, 136), dtype=np.float32),
    }
    with pytest.raises(InvalidInput) as info:
        check_feeds("grasp_log_prob", density, feeds)
    assert info.value.field == "grasp_log_prob.context"
    assert [s.name for s in spec.inputs] == ["bps", "pose"]


def test_unknown_graph(lvm):
    with pytest.raises(KeyError, match="cvae_sample"):
        lvm.run("cvae_sample", {})


def test_warm_up_runs_every_graph(lvm):
    lvm.warm_up(batch=7)


def test_thread_settings_reach_the_sessions(tiny_store):
    directory = tiny_store / CNF_NAME / "1"
    graphs = OnnxGraphs(directory, load_manifest(directory), intra_op_threads=2)
    options = graphs._sessions["encoder"].get_session_options()
    assert options.intra_op_num_threads == 2
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    spinning = OnnxGraphs(directory, load_manifest(directory), allow_spinning=True)
    options = spinning._sessions["encoder"].get_session_options()
    assert options.get_session_config_entry("session.intra_op.allow_spinning") == "1"


def test_corrupt_graph_bytes_name_the_file(tiny_store):
    directory = tiny_store / LVM_NAME / "1"
    manifest = load_manifest(directory)
    with pytest.raises(GraphLoadError) as info:
        OnnxGraphs(directory, manifest, graph_bytes={"encoder.onnx": b"not a model"})
    assert info.value.file == "encoder.onnx"
    assert info.value.message.startswith("encoder.onnx:")


def test_manifest_disagreeing_with_the_graph_names_the_file(tiny_store):
    directory = tiny_store / LVM_NAME / "1"
    manifest = load_manifest(directory)
    encoder = manifest.graphs["encoder"]
    renamed = encoder.model_copy(
        update={"inputs": (encoder.inputs[0].model_copy(update={"name": "distances"}),)}
    )
    bad = manifest.model_copy(update={"graphs": {**manifest.graphs, "encoder": renamed}})
    with pytest.raises(GraphLoadError, match=r"encoder\.onnx: inputs"):
        OnnxGraphs(directory, bad)
    wrong_width = encoder.model_copy(
        update={"outputs": (encoder.outputs[0].model_copy(update={"shape": ("batch", 9)}),)}
    )
    bad = manifest.model_copy(update={"graphs": {**manifest.graphs, "encoder": wrong_width}})
    with pytest.raises(GraphLoadError, match=r"encoder\.onnx: feature has shape"):
        OnnxGraphs(directory, bad)
