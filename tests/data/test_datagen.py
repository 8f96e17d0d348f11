"""The dataset generator: CLI on a tiny set, determinism, resume, frames, summary, validation.

The tiny set is 3 procedural objects (2 train, 1 similar) x 2 views x 20 requested grasps
(collision rejection on, the CLI default, so some objects may store fewer), generated in a
temporary folder; the whole module runs in well under 2 minutes on 2 cores. A queue test
runs the trials through a real ``sim-worker`` on an SQLite queue.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import trimesh

from service.cli import main
from service.data import datagen
from service.data.datagen import (
    DATASET_FILE,
    DONE_FILE,
    GRASPS_FILE,
    LABELS,
    SCHEMA_VERSION,
    ObjectRecord,
    ViewData,
    load_dataset,
    load_example,
    load_object_grasps,
    load_view,
    summarize,
    view_file,
    write_grasps,
    write_view,
)
from service.errors import InvalidInput
from service.geometry.camera import CameraIntrinsics, look_at
from service.geometry.clouds import centre_cloud
from service.geometry.grasps import GraspBatch
from service.geometry.render import load_object_mesh
from service.geometry.rotations import invert_transform, rpy_to_matrix
from service.hand.joints import JOINT_NAMES_15, OPEN_PRESHAPE

pytest.importorskip("pybullet")
pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "tests" / "testdata" / "sample_dataset"
TINY = ["--views", "2", "--grasps", "20", "--splits", "train", "similar"]


def run_cli(*argv: str | Path) -> tuple[int, str, str]:
    """``ffhflow <argv>`` in this process: exit code, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def arrays(root: Path) -> dict[str, dict[str, np.ndarray]]:
    """Every ``.npz`` of a dataset, by relative path, loaded."""
    result = {}
    for path in sorted(root.glob("*/*/*.npz")):
        with np.load(path) as data:
            result[str(path.relative_to(root))] = {key: data[key] for key in data.files}
    return result


def assert_same_arrays(a: Path, b: Path) -> None:
    first, second = arrays(a), arrays(b)
    assert first.keys() == second.keys() and first
    for name, content in first.items():
        assert content.keys() == second[name].keys()
        for key, value in content.items():
            np.testing.assert_array_equal(value, second[name][key], err_msg=f"{name}:{key}")


@pytest.fixture(scope="module")
def dataset(objects: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, str]:
    """The tiny dataset, made by the CLI; with its stdout and stderr."""
    out = tmp_path_factory.mktemp("dataset")
    code, stdout, stderr = run_cli("datagen", "--objects", objects, "--out", out, *TINY)
    assert code == 0, stderr
    return out, stdout, stderr


# ------------------------------------------------------------------------------ the CLI


def test_cli_writes_the_documented_layout(dataset: tuple[Path, str, str]) -> None:
    root, stdout, stderr = dataset
    info = load_dataset(root)
    assert info.schema_version == SCHEMA_VERSION and info.complete and not info.failed
    assert [o.id for o in info.objects] == [
        "train_box_0000",
        "train_cylinder_0000",
        "similar_box_0000",
    ]
    assert info.settings.reject_collisions  # the CLI default
    for entry in info.objects:
        folder = root / entry.path
        names = sorted(p.name for p in folder.iterdir())
        assert names == [DONE_FILE, GRASPS_FILE, view_file(0), view_file(1)]
        record = ObjectRecord.model_validate_json((folder / DONE_FILE).read_text())
        assert record.requested_grasps == 20 and 1 <= record.grasps == entry.grasps <= 20
        assert record.sampler_note is None
        m = record.grasps
        with np.load(folder / GRASPS_FILE) as grasps:
            assert grasps["T_object_palm"].shape == (m, 4, 4)
            assert grasps["joints"].shape == (m, 15)
            assert tuple(grasps["joint_names"]) == JOINT_NAMES_15
            assert grasps["label"].dtype == np.int8 and set(grasps["label"]) <= {0, 1, 2}
            assert grasps["lift_height"].dtype == np.float32
        with np.load(folder / view_file(0)) as view:
            assert view["points"].dtype == np.float32 and view["points"].shape[1] == 3
            assert view["normals"].dtype == np.float16
            np.testing.assert_allclose(view["points"].mean(axis=0), 0.0, atol=1e-5)
            assert view["T_camera_centroid"].shape == (4, 4)
    grasps = info.summary.total.grasps
    assert "3 objects generated" in stdout and f"| **all** | all | 3 | 6 | {grasps} |" in stdout
    if grasps < 60:
        assert f"{grasps} of 60 requested grasps sampled; 0 objects without any" in stdout
    assert "ETA" in stderr and "3/3 objects" in stderr  # the progress bar


