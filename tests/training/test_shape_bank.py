"""Building a shape bank (service.training.shape_bank): the fit, the calibration, the file
and the derived version, and ``ffhflow shape-bank`` end to end on rendered train views."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.errors import InvalidInput
from service.pipeline.novelty import ShapeBank
from service.pipeline.uncertainty import Calibration
from service.training import shape_bank as sb
from tests.fixtures import LVM_NAME, add_shape_bank_version, copy_store, shared_tiny_store


def _views(seed: int = 0) -> sb.BankViews:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0.0, 0.2, size=(6, 32))
    bps = np.repeat(centres, 4, axis=0) + rng.normal(0.0, 0.002, size=(24, 32))
    return sb.BankViews(
        bps=bps.astype(np.float32), objects=np.repeat([f"o{i}" for i in range(6)], 4)
    )


def test_fit_keeps_orthonormal_directions_and_projects_the_views() -> None:
    views = _views()
    bank = sb.fit_bank(views, dims=5)
    np.testing.assert_allclose(bank.components.T @ bank.components, np.eye(5), atol=1e-5)
    expected = (views.bps - views.bps.mean(axis=0)) @ bank.components
    np.testing.assert_allclose(bank.codes, expected, atol=1e-5)
    assert 0.9 < bank.variance_kept <= 1.0  # six clusters: five directions hold them


def test_calibration_leaves_each_object_out() -> None:
    views = _views()
    bank = sb.fit_bank(views, dims=5)
    # Views of one object lie within ~2 mm of each other, the objects ~10 cm apart: the
    # leave-one-object-out distance is the distance between objects, not within one.
    assert bank.loo_distance_m.min() > 0.02
    within = sb.nearest_other_object(bank.codes, np.arange(len(bank.codes)), 32)
    assert within.max() < 0.005


def test_dims_out_of_range_is_refused() -> None:
    with pytest.raises(InvalidInput) as raised:
        sb.fit_bank(_views(), dims=40)
    assert raised.value.field == "dims"


def test_file_is_deterministic_and_served_distances_match_the_fit() -> None:
    bank = sb.fit_bank(_views(), dims=5)
    content = sb.bank_bytes(bank)
    assert content == sb.bank_bytes(sb.fit_bank(_views(), dims=5))
    curve = Calibration((0.0, 100.0), (0.0, 1.0))
    served = ShapeBank.from_bytes(content, curve, ood_threshold_percentile=95.0)
    query = _views(seed=1).bps
    direct = (query - bank.mean) @ bank.components
    nearest = np.sqrt(
        (((direct[:, None, :] - bank.codes[None]) ** 2).sum(-1)).min(axis=1) / query.shape[1]
    )
    np.testing.assert_allclose(served.distances(query), nearest, rtol=1e-4)


def test_curve_never_decreases() -> None:
    values = sb.curve(np.array([0.3, 0.1, 0.2, 0.2]), (0.0, 50.0, 100.0))
    assert values == sorted(values) and values[0] == pytest.approx(0.1)


def test_derived_version_validates_and_refuses_to_overwrite(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    from service.runtime.manifest import load_manifest

    store = copy_store(shared_tiny_store(tmp_path_factory), tmp_path_factory.mktemp("s") / "s")
    source, target = store / LVM_NAME / "1", store / LVM_NAME / "3"
    add_shape_bank_version(source, target)
    manifest = load_manifest(target)
    entry = manifest.uncertainty.shape_bank
    assert entry is not None and entry.views == 24 and entry.objects == 8 and entry.dims == 8
    assert sb.BANK_FILE in manifest.files
    data = json.loads((target / "manifest.json").read_text())
    assert data["derived_from"]["added"] == [sb.BANK_FILE]
    assert data["derived_from"]["version"] == f"{LVM_NAME}/1"
    with pytest.raises(InvalidInput, match="exists"):
        add_shape_bank_version(source, target)


@pytest.fixture(scope="module")
def train_objects(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from service.cli import main

    root = tmp_path_factory.mktemp("bank_objects")
    args = ["objects", "generate", "--out", str(root), "--seed", "0", "--train", "3"]
    assert main([*args, "--similar", "1", "--novel", "1", "--no-ycb"]) == 0
    return root


def test_cli_renders_train_views_and_reuses_them(
    train_objects: Path, tmp_path_factory: pytest.TempPathFactory, capsys
) -> None:
    from service.cli import main
    from service.runtime.model_store import ModelStore

    store = copy_store(shared_tiny_store(tmp_path_factory), tmp_path_factory.mktemp("c") / "s")
    views_file = store.parent / "views.npz"
    common = ["--objects-root", str(train_objects), "--views-per-object", "2", "--dims", "4"]
    common += ["--workers", "1", "--views-file", str(views_file)]
    source = str(store / LVM_NAME / "1")
    assert main(["shape-bank", "--from", source, "--to", str(store / LVM_NAME / "3"), *common]) == 0
    first = (store / LVM_NAME / "3" / sb.BANK_FILE).read_bytes()
    assert main(["shape-bank", "--from", source, "--to", str(store / LVM_NAME / "4"), *common]) == 0
    assert "reusing the views" in capsys.readouterr().out
    assert (store / LVM_NAME / "4" / sb.BANK_FILE).read_bytes() == first
    manifest = json.loads((store / LVM_NAME / "3" / "manifest.json").read_text())
    training = manifest["uncertainty"]["shape_bank"]["training"]
    assert training["split"] == "train" and training["views"] == 6  # 3 objects x 2 views
    registry = ModelStore(store, version_policy="all", max_samples=300)
    registry.load()
    assert registry.ready and registry.get(LVM_NAME, "3")[0].shape_bank
