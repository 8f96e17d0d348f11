"""choose-epsilon: picked on 'similar' only, written into a manifest the runtime still loads."""

from __future__ import annotations

import json

import pytest

from service.errors import InvalidInput
from service.evaluation.epsilon import choose_epsilon, write_epsilon
from tests.fixtures import LVM_NAME, copy_store

pytest.importorskip("onnxruntime")


def _record(split, trial, winners):
    variants = {
        f"eps={eps / 10:.1f}": {"success": eps / 10 in winners, "outcome": "x"} for eps in range(11)
    }
    return {
        "set": split,
        "split": split,
        "object": f"{split}_obj",
        "trial": trial,
        "methods": {LVM_NAME: {"variants": variants}},
    }


def _results(records):
    return {
        "methods": {LVM_NAME: {}},
        "method_order": [LVM_NAME],
        "records": records,
        "objects": [],
    }


def test_choose_epsilon_uses_similar_only_and_breaks_ties():
    records = [_record("similar", t, {0.3, 0.7} if t < 3 else {0.7}) for t in range(4)]
    records += [_record("novel", t, {0.1}) for t in range(40)]  # must be ignored
    choice = choose_epsilon([_results(records)], LVM_NAME)
    assert choice.epsilon == 0.7 and choice.trials == 4
    assert choice.rates[0.7].successes == 4 and choice.rates[0.1].successes == 0
    tie = [_record("similar", t, {0.2, 0.6}) for t in range(3)]
    assert choose_epsilon([_results(tie)], LVM_NAME, current=0.5).epsilon == 0.6
    assert choose_epsilon([_results(tie)], LVM_NAME, current=0.3).epsilon == 0.2
    with pytest.raises(InvalidInput, match="similar"):
        choose_epsilon([_results(records[4:])], LVM_NAME)


def test_write_epsilon_keeps_the_manifest_valid(tiny_store, tmp_path):
    from service.runtime.manifest import load_manifest
    from service.runtime.model_store import ModelStore

    store = copy_store(tiny_store, tmp_path / "store")
    records = [_record("similar", t, {0.8}) for t in range(5)]
    choice = choose_epsilon([_results(records)], LVM_NAME)
    path = write_epsilon(store, LVM_NAME, choice, sources=["results/x/results.json"])
    manifest = load_manifest(path.parent)
    assert manifest.ranking.epsilon == 0.8 and not manifest.ranking.placeholder
    tuned = json.loads(path.read_text())["ranking"]["tuned"]
    assert tuned["split"] == "similar" and tuned["trials"] == 5
    assert tuned["success_rate"]["0.8"] == 1.0
    loaded = ModelStore(store)
    loaded.load()
    assert loaded.ready, loaded.models()
    info, pipeline = loaded.get(LVM_NAME, None)
    assert info.epsilon == 0.8
    assert [m.ready for m in loaded.models()] == [True, True]


def test_choose_epsilon_cli(tiny_store, tmp_path, capsys):
    from service.cli import main
    from service.runtime.manifest import load_manifest

    store = copy_store(tiny_store, tmp_path / "store")
    results = _results([_record("similar", t, {0.4}) for t in range(2)])
    results["schema_version"] = 1
    (tmp_path / "results.json").write_text(json.dumps(results))
    args = ["eval-sim", "choose-epsilon", str(tmp_path), "--model-store", str(store)]
    assert main([*args, "--model", LVM_NAME, "--dry-run"]) == 0
    assert "eps=0.4" in capsys.readouterr().out
    assert load_manifest(store / LVM_NAME / "1").ranking.epsilon != 0.4
    assert main([*args, "--model", LVM_NAME]) == 0
    assert load_manifest(store / LVM_NAME / "1").ranking.epsilon == 0.4
    assert main([*args, "--model", "missing"]) == 2
