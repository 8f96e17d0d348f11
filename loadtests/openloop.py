"""The open-loop, clock-scheduled load generator (serving conventions section 10).

Requests are sent at times fixed in advance by a schedule (offsets in seconds from the
start), whatever the server does: a slow answer never delays the next send, so the offered
load stays what was asked for. Every latency is measured **from the scheduled send time**,
not from the moment the request actually left, so any delay the generator itself adds (its
event loop running late, or the in-flight cap being reached) is counted in the latency
instead of being hidden. A closed-loop generator, which waits for each answer, would lower
its rate exactly when the server slows and report the tail as if nothing happened
("coordinated omission", wrk2's README; k6's open vs closed model docs).

Every run is bounded:

- ``max_in_flight`` caps concurrent requests; a scheduled request that finds the cap reached
  waits for a slot (and the wait counts in its latency);
- each request has a client deadline (``timeout_s``);
- the whole run ends at the last scheduled time plus ``grace_s``: requests not yet sent are
  counted as ``unsent``, requests still running are cancelled and counted as timeouts.
"""

from __future__ import annotations

import asyncio
import math
from collections import Counter
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from loadtests.histogram import LatencyHistogram
from loadtests.targets import Outcome

Send = Callable[[int], Awaitable[Outcome]]
"""Sends request number ``i`` and classifies its answer."""

START_DELAY_S = 0.05
"""Time between building the schedule and its first send (lets the loop settle)."""


def steady_schedule(
    rate: float, duration_s: float, *, poisson: bool = False, seed: int = 0
) -> np.ndarray:
    """Send offsets [s] at ``rate`` per second for ``duration_s``.

    Arguments:
        rate: Requests per second (> 0).
        duration_s: Length of the schedule [s] (> 0).
        poisson: Exponential gaps (a Poisson process of the same mean rate) instead of a
            fixed interval.
        seed: Seed of the Poisson gaps.

    >>> steady_schedule(4.0, 1.0).tolist()
    [0.0, 0.25, 0.5, 0.75]
    """
    if rate <= 0 or duration_s <= 0:
        raise ValueError(f"rate ({rate}) and duration ({duration_s}) must be positive")
    count = max(1, math.floor(rate * duration_s + 1e-9))
    if not poisson:
        return np.arange(count, dtype=np.float64) / rate
    gaps = np.random.default_rng(seed).exponential(1.0 / rate, size=4 * count + 16)
    offsets = np.concatenate([[0.0], np.cumsum(gaps)])
    return offsets[offsets < duration_s]


def burst_schedule(
    base_rate: float, duration_s: float, *, burst_size: int, burst_every_s: float
) -> np.ndarray:
    """A steady ``base_rate`` plus ``burst_size`` simultaneous requests every ``burst_every_s``.

    The first burst comes one period after the start, so a warm-up before it is steady.

    >>> burst_schedule(2.0, 2.0, burst_size=3, burst_every_s=1.0).tolist()
    [0.0, 0.5, 1.0, 1.0, 1.0, 1.0, 1.5]
    """
    if burst_size < 1 or burst_every_s <= 0:
        raise ValueError("burst_size must be ≥ 1 and burst_every_s positive")
    base = steady_schedule(base_rate, duration_s)
    bursts = np.arange(burst_every_s, duration_s, burst_every_s)
    return np.sort(np.concatenate([base, np.repeat(bursts, burst_size)]), kind="stable")


@dataclass(frozen=True)
class Record:
    """One scheduled request.

    Attributes:
        index: Position in the schedule.
        scheduled_s: Scheduled send time, from the run's start [s].
        latency_s: Completion minus *scheduled* time [s] (NaN for unsent requests).
        lag_s: Actual minus scheduled send time [s] (the generator's own delay, including a
            wait for a slot under the in-flight cap; NaN for unsent requests).
        outcome: How it ended; ``unsent`` requests have kind ``error``, status ``unsent``.
    """

    index: int
    scheduled_s: float
    latency_s: float
    lag_s: float
    outcome: Outcome


