"""No false alarm in a healthy, noisy simulated hour (default plant with seats, breakaway)."""

from __future__ import annotations

import pytest

from sva.sim.runner import run_scenario
from sva.sim.scenario import load_scenario


@pytest.mark.slow
def test_no_false_alarm_in_one_simulated_hour() -> None:
    report = run_scenario(load_scenario("healthy-1h")).report
    assert report["duration_s"] == 3600.0
    assert len(report["strokes"]) > 120
    assert report["false_alarms"] == []
    assert all(s["end_state"] in ("S4_CLOSED", "S5_OPEN") for s in report["strokes"])
    assert max(abs(s["plant_target_error_deg"]) for s in report["strokes"]) < 1.0
