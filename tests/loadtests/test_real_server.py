"""Short real runs against servers started by the tests: the tiny exported model over REST
and gRPC, and the slow test doubles (tests/protocol/doubles.py) for overload and queueing."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from loadtests.budgets import ScenarioConfig
from loadtests.scenarios import Endpoints, ScenarioResult, Session, run_scenario
from tests.protocol.conftest import Running, make_settings, start_service
from tests.protocol.doubles import DeterministicPipeline, StaticRegistry

OVERLOAD_BUDGET = {"max_timeout_rate": 0.0, "max_error_rate": 0.0, "min_shed_rate": 0.3}


def _endpoints(running: Running) -> Endpoints:
    return Endpoints(url=running.http_url, grpc_target=running.grpc_target)


def _run(config: ScenarioConfig, running: Running) -> ScenarioResult:
    return asyncio.run(run_scenario(config, _endpoints(running), Session()))


@pytest.mark.parametrize("protocol", ["rest", "grpc"])
def test_short_real_run_on_the_tiny_model(tiny_store: Path, protocol: str) -> None:
    settings = make_settings(model_store=tiny_store, default_model="ffhflow-lvm", max_in_flight=8)
    with start_service(settings) as running:
        steady = ScenarioConfig(
            name="steady", kind="steady", protocol=protocol, rate=4.0, duration_s=2.0,
            warmup_s=0.5, budget={"max_error_rate": 0.0, "max_shed_rate": 0.0, "p99_ms": 5000},
        )  # fmt: skip
        result = _run(steady, running)
        run = result.steps[0].result
        assert result.verdict.passed, result.verdict.failures
        assert run.scheduled == 8 and run.count("ok") == 8
        assert run.latency.count == 8 and run.latency.percentile_ms(50) > 0
        mixed = ScenarioConfig(
            name="mixed", kind="mixed", protocol=protocol, rate=4.0, duration_s=2.0,
            warmup_s=0.5, evaluate_fraction=0.5, budget={"max_error_rate": 0.0},
        )  # fmt: skip
        result = _run(mixed, running)
        assert result.verdict.passed, result.steps[0].result.statuses()
        with running.http() as client:
            metrics = client.get("/metrics").text
        label = f'endpoint="evaluate",protocol="{protocol}",status="200"'
        assert f"grasp_requests_total{{{label}}}" in metrics


@pytest.mark.parametrize("protocol", ["rest", "grpc"])
def test_overload_gives_quick_sheds_not_timeouts(protocol: str) -> None:
    """2 admitted at a time, 0.2 s each (capacity 10/s), offered 40/s: most requests must be
    refused at once with 503 / RESOURCE_EXHAUSTED, none may time out."""
    registry = StaticRegistry([DeterministicPipeline(delay_s=0.2)])
    settings = make_settings(max_in_flight=2, worker_threads=2)
    with start_service(settings, registry) as running:
        config = ScenarioConfig(
            name="overload", kind="overload", protocol=protocol, rate=40.0, duration_s=2.0,
            warmup_s=0.5, num_points=2000, timeout_s=5.0,
            budget={**OVERLOAD_BUDGET, "shed_p99_ms": 1000},
        )  # fmt: skip
        result = _run(config, running)
    run = result.steps[0].result
    assert result.verdict.passed, (result.verdict.failures, run.statuses())
    assert run.count("timeout") == 0 and run.count("error") == 0
    assert run.count("shed") > run.scheduled / 2
    shed_status = "503:overloaded" if protocol == "rest" else "RESOURCE_EXHAUSTED:overloaded"
    assert run.statuses()[shed_status] == run.count("shed")
    # bounds relative to the 5 s client timeout (loose because CI machines are loaded): sheds
    # are answered at once and admitted requests never queue long
    assert run.shed_latency.percentile_ms(99) < 1000.0
    assert run.latency.percentile_ms(99) < 3000.0


def test_a_server_that_queues_instead_of_shedding_fails_the_overload_budget() -> None:
    """The negative control: admission limit far above capacity, so requests queue for the
    one worker thread until the clients' 1 s deadline passes: timeouts, not sheds."""
    registry = StaticRegistry([DeterministicPipeline(delay_s=0.2)])
    settings = make_settings(max_in_flight=500, worker_threads=1, grpc_port=None)
    with start_service(settings, registry) as running:
        config = ScenarioConfig(
            name="overload", kind="overload", rate=40.0, duration_s=2.0, warmup_s=0.0,
            num_points=2000, timeout_s=1.0, budget=OVERLOAD_BUDGET,
        )  # fmt: skip
        result = _run(config, running)
    run = result.steps[0].result
    assert not result.verdict.passed
    assert run.count("timeout") > 20 and run.count("shed") == 0
    assert any(f.startswith("timeout rate") for f in result.verdict.failures)