@dataclass
class RunResult:
    """The measured window of one open-loop run (warm-up excluded).

    Attributes:
        window_s: Length of the measured part of the schedule [s].
        records: Every measured request, in schedule order.
        latency: Latencies of ``ok`` requests.
        shed_latency: Latencies of sheds (how quickly the server said no).
        lag: Send lag of every sent request.
        warmup_requests: Requests scheduled in the warm-up (sent, not counted).
        max_in_flight_seen: Largest number of concurrent requests.
        elapsed_s: Wall time of the whole run, warm-up and drain included [s].
    """

    window_s: float
    records: list[Record] = field(default_factory=list)
    latency: LatencyHistogram = field(default_factory=LatencyHistogram)
    shed_latency: LatencyHistogram = field(default_factory=LatencyHistogram)
    lag: LatencyHistogram = field(default_factory=LatencyHistogram)
    warmup_requests: int = 0
    max_in_flight_seen: int = 0
    elapsed_s: float = 0.0

    def count(self, kind: str) -> int:
        """Measured requests of one outcome kind (``unsent`` counts the unsent errors)."""
        if kind == "unsent":
            return sum(r.outcome.status == "unsent" for r in self.records)
        if kind == "error":
            return sum(
                r.outcome.kind == "error" and r.outcome.status != "unsent" for r in self.records
            )
        return sum(r.outcome.kind == kind for r in self.records)

    @property
    def scheduled(self) -> int:
        """Measured requests scheduled."""
        return len(self.records)

    def rate_of(self, *kinds: str) -> float:
        """Fraction of scheduled requests whose kind is one of ``kinds``; 0 when empty."""
        if not self.records:
            return 0.0
        return sum(self.count(k) for k in kinds) / len(self.records)

    @property
    def offered_rps(self) -> float:
        """Scheduled requests per second of the measured window."""
        return self.scheduled / self.window_s if self.window_s > 0 else 0.0

    @property
    def throughput_rps(self) -> float:
        """Successful requests per second of the measured window."""
        return self.count("ok") / self.window_s if self.window_s > 0 else 0.0

    def statuses(self) -> dict[str, int]:
        """Count of every status label, e.g. ``{"200": 95, "503:overloaded": 5}``."""
        return dict(Counter(r.outcome.status for r in self.records))

    def summary(self) -> dict[str, Any]:
        """Counts, rates and latency percentiles, JSON-ready."""
        return {
            "window_s": self.window_s,
            "scheduled": self.scheduled,
            "ok": self.count("ok"),
            "shed": self.count("shed"),
            "errors": self.count("error"),
            "timeouts": self.count("timeout"),
            "unsent": self.count("unsent"),
            "offered_rps": self.offered_rps,
            "throughput_rps": self.throughput_rps,
            "error_rate": self.rate_of("error", "timeout", "unsent"),
            "shed_rate": self.rate_of("shed"),
            "timeout_rate": self.rate_of("timeout"),
            "latency_ms": self.latency.summary(),
            "shed_latency_ms": self.shed_latency.summary(),
            "lag_ms": self.lag.summary(),
            "statuses": self.statuses(),
            "warmup_requests": self.warmup_requests,
            "max_in_flight_seen": self.max_in_flight_seen,
            "elapsed_s": self.elapsed_s,
        }


