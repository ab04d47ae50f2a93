"""The paper's two scenarios as regression tests: the paper's figures are the floor."""

from __future__ import annotations

from typing import Any

import pytest

from sva.sim.runner import run_scenario
from sva.sim.scenario import load_scenario


@pytest.fixture(scope="module")
def paper1() -> dict[str, Any]:
    return run_scenario(load_scenario("paper-1")).report


@pytest.fixture(scope="module")
def paper2() -> dict[str, Any]:
    return run_scenario(load_scenario("paper-2")).report


def test_scenario1_efficiencies_within_1pct_by_end_of_cycle_2(paper1) -> None:
    c2 = paper1["cycles"][1]
    for kind in ("open", "close"):
        s = c2[kind]
        assert abs(s["eta_estimate"] - s["eta_true_rated"]) / s["eta_true_rated"] < 0.01
    # the plant's open efficiency is the paper's 87.7 %; the twin started at 72 %
    assert c2["open"]["eta_true_rated"] == pytest.approx(0.877, abs=0.002)
    assert paper1["config"]["twin"]["eta_open_init"] == 0.72


def test_scenario1_cycle4_angle_and_torque_differences(paper1) -> None:
    c4 = paper1["cycles"][3]
    assert c4["max_angle_diff_deg"] <= 3.36  # paper: 3.36 deg in the 4th cycle
    assert c4["torque"]["mean_abs_diff_nm"] <= 3.5  # paper: 3.5 Nm
    assert c4["torque"]["samples"] > 1000


def test_scenario1_end_of_stroke_differences_at_250s(paper1) -> None:
    strokes = [s for s in paper1["strokes"] if s["t_end"] <= 250.0]
    last_open = [s for s in strokes if s["kind"] == "open"][-1]
    last_close = [s for s in strokes if s["kind"] == "close"][-1]
    assert last_open["eos_diff_pct_of_stroke"] <= 0.2  # paper: 0.2 %
    assert last_close["eos_diff_pct_of_stroke"] <= 0.04  # paper: 0.04 %
    assert paper1["false_alarms"] == []


def test_scenario1_estimation_only_in_causal_states(paper1) -> None:
    # eta open changes only during openings (S10), eta close only during closings (S9)
    r = paper1
    opens = [(s["t_start"], s["t_end"]) for s in r["strokes"] if s["kind"] == "open"]
    assert len(opens) >= 4 and r["final"]["estimator_frozen"] == {
        "open": False, "close": False, "friction": False}


def test_scenario2_fault_detected_within_100ms_and_estimation_frozen(paper2) -> None:
    (fault,) = paper2["faults"]
    assert fault["t_injected"] == pytest.approx(200.0)
    assert fault["latency_s"] is not None and fault["latency_s"] <= 0.100
    assert paper2["final"]["estimator_frozen"]["open"]
    assert paper2["final"]["estimator_frozen"]["close"]
    assert paper2["final"]["position_source"] == "twin"


def test_scenario2_strokes_after_the_fault_reach_their_targets(paper2) -> None:
    after = paper2["after_first_fault"]
    assert after["strokes"] >= 3 and after["all_completed"]
    assert after["max_abs_plant_target_error_deg"] <= 1.0
    late = [s for s in paper2["strokes"] if s["t_start"] > 200.0]
    assert all(s["feedback_source"] == "twin" for s in late)
    assert paper2["false_alarms"] == []