def test_summary_counts_add_up(dataset: tuple[Path, str, str]) -> None:
    root, _, _ = dataset
    info = load_dataset(root)
    summary = info.summary
    total = summary.total
    assert (total.objects, total.views, total.requested_grasps) == (3, 6, 60)
    assert 3 <= total.grasps <= 60 and total.objects_without_grasps == 0
    assert total.grasps == sum(o.grasps for o in info.objects)
    assert total.success + total.failure + total.collision == total.grasps
    for group in (summary.by_split, summary.by_family):
        for field in ("objects", "requested_grasps", "grasps", "success", "failure", "collision"):
            assert sum(getattr(c, field) for c in group.values()) == getattr(total, field)
    for split, families in summary.by_split_family.items():
        assert sum(c.grasps for c in families.values()) == summary.by_split[split].grasps
    # the per-object arrays agree with the records and the summary
    labels = np.concatenate([load_object_grasps(root, o.id).label for o in info.objects])
    counts = {name: int(np.sum(labels == k)) for k, name in enumerate(LABELS)}
    assert counts == {
        "success": total.success,
        "failure": total.failure,
        "collision": total.collision,
    }
    assert sum(summary.failure_reasons.values()) == total.failure + total.collision
    assert set(summary.by_split) == {"train", "similar"}


def test_same_seed_gives_identical_arrays_with_two_processes(
    objects: Path, dataset: tuple[Path, str, str], tmp_path: Path
) -> None:
    root, _, _ = dataset
    code, _, err = run_cli(
        "datagen", "--objects", objects, "--out", tmp_path, *TINY, "--workers", "2", "--quiet"
    )
    assert code == 0, err
    assert_same_arrays(root, tmp_path)
    for path in root.glob("*/*/*.npz"):  # byte-identical files, even
        assert path.read_bytes() == (tmp_path / path.relative_to(root)).read_bytes()


def test_another_seed_gives_other_data(
    objects: Path, dataset: tuple[Path, str, str], tmp_path: Path
) -> None:
    root, _, _ = dataset
    code, _, err = run_cli(
        "datagen",
        "--objects",
        objects,
        "--out",
        tmp_path,
        *TINY,
        "--seed",
        "1",
        "--limit",
        "1",
        "--quiet",
    )
    assert code == 0, err
    with (
        np.load(root / "train/train_box_0000" / GRASPS_FILE) as a,
        np.load(tmp_path / "train/train_box_0000" / GRASPS_FILE) as b,
    ):
        assert not np.allclose(a["T_object_palm"], b["T_object_palm"])


def test_resume_redoes_only_the_object_without_marker(
    objects: Path, dataset: tuple[Path, str, str], tmp_path: Path
) -> None:
    root, _, _ = dataset
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    redo = copy / "train" / "train_cylinder_0000"
    (redo / DONE_FILE).unlink()  # as if killed before the marker was written
    (redo / GRASPS_FILE).write_bytes(b"half a file")
    kept = {p: p.stat().st_mtime_ns for p in copy.glob("*/*/*") if redo not in p.parents}
    time.sleep(0.01)
    code, stdout, err = run_cli("datagen", "--objects", objects, "--out", copy, *TINY)
    assert code == 0, err
    assert "1 objects generated, 2 already complete" in stdout
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # the others were not rewritten
    assert_same_arrays(root, copy)
    assert load_dataset(copy).summary == load_dataset(root).summary


def test_collision_rejection_lowers_the_collision_share(
    objects: Path, dataset: tuple[Path, str, str], tmp_path: Path
) -> None:
    root, _, _ = dataset
    code, _, err = run_cli(
        "datagen", "--objects", objects, "--out", tmp_path, *TINY, "--limit", "1",
        "--no-reject-collisions", "--quiet",
    )  # fmt: skip
    assert code == 0, err
    off = load_dataset(tmp_path)
    assert not off.settings.reject_collisions
    assert off.config_digest != load_dataset(root).config_digest
    ids = [o.id for o in off.objects]
    assert ids == ["train_box_0000", "similar_box_0000"]
    on_labels = np.concatenate([load_object_grasps(root, i).label for i in ids])
    off_labels = np.concatenate([load_object_grasps(tmp_path, i).label for i in ids])
    collision = LABELS.index("collision")
    assert len(off_labels) == 40 and 2 <= len(on_labels) <= 40
    assert np.mean(on_labels == collision) < np.mean(off_labels == collision)
    # without rejection nothing is dropped: requested == stored, no summary line about it
    assert off.summary.total.requested_grasps == off.summary.total.grasps == 40


