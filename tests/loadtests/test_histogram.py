"""The HDR latency histogram against numpy order statistics on known data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from loadtests.histogram import HIGHEST_US, PERCENTILES, LatencyHistogram


def _filled(values_s: np.ndarray) -> LatencyHistogram:
    hist = LatencyHistogram()
    for value in values_s:
        hist.record(float(value))
    return hist


def _order_statistic(values_s: np.ndarray, percentile: float) -> float:
    """HdrHistogram's definition: the value at rank max(1, round(p·N/100)), in ms."""
    ordered = np.sort(values_s)
    rank = max(1, int(percentile * len(ordered) / 100 + 0.5))
    return float(ordered[rank - 1]) * 1000.0


@pytest.mark.parametrize("percentile", PERCENTILES)
def test_percentiles_match_numpy_on_lognormal_latencies(percentile: float) -> None:
    rng = np.random.default_rng(1)
    values = rng.lognormal(mean=np.log(0.05), sigma=0.8, size=20_000)  # ~50 ms, long tail
    hist = _filled(values)
    got = hist.percentile_ms(percentile)
    exact = _order_statistic(values, percentile)
    # 3 significant digits: within 0.1 % (plus the 1 µs unit)
    assert got == pytest.approx(exact, rel=1e-3, abs=1e-3)
    interpolated = float(np.percentile(values, percentile)) * 1000.0
    assert got == pytest.approx(interpolated, rel=5e-3)


def test_percentiles_of_uniform_integers_are_exact_to_precision() -> None:
    values = np.arange(1, 1001) / 1000.0  # 1 .. 1000 ms
    hist = _filled(values)
    assert hist.count == 1000
    assert hist.percentile_ms(50) == pytest.approx(500.0, rel=1e-3)
    assert hist.percentile_ms(99) == pytest.approx(990.0, rel=1e-3)
    assert hist.percentile_ms(99.9) == pytest.approx(999.0, rel=1e-3)
    assert hist.percentile_ms(100) == pytest.approx(1000.0, rel=1e-3)
    assert hist.min_ms == pytest.approx(1.0, rel=1e-3)
    assert hist.mean_ms == pytest.approx(500.5, rel=1e-3)


def test_a_single_slow_request_shows_in_the_tail_not_the_median() -> None:
    values = np.full(999, 0.010)
    hist = _filled(np.append(values, 2.0))
    assert hist.percentile_ms(50) == pytest.approx(10.0, rel=1e-3)
    assert hist.percentile_ms(99.9) == pytest.approx(10.0, rel=1e-3)
    assert hist.max_ms == pytest.approx(2000.0, rel=1e-3)


def test_merge_equals_recording_everything_in_one() -> None:
    rng = np.random.default_rng(2)
    a, b = rng.exponential(0.02, 3000), rng.exponential(0.2, 1000)
    merged = _filled(a)
    merged.merge(_filled(b))
    together = _filled(np.concatenate([a, b]))
    assert merged.count == 4000
    for p in PERCENTILES:
        assert merged.percentile_ms(p) == together.percentile_ms(p)


def test_encode_decode_round_trip() -> None:
    hist = _filled(np.random.default_rng(3).exponential(0.05, 500))
    copy = LatencyHistogram.decode(hist.encode())
    assert copy.count == 500
    assert copy.summary() == hist.summary()
    assert LatencyHistogram.decode("").count == 0


def test_empty_histogram_gives_nan_and_bad_percentiles_raise() -> None:
    hist = LatencyHistogram()
    assert hist.count == 0 and math.isnan(hist.percentile_ms(99)) and math.isnan(hist.max_ms)
    with pytest.raises(ValueError):
        hist.percentile_ms(101)


def test_out_of_range_values_are_clamped_and_counted() -> None:
    hist = LatencyHistogram()
    hist.record(0.0)
    hist.record(HIGHEST_US / 1e6 * 10)
    assert hist.count == 2 and hist.clamped == 2
    assert hist.min_ms == pytest.approx(0.001)
