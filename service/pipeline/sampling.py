"""Sampling stage: seeded standard-normal noise -> Prior Flow -> Grasp Flow.

Every sample gets its own noise rows (ffhflow-method.md section 14, #3: the reference shared
the Grasp Flow's base noise across a batch), drawn as float32 from numpy's PCG64. The prior
and the grasp noise come from two independent streams spawned from one seed, so a seed
reproduces a request exactly and the first K samples of a larger request equal those of a
request for K (each stream fills its rows in order).

A model's manifest may set sampling *temperatures* (``sampling.prior_temperature`` /
``grasp_temperature``, default 1): the noise rows are multiplied by them before the flows map
them, which concentrates the samples near the flows' modes. The returned log-densities are
the flows' exact densities of the samples produced (a flow's log p(x) does not depend on how
its base noise was drawn).

FFHFlow-lvm: ``prior_sample`` (feature, noise) -> latents z, log p(z | x); ``grasp_sample``
(z, noise) -> encoded grasps, log p(g | z). FFHFlow-cnf: ``grasp_sample`` (feature, noise) ->
grasps, log p(g | x); it has no latents.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from service.errors import InvalidInput
from service.pipeline.encoding import GraphRunner
from service.typed import BoolArray, Float32Array, Float64Array

PRIOR_STREAM = 0
GRASP_STREAM = 1


@dataclass(frozen=True)
class NoiseSource:
    """Two independent standard-normal float32 streams (prior, grasp) from one seed.

    Arguments:
        seed: Non-negative integer, or None for fresh OS entropy.
    """

    seed: int | None = None
    _streams: tuple[np.random.Generator, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.seed is not None and (
            isinstance(self.seed, bool)
            or not isinstance(self.seed, int | np.integer)
            or self.seed < 0
        ):
            raise InvalidInput(
                f"seed: must be a non-negative integer, got {self.seed!r}", field="seed"
            )
        children = np.random.SeedSequence(self.seed).spawn(2)
        object.__setattr__(self, "_streams", tuple(np.random.default_rng(s) for s in children))

    def prior(self, num: int, dim: int) -> Float32Array:
        """(num, dim) float32 noise of the Prior Flow (one row per sample)."""
        return self._streams[PRIOR_STREAM].standard_normal((num, dim), dtype=np.float32)

    def grasp(self, num: int, dim: int) -> Float32Array:
        """(num, dim) float32 noise of the Grasp Flow (one row per sample)."""
        return self._streams[GRASP_STREAM].standard_normal((num, dim), dtype=np.float32)


@dataclass(frozen=True)
class LatentSamples:
    """Prior Flow output for K samples.

    Attributes:
        latents: (K, L) float32 latents z.
        log_prob: (K,) float64 log p(z | x).
    """

    latents: Float32Array = field(repr=False)
    log_prob: Float64Array = field(repr=False)


@dataclass(frozen=True)
class FlowSamples:
    """Everything the flows produced for K samples.

    Attributes:
        grasps: (K, D) float32 encoded grasps (flow space: 136-d lvm, 22-d cnf).
        grasp_log_prob: (K,) float64 log p(g | z) (lvm) or log p(g | x) (cnf).
        latents: (K, L) float32 latents (lvm), else None.
        latent_log_prob: (K,) float64 log p(z | x) (lvm), else None.
    """

    grasps: Float32Array = field(repr=False)
    grasp_log_prob: Float64Array = field(repr=False)
    latents: Float32Array | None = field(default=None, repr=False)
    latent_log_prob: Float64Array | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.grasps)

    def finite(self) -> BoolArray:
        """(K,) True where the grasp, its log-density and the latent's are all finite."""
        mask: BoolArray = np.all(np.isfinite(self.grasps), axis=1) & np.isfinite(
            self.grasp_log_prob
        )
        if self.latent_log_prob is not None:
            mask &= np.isfinite(self.latent_log_prob)
        return mask

    def take(self, index: np.ndarray) -> FlowSamples:
        """The samples at ``index`` (a boolean mask or integer indices)."""
        return FlowSamples(
            grasps=self.grasps[index],
            grasp_log_prob=self.grasp_log_prob[index],
            latents=None if self.latents is None else self.latents[index],
            latent_log_prob=None if self.latent_log_prob is None else self.latent_log_prob[index],
        )


