import numpy as np
import pytest

from service.errors import InvalidInput, InvalidPointCloud
from service.geometry.bps import (
    DEFAULT_NUM_POINTS,
    DEFAULT_RADIUS,
    BpsEncoder,
    encode_brute_force,
    load_basis,
    make_basis,
    save_basis,
)


def test_basis_is_seeded_uniform_ball():
    basis = make_basis()
    assert basis.shape == (DEFAULT_NUM_POINTS, 3) and basis.dtype == np.float32
    np.testing.assert_array_equal(basis, make_basis())
    radii = np.linalg.norm(basis, axis=1)
    assert radii.max() <= DEFAULT_RADIUS + 1e-6
    # Uniform in volume: P(r < R/2) = 1/8; 4096 draws put it within a few sigma of 512.
    assert abs((radii < DEFAULT_RADIUS / 2).sum() - DEFAULT_NUM_POINTS / 8) < 5 * np.sqrt(448)
    assert np.abs(basis.mean(axis=0)).max() < 0.01
    assert not np.array_equal(basis, make_basis(seed=1))


def test_encoding_matches_brute_force():
    rng = np.random.default_rng(3)
    basis = make_basis(512, seed=5)
    encoder = BpsEncoder(basis)
    for n in (1, 7, 2000):
        cloud = rng.normal(scale=0.04, size=(n, 3))
        expected = encode_brute_force(basis.astype(np.float64), cloud)
        np.testing.assert_allclose(encoder.encode(cloud), expected, rtol=1e-6, atol=1e-7)


def test_basis_file_round_trip_with_checksum(tmp_path):
    basis = make_basis(64)
    digest = save_basis(basis, tmp_path / "bps.npy")
    np.testing.assert_array_equal(load_basis(tmp_path / "bps.npy", expected_sha256=digest), basis)
    with pytest.raises(InvalidInput, match="sha256"):
        load_basis(tmp_path / "bps.npy", expected_sha256="0" * 64)


@pytest.mark.parametrize(
    ("cloud", "message"),
    [
        (np.zeros((0, 3)), "at least 1"),
        (np.zeros((10, 2)), r"\(N, 3\)"),
        (np.full((10, 3), np.inf), "NaN or inf"),
        (np.full((10, 3), 1.0), "centre the cloud"),
    ],
)
def test_bad_clouds_are_rejected_with_the_argument_named(cloud, message):
    encoder = BpsEncoder(make_basis(64))
    with pytest.raises(InvalidPointCloud, match=message) as info:
        encoder.encode(cloud, name="points")
    assert info.value.field == "points"


def test_voxel_budget_error_is_bounded_and_one_sided():
    rng = np.random.default_rng(4)
    basis = make_basis(1024, seed=6)
    cloud = rng.normal(scale=0.03, size=(20_000, 3))
    exact = BpsEncoder(basis).encode(cloud)
    voxel = 0.004
    budgeted = BpsEncoder(basis, voxel_size=voxel)
    reduced = budgeted.reduce(cloud)
    assert len(reduced) < len(cloud)
    assert set(map(tuple, reduced)) <= set(map(tuple, cloud))  # kept points are real points
    error = budgeted.encode(cloud) - exact
    assert error.min() >= -1e-6
    assert error.max() <= voxel * np.sqrt(3) + 1e-6


def test_voxel_size_must_be_positive():
    with pytest.raises(InvalidInput, match="voxel_size"):
        BpsEncoder(make_basis(8), voxel_size=0.0)
