"""Sampling stage: seeded independent float32 noise through the exported flows."""

from __future__ import annotations

import numpy as np
import pytest

from service.errors import InvalidInput
from service.pipeline.encoding import cloud_feature, encode_cloud
from service.pipeline.sampling import (
    FlowSamples,
    NoiseSource,
    grasp_log_prob,
    sample_flows,
    sample_grasps,
    sample_latents,
)
from tests.fixtures import TINY_LATENT, sphere_cloud


def test_noise_is_seeded_float32_and_independent():
    a, b = NoiseSource(7), NoiseSource(7)
    prior_a, prior_b = a.prior(50, 6), b.prior(50, 6)
    assert prior_a.dtype == np.float32 and prior_a.shape == (50, 6)
    np.testing.assert_array_equal(prior_a, prior_b)
    np.testing.assert_array_equal(a.grasp(50, 136), b.grasp(50, 136))
    assert not np.array_equal(NoiseSource(8).prior(50, 6), prior_a)
    # every sample has its own rows (section 14, #3): no two rows are equal
    assert len(np.unique(prior_a, axis=0)) == 50
    # the prior and grasp streams are independent, not the same numbers
    assert not np.array_equal(NoiseSource(7).grasp(50, 6), prior_a)
    assert abs(float(prior_a.mean())) < 0.5 and 0.6 < float(prior_a.std()) < 1.4


def test_noise_rows_are_prefix_stable():
    small, large = NoiseSource(3), NoiseSource(3)
    np.testing.assert_array_equal(small.prior(10, 6), large.prior(40, 6)[:10])
    np.testing.assert_array_equal(small.grasp(10, 136), large.grasp(40, 136)[:10])


def test_unseeded_noise_differs():
    assert not np.array_equal(NoiseSource(None).prior(4, 4), NoiseSource(None).prior(4, 4))


@pytest.mark.parametrize("seed", [-1, 1.5, True, "7"])
def test_bad_seed_names_the_field(seed):
    with pytest.raises(InvalidInput) as info:
        NoiseSource(seed)
    assert info.value.field == "seed"


@pytest.fixture(scope="module")
def feature(lvm_pipeline):
    return cloud_feature(
        lvm_pipeline.graphs, encode_cloud(sphere_cloud(), lvm_pipeline.encoder).bps
    )


def test_lvm_sampling_shapes_and_composition(lvm_pipeline, feature):
    timings: dict[str, float] = {}
    samples = sample_flows(
        lvm_pipeline.graphs,
        feature,
        NoiseSource(0),
        25,
        latent_dim=TINY_LATENT,
        flow_dim=136,
        timings=timings,
    )
    assert samples.latents is not None and samples.latent_log_prob is not None
    assert samples.latents.shape == (25, TINY_LATENT) and samples.latent_log_prob.shape == (25,)
    assert samples.grasps.shape == (25, 136) and samples.grasp_log_prob.shape == (25,)
    assert samples.grasp_log_prob.dtype == np.float64
    assert set(timings) == {"prior_flow", "grasp_flow"}
    assert samples.finite().all() and len(samples) == 25
    # the same as running the two stages by hand on the same noise
    noise = NoiseSource(0)
    prior = sample_latents(lvm_pipeline.graphs, feature, noise.prior(25, TINY_LATENT))
    grasps, log_pg = sample_grasps(lvm_pipeline.graphs, prior.latents, noise.grasp(25, 136))
    np.testing.assert_array_equal(prior.latents, samples.latents)
    np.testing.assert_array_equal(grasps, samples.grasps)
    np.testing.assert_array_equal(log_pg, samples.grasp_log_prob)
    # the density graph agrees with the sampler's log-density
    density = grasp_log_prob(lvm_pipeline.graphs, samples.latents, samples.grasps)
    np.testing.assert_allclose(density, samples.grasp_log_prob, rtol=1e-4, atol=1e-2)