def test_table_plane_in_the_object_frame() -> None:
    T_world_object = np.eye(4)
    T_world_object[:3, :3] = rpy_to_matrix(0.3, -0.2, 1.1)
    T_world_object[:3, 3] = [0.05, -0.02, 0.03]
    nx, ny, nz, offset = datagen.table_plane(T_world_object)
    up = np.array([nx, ny, nz])
    rng = np.random.default_rng(0)
    points_object = rng.uniform(-0.2, 0.2, (200, 3))
    world_z = points_object @ T_world_object[:3, :3].T[:, 2] + T_world_object[2, 3]
    np.testing.assert_array_equal(points_object @ up < offset, world_z < 0)
    settings = datagen.make_settings()
    sampler = datagen.sampler_settings(settings, T_world_object)
    assert sampler.reject_collisions and sampler.support_plane == (nx, ny, nz, offset)
    off = datagen.make_settings(reject_collisions=False)
    assert datagen.sampler_settings(off, T_world_object) == off.heuristic
    assert off.digest() != settings.digest()
    assert datagen.DatagenSettings().digest() == off.digest()  # the field's default is off


def test_an_object_without_collision_free_grasps_is_stored_empty(
    objects: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def none_free(*args: object, **kwargs: object) -> GraspBatch:
        raise InvalidInput("settings: no collision-free grasp in 500 candidates", field="settings")

    monkeypatch.setattr(datagen, "sample_heuristic_grasps", none_free)
    settings = datagen.make_settings(views=2, grasps=5)
    report = datagen.generate_dataset(objects, tmp_path, settings, limit=1)
    assert not report.failed and report.generated == ("train_box_0000",)
    record = datagen.read_record(tmp_path / "train" / "train_box_0000")
    assert record is not None
    assert (record.grasps, record.requested_grasps) == (0, 5)
    assert record.labels == {"success": 0, "failure": 0, "collision": 0}
    assert record.sampler_note is not None and "no collision-free grasp" in record.sampler_note
    total = report.info.summary.total
    assert (total.grasps, total.requested_grasps, total.objects_without_grasps) == (0, 5, 1)
    grasps = load_object_grasps(tmp_path, "train_box_0000")
    assert len(grasps.grasps) == 0 and grasps.label.shape == (0,)
    assert "0 of 5 requested grasps sampled; 1 objects without any" in datagen.format_summary(
        report.info.summary
    )
    # a resumed run keeps it
    again = datagen.generate_dataset(objects, tmp_path, settings, limit=1)
    assert again.skipped == ("train_box_0000",) and not again.generated


def test_a_second_split_extends_the_dataset(objects: Path, tmp_path: Path) -> None:
    code, _, err = run_cli(
        "datagen",
        "--objects",
        objects,
        "--out",
        tmp_path,
        "--views",
        "2",
        "--grasps",
        "20",
        "--limit",
        "1",
        "--quiet",
    )
    assert code == 0, err
    assert [o.id for o in load_dataset(tmp_path).objects] == ["train_box_0000"]
    code, stdout, err = run_cli(
        "datagen",
        "--objects",
        objects,
        "--out",
        tmp_path,
        "--views",
        "2",
        "--grasps",
        "20",
        "--splits",
        "similar",
        "--quiet",
    )
    assert code == 0, err
    info = load_dataset(tmp_path)
    assert [o.id for o in info.objects] == ["train_box_0000", "similar_box_0000"]
    assert info.summary.total.objects == 2 and info.selection["splits"] == ["similar"]


# ----------------------------------------------------------------------------- frames


def _synthetic_view(points_object: np.ndarray) -> tuple[ViewData, np.ndarray, np.ndarray]:
    """A view of known points with known poses: the view, T_world_object, T_world_camera."""
    T_world_object = np.eye(4)
    T_world_object[:3, :3] = rpy_to_matrix(0.02, -0.03, 0.6)
    T_world_object[:3, 3] = [0.1, -0.2, 0.001]
    T_world_camera = look_at([0.7, 0.3, 0.5], [0.1, -0.2, 0.05])
    T_camera_object = invert_transform(T_world_camera) @ T_world_object
    camera_points = points_object @ T_camera_object[:3, :3].T + T_camera_object[:3, 3]
    centred, T_camera_centroid = centre_cloud(camera_points)
    view = ViewData(
        points=centred.astype(np.float32),
        normals=np.tile([0.0, 0.0, -1.0], (len(centred), 1)).astype(np.float32),
        T_camera_centroid=T_camera_centroid,
        T_world_camera=T_world_camera,
        T_world_object=T_world_object,
        intrinsics=CameraIntrinsics(),
        rendered_points=len(centred),
    )
    return view, T_world_object, T_world_camera


def test_load_example_maps_grasps_into_the_view_centroid_frame(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    points_object = rng.uniform(-0.03, 0.03, (500, 3)) + [0.0, 0.0, 0.05]
    view, T_world_object, T_world_camera = _synthetic_view(points_object)
    folder = tmp_path / "train" / "synthetic"
    write_view(folder / view_file(0), view)
    # grasp 0: palm at the cloud's centroid, axes of the object; grasp 1: 10 cm above it
    palms = np.tile(np.eye(4), (2, 1, 1))
    palms[:, :3, 3] = points_object.mean(axis=0)
    palms[1, 2, 3] += 0.10
    batch = GraspBatch.from_matrices(palms, np.tile(OPEN_PRESHAPE, (2, 1)), frame_id="object")
    labels = datagen.Labels(
        label=np.array([0, 1], dtype=np.int8),
        failure_reason=np.array([-1, 2], dtype=np.int8),
        lift_height=np.array([0.19, 0.01], dtype=np.float32),
    )
    write_grasps(
        folder / GRASPS_FILE,
        batch,
        labels,
        T_world_object=T_world_object,
        T_world_object_requested=np.eye(4),
    )
    (folder / DONE_FILE).write_text("{}")

    example = load_example(tmp_path, "synthetic", 0)
    T_centroid_camera = invert_transform(view.T_camera_centroid)
    expected = T_centroid_camera @ invert_transform(T_world_camera) @ T_world_object @ palms
    np.testing.assert_allclose(example.grasps.as_matrices(), expected, atol=1e-12)
    assert example.grasps.frame_id == "centroid"
    # the palm at the cloud's centroid lands at the centroid frame's origin ...
    np.testing.assert_allclose(example.grasps.translations[0], 0.0, atol=1e-6)
    # ... turned like the object seen from the camera; the other is 10 cm along object +z
    R_camera_object = view.T_camera_object[:3, :3]
    np.testing.assert_allclose(example.grasps.rotations[0], R_camera_object, atol=1e-12)
    np.testing.assert_allclose(
        example.grasps.translations[1], 0.10 * R_camera_object[:, 2], atol=1e-6
    )
    # the same mapping takes the object-frame points onto the stored centred cloud
    mapped = points_object @ example.T_centroid_object[:3, :3].T + example.T_centroid_object[:3, 3]
    np.testing.assert_allclose(mapped, example.points, atol=1e-6)
    assert list(example.success) == [True, False]
    np.testing.assert_array_equal(example.lift_height, labels.lift_height)


def test_codes_are_read_by_name(dataset: tuple[Path, str, str], tmp_path: Path) -> None:
    """A file listing its label / reason names in another order is re-coded on load."""
    root, _, _ = dataset
    copy = tmp_path / "train" / "train_box_0000"
    shutil.copytree(root / "train" / "train_box_0000", copy)
    with np.load(copy / GRASPS_FILE) as data:
        arrays_ = {key: data[key] for key in data.files}
    original = load_object_grasps(root, "train_box_0000")
    arrays_["label_names"] = arrays_["label_names"][::-1]
    arrays_["label"] = (2 - arrays_["label"]).astype(np.int8)
    reasons = arrays_["failure_reason_names"][::-1]
    arrays_["failure_reason_names"] = reasons
    coded = arrays_["failure_reason"]
    arrays_["failure_reason"] = np.where(coded < 0, -1, len(reasons) - 1 - coded).astype(np.int8)
    datagen.write_npz(copy / GRASPS_FILE, arrays_)
    recoded = load_object_grasps(tmp_path, "train_box_0000")
    np.testing.assert_array_equal(recoded.label, original.label)
    np.testing.assert_array_equal(recoded.failure_reason, original.failure_reason)


def test_generated_views_lie_on_the_object_surface(
    objects: Path, dataset: tuple[Path, str, str]
) -> None:
    """Stored clouds mapped back with the stored transforms land on the mesh (noise only)."""
    root, _, _ = dataset
    mesh = load_object_mesh(objects / "train" / "train_cylinder_0000" / "model.urdf")
    for view in range(2):
        stored = load_view(root, "train_cylinder_0000", view)
        T_object_centroid = invert_transform(stored.T_centroid_object)
        sample = stored.points[:: max(1, len(stored.points) // 300)].astype(np.float64)
        points_object = sample @ T_object_centroid[:3, :3].T + T_object_centroid[:3, 3]
        _, distance, _ = trimesh.proximity.closest_point(mesh, points_object)
        assert np.percentile(distance, 95) < 0.004  # depth noise is ~1-1.5 mm at 0.5-0.9 m
        # normals face the camera: the camera lies on their side of the surface
        camera_in_centroid = -stored.T_camera_centroid[:3, 3]
        facing = np.einsum(
            "ni,ni->n",
            stored.normals[:: max(1, len(stored.points) // 300)],
            camera_in_centroid - sample,
        )
        assert np.mean(facing > 0) > 0.99
    example = load_example(root, "train_cylinder_0000", 1)
    grasps = load_object_grasps(root, "train_cylinder_0000")
    # a grasp mapped into two views' centroid frames is the same grasp in the object frame
    back = invert_transform(example.T_centroid_object) @ example.grasps.as_matrices()
    np.testing.assert_allclose(back, grasps.grasps.as_matrices(), atol=1e-9)


def test_view_in_the_camera_frame_and_its_collision_scene(
    objects: Path, dataset: tuple[Path, str, str]
) -> None:
    """``points_camera`` is the cloud where the camera saw it (on the mesh once mapped to the
    object frame) and ``camera_scene`` is the world table z = 0 seen from that camera."""
    root, _, _ = dataset
    mesh = load_object_mesh(objects / "train" / "train_cylinder_0000" / "model.urdf")
    view = load_view(root, "train_cylinder_0000", 0)
    assert view.points_camera.dtype == np.float32
    assert np.all(view.points_camera[:, 2] > 0.3)  # in front of a camera 0.5-0.9 m away
    T_object_camera = invert_transform(view.T_camera_object)
    points = view.points_camera.astype(np.float64)[::50]
    _, distance, _ = trimesh.proximity.closest_point(
        mesh, points @ T_object_camera[:3, :3].T + T_object_camera[:3, 3]
    )
    assert np.percentile(distance, 95) < 0.004
    scene = view.camera_scene()
    assert scene.use_cloud and scene.support_plane_point is not None
    T_wc = view.T_world_camera
    assert (T_wc[:3, :3] @ scene.support_plane_point + T_wc[:3, 3])[2] == pytest.approx(0.0)
    np.testing.assert_allclose(T_wc[:3, :3] @ scene.support_plane_normal, [0, 0, 1], atol=1e-12)


# ------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        (["--views", "0"], "views"),
        (["--grasps", "0"], "grasps"),
        (["--seed", "-1"], "seed"),
        (["--max-points", "-5"], "max_points"),
        (["--voxel", "-0.01"], "voxel_size_m"),
        (["--splits", "training"], "splits"),
        (["--workers", "0"], "workers"),
        (["--limit", "0"], "limit"),
        (["--queue", "http://nowhere"], "queue"),
    ],
)
def test_bad_arguments_are_rejected_naming_the_field(
    objects: Path, tmp_path: Path, extra: list[str], field: str
) -> None:
    code, stdout, stderr = run_cli("datagen", "--objects", objects, "--out", tmp_path, *extra)
    assert code == 2 and stdout == ""
    assert stderr.startswith(f"ffhflow datagen: {field}:"), stderr
    assert not (tmp_path / DATASET_FILE).exists()


def test_a_missing_object_set_is_rejected(tmp_path: Path) -> None:
    code, _, stderr = run_cli("datagen", "--objects", tmp_path / "none", "--out", tmp_path)
    assert code == 2 and stderr.startswith("ffhflow datagen: objects:")


def test_other_settings_do_not_mix_into_a_dataset(
    objects: Path, dataset: tuple[Path, str, str]
) -> None:
    root, _, _ = dataset
    before = (root / DATASET_FILE).read_bytes()
    code, _, stderr = run_cli(
        "datagen", "--objects", objects, "--out", root, "--views", "3", "--grasps", "20"
    )
    assert code == 2 and stderr.startswith("ffhflow datagen: out:")
    assert (root / DATASET_FILE).read_bytes() == before


def test_loaders_name_what_is_missing(dataset: tuple[Path, str, str]) -> None:
    root, _, _ = dataset
    with pytest.raises(InvalidInput) as error:
        load_example(root, "train_box_0000", 2)
    assert error.value.field == "view"
    with pytest.raises(InvalidInput) as error:
        load_example(root, "no_such_object", 0)
    assert error.value.field == "object_id"
    with pytest.raises(InvalidInput) as error:
        load_dataset(root / "train")
    assert error.value.field == "root"


def test_cli_constants_match_the_library() -> None:
    from service.data import datagen_cli, objects

    assert datagen_cli.SPLITS == objects.SPLITS
    assert datagen_cli.DEFAULT_VIEWS == datagen.DEFAULT_VIEWS
    assert datagen_cli.DEFAULT_GRASPS == datagen.DEFAULT_GRASPS


def test_eta_line() -> None:
    from service.data.datagen_cli import EtaPrinter

    event = datagen.ProgressEvent(
        done=1, total=4, skipped=0, failed=0, trials=200, elapsed_s=10.0, object_id="x"
    )
    line = EtaPrinter(io.StringIO(), width=8).line(event)
    assert line.startswith("[##......] 1/4 objects, 200 trials (20.0/s)")
    assert line.endswith("elapsed 0:00:10, ETA 0:00:30")


def test_summary_of_no_records_is_empty() -> None:
    summary = summarize([])
    assert summary.total.grasps == 0 and summary.by_split == {}
    record = ObjectRecord(
        object_id="a",
        split="train",
        family="box",
        config_digest="d",
        object_digest="o",
        views=1,
        points=[10],
        rendered_points=[10],
        grasps=4,
        labels={"success": 1, "failure": 2, "collision": 1},
        failure_reasons={},
        seconds={},
    )
    counts = summarize([record, record]).total
    assert (counts.grasps, counts.success, counts.success_rate) == (8, 2, 0.25)
    assert counts.executed_success_rate == pytest.approx(1 / 3)


# ------------------------------------------------------------------------------ queue


@pytest.fixture
def sim_worker(tmp_path: Path) -> Iterator[tuple[str, str]]:
    """A 2-process ``sim-worker`` on an SQLite queue in ``tmp_path``; yields the queue URL."""
    url = f"sqlite:///{tmp_path}/queue.db"
    name = f"t_{uuid.uuid4().hex[:12]}"
    log = open(tmp_path / "worker.log", "wb")  # closed in the finally below
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "service",
            "sim-worker",
            "--queue",
            url,
            "--queue-name",
            name,
            "--workers",
            "2",
        ],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        yield url, name
    finally:
        process.terminate()
        try:
            process.wait(20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)
        log.close()


def test_queue_run_gives_the_local_arrays(
    objects: Path, dataset: tuple[Path, str, str], sim_worker: tuple[str, str], tmp_path: Path
) -> None:
    root, _, _ = dataset
    url, name = sim_worker
    out = tmp_path / "queued"
    code, stdout, err = run_cli(
        "datagen",
        "--objects",
        objects,
        "--out",
        out,
        *TINY,
        "--queue",
        url,
        "--queue-name",
        name,
        "--quiet",
    )
    assert code == 0, err
    assert_same_arrays(root, out)
    assert load_dataset(out).summary == load_dataset(root).summary
    # resubmitting (a resumed run) reuses the finished jobs: same result, nothing re-run
    (out / "train" / "train_box_0000" / DONE_FILE).unlink()
    code, stdout, err = run_cli(
        "datagen",
        "--objects",
        objects,
        "--out",
        out,
        *TINY,
        "--queue",
        url,
        "--queue-name",
        name,
        "--quiet",
    )
    assert code == 0 and "1 objects generated, 2 already complete" in stdout
    assert_same_arrays(root, out)


# ------------------------------------------------------------------------------ sample


def test_committed_sample_dataset_loads() -> None:
    info = load_dataset(SAMPLE)
    total = sum(p.stat().st_size for p in SAMPLE.rglob("*") if p.is_file())
    assert total <= 2 * 1024 * 1024
    assert info.complete and info.objects
    assert {o.split for o in info.objects} >= {"train", "similar"}
    for entry in info.objects:
        record = json.loads((SAMPLE / entry.path / DONE_FILE).read_text())
        assert record["config_digest"] == info.config_digest
        for view in range(entry.views):
            example = load_example(SAMPLE, entry.id, view)
            assert len(example.grasps) == entry.grasps == len(example.label)
            assert example.points.dtype == np.float32 and len(example.points) >= 50
    assert info.summary.total.grasps == sum(o.grasps for o in info.objects)
