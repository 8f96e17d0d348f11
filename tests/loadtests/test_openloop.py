"""The open-loop scheduler: keeps its schedule, counts latency from the scheduled time, stays
bounded. Fake sends here; a real slow server in test_real_server.py."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from loadtests.openloop import burst_schedule, run_open_loop, steady_schedule
from loadtests.targets import Outcome

OK = Outcome("ok", "200")


def test_steady_and_burst_schedules() -> None:
    assert steady_schedule(10.0, 2.0).tolist() == pytest.approx([i / 10 for i in range(20)])
    poisson = steady_schedule(200.0, 5.0, poisson=True, seed=1)
    assert len(poisson) == pytest.approx(1000, rel=0.1)
    assert np.all(np.diff(poisson) >= 0) and poisson[-1] < 5.0
    burst = burst_schedule(1.0, 4.0, burst_size=5, burst_every_s=2.0)
    assert len(burst) == 4 + 5
    assert np.count_nonzero(burst == 2.0) == 6  # the steady send at 2 s plus the burst
    with pytest.raises(ValueError):
        steady_schedule(0.0, 1.0)


def test_fast_server_sends_on_schedule() -> None:
    async def send(index: int) -> Outcome:
        return OK

    offsets = steady_schedule(50.0, 1.0)
    started = time.monotonic()
    result = asyncio.run(run_open_loop(send, offsets, max_in_flight=8, timeout_s=1.0))
    elapsed = time.monotonic() - started
    assert result.scheduled == 50 and result.count("ok") == 50
    assert 0.95 <= elapsed < 3.0  # the schedule, not the server, set the pace (loose: loaded CI)
    assert result.lag.percentile_ms(99) < 250.0
    assert [r.index for r in result.records] == list(range(50))


def test_slow_server_latency_grows_from_the_scheduled_time() -> None:
    """One request at a time, 50 ms each, offered 40/s (twice capacity): request k finishes
    at about 50 ms·(k+1) but was scheduled at 25 ms·k, so its latency is ~25 ms·k + 50 ms.
    A closed-loop client would report a flat 50 ms; this one must show the queue."""
    lock = asyncio.Lock()

    async def send(index: int) -> Outcome:
        async with lock:
            await asyncio.sleep(0.05)
        return OK

    offsets = steady_schedule(40.0, 1.0)
    result = asyncio.run(run_open_loop(send, offsets, max_in_flight=64, timeout_s=5.0))
    latencies = np.array([r.latency_s for r in result.records])
    assert result.count("ok") == 40
    assert latencies[0] < 0.3
    assert latencies[-1] > 0.9  # ~1.03 s
    assert np.all(np.diff(latencies[5:]) > 0.0)  # monotone growth once queued
    slope = np.polyfit(np.arange(len(latencies)), latencies, 1)[0]
    assert slope == pytest.approx(0.025, rel=0.5)  # a loaded machine's sleeps run long
    assert result.latency.percentile_ms(99) > 900.0
    # the generator itself kept the schedule: the queue (~1 s) is the server's
    assert result.lag.percentile_ms(99) < 250.0


def test_in_flight_cap_is_respected_and_its_wait_is_counted() -> None:
    active = 0
    peak = 0

    async def send(index: int) -> Outcome:
        nonlocal active, peak
        active += 1
        peak = max(peak, active)
        await asyncio.sleep(0.2)
        active -= 1
        return OK

    offsets = steady_schedule(50.0, 0.4)  # 20 requests, cap 2: ~2 s of work
    result = asyncio.run(run_open_loop(send, offsets, max_in_flight=2, timeout_s=5.0))
    assert peak == 2 and result.max_in_flight_seen == 2
    assert result.count("ok") == 20
    last = result.records[-1]
    assert last.lag_s > 1.0  # waited for a slot ...
    assert last.latency_s > last.lag_s + 0.19  # ... and the wait is part of its latency


def test_run_stops_by_itself_with_timeouts_and_unsent() -> None:
    async def send(index: int) -> Outcome:
        await asyncio.sleep(100.0)  # a server that never answers
        return OK

    offsets = steady_schedule(20.0, 0.5)  # 10 requests in 0.45 s
    started = time.monotonic()
    result = asyncio.run(run_open_loop(send, offsets, max_in_flight=2, timeout_s=0.2, grace_s=0.3))
    assert time.monotonic() - started < 3.0  # not the 100 s the server would take
    assert result.scheduled == 10 and result.count("ok") == 0
    assert result.count("unsent") >= 1
    assert result.count("timeout") >= 6
    assert result.count("timeout") + result.count("unsent") == 10
    assert result.rate_of("error", "timeout", "unsent") == 1.0


def test_warmup_is_sent_but_not_measured_and_send_errors_are_errors() -> None:
    sent: list[int] = []

    async def send(index: int) -> Outcome:
        sent.append(index)
        if index % 2:
            raise ConnectionResetError("boom")
        return OK

    offsets = steady_schedule(40.0, 1.0)
    result = asyncio.run(
        run_open_loop(send, offsets, max_in_flight=4, timeout_s=1.0, warmup_s=0.5, window_s=0.5)
    )
    assert len(sent) == 40 and result.warmup_requests == 20 and result.scheduled == 20
    assert result.count("ok") == 10 and result.count("error") == 10
    assert result.statuses() == {"200": 10, "ConnectionResetError": 10}
    assert result.offered_rps == pytest.approx(40.0)
    assert result.throughput_rps == pytest.approx(20.0)
