"""The view ranker: fitted on labelled views, exported, added to a version and served."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("onnxruntime")

from service.hand.joints import JOINT_NAMES_15  # noqa: E402
from service.pipeline.view_ranking import FEATURE_NAMES, FEATURE_SETS, LOCAL_FEATURES  # noqa: E402
from service.training import view_ranker as vr  # noqa: E402
from service.types import GenerateRequest, SceneSpec  # noqa: E402
from tests.fixtures import (  # noqa: E402
    LVM_NAME,
    add_closing_version,
    add_synthetic_view_ranker,
    copy_store,
    mustard_view,
    shared_tiny_store,
    synthetic_views,
)


def test_a_fitted_ranker_finds_the_lifting_candidates():
    config = vr.RankerConfig(hidden=8, steps=300)
    model = vr.fit(synthetic_views(120, 0, collisions=True), config)
    held = synthetic_views(60, 1, collisions=True)
    assert vr.served_rate(None, held) < 40.0
    assert vr.served_rate(model, held) > 90.0
    # the same config and data give the same ranker
    again = vr.fit(synthetic_views(120, 0, collisions=True), config)
    np.testing.assert_array_equal(vr.scores(model, held[0]), vr.scores(again, held[0]))


def test_an_ensemble_averages_networks_fitted_with_consecutive_seeds():
    import dataclasses

    views = synthetic_views(40, 4)
    config = vr.RankerConfig(hidden=8, steps=60, seed=5, members=3)
    ensemble = vr.fit(views, config)
    singles = [
        vr.fit(views, dataclasses.replace(config, members=1, seed=seed)) for seed in (5, 6, 7)
    ]
    expected = np.mean([vr.scores(m, views[0]) for m in singles], axis=0)
    np.testing.assert_allclose(vr.scores(ensemble, views[0]), expected, rtol=1e-5, atol=1e-6)
    assert not np.allclose(vr.scores(singles[0], views[0]), expected)  # the members differ
    one = vr.fit(views, dataclasses.replace(config, members=1))
    np.testing.assert_array_equal(vr.scores(one, views[0]), vr.scores(singles[0], views[0]))
    with pytest.raises(ValueError, match="members"):
        vr.fit(views, dataclasses.replace(config, members=0))


def test_the_protocol_skips_collisions_and_fails_empty_views():
    view = vr.Trial(
        features=np.zeros((3, len(FEATURE_NAMES)), np.float32),
        labels=("collision", "success", "lost_contact"),
    )
    assert vr.served_success(view, [0, 1, 2]) and not vr.served_success(view, [2, 1, 0])
    assert not vr.served_success(view, [0], top=1)
    empty = vr.Trial(features=np.zeros((0, len(FEATURE_NAMES)), np.float32), labels=())
    assert vr.served_rate(None, [empty]) == 0.0


def test_within_view_loss_prefers_lifting_candidates_first():
    import torch

    lifted = torch.tensor([[0.0, 1.0, 0.0]])
    valid = torch.tensor([[True, True, False]])
    good = vr.within_view_loss(torch.tensor([[0.0, 5.0, 99.0]]), lifted, valid)
    bad = vr.within_view_loss(torch.tensor([[5.0, 0.0, 99.0]]), lifted, valid)
    assert float(good) < 0.01 < float(bad)  # the padded candidate's score does not count


@pytest.fixture(scope="module")
def ranked_store(tmp_path_factory):
    """The tiny lvm as version 2 (a closing check), version 3 (2 plus a view ranker of
    feature set 1) and version 4 (2 plus one of feature set 2); the two torch rankers."""
    store = copy_store(
        shared_tiny_store(tmp_path_factory), tmp_path_factory.mktemp("ranker") / "store"
    )

    add_closing_version(store)
    model = add_synthetic_view_ranker(store / LVM_NAME / "2", store / LVM_NAME / "3")
    local = add_synthetic_view_ranker(
        store / LVM_NAME / "2", store / LVM_NAME / "4", seed=3, version=2
    )
    return store, model, local


def test_add_view_ranker_writes_a_checked_version(ranked_store):
    from service.runtime.manifest import load_manifest
    from service.runtime.model_store import verify_files

    store = ranked_store[0]
    manifest = load_manifest(store / LVM_NAME / "3")
    verify_files(store / LVM_NAME / "3", manifest)
    ranker = manifest.ranking.view_ranker
    assert ranker is not None and ranker.features == FEATURE_NAMES and ranker.hidden == 8
    assert manifest.graphs["view_ranker"].width("features") == len(FEATURE_NAMES)
    source = json.loads((store / LVM_NAME / "2" / "manifest.json").read_text())
    assert set(manifest.files) == set(source["files"]) | {"view_ranker.onnx"}
    refused = [
        ("2", "3", 1, FileExistsError, "exists"),  # versions are immutable
        ("1", "9", 1, ValueError, "ranking.closing"),  # the source has no closing check
        ("2", "9", 2, ValueError, "feature set 2"),  # a set-1 ranker is not a set-2 one
    ]
    for source, target, version, error, match in refused:
        with pytest.raises(error, match=match):
            vr.add_view_ranker(
                ranked_store[1],
                store / LVM_NAME / source,
                store / LVM_NAME / target,
                config=vr.RankerConfig(),
                training={},
                version=version,
            )
    assert not (store / LVM_NAME / "9").exists()
    local = load_manifest(store / LVM_NAME / "4").ranking.view_ranker
    assert local is not None and local.features == FEATURE_SETS[2]
    assert len(FEATURE_SETS[2]) == len(FEATURE_NAMES) + len(LOCAL_FEATURES)


def test_an_exported_ensemble_is_served(ranked_store, ycb_dir):
    """An ensemble exports as one graph (checked against torch by onnxruntime in
    add_view_ranker), records its members and is served with the torch scores."""
    import torch

    from service.runtime.manifest import load_manifest
    from service.runtime.model_store import ModelStore

    store = ranked_store[0]
    config = vr.RankerConfig(hidden=4, steps=20, members=3)
    model = vr.fit(synthetic_views(20, 8), config)
    vr.add_view_ranker(model, store / LVM_NAME / "2", store / LVM_NAME / "6", config=config,
                       training={})  # fmt: skip
    ranker = load_manifest(store / LVM_NAME / "6").ranking.view_ranker
    assert ranker is not None and ranker.members == 3
    assert load_manifest(store / LVM_NAME / "3").ranking.view_ranker.members == 1  # default
    registry = ModelStore(store, version_policy="all", max_samples=300)
    registry.load()
    served = registry.get(LVM_NAME, "6")[1]
    features = synthetic_views(1, 9)[0].features
    out = served.graphs.run(ranker.graph, {"features": features})["score"]
    with torch.no_grad():
        expected = model(torch.from_numpy(features)).numpy()
    np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-5)


def test_a_refit_replaces_the_sources_ranker(ranked_store):
    """A version derived from one that has a ranker gets the new graph in its place
    (``derived_from.replaced``), every other file the source's."""
    store = ranked_store[0]
    refit = vr.fit(synthetic_views(20, 7), vr.RankerConfig(hidden=4, steps=20))
    source, target = store / LVM_NAME / "3", store / LVM_NAME / "5"
    vr.add_view_ranker(
        refit, source, target, config=vr.RankerConfig(hidden=4, steps=20), training={}
    )
    old = json.loads((source / "manifest.json").read_text())
    new = json.loads((target / "manifest.json").read_text())
    assert new["derived_from"]["replaced"] == ["view_ranker"]
    assert "added" not in new["derived_from"] and new["ranking"]["view_ranker"]["hidden"] == 4
    assert new["files"]["view_ranker.onnx"] != old["files"]["view_ranker.onnx"]
    assert {k: v for k, v in new["files"].items() if k != "view_ranker.onnx"} == {
        k: v for k, v in old["files"].items() if k != "view_ranker.onnx"
    }


