"""Report v2: detections attributed to fault windows, false alarms everywhere, time on the twin,
bias at detection."""

from __future__ import annotations

import pytest

from sva.sim.runner import run_scenario
from sva.sim.scenario import scenario_from_text

# The second fault starts 2.8 s after the first is cleared: recovery takes recovery_time
# (2 s) of positive evidence, which begins once the stuck window and a roughness block after
# the jump back are clean again (up to ~0.5 s).
TEXT = """name: attribution
duration: 40
actuator: {seed: 5, detector: {recovery_time: 2.0}}
cycle: {start: 1, open_dwell: 6, close_dwell: 6, count: 0}
faults:
  - {t: 0.5, sensor: position, kind: ZERO_VOLT, until: 0.8}
  - {t: 3.6, sensor: position, kind: ZERO_VOLT, until: 4.6}
  - {t: 20.0, sensor: torque, kind: NOISE_BURST, value: 3000, duration: 0.5}
"""


@pytest.fixture(scope="module")
def report() -> dict:
    return run_scenario(scenario_from_text(TEXT, "attribution.yaml")).report


def test_every_detection_and_recovery_is_attributed(report: dict) -> None:
    first, second, _ = report["faults"]
    for f in (first, second):
        assert f["latency_s"] is not None and f["latency_s"] <= 0.1
        assert len(f["detections"]) == 1 and len(f["recoveries"]) == 1
    assert second["t_detected"] > second["t_injected"] >= first["t_recovered"]
    # bias = reading (-30 deg: 0 V) - true angle: closed at 0.5 s, opening at 3.6 s
    assert first["bias_at_detection"] == pytest.approx(-30.0, abs=0.5)
    assert second["bias_at_detection"] < -35.0
    pos = report["sensors"]["position"]
    assert pos["detections"] == 2 and pos["recoveries"] == 2 and pos["false_alarms"] == 0
    assert pos["time_on_twin_s"] > 0.3 + 1.0 + 2 * 2.0 - 0.1  # faulty + recovery time


def test_a_detection_during_a_noise_burst_is_a_false_alarm(report: dict) -> None:
    burst = report["faults"][2]
    assert burst["failure"] is False and burst["detections"] == []
    alarms = [a for a in report["false_alarms"] if a["sensor"] == "torque"]
    assert alarms, "a 3000 N m noise burst drives the transmitter out of range"
    assert alarms[0]["during"] == ["faults[2] torque NOISE_BURST"]
    assert report["false_alarms_per_hour"] == pytest.approx(
        3600.0 * len(report["false_alarms"]) / 40.0)
    assert report["sensors"]["torque"]["time_on_twin_s"] > 0.0
    (first,) = [d for d in report["detections"] if d["sensor"] == "torque"
                and d["kind"] == "fault"][:1]
    assert first["false_alarm"] and first["fault"] is None