def test_lvm_sampling_is_deterministic_per_seed(lvm_pipeline, feature):
    def run(seed):
        return sample_flows(
            lvm_pipeline.graphs,
            feature,
            NoiseSource(seed),
            10,
            latent_dim=TINY_LATENT,
            flow_dim=136,
        )

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a.grasps, b.grasps)
    np.testing.assert_array_equal(a.latent_log_prob, b.latent_log_prob)
    assert not np.array_equal(a.grasps, c.grasps)
    assert len(np.unique(a.grasps, axis=0)) == 10  # independent noise: distinct samples


def test_cnf_sampling_has_no_latents(cnf_pipeline):
    feature = cloud_feature(
        cnf_pipeline.graphs, encode_cloud(sphere_cloud(), cnf_pipeline.encoder).bps
    )
    timings: dict[str, float] = {}
    samples = sample_flows(
        cnf_pipeline.graphs,
        feature,
        NoiseSource(0),
        12,
        latent_dim=None,
        flow_dim=22,
        timings=timings,
    )
    assert samples.latents is None and samples.latent_log_prob is None
    assert samples.grasps.shape == (12, 22) and samples.grasp_log_prob.shape == (12,)
    assert set(timings) == {"grasp_flow"}


def test_finite_mask_and_take():
    grasps = np.zeros((3, 4), dtype=np.float32)
    grasps[1, 2] = np.nan
    samples = FlowSamples(
        grasps=grasps,
        grasp_log_prob=np.array([0.0, 1.0, -np.inf]),
        latents=np.zeros((3, 2), dtype=np.float32),
        latent_log_prob=np.array([0.0, 0.0, 0.0]),
    )
    mask = samples.finite()
    assert mask.tolist() == [True, False, False]
    kept = samples.take(mask)
    assert len(kept) == 1 and kept.latents is not None and kept.latents.shape == (1, 2)


def test_temperatures_scale_the_noise_rows(lvm_pipeline, feature):
    def run(**temperatures):
        return sample_flows(
            lvm_pipeline.graphs,
            feature,
            NoiseSource(4),
            20,
            latent_dim=TINY_LATENT,
            flow_dim=136,
            **temperatures,
        )

    plain, explicit = run(), run(prior_temperature=1.0, grasp_temperature=1.0)
    np.testing.assert_array_equal(plain.grasps, explicit.grasps)
    cooled = run(prior_temperature=0.7, grasp_temperature=0.5)
    # exactly the two stages run by hand on the scaled noise rows
    noise = NoiseSource(4)
    prior = sample_latents(
        lvm_pipeline.graphs, feature, noise.prior(20, TINY_LATENT) * np.float32(0.7)
    )
    grasps, log_pg = sample_grasps(
        lvm_pipeline.graphs, prior.latents, noise.grasp(20, 136) * np.float32(0.5)
    )
    np.testing.assert_array_equal(cooled.latents, prior.latents)
    np.testing.assert_array_equal(cooled.grasps, grasps)
    np.testing.assert_array_equal(cooled.grasp_log_prob, log_pg)
    assert not np.array_equal(cooled.grasps, plain.grasps)
    # the returned log-density is still the flow's exact density of what it produced
    density = grasp_log_prob(lvm_pipeline.graphs, cooled.latents, cooled.grasps)
    np.testing.assert_allclose(density, cooled.grasp_log_prob, rtol=1e-4, atol=1e-2)
    # cooler noise: samples nearer the flows' modes, i.e. denser on average
    assert cooled.grasp_log_prob.mean() > plain.grasp_log_prob.mean()


@pytest.mark.parametrize("temperature", [0.0, -0.5, float("nan")])
def test_bad_temperature_names_the_field(lvm_pipeline, feature, temperature):
    with pytest.raises(InvalidInput) as info:
        sample_flows(
            lvm_pipeline.graphs,
            feature,
            NoiseSource(0),
            3,
            latent_dim=TINY_LATENT,
            flow_dim=136,
            grasp_temperature=temperature,
        )
    assert info.value.field == "temperature"