def sample_latents(
    graphs: GraphRunner, feature: Float32Array, noise: Float32Array
) -> LatentSamples:
    """Prior Flow: (1, F) feature (broadcast) and (K, L) noise -> K latents and log p(z | x)."""
    out = graphs.run("prior_sample", {"context": feature, "noise": noise})
    return LatentSamples(
        latents=out["latent"], log_prob=out["log_prob"].astype(np.float64).reshape(-1)
    )


def sample_grasps(
    graphs: GraphRunner, context: Float32Array, noise: Float32Array
) -> tuple[Float32Array, Float64Array]:
    """Grasp Flow: context (1 or K, C) and (K, D) noise -> (K, D) grasps and (K,) log-density.

    The context is the latents (lvm, one row per sample) or the feature (cnf, one row).
    """
    out = graphs.run("grasp_sample", {"context": context, "noise": noise})
    return out["grasp"], out["log_prob"].astype(np.float64).reshape(-1)


def grasp_log_prob(
    graphs: GraphRunner, context: Float32Array, grasps: Float32Array
) -> Float64Array:
    """Grasp Flow density of given encoded grasps: context (1 or K, C), grasps (K, D) -> (K,)."""
    out = graphs.run("grasp_log_prob", {"context": context, "grasp": grasps})
    return out["log_prob"].astype(np.float64).reshape(-1)


def sample_cvae(
    graphs: GraphRunner, bps: Float32Array, noise: Float32Array
) -> tuple[Float32Array, Float32Array, Float32Array]:
    """cVAE decoder: (1, M) BPS (broadcast) and (K, L) N(0, I) noise -> (K, 3, 3) rotations,
    (K, 3) translations [m] and (K, 15) joints [rad], centroid frame (the ``cvae_sample``
    graph)."""
    out = graphs.run("cvae_sample", {"bps": bps, "noise": noise})
    return out["rotation"], out["translation"], out["joints"]


def tempered(noise: Float32Array, temperature: float) -> Float32Array:
    """``noise`` scaled by ``temperature`` (float32; the same array when it is 1)."""
    if temperature == 1.0:
        return noise
    if not temperature > 0.0:
        raise InvalidInput(f"temperature: must be > 0, got {temperature!r}", field="temperature")
    scaled: Float32Array = noise * np.float32(temperature)
    return scaled


def sample_flows(
    graphs: GraphRunner,
    feature: Float32Array,
    noise: NoiseSource,
    num_samples: int,
    *,
    latent_dim: int | None,
    flow_dim: int,
    timings: dict[str, float] | None = None,
    prior_temperature: float = 1.0,
    grasp_temperature: float = 1.0,
) -> FlowSamples:
    """K samples of the model: lvm when ``latent_dim`` is given, else cnf.

    Arguments:
        graphs: The model's graphs.
        feature: (1, F) float32 cloud feature.
        noise: The request's noise streams.
        num_samples: K >= 1.
        latent_dim: Width of z (lvm), or None (cnf: the feature is the Grasp Flow's context).
        flow_dim: Width of the encoded grasps.
        timings: If given, receives ``prior_flow`` and ``grasp_flow`` wall times [ms].
        prior_temperature: Scale of the Prior Flow's noise rows (the manifest's
            ``sampling``); 1.0 draws from the trained distribution.
        grasp_temperature: Scale of the Grasp Flow's noise rows.
    """
    clock = time.perf_counter
    grasp_noise = tempered(noise.grasp(num_samples, flow_dim), grasp_temperature)
    if latent_dim is None:
        start = clock()
        grasps, log_pg = sample_grasps(graphs, feature, grasp_noise)
        if timings is not None:
            timings["grasp_flow"] = (clock() - start) * 1e3
        return FlowSamples(grasps=grasps, grasp_log_prob=log_pg)
    start = clock()
    prior_noise = tempered(noise.prior(num_samples, latent_dim), prior_temperature)
    prior = sample_latents(graphs, feature, prior_noise)
    middle = clock()
    grasps, log_pg = sample_grasps(graphs, prior.latents, grasp_noise)
    if timings is not None:
        timings["prior_flow"] = (middle - start) * 1e3
        timings["grasp_flow"] = (clock() - middle) * 1e3
    return FlowSamples(
        grasps=grasps,
        grasp_log_prob=log_pg,
        latents=prior.latents,
        latent_log_prob=prior.log_prob,
    )
