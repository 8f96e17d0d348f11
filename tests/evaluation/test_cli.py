"""eval-sim's command line: the KEY=VALUE overrides of the lift test."""

from __future__ import annotations

import pytest

from service.errors import InvalidInput
from service.evaluation.cli import parse_overrides
from service.sim.trial import TrialSettings


def test_overrides_are_read_as_json_then_validated_by_the_settings():
    overrides = parse_overrides(
        ["friction=1.2", "solver_iterations=100", "table=false", " lift_time_s =2"],
        option="--trial",
    )
    assert overrides == {
        "friction": 1.2,
        "solver_iterations": 100,
        "table": False,
        "lift_time_s": 2,
    }
    settings = TrialSettings(**overrides)
    assert (settings.friction, settings.lift_time_s, settings.table) == (1.2, 2.0, False)
    assert parse_overrides([], option="--trial") == {}
    assert parse_overrides(["note=slow lift"], option="--x") == {"note": "slow lift"}


@pytest.mark.parametrize(
    ("pairs", "message"),
    [(["friction"], "KEY=VALUE"), (["=1"], "KEY=VALUE"), (["friction=1", "friction=2"], "twice")],
)
def test_malformed_overrides_name_the_option(pairs, message):
    with pytest.raises(InvalidInput, match=f"--trial: .*{message}"):
        parse_overrides(pairs, option="--trial")
