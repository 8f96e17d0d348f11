"""Budget files parse, and verdicts pass and fail for the right reasons."""

from __future__ import annotations

from pathlib import Path

import pytest

from loadtests.budgets import (
    CONTROL_LOOP_BUDGETS,
    DEFAULT_BUDGETS,
    Verdict,
    judge_rss,
    judge_run,
    judge_sweep,
    load_budgets,
)
from tests.loadtests.conftest import make_result


def test_shipped_budget_files_parse() -> None:
    standard = load_budgets(DEFAULT_BUDGETS)
    kinds = {c.kind for c in standard.scenarios.values()}
    assert kinds == {"steady", "burst", "large", "mixed", "overload", "sweep", "soak"}
    assert {c.protocol for c in standard.scenarios.values()} == {"rest", "grpc"}
    assert standard.scenarios["large"].num_points == 100_000
    assert standard.scenarios["steady"].num_points == 20_000
    assert standard.scenarios["steady"].num_samples == 100
    control = load_budgets(CONTROL_LOOP_BUDGETS)
    assert control.scenarios["sweep"].budget["p99_ms"] == 50
    assert control.scenarios["soak"].duration_s == 300
    assert control.scenarios["soak"].rate_factor == pytest.approx(0.7)
    assert control.scenarios["soak"].budget["p99_ms"] == 50
    # a bare kind that the file does not name gets the file's defaults
    assert control.scenario("burst").kind == "burst"
    assert control.scenario("burst").num_points == 20_000
    with pytest.raises(KeyError):
        control.scenario("nope")


def test_unknown_keys_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[scenarios.a]\nkind = "steady"\nrat = 3\n')
    with pytest.raises(ValueError, match="rat"):
        load_budgets(bad)
    bad.write_text('[scenarios.a]\nkind = "steady"\n[scenarios.a.budget]\np98_ms = 3\n')
    with pytest.raises(ValueError, match="p98_ms"):
        load_budgets(bad)
    bad.write_text('[scenarios.a]\nkind = "sweep"\n')
    with pytest.raises(ValueError, match="rates"):
        load_budgets(bad)


def _steady(latency_s: float = 0.02, n: int = 100) -> list[tuple[float, str]]:
    return [(latency_s, "ok")] * n


def test_run_within_budget_passes() -> None:
    result = make_result(_steady(), window_s=10.0)
    budget = {"p50_ms": 25, "p99_ms": 25, "max_error_rate": 0.0, "max_shed_rate": 0.0}
    verdict = judge_run(result, {**budget, "min_throughput": 0.95})
    assert verdict.passed and verdict.failures == ()
    assert len(verdict.checks) == 5


def test_a_slow_tail_fails_p99_but_not_p50() -> None:
    outcomes = _steady(0.02, 97) + [(0.5, "ok")] * 3
    verdict = judge_run(make_result(outcomes), {"p50_ms": 25, "p99_ms": 50})
    assert not verdict.passed
    assert len(verdict.failures) == 1 and verdict.failures[0].startswith("p99 ")


@pytest.mark.parametrize(
    ("outcomes", "budget", "failed"),
    [
        (_steady(n=98) + [(1.0, "timeout")] * 2, {"max_error_rate": 0.01}, "error rate"),
        (_steady(n=99) + [(0.0, "unsent")], {"max_error_rate": 0.0}, "error rate"),
        (_steady(n=99) + [(0.05, "error")], {"max_error_rate": 0.0}, "error rate"),
        (_steady(n=99) + [(1.0, "timeout")], {"max_timeout_rate": 0.0}, "timeout rate"),
        (_steady(n=95) + [(0.001, "shed")] * 5, {"max_shed_rate": 0.0}, "shed rate"),
        (_steady(n=100), {"min_shed_rate": 0.1}, "shed rate"),
        (_steady(n=50) + [(0.4, "shed")] * 50, {"shed_p99_ms": 100}, "shed p99"),
        (_steady(n=50), {"min_throughput": 0.95}, "throughput/offered"),
        ([(1.0, "timeout")] * 10, {"p99_ms": 50}, "p99"),
    ],
)
def test_each_budget_fails_for_its_own_reason(
    outcomes: list[tuple[float, str]], budget: dict[str, float], failed: str
) -> None:
    # 100 requests offered in 10 s; "min_throughput" case: 50 ok of 100 offered
    window = 10.0 if len(outcomes) == 100 else len(outcomes) / 10.0
    if failed == "throughput/offered":
        outcomes = outcomes + [(0.0, "unsent")] * 50
        window = 10.0
    verdict = judge_run(make_result(outcomes, window_s=window), budget)
    assert not verdict.passed
    assert verdict.failures and verdict.failures[0].startswith(failed), verdict.failures


def test_sheds_are_not_errors_and_overload_passes_when_it_sheds_quickly() -> None:
    outcomes = _steady(0.2, 30) + [(0.005, "shed")] * 70
    budget = {"max_error_rate": 0.0, "max_timeout_rate": 0.0, "min_shed_rate": 0.3}
    verdict = judge_run(make_result(outcomes), {**budget, "shed_p99_ms": 50})
    assert verdict.passed, verdict.failures


def test_shed_latency_is_not_judged_without_sheds() -> None:
    verdict = judge_run(make_result(_steady()), {"shed_p99_ms": 50})
    assert verdict.passed and verdict.checks == ("shed p99 n/a (no sheds)",)


def test_empty_run_fails() -> None:
    assert not judge_run(make_result([]), {}).passed


def test_sweep_verdict_picks_the_highest_sustained_rate() -> None:
    steps = [
        (2.0, Verdict(True)),
        (4.0, Verdict(True)),
        (8.0, Verdict(False)),
        (6.0, Verdict(True)),
    ]
    best, verdict = judge_sweep(steps, {"min_sustained_rate": 5.0})
    assert best == 6.0 and verdict.passed
    best, verdict = judge_sweep(steps, {"min_sustained_rate": 10.0})
    assert best == 6.0 and not verdict.passed
    best, verdict = judge_sweep([(2.0, Verdict(False))], {})
    assert best is None and not verdict.passed


def test_rss_verdict() -> None:
    assert judge_rss(10.0, {"max_rss_growth_mb": 50}).passed
    assert not judge_rss(80.0, {"max_rss_growth_mb": 50}).passed
    assert not judge_rss(None, {"max_rss_growth_mb": 50}).passed
    assert judge_rss(None, {}).passed
    combined = Verdict.combine(Verdict(True), judge_rss(80.0, {"max_rss_growth_mb": 50}))
    assert not combined.passed and combined.failures[0].startswith("RSS growth")