@pytest.mark.parametrize(("version", "feature_set"), [("3", 1), ("4", 2)])
def test_the_served_order_is_the_rankers_among_the_checked_grasps(
    ranked_store, ycb_dir, version, feature_set
):
    import torch

    from service.pipeline.pipeline import collision_scene
    from service.pipeline.view_ranking import check_view_features
    from service.runtime.model_store import ModelStore

    store, model = ranked_store[0], ranked_store[feature_set]
    registry = ModelStore(store, version_policy="all", max_samples=300)
    registry.load()
    closing, ranked = registry.get(LVM_NAME, "2")[1], registry.get(LVM_NAME, version)[1]
    view = mustard_view(ycb_dir)
    point, normal = view["table"]
    scene = SceneSpec(support_plane_point=point, support_plane_normal=normal, use_cloud=True)
    ask = GenerateRequest(
        points=view["points"], frame_id="camera", num_samples=200, top_k=200, seed=11, scene=scene
    )
    before, after = closing.generate(ask), ranked.generate(ask)
    assert before.scores.view_rank is None and "view_rank" not in before.timings_ms
    assert after.scores.view_rank is not None and "view_rank" in after.timings_ms
    assert after.closing is not None and before.closing is not None
    checked = after.closing.checked
    assert 0 < checked.sum() < len(checked), "the tiny model should give both kinds"
    # the checked grasps first, in decreasing ranker score; the others after, score NaN
    count = int(checked.sum())
    assert checked[:count].all() and not checked[count:].any()
    score = after.scores.view_rank
    assert np.all(np.diff(score[:count]) <= 0) and np.isnan(score[count:]).all()
    # the same grasps as version 2, reordered; the unchecked ones keep their order
    assert sorted(map(tuple, after.grasps.translations.round(9))) == sorted(
        map(tuple, before.grasps.translations.round(9))
    )
    np.testing.assert_array_equal(
        after.grasps.translations[count:], before.grasps.translations[~before.closing.checked]
    )
    # served scores are the torch model's on the features of the served grasps
    features = check_view_features(
        after.closing,
        after.grasps.as_matrices(),
        after.grasps.joints_in_order(JOINT_NAMES_15),
        collision_scene(scene, view["points"].astype(np.float64)),
        after.scores.evaluator_success_prob,
        after.scores.grasp_log_likelihood,
        version=feature_set,
    )
    assert features.shape[1] == len(FEATURE_SETS[feature_set])
    with torch.no_grad():
        expected = model(torch.from_numpy(features)).numpy()
    np.testing.assert_allclose(score[:count], expected, rtol=1e-4, atol=1e-4)
    # without the cloud there is nothing to rank: version 2's answer
    no_cloud = GenerateRequest(
        points=view["points"], frame_id="camera", num_samples=50, top_k=10, seed=3
    )
    plain = ranked.generate(no_cloud)
    assert plain.scores.view_rank is None and not math.isnan(plain.scores.score[0])


