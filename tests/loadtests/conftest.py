"""Fixtures of the load-test tests: the tiny real model store and helpers to build runs."""

from __future__ import annotations

from pathlib import Path

import pytest

from loadtests.openloop import Record, RunResult
from loadtests.targets import Outcome
from tests.fixtures import shared_tiny_store


@pytest.fixture(scope="session")
def tiny_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny exported FFHFlow-lvm model store (real ONNX graphs; needs torch to build)."""
    return shared_tiny_store(tmp_path_factory)


def make_result(
    outcomes: list[tuple[float, str]], *, window_s: float = 10.0, status: str | None = None
) -> RunResult:
    """A :class:`RunResult` from ``(latency_s, kind)`` pairs (kind ``unsent`` allowed)."""
    result = RunResult(window_s=window_s)
    for i, (latency, kind) in enumerate(outcomes):
        if kind == "unsent":
            outcome = Outcome("error", "unsent")
        else:
            outcome = Outcome(kind, status or kind)  # type: ignore[arg-type]
        result.records.append(Record(i, i * 0.1, latency, 0.0, outcome))
        if kind == "ok":
            result.latency.record(latency)
        elif kind == "shed":
            result.shed_latency.record(latency)
    return result
