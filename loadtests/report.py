"""The load-test report: Markdown tables, a latency-versus-rate plot (PNG) and raw JSON.

``report.md`` has the verdict per scenario, one row per run (scenario and rate) with p50,
p90, p95, p99, p99.9, max, throughput and the ok / shed / error / timeout / unsent counts,
the sweep's sustained rate and the soak's RSS. ``latency_vs_rate.png`` plots the latency
percentiles of every run against its offered rate (log scale), the sweep as lines, the
other scenarios as points, with the p99 budget as a dashed line, and below it the share of
sheds and failures per rate. ``results.json`` keeps everything, the HDR histograms included.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from loadtests.histogram import PERCENTILES
from loadtests.scenarios import ScenarioResult

REPORT = "report.md"
PLOT = "latency_vs_rate.png"
RESULTS = "results.json"


@dataclass(frozen=True)
class RunInfo:
    """Context printed at the top of the report."""

    command: str
    budgets: str
    url: str
    grpc_target: str | None
    started: dt.datetime
    load_before: tuple[float, float, float]
    load_after: tuple[float, float, float]
    server: str


def machine_line() -> str:
    """CPU count, platform and Python of this machine."""
    return (
        f"{platform.machine()} {platform.system()} {platform.release()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}"
    )


def _ms(value: float) -> str:
    if math.isnan(value):
        return "–"
    return f"{value:.1f}" if value < 1000 else f"{value:.0f}"


def _verdict(passed: bool) -> str:
    return "**PASS**" if passed else "**FAIL**"


ROW_HEADER = (
    "| scenario | proto | points | rate | sent | ok | shed | err | t/o | unsent | ok/s "
    + "| "
    + " | ".join(f"p{p:g}" for p in PERCENTILES)
    + " | max | shed p99 | lag p99 | verdict |"
)


def _row(result: ScenarioResult, step_index: int) -> str:
    step = result.steps[step_index]
    run = step.result
    c = result.config
    cells = [
        c.name,
        c.protocol,
        f"{c.num_points:,}",
        f"{step.rate:g}",
        str(run.scheduled),
        str(run.count("ok")),
        str(run.count("shed")),
        str(run.count("error")),
        str(run.count("timeout")),
        str(run.count("unsent")),
        f"{run.throughput_rps:.1f}",
        *(_ms(run.latency.percentile_ms(p)) for p in PERCENTILES),
        _ms(run.latency.max_ms),
        _ms(run.shed_latency.percentile_ms(99.0)),
        _ms(run.lag.percentile_ms(99.0)),
        "pass" if step.verdict.passed else "fail",
    ]
    return "| " + " | ".join(cells) + " |"


def markdown(results: list[ScenarioResult], info: RunInfo) -> str:
    """The whole report as Markdown."""
    passed = all(r.verdict.passed for r in results)
    lines = [
        "# Load test report",
        "",
        f"Verdict: {_verdict(passed)} ({sum(r.verdict.passed for r in results)} of "
        f"{len(results)} scenarios within budget)",
        "",
        f"- command: `{info.command}`",
        f"- budgets: `{info.budgets}`",
        f"- server: {info.server}; REST {info.url}, gRPC {info.grpc_target or '–'}",
        f"- machine: {machine_line()}",
        f"- started {info.started.isoformat(timespec='seconds')}; load average "
        f"{info.load_before[0]:.2f} before, {info.load_after[0]:.2f} after "
        "(figures from a loaded machine are upper bounds)",
        "",
        "Latencies in ms of successful requests, measured from each request's *scheduled* "
        "send time (open loop); `lag p99` is how late the generator itself sent (large "
        "values: the client's in-flight cap was reached or the generator was starved). "
        "Counts are over the measured window, warm-up excluded.",
        "",
        "## Verdicts",
        "",
        "| scenario | kind | verdict | failed checks |",
        "|---|---|---|---|",
    ]
    for r in results:
        failed = "; ".join(r.verdict.failures) or "–"
        lines.append(
            f"| {r.config.name} | {r.config.kind} | {_verdict(r.verdict.passed)} | {failed} |"
        )
    lines += ["", "## Runs", "", ROW_HEADER, "|" + "---|" * (ROW_HEADER.count("|") - 1)]
    for r in results:
        for i in range(len(r.steps)):
            lines.append(_row(r, i))
    sweeps = [r for r in results if r.config.kind == "sweep"]
    for r in sweeps:
        p99 = r.config.budget.get("p99_ms")
        best = "none" if r.sustained_rate is None else f"{r.sustained_rate:g} req/s"
        lines += [
            "",
            f"## Sweep `{r.config.name}`",
            "",
            f"Highest sustained rate: **{best}** (p99 ≤ {p99:g} ms and the error / shed budgets; "
            f"{r.config.num_points:,} points, {r.config.num_samples} grasps per request, "
            f"{r.config.duration_s:g} s per step)."
            if p99 is not None
            else f"Highest sustained rate: **{best}**.",
        ]
    soaks = [r for r in results if r.config.kind == "soak"]
    for r in soaks:
        lines += ["", f"## Soak `{r.config.name}`", ""]
        if r.rss_samples:
            first, last = r.rss_samples[0][1], r.rss_samples[-1][1]
            peak = max(v for _, v in r.rss_samples)
            growth = "n/a" if r.rss_growth_mb is None else f"{r.rss_growth_mb:+.1f} MB"
            lines.append(
                f"{r.config.rate:g} req/s for {r.config.duration_s:g} s; server RSS "
                f"{first / 1e6:.1f} MB at the start, {last / 1e6:.1f} MB at the end, peak "
                f"{peak / 1e6:.1f} MB; growth (median of the last {3} samples minus the first "
                f"{3}, warm-up excluded): **{growth}** ({len(r.rss_samples)} samples)."
            )
        else:
            lines.append("No RSS samples.")
    notes = [(r.config.name, n) for r in results for n in r.notes]
    if notes:
        lines += ["", "## Notes", ""] + [f"- {name}: {note}" for name, note in notes]
    statuses = [(r.config.name, s.rate, s.result.statuses()) for r in results for s in r.steps]
    lines += ["", "## Status counts", ""]
    for name, rate, counts in statuses:
        text = ", ".join(f"`{k}` {v}" for k, v in sorted(counts.items()))
        lines.append(f"- {name} @ {rate:g}/s: {text}")
    lines += ["", f"![latency versus rate]({PLOT})", ""]
    return "\n".join(lines)


def plot(results: list[ScenarioResult], path: Path) -> Path:
    """Latency percentiles and shed / failure shares against offered rate (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(
        2, 1, figsize=(9, 7.5), sharex=True, gridspec_kw={"height_ratios": [3, 1.2]}
    )
    colours = {50.0: "tab:blue", 95.0: "tab:orange", 99.0: "tab:red", 99.9: "tab:purple"}
    markers = ["o", "s", "^", "D", "v", "P", "X", "*", "h"]
    budget_p99: list[float] = []
    for r in results:
        if r.config.kind == "sweep" and "p99_ms" in r.config.budget:
            budget_p99.append(r.config.budget["p99_ms"])
        rates = [s.rate for s in r.steps]
        if r.config.kind == "sweep":
            for p, colour in colours.items():
                values = [s.result.latency.percentile_ms(p) for s in r.steps]
                top.plot(rates, values, "-o", color=colour, label=f"{r.config.name} p{p:g}")
            shed = [100 * s.result.rate_of("shed") for s in r.steps]
            fail = [100 * s.result.rate_of("error", "timeout", "unsent") for s in r.steps]
            bottom.plot(rates, shed, "-o", color="tab:olive", label=f"{r.config.name} shed")
            bottom.plot(rates, fail, "-x", color="black", label=f"{r.config.name} failed")
    others = [r for r in results if r.config.kind != "sweep"]
    for i, r in enumerate(others):
        marker = markers[i % len(markers)]
        for s in r.steps:
            label = f"{r.config.name} ({r.config.protocol}, {r.config.num_points // 1000}k pts)"
            p50 = s.result.latency.percentile_ms(50.0)
            p99 = s.result.latency.percentile_ms(99.0)
            top.scatter([s.rate], [p99], marker=marker, color="tab:red", edgecolor="black")
            top.scatter([s.rate], [p50], marker=marker, color="tab:blue", edgecolor="black")
            top.plot([s.rate, s.rate], [p50, p99], color="grey", lw=0.8)
            top.annotate(
                label, (s.rate, p99), textcoords="offset points", xytext=(5, 4), fontsize=7
            )
            bottom.scatter(
                [s.rate], [100 * s.result.rate_of("shed")], marker=marker, color="tab:olive"
            )
            bottom.scatter(
                [s.rate],
                [100 * s.result.rate_of("error", "timeout", "unsent")],
                marker=marker,
                color="black",
            )
    for value in sorted(set(budget_p99)):
        top.axhline(value, ls="--", color="tab:red", lw=1, label=f"p99 budget {value:g} ms")
    if not bottom.get_legend_handles_labels()[0] and others:
        bottom.scatter([], [], color="tab:olive", label="shed")
        bottom.scatter([], [], color="black", label="errors + timeouts + unsent")
    top.set_xscale("log")
    top.set_yscale("log")
    top.set_ylabel("latency from scheduled send [ms]")
    top.set_title("Latency versus offered rate (points: p50 blue, p99 red per scenario)")
    top.grid(True, which="both", alpha=0.3)
    if top.get_legend_handles_labels()[0]:
        top.legend(fontsize=7, loc="upper left")
    bottom.set_xlabel("offered rate [requests/s]")
    bottom.set_ylabel("% of requests")
    bottom.set_ylim(-5, 105)
    bottom.grid(True, alpha=0.3)
    if bottom.get_legend_handles_labels()[0]:
        bottom.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(results: list[ScenarioResult], info: RunInfo, out_dir: Path) -> dict[str, Path]:
    """Write ``report.md``, ``latency_vs_rate.png`` and ``results.json`` under ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"report": out_dir / REPORT, "plot": out_dir / PLOT, "results": out_dir / RESULTS}
    plot(results, paths["plot"])
    paths["report"].write_text(markdown(results, info))
    payload: dict[str, Any] = {
        "command": info.command,
        "budgets": info.budgets,
        "url": info.url,
        "grpc_target": info.grpc_target,
        "started": info.started.isoformat(),
        "load_before": info.load_before,
        "load_after": info.load_after,
        "machine": machine_line(),
        "passed": all(r.verdict.passed for r in results),
        "scenarios": [r.summary() for r in results],
    }
    paths["results"].write_text(json.dumps(payload, indent=1, default=_json_default))
    return paths


def _json_default(value: Any) -> Any:
    if isinstance(value, float) and math.isnan(value):
        return None
    return str(value)


def console_summary(results: list[ScenarioResult]) -> str:
    """A few lines for the terminal: one per run, then the verdict."""
    lines = []
    for r in results:
        for s in r.steps:
            run = s.result
            lines.append(
                f"{r.config.name:<14} {r.config.protocol:<4} {s.rate:>7g}/s  "
                f"ok {run.count('ok'):>5}  shed {run.count('shed'):>5}  "
                f"err {run.count('error'):>3}  t/o {run.count('timeout'):>3}  "
                f"unsent {run.count('unsent'):>3}  "
                f"p50 {_ms(run.latency.percentile_ms(50)):>7}  "
                f"p99 {_ms(run.latency.percentile_ms(99)):>7}  "
                f"p99.9 {_ms(run.latency.percentile_ms(99.9)):>7} ms  "
                f"{'pass' if s.verdict.passed else 'FAIL'}"
            )
        extra = ""
        if r.config.kind == "sweep":
            extra = f" (sustained rate: {r.sustained_rate if r.sustained_rate else 'none'})"
        if r.config.kind == "soak":
            growth = "n/a" if r.rss_growth_mb is None else f"{r.rss_growth_mb:+.1f} MB"
            extra = f" (RSS growth {growth})"
        status = "PASS" if r.verdict.passed else "FAIL: " + "; ".join(r.verdict.failures)
        lines.append(f"  -> {r.config.name}: {status}{extra}")
    passed = all(r.verdict.passed for r in results)
    lines.append(f"VERDICT: {'PASS' if passed else 'FAIL'}")
    return "\n".join(lines)
