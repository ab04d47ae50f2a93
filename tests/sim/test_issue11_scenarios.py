"""The issue-11 built-in scenarios load, run (shortened) and inject at the resolved time.

Detection outcomes are not asserted here: the detectors for these faults are being built.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from sva.sim.runner import run_scenario
from sva.sim.scenario import BUILTIN, RelTime, Scenario, load_scenario

ISSUE11 = ("drift-rest", "drift-motion", "bias-step", "noise-burst", "torque-stuck",
           "pump-wear", "sudden-leak")


def expected_time(at: RelTime, sc: Scenario, strokes: list[dict[str, Any]]) -> float:
    """The phase's time from the strokes the report lists (the cycle's n-th open / close)."""
    assert sc.cycle is not None
    kind = "open" if at.phase.endswith("open") else "close"
    stroke = [s for s in strokes if s["kind"] == kind][at.cycle - 1]
    dwell = sc.cycle.open_dwell if kind == "open" else sc.cycle.close_dwell
    start = at.phase.split("-")[0]
    base = {"start": stroke["t_start"], "end": stroke["t_end"],
            "rest": stroke["t_end"] + 0.5 * dwell}.get(start)
    return (base if base is not None else stroke["t_start"]) + at.offset


@pytest.mark.parametrize("name", ISSUE11)
def test_issue11_scenario_runs_and_injects_at_the_resolved_time(name: str) -> None:
    assert name in BUILTIN
    sc = load_scenario(name)
    assert sc.description and sc.cycle is not None and sc.cycle.open_dwell == 20.0
    items = [*sc.faults, *sc.plant_changes]
    assert len(items) >= 1
    last = max(x.at.cycle for x in items if x.at is not None)
    short = dataclasses.replace(sc, duration=62.5 * last + 10.0)  # the paper's cycle: ~62 s
    r = run_scenario(short).report
    records = [*r["faults"], *r["plant_changes"]]
    for item, rec in zip(items, records, strict=True):
        t = rec.get("t_injected", rec.get("t_start"))
        assert t is not None, f"{name}: not injected in {short.duration} s"
        assert item.at is not None
        want = expected_time(item.at, sc, r["strokes"])
        if item.at.phase.startswith("mid"):
            stroke = [s for s in r["strokes"] if item.at.phase.endswith(s["kind"])][
                item.at.cycle - 1]
            assert stroke["t_start"] < t < stroke["t_end"]
        else:
            assert t == pytest.approx(want, abs=0.02)
