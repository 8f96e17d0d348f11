"""The scenarios: one open-loop schedule, payload and operation mix per kind.

========== ==========================================================================
steady     ``rate`` generate requests per second, fixed interval (or Poisson)
burst      steady ``rate`` plus ``burst_size`` simultaneous requests every ``burst_every_s``
large      steady, with large clouds (100,000 points in the budgets files)
mixed      steady, a seeded ``evaluate_fraction`` of the requests are evaluate calls on the
           100 grasps of one earlier generate (JSON body on REST)
overload   steady past capacity: the server must shed (503 / RESOURCE_EXHAUSTED) at once,
           not queue until clients time out
sweep      steady steps at increasing ``rates``; the highest step within the budget is the
           sustained rate; stops after ``stop_after_failures`` failing steps in a row
soak       steady for a long window while the server's RSS is sampled every
           ``rss_every_s``; reports the growth
========== ==========================================================================
"""

from __future__ import annotations

import asyncio
import statistics
from dataclasses import dataclass, field
from typing import Any

import httpx
import numpy as np

from loadtests.budgets import (
    ScenarioConfig,
    Verdict,
    judge_rss,
    judge_run,
    judge_sweep,
)
from loadtests.openloop import RunResult, burst_schedule, run_open_loop, steady_schedule
from loadtests.payloads import make_cloud
from loadtests.server import rss_bytes
from loadtests.targets import (
    GrpcTarget,
    Op,
    RestTarget,
    Target,
    Workload,
    check_loopback,
    grpc_host,
    url_host,
)

RSS_EDGE_SAMPLES = 3
"""Soak growth = median of the last samples minus median of the first ones (this many)."""


@dataclass(frozen=True)
class Endpoints:
    """Where the server is.

    Attributes:
        url: REST base URL.
        grpc_target: gRPC ``host:port`` (None = REST only).
        api_key: Bearer token, if the server wants one.
        server_pid: The server's pid on this machine (RSS from /proc), None = from /metrics.
        allow_remote: Permit non-loopback targets.
    """

    url: str
    grpc_target: str | None = None
    api_key: str | None = None
    server_pid: int | None = None
    allow_remote: bool = False

    def check(self) -> None:
        """Raise :class:`~loadtests.targets.LoopbackError` for a non-loopback target."""
        check_loopback(url_host(self.url), allow_remote=self.allow_remote)
        if self.grpc_target is not None:
            check_loopback(grpc_host(self.grpc_target), allow_remote=self.allow_remote)


@dataclass
class StepResult:
    """One open-loop run at one rate."""

    rate: float
    result: RunResult
    verdict: Verdict


@dataclass
class ScenarioResult:
    """A scenario's runs, verdict and extras.

    Attributes:
        config: The settings used (with the resolved rate).
        steps: One run, or one per sweep step.
        verdict: Pass/fail against the budget.
        sustained_rate: Sweep: highest rate within budget (None: none).
        rss_samples: Soak: (seconds from the start, RSS bytes).
        rss_growth_mb: Soak: growth over the window [MB] (None: not measurable).
        notes: Remarks for the report (rate resolution, missing samples).
    """

    config: ScenarioConfig
    steps: list[StepResult]
    verdict: Verdict
    sustained_rate: float | None = None
    rss_samples: list[tuple[float, int]] = field(default_factory=list)
    rss_growth_mb: float | None = None
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """JSON-ready results."""
        return {
            "name": self.config.name,
            "kind": self.config.kind,
            "protocol": self.config.protocol,
            "rate": self.config.rate,
            "num_points": self.config.num_points,
            "num_samples": self.config.num_samples,
            "budget": self.config.budget,
            "passed": self.verdict.passed,
            "failures": list(self.verdict.failures),
            "checks": list(self.verdict.checks),
            "sustained_rate": self.sustained_rate,
            "rss_samples": self.rss_samples,
            "rss_growth_mb": self.rss_growth_mb,
            "notes": self.notes,
            "steps": [
                {
                    "rate": s.rate,
                    "passed": s.verdict.passed,
                    "failures": list(s.verdict.failures),
                    **s.result.summary(),
                    "latency_hdr": s.result.latency.encode(),
                }
                for s in self.steps
            ],
        }


@dataclass
class Session:
    """State carried between the scenarios of one invocation (the last sweep's result)."""

    sustained_rate: float | None = None
    results: list[ScenarioResult] = field(default_factory=list)


def make_target(config: ScenarioConfig, endpoints: Endpoints) -> Target:
    """The REST or gRPC target for a scenario."""
    if config.protocol == "grpc":
        if endpoints.grpc_target is None:
            raise ValueError(f"{config.name}: gRPC scenario but no gRPC target")
        return GrpcTarget(
            endpoints.grpc_target, timeout_s=config.timeout_s, api_key=endpoints.api_key
        )
    return RestTarget(
        endpoints.url,
        timeout_s=config.timeout_s,
        max_connections=config.max_in_flight,
        api_key=endpoints.api_key,
    )


def schedule(config: ScenarioConfig, rate: float) -> np.ndarray:
    """Send offsets for the warm-up plus the window at ``rate``."""
    total = config.warmup_s + config.duration_s
    if config.kind == "burst":
        return burst_schedule(
            rate, total, burst_size=config.burst_size, burst_every_s=config.burst_every_s
        )
    return steady_schedule(rate, total, poisson=config.poisson, seed=int(rate * 1000))