def test_a_ranker_fitted_on_other_features_is_refused(ranked_store, tmp_path):
    from service.errors import ModelNotReady
    from service.runtime.manifest import load_manifest
    from service.runtime.model_store import ModelStore

    store = copy_store(ranked_store[0], tmp_path / "store")
    path = store / LVM_NAME / "3" / "manifest.json"
    data = json.loads(path.read_text())
    data["ranking"]["view_ranker"]["features"][0] = "something_else"
    path.write_text(json.dumps(data))
    manifest = load_manifest(store / LVM_NAME / "3")
    registry = ModelStore(store, version_policy="all", max_samples=300)
    registry.load()
    with pytest.raises(ModelNotReady, match="view_ranker.features"):
        registry.get(LVM_NAME, "3")
    assert manifest.ranking.view_ranker is not None  # the manifest itself is well-formed
    registry.get(LVM_NAME, "2")  # the other versions are served


def test_a_short_answer_is_the_head_of_the_full_ranking(ranked_store, ycb_dir):
    """With a view ranker every sample is ranked, whatever top_k: a top_k answer is the
    head of the full answer, and collision_free_only keeps its first free grasps."""
    from service.runtime.model_store import ModelStore

    registry = ModelStore(ranked_store[0], version_policy="all", max_samples=300)
    registry.load()
    ranked = registry.get(LVM_NAME, "3")[1]
    view = mustard_view(ycb_dir)
    point, normal = view["table"]
    scene = SceneSpec(support_plane_point=point, support_plane_normal=normal, use_cloud=True)

    def ask(top_k: int, free_only: bool = False):
        return ranked.generate(
            GenerateRequest(points=view["points"], frame_id="camera", num_samples=120,
                            top_k=top_k, seed=5, scene=scene, collision_free_only=free_only)
        )  # fmt: skip

    full, short, free = ask(120), ask(12), ask(6, True)
    assert full.collision is not None and short.collision is not None
    assert short.scores.view_rank is not None and full.scores.view_rank is not None
    np.testing.assert_array_equal(short.grasps.translations, full.grasps.translations[:12])
    np.testing.assert_array_equal(short.scores.view_rank, full.scores.view_rank[:12])
    assert short.collision.contacts == full.collision.contacts[:12]
    assert short.closing is not None and np.array_equal(
        short.closing.passes, full.closing.passes[:12]
    )
    first_free = np.flatnonzero(~full.collision.in_collision)[:6]
    assert free.collision is not None and not free.collision.in_collision.any()
    np.testing.assert_array_equal(free.grasps.translations, full.grasps.translations[first_free])
    # contacts are listed for the returned grasps in collision
    colliding = np.flatnonzero(full.collision.in_collision)
    assert len(colliding) and all(full.collision.contacts[i] for i in colliding)