def test_slow_real_server_shows_growing_latency() -> None:
    """One worker thread, 0.1 s per request (10/s), offered 20/s for 2 s: the server queues
    and latency from the scheduled time grows by ~50 ms per request; it is not hidden."""
    registry = StaticRegistry([DeterministicPipeline(delay_s=0.1)])
    settings = make_settings(max_in_flight=200, worker_threads=1, grpc_port=None)
    with start_service(settings, registry) as running:
        config = ScenarioConfig(
            name="steady", kind="steady", rate=20.0, duration_s=2.0, warmup_s=0.0,
            num_points=2000, timeout_s=10.0,
        )  # fmt: skip
        result = _run(config, running)
    run = result.steps[0].result
    latencies = [r.latency_s for r in run.records]
    assert run.count("ok") == 40
    assert latencies[0] < 0.5
    assert latencies[-1] > 1.5  # ~2.1 s: 40 × 0.1 s of work minus the 1.95 s schedule
    assert sum(latencies[-10:]) / 10 > sum(latencies[:10]) / 10 + 1.0
    # the queue is the server's, not the generator's: a closed-loop client's lag would be
    # the whole ~2 s of growth. The bound is relative because the server shares this process
    # and CI machines are loaded (a fixed 250 ms bound once failed at 316 ms).
    assert run.lag.percentile_ms(99) < 0.5 * latencies[-1] * 1000.0


def test_sweep_then_relative_rates_and_a_soak_with_rss_from_metrics() -> None:
    """What ``record`` does, in seconds: a sweep, then scenarios whose rate is a factor of
    the sweep's sustained rate, and a soak reading RSS from ``/metrics`` (no pid given)."""
    registry = StaticRegistry([DeterministicPipeline(delay_s=0.01)])
    settings = make_settings(max_in_flight=8, grpc_port=None)
    common = {"warmup_s": 0.2, "duration_s": 1.0, "num_points": 500}
    sweep = ScenarioConfig(
        name="sweep", kind="sweep", rates=(5.0, 10.0), budget={"p99_ms": 1000.0}, **common
    )
    past = ScenarioConfig(name="past", kind="overload", rate=99.0, rate_factor=1.5, **common)
    soak = ScenarioConfig(
        name="soak", kind="soak", rate=99.0, rate_factor=0.5, rss_every_s=0.2,
        budget={"max_rss_growth_mb": 1000.0, "max_error_rate": 0.0}, **common,
    )  # fmt: skip
    session = Session()
    with start_service(settings, registry) as running:
        endpoints = _endpoints(running)

        async def run_all() -> None:
            for config in (sweep, past, soak):
                await run_scenario(config, endpoints, session)

        asyncio.run(run_all())
    swept, past_result, soaked = session.results
    assert swept.sustained_rate == 10.0 and len(swept.steps) == 2
    assert past_result.config.rate == 15.0 and "1.5 × the sweep" in past_result.notes[0]
    assert soaked.config.rate == 5.0 and soaked.verdict.passed, soaked.verdict.failures
    assert len(soaked.rss_samples) >= 3 and soaked.rss_growth_mb is not None


def test_relative_rate_falls_back_without_a_sustained_sweep() -> None:
    from loadtests.scenarios import _resolve_rate

    config = ScenarioConfig(name="soak", kind="soak", rate=2.0, rate_factor=0.7)
    resolved, notes = _resolve_rate(config, Session(sustained_rate=None))
    assert resolved.rate == 2.0 and "no sweep" in notes[0]
    resolved, notes = _resolve_rate(config, Session(sustained_rate=10.0))
    assert resolved.rate == pytest.approx(7.0)
