"""State machine: every transition T0-T19 driven through the actuator loop, every refusal."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import pytest

from sva.config.schema import ActuatorConfig, ControllerParams, FailSafeParams, PlantParams
from sva.control.fsm import TRANSITIONS, GuardContext, StateMachine, markdown_table
from sva.profile import Command, Refusal, State
from sva.sim.actuator import Actuator

S = State


def until(a: Actuator, cond: Callable[[Actuator], bool], seconds: float) -> None:
    end = a.t + seconds
    while not cond(a):
        assert a.t < end, f"condition not met within {seconds} s (state {a.state.name})"
        a.step()


def in_state(state: State) -> Callable[[Actuator], bool]:
    return lambda a: a.state == state


def fired(a: Actuator) -> set[int]:
    return {tr.tid for _, tr in a.transitions}


def test_full_life_cycle_covers_the_normal_transitions() -> None:
    a = Actuator(ActuatorConfig(start_preloaded=False))
    assert a.state == S.S1_OFF
    assert a.command(Command.POWER_ON) == Refusal.NONE  # T0
    until(a, in_state(S.S8_SAFE), 5.0)  # T1
    assert a.command(Command.PRELOAD) == Refusal.NONE  # T3
    until(a, in_state(S.S4_CLOSED), 30.0)  # T4
    assert a.command(Command.OPEN) == Refusal.NONE  # T6
    until(a, lambda a: a.feedback() > 20.0, 10.0)
    assert a.command(Command.HOLD) == Refusal.NONE  # T10
    assert a.state == S.S6_HOLDING
    assert a.command(Command.OPEN) == Refusal.NONE  # T12
    until(a, in_state(S.S5_OPEN), 20.0)  # T7
    assert a.command(Command.CLOSE) == Refusal.NONE  # T8
    until(a, lambda a: a.feedback() < 70.0, 10.0)
    assert a.command(Command.HOLD) == Refusal.NONE  # T11
    assert a.command(Command.CLOSE) == Refusal.NONE  # T13
    until(a, lambda a: a.feedback() < 50.0, 10.0)
    assert a.command(Command.OPEN) == Refusal.NONE  # T15
    until(a, lambda a: a.feedback() > 55.0, 10.0)
    assert a.command(Command.CLOSE) == Refusal.NONE  # T14
    until(a, in_state(S.S4_CLOSED), 20.0)  # T9
    assert abs(a.truth.position - 0.0) < 1.0
    assert a.command(Command.OPEN) == Refusal.NONE
    until(a, lambda a: a.feedback() > 60.0, 15.0)
    assert a.command(Command.ESD) == Refusal.NONE  # T16
    assert a.state == S.S7_ESD
    until(a, in_state(S.S8_SAFE), 15.0)  # T17
    assert a.truth.position < 1.0
    assert fired(a) >= {0, 1, 3, 4, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17}


def test_fault_transitions_and_reset() -> None:
    cfg = ActuatorConfig(controller=ControllerParams(stroke_timeout=5.0, preload_timeout=1.0,
                                                     esd_timeout=3.0))
    a = Actuator(cfg)
    assert a.command(Command.OPEN) == Refusal.NONE
    until(a, in_state(S.S11_FAULT), 8.0)  # T18 stroke timeout (5 s: the least the EDS allows)
    assert a.command(Command.OPEN) == Refusal.FAULT_ACTIVE
    assert a.command(Command.RESET) == Refusal.NONE  # T19
    assert a.state == S.S2_INITIALISING
    until(a, in_state(S.S8_SAFE), 10.0)  # T1, the spring closed it
    assert a.command(Command.PRELOAD) == Refusal.NONE
    # preload cannot finish in 1 s: T5
    until(a, in_state(S.S11_FAULT), 3.0)
    assert {18, 19, 1, 5} <= fired(a)


def test_initialisation_fails_when_the_valve_does_not_close() -> None:
    plant = dataclasses.replace(PlantParams(), failsafe=FailSafeParams(orifice_area=1e-12))
    cfg = ActuatorConfig(plant=plant, controller=ControllerParams(stroke_timeout=5.0,
                                                                 esd_timeout=3.0))
    a = Actuator(cfg)
    a.command(Command.OPEN)
    until(a, in_state(S.S11_FAULT), 5.0)
    a.command(Command.RESET)
    until(a, in_state(S.S11_FAULT), 6.0)  # T2
    assert a.transitions[-1][1].tid == 2


def ctx(position: float = 0.0, target: float = 90.0, preloaded: bool = True,
        source: bool = True) -> GuardContext:
    return GuardContext(position=position, target=target, open_target=90.0, close_target=0.0,
                        position_source_ok=source, preloaded=preloaded, eos_tolerance=0.3)


REFUSALS = [
    (S.S1_OFF, Command.OPEN, ctx(), Refusal.POWER_OFF),
    (S.S1_OFF, Command.PRELOAD, ctx(), Refusal.POWER_OFF),
    (S.S2_INITIALISING, Command.OPEN, ctx(), Refusal.NOT_ALLOWED_IN_STATE),
    (S.S3_PRELOADING, Command.OPEN, ctx(), Refusal.NOT_ALLOWED_IN_STATE),
    (S.S4_CLOSED, Command.CLOSE, ctx(target=0.0), Refusal.ALREADY_THERE),
    (S.S4_CLOSED, Command.OPEN, ctx(preloaded=False), Refusal.NOT_PRELOADED),
    (S.S4_CLOSED, Command.OPEN, ctx(source=False), Refusal.NO_POSITION_SOURCE),
    (S.S4_CLOSED, Command.PRELOAD, ctx(), Refusal.NOT_ALLOWED_IN_STATE),
    (S.S4_CLOSED, Command.HOLD, ctx(), Refusal.NOT_ALLOWED_IN_STATE),
    (S.S4_CLOSED, Command.RESET, ctx(), Refusal.NOT_ALLOWED_IN_STATE),
    (S.S4_CLOSED, Command.GOTO, ctx(target=120.0), Refusal.TARGET_OUT_OF_RANGE),
    (S.S5_OPEN, Command.OPEN, ctx(position=90.0), Refusal.ALREADY_THERE),
    (S.S6_HOLDING, Command.GOTO, ctx(position=40.0, target=40.1), Refusal.ALREADY_THERE),
    (S.S7_ESD, Command.OPEN, ctx(), Refusal.ESD_LATCHED),
    (S.S7_ESD, Command.PRELOAD, ctx(), Refusal.NOT_ALLOWED_IN_STATE),
    (S.S8_SAFE, Command.OPEN, ctx(), Refusal.ESD_LATCHED),
    (S.S8_SAFE, Command.CLOSE, ctx(target=0.0), Refusal.ESD_LATCHED),
    (S.S9_CLOSING, Command.PRELOAD, ctx(position=50, target=0), Refusal.NOT_ALLOWED_IN_STATE),
    (S.S10_OPENING, Command.RESET, ctx(position=50), Refusal.NOT_ALLOWED_IN_STATE),
    (S.S11_FAULT, Command.OPEN, ctx(), Refusal.FAULT_ACTIVE),
    (S.S11_FAULT, Command.PRELOAD, ctx(), Refusal.FAULT_ACTIVE),
]


@pytest.mark.parametrize(("state", "cmd", "context", "reason"), REFUSALS,
                         ids=[f"{s.name}-{c.name}" for s, c, _, _ in REFUSALS])
def test_refused_commands_give_their_reason_and_change_nothing(
        state: State, cmd: Command, context: GuardContext, reason: Refusal) -> None:
    fsm = StateMachine(state)
    got, tr = fsm.command(cmd, context, 1.0)
    assert (got, tr) == (reason, None)
    assert fsm.state == state and fsm.history == []


@pytest.mark.parametrize("state", list(State))
@pytest.mark.parametrize("cmd", [c for c in Command if c != Command.NONE])
def test_every_state_command_pair_is_accepted_by_the_table_or_refused(
        state: State, cmd: Command) -> None:
    fsm = StateMachine(state)
    c = ctx(position=45.0, target=90.0 if cmd != Command.CLOSE else 0.0)
    got, tr = fsm.command(cmd, c, 0.0)
    if got == Refusal.NONE:
        assert tr is None or (state in tr.sources and fsm.state == tr.target)
    else:
        assert tr is None and fsm.state == state


def test_esd_is_honoured_from_every_state() -> None:
    for state in State:
        fsm = StateMachine(state)
        got, _ = fsm.command(Command.ESD, ctx(), 0.0)
        assert got == Refusal.NONE
        assert fsm.state in (S.S7_ESD, S.S1_OFF, S.S2_INITIALISING, S.S8_SAFE)


def test_table_is_complete_and_documented() -> None:
    assert [t.tid for t in TRANSITIONS] == list(range(20))
    doc = Path(__file__).parents[2] / "docs" / "state-machine.md"
    assert markdown_table() in doc.read_text(encoding="utf-8"), \
        "docs/state-machine.md is stale: regenerate with python -m sva.control.fsm"


@pytest.mark.parametrize(("state", "cmd", "position", "target"), [
    (S.S5_OPEN, Command.OPEN, 89.69, 90.0),  # stroke ended at the edge of the band
    (S.S5_OPEN, Command.GOTO, 89.6, 90.0),
    (S.S4_CLOSED, Command.CLOSE, 0.34, 0.0),
    (S.S4_CLOSED, Command.GOTO, 0.4, 0.0),
])
def test_end_position_states_say_already_there_whatever_the_noise(state, cmd, position,
                                                                  target) -> None:
    fsm = StateMachine(state)
    got, tr = fsm.command(cmd, ctx(position=position, target=target), 0.0)
    assert (got, tr) == (Refusal.ALREADY_THERE, None)