# ---------------------------------------------------------------------- features files


def _features_file(path, seed, sets, *, backoff):
    """A ``benchmarks.ranker_features`` file of random trials: each candidate lifts when its
    first geometry column is high; with ``backoff`` each record carries ``backoff_m``."""
    from service.pipeline.view_ranking import GEOMETRY_FEATURES

    rng = np.random.default_rng(seed)
    trials = {}
    for name in sets:
        records = []
        for _ in range(12):
            count = 8
            geometry = rng.normal(size=(count, len(GEOMETRY_FEATURES)))
            record = {
                "set": name,
                "labels": ["success" if g > 0.8 else "failure" for g in geometry[:, 0]],
                "features": geometry.tolist(),
                "local": rng.normal(size=(count, len(LOCAL_FEATURES))).tolist(),
                "fingers": rng.integers(0, 6, count).tolist(),
                "above_top_m": rng.normal(0.0, 0.01, count).tolist(),
                "evaluator": rng.uniform(0.05, 0.95, count).tolist(),
                "grasp_ll": rng.normal(size=count).tolist(),
            }
            if backoff:
                record["backoff_m"] = (0.005 * rng.integers(0, 5, count)).tolist()
            records.append(record)
        trials[name] = records
    path.write_text(
        json.dumps(
            {
                "method": f"m{seed}",
                "sources": [{"path": f"run{seed}", "sha256": "0" * 64}],
                "sets": list(sets),
                "feature_names": list(GEOMETRY_FEATURES),
                "local_feature_names": list(LOCAL_FEATURES),
                "trials": trials,
            }
        )
    )
    return path


def test_saved_trials_carry_the_backoff_in_feature_set_3(tmp_path):
    from service.pipeline.closing import ClosingRule

    rule = ClosingRule(4, reach_margin_m=0.01)
    moved = json.loads(_features_file(tmp_path / "a.json", 0, ["train"], backoff=True).read_text())
    plain = json.loads(_features_file(tmp_path / "b.json", 0, ["train"], backoff=False).read_text())
    third = vr.trials_of(moved, ["train"], rule, 3)
    second = vr.trials_of(moved, ["train"], rule, 2)
    assert third[0].features.shape == (8, len(FEATURE_SETS[3]))
    np.testing.assert_array_equal(third[0].features[:, :-1], second[0].features)
    np.testing.assert_allclose(third[0].features[:, -1], moved["trials"]["train"][0]["backoff_m"])
    # a run of a model without a back-off: nothing moved
    assert np.all(vr.trials_of(plain, ["train"], rule, 3)[0].features[:, -1] == 0.0)
    moved["trials"]["train"][0]["backoff_m"] = [0.0]
    with pytest.raises(ValueError, match="backoff_m"):
        vr.trials_of(moved, ["train"], rule, 3)


def test_the_cli_fits_on_the_sets_of_several_features_files(ranked_store, tmp_path, capsys):
    from service.cli import main
    from service.runtime.manifest import load_manifest

    store, _, _ = ranked_store
    old = _features_file(tmp_path / "old.json", 1, ["train", "similar"], backoff=False)
    new = _features_file(tmp_path / "new.json", 2, ["train", "train_b"], backoff=True)
    target = tmp_path / "store" / LVM_NAME / "7"
    args = ["view-ranker", "--features", str(old), str(new), "--from", str(store / LVM_NAME / "2"),
            "--to", str(target), "--sets", "train", "train_b", "--feature-set", "3",
            "--hidden", "4", "--steps", "30"]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "old.json similar: 12 views" in out
    training = load_manifest(target).ranking.view_ranker
    assert training is not None and training.features == FEATURE_SETS[3]
    record = training.training
    assert record["trials"] == 36  # train of both files, train_b of the new one
    assert record["features_file"] == ["old.json", "new.json"]
    assert len(record["features_sha256"]) == 2 and record["method"] == ["m1", "m2"]
    missing = ["view-ranker", "--features", str(old), "--from", str(store / LVM_NAME / "2"),
               "--to", str(tmp_path / "x" / "8"), "--sets", "nowhere"]  # fmt: skip
    with pytest.raises(SystemExit, match="none of the features files"):
        main(missing)
