"""``python -m loadtests``: exit codes, report files, the spawned server (what ``make
loadtest`` does), the loopback guard and the Locust file's import guard."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import pytest

from loadtests.cli import main
from tests.protocol.conftest import make_settings, start_service
from tests.protocol.doubles import DeterministicPipeline, StaticRegistry

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_run_against_a_running_server_writes_the_report(tmp_path: Path) -> None:
    registry = StaticRegistry([DeterministicPipeline(delay_s=0.01)])
    with start_service(make_settings(), registry) as running:
        argv = [
            "run", "--scenario", "steady", "--url", running.http_url, "--rate", "5",
            "--duration", "1.5", "--warmup", "0.3", "--points", "500", "--out", str(tmp_path),
        ]  # fmt: skip
        assert main(argv) == 0
        strict = tmp_path / "strict.toml"
        strict.write_text(
            '[scenarios.steady]\nkind = "steady"\nrate = 5.0\nduration_s = 1.0\n'
            "warmup_s = 0.2\nnum_points = 500\n[scenarios.steady.budget]\np50_ms = 0.001\n"
        )
        argv = ["run", "--scenario", "steady", "--budgets", str(strict), "--url", running.http_url]
        assert main([*argv, "--out", str(tmp_path / "fail")]) == 1
    report = (tmp_path / "report.md").read_text()
    assert "Verdict: **PASS**" in report and "| steady | rest | 500 | 5 |" in report
    assert (tmp_path / "latency_vs_rate.png").read_bytes()[:8] == PNG_MAGIC
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["passed"] is True and results["scenarios"][0]["steps"][0]["ok"] == 7
    failed = (tmp_path / "fail" / "report.md").read_text()
    assert "Verdict: **FAIL**" in failed and "p50 " in failed


def test_remote_targets_are_refused(tmp_path: Path) -> None:
    argv = ["run", "--scenario", "steady", "--url", "http://10.11.12.13:8000"]
    assert main([*argv, "--out", str(tmp_path)]) == 2
    assert not (tmp_path / "report.md").exists()
    argv = ["run", "--scenario", "steady", "--url", "http://127.0.0.1:1"]
    assert main([*argv, "--grpc-target", "203.0.113.7:8001", "--out", str(tmp_path)]) == 2


def test_unknown_scenario_is_a_usage_error(tmp_path: Path) -> None:
    assert main(["run", "--scenario", "nope", "--url", "http://127.0.0.1:1"]) == 2
    assert main(["standard", "--only", "nope", "--url", "http://127.0.0.1:1"]) == 2


@pytest.mark.slow
def test_standard_spawns_a_server_and_judges_every_scenario(
    tiny_store: Path, tmp_path: Path
) -> None:
    budgets = tmp_path / "budgets.toml"
    budgets.write_text(
        """
[defaults]
num_points = 2000
warmup_s = 0.5
duration_s = 2.0
rate = 3.0
[scenarios.steady]
kind = "steady"
[scenarios.steady.budget]
max_error_rate = 0.0
max_shed_rate = 0.0
[scenarios.soak]
kind = "soak"
protocol = "grpc"
duration_s = 3.0
rss_every_s = 0.5
[scenarios.soak.budget]
max_error_rate = 0.0
max_rss_growth_mb = 500
[scenarios.impossible]
kind = "steady"
[scenarios.impossible.budget]
p99_ms = 0.001
"""
    )
    out = tmp_path / "out"
    argv = ["standard", "--budgets", str(budgets), "--model-store", str(tiny_store)]
    assert main([*argv, "--out", str(out)]) == 1  # "impossible" fails, the rest pass
    results = json.loads((out / "results.json").read_text())
    verdicts = {s["name"]: s["passed"] for s in results["scenarios"]}
    assert verdicts == {"steady": True, "soak": True, "impossible": False}
    soak = next(s for s in results["scenarios"] if s["name"] == "soak")
    assert len(soak["rss_samples"]) >= 4 and soak["rss_growth_mb"] is not None
    assert all(rss > 10_000_000 for _, rss in soak["rss_samples"])
    assert "spawned" in (out / "report.md").read_text()
    assert (out / "server.log").exists()


def test_locustfile_imports_without_locust() -> None:
    module = importlib.import_module("loadtests.locustfile")
    if module.locust is None:
        assert not hasattr(module, "RestUser")
    else:  # pragma: no cover - where Locust is installed
        assert hasattr(module, "RestUser") and hasattr(module, "GrpcUser")
    body, query = module.generate_request(num_points=1000)
    assert len(body) == 12_000 and query["num_samples"] == 100
