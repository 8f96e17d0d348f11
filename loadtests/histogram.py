"""Latency histograms: HdrHistogram (PyPI ``hdrhistogram``) in integer microseconds.

An HDR histogram keeps every recorded value to a fixed number of significant digits (3 here:
a reported percentile is within 0.1 % of the true order statistic) over a wide range in
constant memory, so a long soak costs the same as a short run and histograms from several
windows merge exactly. Percentiles follow HdrHistogram's definition: the smallest recorded
value (to the histogram's precision) at or below which ``p`` % of the values lie, i.e. the
"inverted CDF" order statistic, never an interpolation between two samples.
"""

from __future__ import annotations

import math
from typing import Any

from hdrh.histogram import HdrHistogram

LOWEST_US = 1
"""Smallest trackable latency [µs]; shorter values are recorded as 1 µs."""
HIGHEST_US = 3_600_000_000
"""Largest trackable latency [µs] (one hour); longer values are clamped to it."""
SIGNIFICANT_DIGITS = 3

PERCENTILES = (50.0, 90.0, 95.0, 99.0, 99.9)
"""The percentiles every report shows (serving conventions section 10)."""


class LatencyHistogram:
    """Latencies in seconds in, milliseconds out; 1 µs resolution, 3 significant digits.

    >>> h = LatencyHistogram()
    >>> for ms in (0.5, 1.0, 1.5, 2.0, 100.0):
    ...     h.record(ms / 1000)
    >>> h.count, h.percentile_ms(50), h.percentile_ms(100)
    (5, 1.5, 100.031)

    (100 ms lies in a bucket 64 µs wide: the maximum is reported as its bucket's top.)
    """

    def __init__(self) -> None:
        self._hist: Any = HdrHistogram(LOWEST_US, HIGHEST_US, SIGNIFICANT_DIGITS)
        self.clamped = 0
        """Values outside [1 µs, 1 h] that were clamped to the range."""

    def record(self, seconds: float) -> None:
        """Record one latency [s] (negative or NaN values are programmer errors)."""
        assert not math.isnan(seconds) and seconds >= 0.0, seconds
        micros = round(seconds * 1e6)
        if micros < LOWEST_US or micros > HIGHEST_US:
            self.clamped += 1
            micros = min(max(micros, LOWEST_US), HIGHEST_US)
        self._hist.record_value(micros)

    @property
    def count(self) -> int:
        """Number of recorded values."""
        return int(self._hist.get_total_count())

    def percentile_ms(self, percentile: float) -> float:
        """The ``percentile`` (0..100) latency [ms]; NaN when empty."""
        if not 0.0 <= percentile <= 100.0:
            raise ValueError(f"percentile: {percentile} is outside 0..100")
        if self.count == 0:
            return math.nan
        if percentile == 100.0:
            return self.max_ms
        return float(self._hist.get_value_at_percentile(percentile)) / 1000.0

    @property
    def max_ms(self) -> float:
        """Largest recorded latency [ms] (to the histogram's precision); NaN when empty."""
        if self.count == 0:
            return math.nan
        return float(self._hist.get_highest_equivalent_value(self._hist.get_max_value())) / 1000.0

    @property
    def min_ms(self) -> float:
        """Smallest recorded latency [ms]; NaN when empty."""
        if self.count == 0:
            return math.nan
        return float(self._hist.get_min_value()) / 1000.0

    @property
    def mean_ms(self) -> float:
        """Mean latency [ms]; NaN when empty."""
        if self.count == 0:
            return math.nan
        return float(self._hist.get_mean_value()) / 1000.0

    def merge(self, other: LatencyHistogram) -> None:
        """Add every value of ``other`` to this histogram."""
        if other.count:
            self._hist.add(other._hist)
        self.clamped += other.clamped

    def summary(self) -> dict[str, float]:
        """``count``, ``min``, ``mean``, ``max`` and ``p50`` … ``p99.9`` [ms]."""
        out: dict[str, float] = {
            "count": float(self.count),
            "min": self.min_ms,
            "mean": self.mean_ms,
            "max": self.max_ms,
        }
        for p in PERCENTILES:
            out[percentile_key(p)] = self.percentile_ms(p)
        return out

    def encode(self) -> str:
        """The histogram in HdrHistogram's compressed base64 form (empty string when empty)."""
        if self.count == 0:
            return ""
        encoded: bytes = self._hist.encode()
        return encoded.decode("ascii")

    @classmethod
    def decode(cls, text: str) -> LatencyHistogram:
        """The inverse of :meth:`encode`."""
        hist = cls()
        if text:
            hist._hist.decode_and_add(text.encode("ascii"))
        return hist


def percentile_key(percentile: float) -> str:
    """``50.0`` -> ``"p50"``, ``99.9`` -> ``"p99.9"``."""
    return f"p{percentile:g}"
