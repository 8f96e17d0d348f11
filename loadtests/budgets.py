"""Scenario settings and latency budgets from a TOML file, and the pass/fail verdict.

File layout (``loadtests/budgets.toml``, ``loadtests/budgets_control_loop.toml``)::

    [defaults]                 # every scenario's settings unless it overrides them
    num_points = 20000
    num_samples = 100
    ...
    [scenarios.steady]         # run in file order by `python -m loadtests standard`
    kind = "steady"            # steady | burst | large | mixed | overload | sweep | soak
    protocol = "rest"          # rest | grpc
    rate = 4.0
    duration_s = 15
    [scenarios.steady.budget]  # every key optional
    p99_ms = 600
    max_error_rate = 0.01

Budget keys (a missing key is not checked):

- ``p50_ms``, ``p90_ms``, ``p95_ms``, ``p99_ms``, ``p999_ms`` (99.9 %): latency
  percentiles of successful requests [ms];
- ``max_error_rate``: (errors + timeouts + unsent) / scheduled; sheds are not errors;
- ``max_timeout_rate``: timeouts / scheduled;
- ``max_shed_rate``: sheds / scheduled (0 for a steady rate the server should sustain);
- ``min_shed_rate``: sheds / scheduled (overload: proves the run really was past capacity);
- ``shed_p99_ms``: 99th percentile of the time to a shed (shedding must be quick; not
  checked when nothing was shed);
- ``min_throughput``: successful requests per second over offered, e.g. 0.95;
- ``min_sustained_rate``: sweep: the highest sustained rate must reach this [req/s];
- ``max_rss_growth_mb``: soak: server RSS growth over the window [MB].

A sweep step is *sustained* when it meets the sweep's latency, error and shed budgets;
``min_sustained_rate`` then judges the sweep. Overload and soak scenarios may give their
rate relative to the last sweep in the same session (``rate_factor``), falling back to
``rate`` when no sweep ran or none sustained.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from loadtests.openloop import RunResult

KINDS = ("steady", "burst", "large", "mixed", "overload", "sweep", "soak")
PROTOCOLS = ("rest", "grpc")
LATENCY_KEYS = {"p50_ms": 50.0, "p90_ms": 90.0, "p95_ms": 95.0, "p99_ms": 99.0, "p999_ms": 99.9}
BUDGET_KEYS = frozenset(
    {
        *LATENCY_KEYS,
        "max_error_rate",
        "max_timeout_rate",
        "max_shed_rate",
        "min_shed_rate",
        "shed_p99_ms",
        "min_throughput",
        "min_sustained_rate",
        "max_rss_growth_mb",
    }
)
HERE = Path(__file__).resolve().parent
DEFAULT_BUDGETS = HERE / "budgets.toml"
CONTROL_LOOP_BUDGETS = HERE / "budgets_control_loop.toml"


@dataclass(frozen=True)
class ScenarioConfig:
    """One scenario's settings (defaults, overridden by its table, then by CLI flags).

    Attributes:
        name: Table name, e.g. ``steady-grpc``.
        kind: What it does (``KINDS``; loadtests/README.md).
        protocol: ``rest`` or ``grpc``.
        rate: Offered requests per second (steady part, for bursts).
        duration_s: Measured window [s] (per step for a sweep).
        warmup_s: Time at the same rate before the window, not measured [s].
        num_points: Points per cloud.
        num_samples: Grasps sampled per request (``num_samples``).
        top_k: Grasps returned.
        max_in_flight: Client cap on concurrent requests.
        timeout_s: Client deadline per request [s].
        poisson: Exponential inter-arrival gaps instead of a fixed interval.
        evaluate_fraction: Share of evaluate requests (mixed).
        burst_size: Requests sent at once per burst.
        burst_every_s: Period of the bursts [s].
        rates: Sweep steps [req/s], in order.
        stop_after_failures: A sweep stops after this many consecutive unsustained steps.
        rate_factor: Rate relative to the last sweep's highest sustained rate (0 = absolute).
        rss_every_s: Soak: period of the server RSS samples [s].
        budget: Budget keys -> limits.
    """

    name: str
    kind: str = "steady"
    protocol: str = "rest"
    rate: float = 5.0
    duration_s: float = 15.0
    warmup_s: float = 2.0
    num_points: int = 20_000
    num_samples: int = 100
    top_k: int = 20
    max_in_flight: int = 64
    timeout_s: float = 10.0
    poisson: bool = False
    evaluate_fraction: float = 0.0
    burst_size: int = 10
    burst_every_s: float = 5.0
    rates: tuple[float, ...] = ()
    stop_after_failures: int = 2
    rate_factor: float = 0.0
    rss_every_s: float = 5.0
    budget: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"{self.name}: kind {self.kind!r} is not one of {KINDS}")
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"{self.name}: protocol {self.protocol!r} is not one of {PROTOCOLS}")
        if self.rate <= 0 or self.duration_s <= 0 or self.warmup_s < 0:
            raise ValueError(f"{self.name}: rate and duration_s must be positive")
        if not 0.0 <= self.evaluate_fraction <= 1.0:
            raise ValueError(f"{self.name}: evaluate_fraction must be in [0, 1]")
        if self.kind == "sweep" and not self.rates:
            raise ValueError(f"{self.name}: a sweep needs rates")
        unknown = set(self.budget) - BUDGET_KEYS
        if unknown:
            raise ValueError(f"{self.name}: unknown budget keys {sorted(unknown)}")

    def with_overrides(self, **overrides: Any) -> ScenarioConfig:
        """A copy with every non-None override applied."""
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})


_FIELDS = {f.name for f in fields(ScenarioConfig)} - {"name", "budget"}


def _settings(table: dict[str, Any], where: str) -> dict[str, Any]:
    unknown = set(table) - _FIELDS - {"budget", "description"}
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}")
    out = {k: v for k, v in table.items() if k in _FIELDS}
    if "rates" in out:
        out["rates"] = tuple(float(r) for r in out["rates"])
    return out


@dataclass(frozen=True)
class BudgetFile:
    """A parsed budgets file: scenarios in file order."""

    path: Path
    scenarios: dict[str, ScenarioConfig]
    descriptions: dict[str, str]
    defaults: dict[str, Any]

    def scenario(self, name: str) -> ScenarioConfig:
        """The named scenario; a bare kind (e.g. ``soak``) not in the file gets the defaults."""
        if name in self.scenarios:
            return self.scenarios[name]
        if name in KINDS:
            return ScenarioConfig(name=name, **{**self.defaults, "kind": name})
        raise KeyError(f"{name!r}: not a scenario of {self.path} ({', '.join(self.scenarios)})")


def load_budgets(path: Path = DEFAULT_BUDGETS) -> BudgetFile:
    """Parse a budgets TOML file (module docstring); fails on unknown keys."""
    data = tomllib.loads(Path(path).read_text())
    defaults = _settings(data.get("defaults", {}), f"{path} [defaults]")
    scenarios: dict[str, ScenarioConfig] = {}
    descriptions: dict[str, str] = {}
    for name, table in data.get("scenarios", {}).items():
        settings = {**defaults, **_settings(table, f"{path} [scenarios.{name}]")}
        settings.setdefault("kind", name if name in KINDS else "steady")
        budget = {str(k): float(v) for k, v in table.get("budget", {}).items()}
        scenarios[name] = ScenarioConfig(name=name, budget=budget, **settings)
        descriptions[name] = str(table.get("description", ""))
    return BudgetFile(
        path=Path(path), scenarios=scenarios, descriptions=descriptions, defaults=defaults
    )


@dataclass(frozen=True)
class Verdict:
    """Pass/fail of one scenario (or sweep step) with the reason for every failed check."""

    passed: bool
    failures: tuple[str, ...] = ()
    checks: tuple[str, ...] = ()

    @classmethod
    def combine(cls, *verdicts: Verdict) -> Verdict:
        """All must pass."""
        return cls(
            passed=all(v.passed for v in verdicts),
            failures=tuple(f for v in verdicts for f in v.failures),
            checks=tuple(c for v in verdicts for c in v.checks),
        )


class _Checker:
    def __init__(self) -> None:
        self.failures: list[str] = []
        self.checks: list[str] = []

    def at_most(self, label: str, value: float, limit: float, unit: str = "") -> None:
        ok = not math.isnan(value) and value <= limit
        text = f"{label} {_fmt(value)}{unit} ≤ {_fmt(limit)}{unit}"
        self.checks.append(text)
        if not ok:
            self.failures.append(f"{label} {_fmt(value)}{unit} > {_fmt(limit)}{unit}")

    def at_least(self, label: str, value: float, limit: float, unit: str = "") -> None:
        ok = not math.isnan(value) and value >= limit
        text = f"{label} {_fmt(value)}{unit} ≥ {_fmt(limit)}{unit}"
        self.checks.append(text)
        if not ok:
            self.failures.append(f"{label} {_fmt(value)}{unit} < {_fmt(limit)}{unit}")

    def verdict(self) -> Verdict:
        return Verdict(not self.failures, tuple(self.failures), tuple(self.checks))


def _fmt(value: float) -> str:
    if math.isnan(value):
        return "n/a"
    return f"{value:.4g}"


def judge_run(result: RunResult, budget: dict[str, float]) -> Verdict:
    """Check one open-loop run against the latency, error, shed and throughput budgets.

    A run with no successful request fails any latency budget (its percentiles are n/a).
    """
    check = _Checker()
    if result.scheduled == 0:
        return Verdict(False, ("no request was measured",))
    for key, percentile in LATENCY_KEYS.items():
        if key in budget:
            check.at_most(f"p{percentile:g}", result.latency.percentile_ms(percentile), budget[key])
    if "max_error_rate" in budget:
        value = result.rate_of("error", "timeout", "unsent")
        check.at_most("error rate", value, budget["max_error_rate"])
    if "max_timeout_rate" in budget:
        check.at_most("timeout rate", result.rate_of("timeout"), budget["max_timeout_rate"])
    if "max_shed_rate" in budget:
        check.at_most("shed rate", result.rate_of("shed"), budget["max_shed_rate"])
    if "min_shed_rate" in budget:
        check.at_least("shed rate", result.rate_of("shed"), budget["min_shed_rate"])
    if "shed_p99_ms" in budget:
        if result.shed_latency.count:
            shed_p99 = result.shed_latency.percentile_ms(99.0)
            check.at_most("shed p99", shed_p99, budget["shed_p99_ms"])
        else:  # nothing was shed: nothing to time (min_shed_rate asks for sheds)
            check.checks.append("shed p99 n/a (no sheds)")
    if "min_throughput" in budget:
        ratio = result.throughput_rps / result.offered_rps if result.offered_rps else 0.0
        check.at_least("throughput/offered", ratio, budget["min_throughput"])
    return check.verdict()


def sustained_rate(steps: list[tuple[float, Verdict]]) -> float | None:
    """The highest step rate whose verdict passed, or None."""
    passed = [rate for rate, verdict in steps if verdict.passed]
    return max(passed) if passed else None


def judge_sweep(
    steps: list[tuple[float, Verdict]], budget: dict[str, float]
) -> tuple[float | None, Verdict]:
    """The sweep's highest sustained rate and its verdict (``min_sustained_rate``)."""
    best = sustained_rate(steps)
    check = _Checker()
    if "min_sustained_rate" in budget:
        value = math.nan if best is None else best
        check.at_least("sustained rate", value, budget["min_sustained_rate"], " req/s")
    elif best is None:
        check.failures.append("no step sustained its budget")
    return best, check.verdict()


def judge_rss(growth_mb: float | None, budget: dict[str, float]) -> Verdict:
    """Check a soak's server RSS growth; unknown growth fails a growth budget."""
    check = _Checker()
    if "max_rss_growth_mb" in budget:
        value = math.nan if growth_mb is None else growth_mb
        check.at_most("RSS growth", value, budget["max_rss_growth_mb"], " MB")
    return check.verdict()