async def run_open_loop(
    send: Send,
    offsets: np.ndarray,
    *,
    max_in_flight: int,
    timeout_s: float,
    warmup_s: float = 0.0,
    grace_s: float | None = None,
    window_s: float | None = None,
) -> RunResult:
    """Send request ``i`` at ``offsets[i]`` seconds after the start, whatever the answers.

    Arguments:
        send: Sends request ``i`` and returns its :class:`~loadtests.targets.Outcome`.
        offsets: Non-decreasing send offsets [s] (warm-up included).
        max_in_flight: Cap on concurrent requests (≥ 1).
        timeout_s: Client deadline per request [s], from its actual send.
        warmup_s: Requests scheduled before this offset are sent but not measured.
        grace_s: Time after the last scheduled send before the run is cut off [s];
            None = ``timeout_s + 1``.
        window_s: Length of the measured window [s] for the rates; None = from ``warmup_s``
            to the last offset plus one mean interval.

    Returns:
        The measured window (:class:`RunResult`).
    """
    if max_in_flight < 1:
        raise ValueError(f"max_in_flight: {max_in_flight} must be at least 1")
    offsets = np.asarray(offsets, dtype=np.float64)
    if len(offsets) and np.any(np.diff(offsets) < 0):
        raise ValueError("offsets: must be non-decreasing")
    grace = timeout_s + 1.0 if grace_s is None else grace_s
    loop = asyncio.get_running_loop()
    slots = asyncio.Semaphore(max_in_flight)
    start = loop.time() + START_DELAY_S
    last = float(offsets[-1]) if len(offsets) else 0.0
    hard_deadline = start + last + grace
    records: dict[int, Record] = {}
    tasks: dict[int, asyncio.Task[None]] = {}
    sent_at: dict[int, float] = {}
    in_flight = 0
    max_seen = 0

    async def one(index: int, scheduled: float) -> None:
        nonlocal in_flight, max_seen
        in_flight += 1
        max_seen = max(max_seen, in_flight)
        sent = loop.time()
        sent_at[index] = sent
        try:
            outcome = await asyncio.wait_for(send(index), timeout_s)
        except TimeoutError:
            outcome = Outcome("timeout", "client-deadline")
        except Exception as error:  # a broken target must not stop the run
            outcome = Outcome("error", type(error).__name__)
        finally:
            in_flight -= 1
            slots.release()
        records[index] = Record(
            index, scheduled - start, loop.time() - scheduled, sent - scheduled, outcome
        )

    unsent_from = len(offsets)
    for index, offset in enumerate(offsets):
        scheduled = start + float(offset)
        delay = scheduled - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        remaining = hard_deadline - loop.time()
        try:
            if remaining <= 0:
                raise TimeoutError
            await asyncio.wait_for(slots.acquire(), remaining)
        except TimeoutError:
            unsent_from = index
            break
        tasks[index] = asyncio.create_task(one(index, scheduled))
    if tasks:
        _, pending = await asyncio.wait(
            tasks.values(), timeout=max(0.0, hard_deadline - loop.time())
        )
        for task in pending:
            task.cancel()
        await asyncio.gather(*pending, return_exceptions=True)
    cut = loop.time()
    for index in tasks:
        if index not in records:  # cancelled at the hard deadline
            scheduled = start + float(offsets[index])
            lag = sent_at.get(index, cut) - scheduled
            records[index] = Record(
                index, float(offsets[index]), cut - scheduled, lag, Outcome("timeout", "cut-off")
            )
    for index in range(unsent_from, len(offsets)):
        nan = math.nan
        records[index] = Record(index, float(offsets[index]), nan, nan, Outcome("error", "unsent"))
    measured = [records[i] for i in range(len(offsets)) if offsets[i] >= warmup_s]
    if window_s is None:
        span = last - warmup_s
        mean_gap = span / max(1, len(measured) - 1) if len(measured) > 1 else 0.0
        window_s = span + mean_gap
    result = RunResult(
        window_s=window_s,
        records=measured,
        warmup_requests=len(offsets) - len(measured),
        max_in_flight_seen=max_seen,
        elapsed_s=cut - start,
    )
    for record in measured:
        if math.isnan(record.latency_s):
            continue
        result.lag.record(max(0.0, record.lag_s))
        if record.outcome.kind == "ok":
            result.latency.record(record.latency_s)
        elif record.outcome.kind == "shed":
            result.shed_latency.record(record.latency_s)
    return result
