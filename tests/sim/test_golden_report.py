"""A short scenario's report and trace against a golden file made before the run loop was
made faster: the speed-ups must not change a single number (only the wall time may differ).

The golden file was written by the code at d36cbf0 (before the fast path). A change that is
meant to change results regenerates it, and says so in its commit message::

    PYTHONPATH=src .venv/bin/python tests/sim/test_golden_report.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from sva.sim.runner import run_scenario
from sva.sim.scenario import scenario_from_text

GOLDEN = Path(__file__).parent / "golden" / "short-report.json"

#: Two cycles with a position fault that clears (the watch path, a recovery), a torque bias
#: and a plant ramp: every per-period path of the run loop is taken.
SCENARIO = """name: golden-short
duration: 60.0
actuator:
  seed: 5
cycle: {start: 1.0, open_dwell: 4.0, close_dwell: 4.0, count: 3}
faults:
  - {t: 9.0, sensor: position, kind: ZERO_VOLT, duration: 6.0}
  - {t: 33.0, sensor: torque, kind: BIAS, value: 400.0}
plant_changes:
  - {param: pump.eta_ref, to: 0.85, t_start: 20.0, duration: 10.0, kind: ramp}
plant_faults:
  - {kind: JAM, value: 3000, ramp: 1, t: 45.0, duration: 3.0}
"""

#: Depends on the machine and its load: not part of the result.
TIMING = ("wall_time_s", "real_time_factor")


def result() -> dict[str, Any]:
    r = run_scenario(scenario_from_text(SCENARIO, "<golden>"))
    report = {k: v for k, v in r.report.items() if k not in TIMING}
    # every 5th trace sample (the file stays small; any change shows in every sample)
    trace = {name: getattr(r.trace, name)[::5] for name in r.trace.__slots__}
    # through JSON, as the golden file was: numpy floats and tuples become plain values
    return json.loads(json.dumps({"report": report, "trace": trace}))


def test_report_and_trace_match_the_golden_file() -> None:
    golden = json.loads(GOLDEN.read_text(encoding="utf-8"))
    now = result()
    assert now["report"]["faults"][0]["t_detected"] is not None  # the scenario does something
    assert len(now["trace"]["t"]) == 121
    for key in golden["report"]:
        assert now["report"][key] == golden["report"][key], key
    assert now["report"].keys() == golden["report"].keys()
    for name, values in golden["trace"].items():
        assert now["trace"][name] == values, name


if __name__ == "__main__":  # regenerate the golden file
    GOLDEN.write_text(json.dumps(result(), indent=1) + "\n", encoding="utf-8")
    sys.stdout.write(f"wrote {GOLDEN}\n")