def operations(config: ScenarioConfig, count: int) -> list[Op]:
    """Seeded generate / evaluate mix of ``count`` requests."""
    if config.evaluate_fraction <= 0:
        return ["generate"] * count
    draws = np.random.default_rng(7).random(count)
    return ["evaluate" if d < config.evaluate_fraction else "generate" for d in draws]


async def _one_run(config: ScenarioConfig, target: Target, rate: float) -> RunResult:
    offsets = schedule(config, rate)
    ops = operations(config, len(offsets))

    async def send(index: int) -> Any:
        return await target.call(ops[index])

    return await run_open_loop(
        send,
        offsets,
        max_in_flight=config.max_in_flight,
        timeout_s=config.timeout_s,
        warmup_s=config.warmup_s,
        window_s=config.duration_s,
    )


def _resolve_rate(config: ScenarioConfig, session: Session) -> tuple[ScenarioConfig, list[str]]:
    if config.rate_factor <= 0:
        return config, []
    if session.sustained_rate is None:
        note = (
            f"rate_factor {config.rate_factor:g} of a sweep's sustained rate, but no sweep "
            f"sustained one in this session: used the fixed rate {config.rate:g} req/s"
        )
        return config, [note]
    rate = round(config.rate_factor * session.sustained_rate, 3)
    note = (
        f"rate {rate:g} req/s = {config.rate_factor:g} × the sweep's sustained "
        f"{session.sustained_rate:g} req/s"
    )
    return config.with_overrides(rate=rate), [note]


async def run_scenario(
    config: ScenarioConfig, endpoints: Endpoints, session: Session | None = None
) -> ScenarioResult:
    """Run one scenario against the server and judge it against its budget."""
    endpoints.check()
    session = session if session is not None else Session()
    config, notes = _resolve_rate(config, session)
    workload = Workload(
        cloud=make_cloud(config.num_points, seed=0),
        num_samples=config.num_samples,
        top_k=min(config.top_k, config.num_samples),
    )
    target = make_target(config, endpoints)
    try:
        await target.prepare(workload, evaluate=config.evaluate_fraction > 0)
        if config.kind == "sweep":
            outcome = await _sweep(config, target)
            session.sustained_rate = outcome.sustained_rate
        elif config.kind == "soak":
            outcome = await _soak(config, target, endpoints)
        else:
            result = await _one_run(config, target, config.rate)
            verdict = judge_run(result, config.budget)
            outcome = ScenarioResult(config, [StepResult(config.rate, result, verdict)], verdict)
    finally:
        await target.aclose()
    outcome.notes[:0] = notes
    session.results.append(outcome)
    return outcome


async def _sweep(config: ScenarioConfig, target: Target) -> ScenarioResult:
    steps: list[StepResult] = []
    failures_in_a_row = 0
    for rate in config.rates:
        result = await _one_run(config, target, rate)
        verdict = judge_run(result, config.budget)
        steps.append(StepResult(rate, result, verdict))
        failures_in_a_row = 0 if verdict.passed else failures_in_a_row + 1
        if failures_in_a_row >= config.stop_after_failures:
            break
    best, verdict = judge_sweep([(s.rate, s.verdict) for s in steps], config.budget)
    notes = []
    if len(steps) < len(config.rates):
        notes.append(
            f"stopped after {config.stop_after_failures} failing steps in a row "
            f"({len(steps)} of {len(config.rates)} rates run)"
        )
    return ScenarioResult(config, steps, verdict, sustained_rate=best, notes=notes)


def rss_growth_mb(samples: list[tuple[float, int]], *, after_s: float = 0.0) -> float | None:
    """Median of the last few RSS samples minus the median of the first few [MB].

    Samples before ``after_s`` (the warm-up) are ignored; None with fewer than two samples.
    """
    values = [rss for t, rss in samples if t >= after_s]
    if len(values) < 2:
        return None
    edge = max(1, min(RSS_EDGE_SAMPLES, len(values) // 2))
    first = statistics.median(values[:edge])
    last = statistics.median(values[-edge:])
    return (last - first) / 1e6


async def _soak(config: ScenarioConfig, target: Target, endpoints: Endpoints) -> ScenarioResult:
    samples: list[tuple[float, int]] = []
    loop = asyncio.get_running_loop()
    started = loop.time()
    stop = asyncio.Event()
    async with httpx.AsyncClient(base_url=endpoints.url, timeout=5.0) as client:

        async def sample() -> None:
            while not stop.is_set():
                rss = await rss_bytes(
                    pid=endpoints.server_pid, client=client, api_key=endpoints.api_key
                )
                if rss is not None:
                    samples.append((loop.time() - started, rss))
                try:
                    await asyncio.wait_for(stop.wait(), config.rss_every_s)
                except TimeoutError:
                    pass

        sampler = asyncio.create_task(sample())
        try:
            result = await _one_run(config, target, config.rate)
        finally:
            stop.set()
            await sampler
        rss = await rss_bytes(pid=endpoints.server_pid, client=client, api_key=endpoints.api_key)
        if rss is not None:
            samples.append((loop.time() - started, rss))
    growth = rss_growth_mb(samples, after_s=config.warmup_s)
    run_verdict = judge_run(result, config.budget)
    verdict = Verdict.combine(run_verdict, judge_rss(growth, config.budget))
    notes = [] if samples else ["no RSS samples: pass --server-pid or expose /metrics"]
    return ScenarioResult(
        config,
        [StepResult(config.rate, result, run_verdict)],
        verdict,
        rss_samples=samples,
        rss_growth_mb=growth,
        notes=notes,
    )
