"""Prometheus metrics of the grasp service (serving conventions section 5).

One :class:`ServiceMetrics` per server, on its own ``CollectorRegistry`` (several servers in
one test process do not collide); the data plane records into it, ``GET /metrics`` renders
it. Labels never carry request or object ids.
"""

from __future__ import annotations

from collections.abc import Mapping

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    PlatformCollector,
    ProcessCollector,
    generate_latest,
)

LATENCY_BUCKETS = (
    0.001,
    0.0025,
    0.005,
    0.01,
    0.025,
    0.05,
    0.075,
    0.1,
    0.25,
    0.5,
    0.75,
    1.0,
    2.5,
    5.0,
    10.0,
    30.0,
)
"""Request and stage latency buckets [s]: ms-scale stages up to slow CPU generations."""

BATCH_BUCKETS = (1, 5, 10, 20, 50, 100, 200, 500, 1000, 2000)
"""Items (samples or grasps) per executed batch."""

LOG_LIKELIHOOD_BUCKETS = (-1000.0, -300.0, -100.0, -50.0, -30.0, -20.0, -10.0, -5.0, 0.0, 5.0, 10.0)
"""Object log-likelihood buckets (nats); drift shows as mass moving to the left."""

CONTENT_TYPE = CONTENT_TYPE_LATEST
"""Content type of :meth:`ServiceMetrics.render`."""


class ServiceMetrics:
    """The metric families of one server."""

    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        self.registry = registry if registry is not None else CollectorRegistry()
        r = self.registry
        ProcessCollector(registry=r)
        PlatformCollector(registry=r)
        self.request_duration = Histogram(
            "grasp_request_duration_seconds",
            "End-to-end request time, parse to encode [s].",
            ["model", "version", "endpoint", "protocol", "status"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.queue_duration = Histogram(
            "grasp_queue_duration_seconds",
            "Time a request's CPU work waited for a pool thread [s].",
            ["model", "version"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.stage_duration = Histogram(
            "grasp_stage_duration_seconds",
            "Time per pipeline stage [s].",
            ["model", "version", "stage"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.batch_size = Histogram(
            "grasp_batch_size",
            "Items (samples or grasps) per executed batch.",
            ["model", "version"],
            buckets=BATCH_BUCKETS,
            registry=r,
        )
        self.in_flight = Gauge(
            "grasp_requests_in_flight",
            "Requests being served now.",
            ["endpoint", "protocol"],
            registry=r,
        )
        self.requests = Counter(
            "grasp_requests",
            "Requests served, by outcome (HTTP-style status code, for gRPC too).",
            ["endpoint", "protocol", "status"],
            registry=r,
        )
        self.model_ready = Gauge(
            "grasp_model_ready",
            "1 when the model version is loaded and warmed up.",
            ["model", "version"],
            registry=r,
        )
        self.model_load_duration = Gauge(
            "grasp_model_load_duration_seconds",
            "How long loading the registry took [s] (per model version).",
            ["model", "version"],
            registry=r,
        )
        self.object_log_likelihood = Histogram(
            "grasp_object_log_likelihood",
            "Prior Flow object log-likelihood per generate request (for drift).",
            ["model", "version"],
            buckets=LOG_LIKELIHOOD_BUCKETS,
            registry=r,
        )

    def observe_stages(self, model: str, version: str, timings_ms: Mapping[str, float]) -> None:
        """Record per-stage wall times given in milliseconds."""
        for stage, ms in timings_ms.items():
            self.stage_duration.labels(model, version, stage).observe(max(ms, 0.0) / 1000.0)

    def render(self) -> bytes:
        """The Prometheus text exposition of every family."""
        return generate_latest(self.registry)
