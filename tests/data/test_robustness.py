"""Robust labels: perturbed re-execution of a dataset's successes.

The dataset is made here by the current code: the committed sample dataset predates trial
settings (the squeeze, the pads' torsional friction) that its ``dataset.json`` therefore
lacks, so re-executing its grasps today would not reproduce its labels.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from service.data.datagen import LABELS, load_object_grasps
from service.data.heuristic import GRASP_OFFSET_M
from service.data.objects import generate_object_set
from service.data.robustness import (
    ROBUSTNESS_FILE,
    RobustnessSettings,
    perturbed_copies,
    read_robustness,
    robust_positive_rows,
    run_robustness,
)
from service.errors import InvalidInput
from service.geometry.grasps import GraspBatch
from tests.data.test_datagen import run_cli

pytest.importorskip("pybullet")

SIMILAR = "similar_box_0000"
TRAIN = "train_box_0000"


def successes(dataset: Path, object_id: str) -> int:
    """Successes among the object's simulated grasps. Read from the data, not pinned: one
    contact-rich lift can end the other way on another CPU (measured: 2 instead of 3 of the
    train box's 16 on a Xeon whose floating point differs in the last bits)."""
    count = int(
        np.sum(np.asarray(load_object_grasps(dataset, object_id).label) == LABELS.index("success"))
    )
    assert count > 0, f"{object_id}: no success to re-execute; the test needs one"
    return count


@pytest.fixture(scope="module")
def sample_objects(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two boxes: one train, one similar (seed 0)."""
    folder = tmp_path_factory.mktemp("robust_objects")
    generate_object_set(folder, counts={"train": 1, "similar": 1, "novel": 0}, seed=0)
    return folder


@pytest.fixture(scope="module")
def made(sample_objects: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One view and 16 simulated heuristic grasps per box (about 15 s)."""
    out = tmp_path_factory.mktemp("robust_dataset") / "dataset"
    code, _, err = run_cli(
        "datagen", "--objects", sample_objects, "--out", out, "--splits", "train", "similar",
        "--views", "1", "--grasps", "16", "--workers", "1", "--quiet",
    )  # fmt: skip
    assert code == 0, err
    return out


@pytest.fixture
def dataset(made: Path, tmp_path: Path) -> Path:
    """A writable copy of the made dataset (robustness files go beside grasps.npz)."""
    return Path(shutil.copytree(made, tmp_path / "dataset"))


def _grasp_points(grasps: GraspBatch) -> np.ndarray:
    offset = np.array([GRASP_OFFSET_M[0], GRASP_OFFSET_M[1], 0.0])
    return grasps.translations + grasps.rotations @ offset


def test_each_copy_moves_and_turns_by_exactly_the_settings() -> None:
    rng = np.random.default_rng(0)
    rotations = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0])])
    grasps = GraspBatch(rotations, rng.normal(size=(2, 3)) * 0.05, np.zeros((2, 15)), "object")
    settings = RobustnessSettings(checks=5, shift_m=0.005, angle_rad=0.1)
    copies = perturbed_copies(grasps, settings, np.random.default_rng(1))
    assert len(copies) == 10 and copies.frame_id == "object"
    originals = grasps[np.repeat([0, 1], 5)]
    moved = np.linalg.norm(_grasp_points(copies) - _grasp_points(originals), axis=1)
    np.testing.assert_allclose(moved, 0.005, atol=1e-12)
    relative = np.einsum("nji,njk->nik", originals.rotations, copies.rotations)
    angles = np.arccos(np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1, 1))
    np.testing.assert_allclose(angles, 0.1, atol=1e-9)
    # every copy has its own direction
    assert len(np.unique(np.round(copies.translations, 9), axis=0)) == 10
    np.testing.assert_array_equal(copies.joints, originals.joints)


def test_unchanged_successes_lift_again_and_files_resume(
    dataset: Path, sample_objects: Path
) -> None:
    # No perturbation: the same trial world as the data generation must lift every success
    # again (the simulator is deterministic) -- a wrong spawn pose or trial setting fails here.
    still = RobustnessSettings(checks=1, shift_m=0.0, angle_rad=0.0)
    n = successes(dataset, SIMILAR)
    summary = run_robustness(dataset, sample_objects, still, splits=["similar"])
    assert (summary.objects, summary.successes, summary.computed) == (1, n, 1)
    result = read_robustness(dataset, SIMILAR)
    assert result is not None and result.lifted.shape == (n, 1)
    assert result.lifted.all()
    stored = load_object_grasps(dataset, SIMILAR)
    assert (np.asarray(stored.label)[result.grasp_index] == 0).all()  # the successes' rows
    assert summary.robust_share[1.0] == 1.0
    again = run_robustness(dataset, sample_objects, still, splits=["similar"])
    assert again.computed == 0 and again.successes == n  # from the file

    moved = RobustnessSettings(checks=3, shift_m=0.02, angle_rad=0.2)
    first = run_robustness(dataset, sample_objects, moved, splits=["similar"])
    assert first.computed == 1  # other settings: recomputed
    lifted = read_robustness(dataset, SIMILAR)
    assert lifted is not None and lifted.lifted.shape == (n, 3)
    (dataset / "similar" / SIMILAR / ROBUSTNESS_FILE).unlink()
    run_robustness(dataset, sample_objects, moved, splits=["similar"])
    repeat = read_robustness(dataset, SIMILAR)
    assert repeat is not None
    np.testing.assert_array_equal(repeat.lifted, lifted.lifted)  # seeded per object

    rows = robust_positive_rows(dataset, SIMILAR, 0.0)
    np.testing.assert_array_equal(rows, lifted.grasp_index)
    strict = robust_positive_rows(dataset, SIMILAR, 1.0)
    assert set(strict) <= set(rows)
    with pytest.raises(InvalidInput) as info:
        robust_positive_rows(dataset, TRAIN, 0.5)
    assert info.value.field == "min_robustness" and "ffhflow robustness" in info.value.message


def test_cli_and_refusals(dataset: Path, sample_objects: Path, tmp_path: Path) -> None:
    code, out, err = run_cli(
        "robustness", "--data", dataset, "--objects", sample_objects, "--splits", "train",
        "--limit", "1", "--checks", "1", "--quiet",
    )  # fmt: skip
    assert code == 0, err
    assert (
        f"1 objects (1 computed now), {successes(dataset, TRAIN)} successes re-executed x 1" in out
    )
    assert (dataset / "train" / TRAIN / ROBUSTNESS_FILE).is_file()
    other = tmp_path / "other_objects"
    generate_object_set(other, counts={"train": 1, "similar": 0, "novel": 0}, seed=3)
    code, _, err = run_cli("robustness", "--data", dataset, "--objects", other)
    assert code == 2 and "not the object set" in err
    code, _, err = run_cli(
        "robustness", "--data", dataset, "--objects", sample_objects, "--checks", "0"
    )
    assert code == 2 and "checks" in err
