"""Training data: the BPS cache, the generator pairing (section 5) and the evaluator mix
(section 7), on the committed sample dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from service.data.datagen import load_dataset, load_example, load_object_grasps  # noqa: E402
from service.geometry.bps import BpsEncoder, make_basis  # noqa: E402
from service.geometry.rotations import euler_sxyz_to_matrix, matrix_to_euler_sxyz  # noqa: E402
from service.pipeline import decoding as dec  # noqa: E402
from service.training import data as td  # noqa: E402
from service.training import representation as rep  # noqa: E402
from service.training.config import HardNegativeConfig, RepresentationConfig  # noqa: E402

pytestmark = pytest.mark.train

SAMPLE = Path(__file__).parents[1] / "testdata" / "sample_dataset"
M = 64


@pytest.fixture(scope="module")
def basis():
    return make_basis(M, seed=3)


@pytest.fixture(scope="module")
def cache(tmp_path_factory, basis):
    return td.build_bps_cache(SAMPLE, basis, cache_dir=tmp_path_factory.mktemp("bps"))


@pytest.fixture(scope="module")
def table(cache):
    return td.load_grasp_table(SAMPLE, cache.object_ids)


def param(positional_encoding: bool = True) -> dec.GraspParameterisation:
    return RepresentationConfig().parameterisation(positional_encoding=positional_encoding)


def positives_per_object(table) -> dict[str, int]:
    return {o: len(rows) for o, rows in table.positives.items()}


# ------------------------------------------------------------------------- the cache


def test_cache_holds_every_view_encoded_with_the_basis(cache, basis):
    info = load_dataset(SAMPLE)
    assert len(cache) == sum(o.views for o in info.objects)
    assert cache.features.shape == (len(cache), M) and cache.features.dtype == np.float32
    assert set(cache.splits) == {"train", "similar", "novel"}
    encoder = BpsEncoder(basis)
    for row in (0, 5, len(cache) - 1):
        example = load_example(SAMPLE, cache.object_ids[row], int(cache.views[row]))
        np.testing.assert_array_equal(cache.features[row], encoder.encode(example.points))
        np.testing.assert_allclose(cache.T_centroid_object[row], example.T_centroid_object)


def test_cache_is_reused_and_keyed_by_basis(tmp_path, basis):
    first = td.build_bps_cache(SAMPLE, basis, cache_dir=tmp_path)
    again = td.build_bps_cache(SAMPLE, basis, cache_dir=tmp_path)
    assert first.built and not again.built and again.path == first.path
    np.testing.assert_array_equal(first.features, again.features)
    other = td.build_bps_cache(SAMPLE, make_basis(M, seed=4), cache_dir=tmp_path)
    assert other.built and other.path != first.path
    voxel = td.build_bps_cache(SAMPLE, basis, cache_dir=tmp_path, voxel_size=0.01)
    assert voxel.path != first.path
    assert not np.array_equal(voxel.features, first.features)
    assert not list(tmp_path.glob(".*tmp*")), "temporary files left behind"


def test_parallel_build_equals_serial_and_reports_progress(tmp_path, cache, basis):
    calls = []
    parallel = td.build_bps_cache(
        SAMPLE, basis, cache_dir=tmp_path, workers=2, progress=lambda d, t: calls.append((d, t))
    )
    np.testing.assert_array_equal(parallel.features, cache.features)
    assert calls[-1] == (len(cache), len(cache))
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)


def test_grasp_table_drops_collisions(table, cache):
    for object_id in set(cache.object_ids):
        stored = load_object_grasps(SAMPLE, object_id)
        assert len(table.positives[object_id]) == int((stored.label == td.SUCCESS).sum())
        assert len(table.failures[object_id]) == int((stored.label == td.FAILURE).sum())
    assert table.success.sum() == sum(len(v) for v in table.positives.values())
    assert len(table.success) == len(table.T_object_palm) == len(table.joints)


# ------------------------------------------------------------------- generator pairs


def test_each_view_is_listed_once_per_positive_of_its_object(cache, table):
    ds = td.GraspDataset(cache, table, split="train", param=param(), seed=0)
    counts = positives_per_object(table)
    rows = [i for i, s in enumerate(cache.splits) if s == "train"]
    assert len(ds) == sum(counts[cache.object_ids[i]] for i in rows) > 0
    epoch = ds.epoch(0)
    listed = np.bincount(epoch.view_rows, minlength=len(cache))
    for i in range(len(cache)):
        want = counts[cache.object_ids[i]] if cache.splits[i] == "train" else 0
        assert listed[i] == want
    for view_row, grasp_row in zip(epoch.view_rows, epoch.grasp_rows, strict=True):
        assert grasp_row in table.positives[cache.object_ids[view_row]]


def test_batches_are_the_grasps_in_the_views_centroid_frame(cache, table):
    for positional_encoding in (False, True):
        p = param(positional_encoding)
        ds = td.GraspDataset(cache, table, split="train", param=p, seed=0)
        object_id = max(table.positives, key=lambda o: len(table.positives[o]))
        row = cache.object_ids.index(object_id) + 1  # its second view
        example = load_example(SAMPLE, object_id, int(cache.views[row]))
        wanted = example.grasps[np.flatnonzero(example.success)]
        rows = table.positives[object_id]
        index = td.EpochIndex(
            np.full(len(rows), row), rows, np.zeros(len(rows), int), np.zeros((len(rows), 6), int)
        )
        batch = ds.batch(index)
        np.testing.assert_allclose(batch.rotations.numpy(), wanted.rotations, atol=1e-6)
        np.testing.assert_allclose(batch.translations.numpy(), wanted.translations, atol=1e-6)
        np.testing.assert_allclose(batch.joints.numpy(), wanted.joints, atol=1e-6)
        np.testing.assert_array_equal(
            batch.bps.numpy(), np.stack([cache.features[row]] * len(rows))
        )
        # datagen names the frame "centroid", the parameterisation "object_centroid".
        relabelled = wanted.transformed(np.eye(4), frame_id=p.frame_id)
        vector = dec.encode_grasps(relabelled, p)
        flow = rep.encode_vector(batch.vector, p).numpy()
        assert flow.shape == vector.shape
        np.testing.assert_allclose(flow, vector, atol=2e-4)


def test_epochs_are_seeded_shuffled_and_steps_wrap(cache, table):
    a = td.GraspDataset(cache, table, split="train", param=param(), seed=0)
    b = td.GraspDataset(cache, table, split="train", param=param(), seed=0)
    c = td.GraspDataset(cache, table, split="train", param=param(), seed=1)
    np.testing.assert_array_equal(a.epoch(3).view_rows, b.epoch(3).view_rows)
    np.testing.assert_array_equal(a.epoch(3).grasp_rows, b.epoch(3).grasp_rows)
    assert not np.array_equal(a.epoch(0).view_rows, a.epoch(1).view_rows)
    assert not np.array_equal(a.epoch(0).view_rows, c.epoch(0).view_rows)
    big = 3 * len(a) + 5  # one batch spanning four epochs
    index = a.step_index(2, big)
    assert len(index) == big
    start = 2 * big
    first_epoch, offset = divmod(start, len(a))
    np.testing.assert_array_equal(index.view_rows[0], a.epoch(first_epoch).view_rows[offset])
    np.testing.assert_array_equal(a.step_index(7, 16).grasp_rows, b.step_index(7, 16).grasp_rows)


def test_validation_uses_the_similar_split_only(cache, table):
    ds = td.GraspDataset(cache, table, split="similar", param=None, seed=0)
    assert {cache.splits[i] for i in ds.epoch(0).view_rows} == {"similar"}
    batches = list(ds.fixed_batches(3, 100))
    assert sum(len(b) for b in batches) == len(ds)
    assert ds.batch(batches[0]).vector is None  # cVAE: no parameterisation


# ------------------------------------------------------------------- evaluator mix


def test_evaluator_mix_is_30_30_40_without_collisions(cache, table):
    ds = td.EvaluatorDataset(cache, table, split="train", seed=0)
    want = np.zeros(3, dtype=int)
    for i, split in enumerate(cache.splits):
        if split != "train":
            continue
        oid = cache.object_ids[i]
        p, f = len(table.positives[oid]), len(table.failures[oid])
        if p:
            want += [p, round(p) if f else 0, round(4 * p / 3)]
    epoch = ds.epoch(0)
    np.testing.assert_array_equal(np.bincount(epoch.group, minlength=3), want)
    assert len(ds) == want.sum()
    positive = epoch.group == td.POSITIVE
    np.testing.assert_array_equal(table.success[epoch.grasp_rows], positive | (epoch.group == 2))
    batch = ds.batch(epoch)
    np.testing.assert_array_equal(batch.labels.numpy(), positive.astype(np.float32))
    assert batch.pose.shape == (len(ds), 12) and batch.joints.shape == (len(ds), 15)
    assert batch.pose_with_joints().shape == (len(ds), 27)


def test_hard_negatives_move_a_positive_by_exactly_the_offsets(cache, table):
    hard = HardNegativeConfig()
    ds = td.EvaluatorDataset(cache, table, split="train", hard_negatives=hard, seed=0)
    epoch = ds.epoch(0)
    rows = np.flatnonzero(epoch.group == td.HARD_NEGATIVE)
    assert len(rows) and np.all(np.abs(epoch.signs[rows]) == 1)
    assert np.all(epoch.signs[epoch.group != td.HARD_NEGATIVE] == 0)
    index = epoch.take(rows)
    moved = ds.batch(index).pose.numpy().astype(np.float64)
    source = ds.centroid_grasps(index)
    np.testing.assert_allclose(
        moved[:, 9:] - source.translations, hard.translation * index.signs[:, 3:], atol=1e-6
    )
    euler = matrix_to_euler_sxyz(source.rotations) + hard.rotation * index.signs[:, :3]
    np.testing.assert_allclose(moved[:, :9], euler_sxyz_to_matrix(euler).reshape(-1, 9), atol=1e-6)


def test_empty_split_has_no_examples(cache, table):
    # The novel torus has no positives: no generator or evaluator examples.
    assert len(td.GraspDataset(cache, table, split="novel")) == 0
    assert len(td.EvaluatorDataset(cache, table, split="novel")) == 0
    with pytest.raises(ValueError, match="no examples"):
        td.GraspDataset(cache, table, split="novel").step_index(0, 4)


# ------------------------------------------------------------------ extra grasps


def _extra_copy(tmp_path: Path, *, drop: str | None = None, manifest: str | None = None) -> Path:
    """A copy of the sample dataset, optionally without object ``drop`` in its listing or
    claiming another object set."""
    import json
    import shutil

    copy = tmp_path / "extra"
    shutil.copytree(SAMPLE, copy)
    info = json.loads((copy / "dataset.json").read_text())
    info["objects"] = [o for o in info["objects"] if o["id"] != drop]
    if manifest is not None:
        info["manifest"]["digest"] = manifest
    (copy / "dataset.json").write_text(json.dumps(info))
    return copy


def test_extra_grasps_are_appended_per_object(tmp_path, cache, table):
    dropped = cache.object_ids[0]
    extra = _extra_copy(tmp_path, drop=dropped)
    td.check_extra_grasps(SAMPLE, [extra])
    merged = td.load_grasp_table(SAMPLE, cache.object_ids, extra=[extra])
    for object_id in set(cache.object_ids):
        factor = 1 if object_id == dropped else 2
        assert len(merged.positives[object_id]) == factor * len(table.positives[object_id])
        assert len(merged.failures[object_id]) == factor * len(table.failures[object_id])
        # the appended rows are the copy's grasps: the same poses again, labels kept
        rows = merged.positives[object_id]
        np.testing.assert_array_equal(
            merged.T_object_palm[rows[: len(rows) // factor]],
            table.T_object_palm[table.positives[object_id]],
        )
        if factor == 2:
            np.testing.assert_array_equal(
                merged.T_object_palm[rows[len(rows) // 2 :]],
                table.T_object_palm[table.positives[object_id]],
            )
    assert merged.success.sum() == sum(len(v) for v in merged.positives.values())


def test_extra_grasps_of_another_object_set_are_refused(tmp_path):
    other = _extra_copy(tmp_path, manifest="0" * 64)
    with pytest.raises(ValueError, match="another object set"):
        td.check_extra_grasps(SAMPLE, [other])
    with pytest.raises(ValueError, match="no dataset.json"):
        td.check_extra_grasps(SAMPLE, [tmp_path / "nothing"])


def test_min_robustness_keeps_the_robust_successes_only(tmp_path, cache, table):
    import shutil

    from service.data.datagen import object_folder, write_npz
    from service.data.robustness import ROBUSTNESS_FILE
    from service.errors import InvalidInput

    root = Path(shutil.copytree(SAMPLE, tmp_path / "dataset"))
    objects = sorted(set(cache.object_ids))
    with pytest.raises(InvalidInput, match="ffhflow robustness"):
        td.load_grasp_table(root, objects, min_robustness=0.5)
    expected = {}
    for object_id in objects:
        label = np.asarray(load_object_grasps(root, object_id).label)
        success = np.flatnonzero(label == 0)
        # copies alternate: success i lifted i % 3 of its 2 copies (0, 1 or 2)
        lifted = np.array([[k < i % 3 for k in range(2)] for i in range(len(success))])
        write_npz(
            object_folder(root, object_id) / ROBUSTNESS_FILE,
            {
                "grasp_index": success.astype(np.int64),
                "lifted": lifted.reshape(len(success), 2),
                "settings_digest": np.array("test"),
            },
        )
        expected[object_id] = [int(s) for i, s in enumerate(success) if i % 3 >= 1]
    filtered = td.load_grasp_table(root, objects, min_robustness=0.5)
    everything = td.load_grasp_table(root, objects, min_robustness=0.0)
    for object_id in objects:
        assert len(everything.positives[object_id]) == len(table.positives[object_id])
        assert len(filtered.positives[object_id]) == len(expected[object_id])
        # the fragile successes are dropped, not turned into failures
        assert len(filtered.failures[object_id]) == len(table.failures[object_id])
        stored = load_object_grasps(root, object_id).grasps.as_matrices()
        np.testing.assert_array_equal(
            filtered.T_object_palm[filtered.positives[object_id]], stored[expected[object_id]]
        )
    assert sum(map(len, expected.values())) < sum(map(len, table.positives.values()))
