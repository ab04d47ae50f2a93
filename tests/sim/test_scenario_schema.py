"""Scenario schema v2: relative times, plant changes, plant faults, every sensor; errors name
the key and the line; the runner resolves the times while the run goes."""

from __future__ import annotations

import pytest

from sva.config.loader import ConfigError
from sva.profile import Command, Refusal
from sva.sim.runner import run_scenario
from sva.sim.scenario import PlantChange, RelTime, scenario_from_text

CYCLE = "cycle: {start: 1, open_dwell: 6, close_dwell: 6, count: 0}\n"


def load(body: str, duration: float = 60.0):
    return scenario_from_text(f"name: t\nduration: {duration}\nactuator: {{seed: 3}}\n"
                              f"{CYCLE}{body}", "t.yaml")


@pytest.mark.parametrize(("body", "message"), [
    ("faults:\n  - {sensor: flow, kind: BIAS, t: 1}\n", "t.yaml:6: faults[0].sensor: 'flow'"),
    ("faults:\n  - {sensor: p_a, kind: BIAS}\n", "t.yaml:6: faults[0]: give one of t or at"),
    ("faults:\n  - {sensor: p_a, kind: BIAS, t: 1, until: 3, duration: 2}\n",
     "give at most one of until, duration, until_at"),
    ("faults:\n  - {sensor: p_a, kind: BIAS, at: {cycle: 1, phase: middle}}\n",
     "t.yaml:6: faults[0].at.phase: 'middle' is not one of"),
    ("plant_changes:\n  - {param: cylinder.area, to: 1.0e-3, t: 1, kind: step}\n",
     "only pump, motor, load parameters can change"),
    ("plant_changes:\n  - {param: pump.eta_reff, to: 0.8, t: 1, kind: step}\n",
     "is not a number parameter (one of pump.displacement_cm3, pump.eta_ref"),
    ("plant_changes:\n  - {param: pump.eta_ref,\n     from: 0.9, to: 1.5, t_start: 1, t_end: 9}\n",
     "t.yaml:7: plant_changes[0].to: eta_ref must be in (0, 1]"),
    ("plant_changes:\n  - {param: pump.eta_ref, from: -1, to: 0.8, t_start: 1, t_end: 9}\n",
     "t.yaml:6: plant_changes[0].from: eta_ref must be in (0, 1]"),
    ("plant_changes:\n  - {param: pump.eta_ref_close, to: 0.8, t_start: 1, t_end: 9}\n",
     "t.yaml:6: plant_changes[0].param: pump.eta_ref_close is unset in this plant: give from"),
    ("plant_changes:\n  - {param: load.coulomb, to: 200, t_start: 9, t_end: 3}\n",
     "t_end must be after t_start"),
    ("plant_faults:\n  - {kind: JAM, t: 3}\n", "a JAM needs value"),
])
def test_bad_entries_name_the_key_and_the_line(body: str, message: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load(body)
    assert message in str(exc.value)


def test_relative_times_need_a_cycle() -> None:
    text = ("duration: 10\nfaults:\n  - {sensor: position, kind: BIAS,\n"
            "     at: {cycle: 1, phase: mid-open}}\n")
    with pytest.raises(ConfigError, match=r"t.yaml:4: faults\[0\].at: a time relative"):
        scenario_from_text(text, "t.yaml")


def test_plant_change_paths_and_kinds() -> None:
    sc = load("plant_changes:\n  - {param: pump.eta_ref, from: 0.877, to: 0.8, t_start: 10,"
              " t_end: 50}\n  - {kind: step, param: load.seat_factor, to: 1.0,"
              " at: {cycle: 2, phase: rest-open}}\n")
    ramp, step = sc.plant_changes
    assert ramp.from_ == 0.877 and ramp.start == 10.0 and ramp.length(10.0) == 40.0
    assert step.start == RelTime(2, "rest-open") and step.length(99.0) == 0.0
    with pytest.raises(ValueError, match="needs duration"):
        PlantChange("pump.eta_ref", 0.8, at=RelTime(1), t_end=9.0)


def test_relative_faults_fire_at_the_resolved_phase_and_clear_after_their_duration() -> None:
    sc = load("faults:\n"
              "  - {sensor: p_b, kind: STUCK, value: 7, at: {cycle: 2, phase: mid-open},"
              " duration: 3}\n"
              "  - {sensor: motor_speed, kind: BIAS, value: 50,"
              " at: {cycle: 1, phase: rest-open, offset: 1.0},"
              " until_at: {cycle: 1, phase: start-close}}\n")
    result = run_scenario(sc)
    r, a = result.report, result.actuator
    opens = [s for s in r["strokes"] if s["kind"] == "open"]
    closes = [s for s in r["strokes"] if s["kind"] == "close"]
    stuck, speed = r["faults"]
    # mid-open of cycle 2: the plant passes 45 deg during the second opening stroke
    i = min(range(len(result.trace.t)), key=lambda k: abs(result.trace.t[k]
                                                          - stuck["t_injected"]))
    assert opens[1]["t_start"] < stuck["t_injected"] < opens[1]["t_end"]
    assert result.trace.position_true[i] == pytest.approx(45.0, abs=3.0)
    assert stuck["t_cleared"] == pytest.approx(stuck["t_injected"] + 3.0, abs=0.011)
    rest = opens[0]["t_end"] + 3.0 + 1.0  # halfway through the 6 s dwell, + 1 s
    assert speed["t_injected"] == pytest.approx(rest, abs=0.011)
    assert speed["t_cleared"] == pytest.approx(closes[0]["t_start"], abs=0.011)
    assert not a.world.fault_injected("p_b") and speed["failure"]


def test_plant_ramp_and_step_reach_the_plant() -> None:
    sc = load("plant_changes:\n  - {param: pump.eta_ref, from: 0.877, to: 0.80, t_start: 5,"
              " t_end: 25}\n  - {kind: step, param: load.coulomb, to: 170.0,"
              " at: {cycle: 1, phase: end-open}}\n", duration=40.0)
    result = run_scenario(sc)
    r, a = result.report, result.actuator
    assert a.world.model.params.pump.eta_ref == 0.80
    assert a.world.model.params.load.coulomb == 170.0
    assert r["final"]["plant_changed"] == {"pump.eta_ref": 0.80, "load.coulomb": 170.0}
    step = r["plant_changes"][1]
    assert step["t_start"] == pytest.approx(r["strokes"][0]["t_end"], abs=0.011)
    close = r["strokes"][1]
    assert close["coulomb_true_nm"] == 170.0  # the stroke's truth is the changed plant's
    assert a.config.plant.load.coulomb == 150.0  # the firmware's design data is unchanged


def test_a_jam_stalls_the_valve_and_a_refusal_is_reported() -> None:
    sc = load("plant_faults:\n  - {kind: JAM, value: 5000, ramp: 0.5,"
              " at: {cycle: 1, phase: mid-open}}\n", duration=40.0)
    r = run_scenario(sc).report
    jam = r["plant_faults"][0]
    assert jam["t_injected"] is not None
    first = r["strokes"][0]
    assert first["end_state"] != "S5_OPEN" and first["plant_end_deg"] < 60.0
    assert jam["after"]["strokes"] == 1 and jam["after"]["any_s11"]  # the stroke it struck
    assert r["final"]["plant_changed"]["load.coulomb"] == 5000
    # S11: the cycle's next commands are refused, each with its reason
    assert r["refusals"] and r["refusals"][0]["command"] == "CLOSE"
    assert {x["refusal"] for x in r["refusals"]} == {"FAULT_ACTIVE"}


def test_a_broken_coupling_leaves_the_valve_where_it_is() -> None:
    sc = load("plant_faults:\n  - {kind: BROKEN_COUPLING, at: {cycle: 1, phase: start-open},"
              " duration: 20}\n", duration=30.0)
    result = run_scenario(sc)
    r = result.report
    assert r["plant_faults"][0]["t_cleared"] == pytest.approx(21.0, abs=0.011)
    assert max(result.trace.position_true[:150]) < 1.0  # 15 s: the valve never moved
    assert result.actuator.world.model.params.pump.coupled


def test_refusals_of_timed_commands_are_reported() -> None:
    sc = scenario_from_text("duration: 2\ncommands:\n  - {t: 0.5, command: PRELOAD}\n", "t")
    r = run_scenario(sc).report
    (refusal,) = r["refusals"]
    assert refusal["command"] == Command.PRELOAD.name and refusal["by"] == "command"
    assert refusal["refusal"] in Refusal.__members__ and refusal["refusal"] != "NONE"
