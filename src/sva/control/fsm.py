"""The actuator's finite-state machine: states S1-S11, transitions T0-T19, in one table.

The table below is the single definition; ``docs/state-machine.md`` is generated from it
(``python -m sva.control.fsm``) and a test keeps the two in step.  A transition fires either on
a command (from the bus or a scenario) or on an event computed by the actuator loop; its guard is
checked against a :class:`GuardContext`.  Commands that no transition accepts are refused with a
:class:`~sva.profile.Refusal` reason.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from sva.profile import Command, Refusal, State

S = State


class Event(Enum):
    """Events the firmware's supervision raises (the other kind of trigger is a Command)."""

    INIT_OK = "init_ok"
    INIT_FAILED = "init_failed"
    PRELOADED = "preloaded"
    PRELOAD_TIMEOUT = "preload_timeout"
    OPEN_REACHED = "open_reached"
    CLOSE_REACHED = "close_reached"
    HOLD_REACHED = "hold_reached"  # an intermediate (GOTO) target reached
    STROKE_FAULT = "stroke_fault"
    CLOSED_BY_SPRING = "closed_by_spring"


@dataclass(frozen=True, slots=True)
class GuardContext:
    """What guards may look at."""

    position: float  # deg, the controller's feedback (sensor or twin)
    target: float  # deg, the requested target (OPEN/CLOSE/GOTO)
    open_target: float
    close_target: float
    position_source_ok: bool  # a valid position source exists
    preloaded: bool  # spring cylinder at preload pressure
    eos_tolerance: float


Guard = Callable[[GuardContext], bool]


def _always(_: GuardContext) -> bool:
    return True


def _target_above(c: GuardContext) -> bool:
    return c.position_source_ok and c.target > c.position + c.eos_tolerance


def _target_below(c: GuardContext) -> bool:
    return c.position_source_ok and c.target < c.position - c.eos_tolerance


def _ready_to_open(c: GuardContext) -> bool:
    return c.preloaded and _target_above(c)


@dataclass(frozen=True, slots=True)
class Transition:
    tid: int  # T-number
    sources: tuple[State, ...]
    target: State
    trigger: Command | Event
    guard: Guard
    guard_text: str
    description: str

    @property
    def name(self) -> str:
        return f"T{self.tid}"


_MOVING_OR_READY = (S.S3_PRELOADING, S.S4_CLOSED, S.S5_OPEN, S.S6_HOLDING, S.S9_CLOSING,
                    S.S10_OPENING, S.S11_FAULT)

TRANSITIONS: tuple[Transition, ...] = (
    Transition(0, (S.S1_OFF,), S.S2_INITIALISING, Command.POWER_ON, _always, "-",
               "power applied: self-test, fail-safe spring released"),
    Transition(1, (S.S2_INITIALISING,), S.S8_SAFE, Event.INIT_OK, _always, "-",
               "self-test passed and valve closed by the spring"),
    Transition(2, (S.S2_INITIALISING,), S.S11_FAULT, Event.INIT_FAILED, _always, "-",
               "self-test failed or valve not closed within the ESD timeout"),
    Transition(3, (S.S8_SAFE,), S.S3_PRELOADING, Command.PRELOAD, _always, "-",
               "preload the fail-safe spring (function 1)"),
    Transition(4, (S.S3_PRELOADING,), S.S4_CLOSED, Event.PRELOADED, _always, "-",
               "spring cylinder at preload pressure; solenoid holds it"),
    Transition(5, (S.S3_PRELOADING,), S.S11_FAULT, Event.PRELOAD_TIMEOUT, _always, "-",
               "preload pressure not reached in time"),
    Transition(6, (S.S4_CLOSED,), S.S10_OPENING, Command.OPEN, _ready_to_open,
               "spring preloaded, position source valid, target above position",
               "open (function 2), or GOTO a target above the position"),
    Transition(7, (S.S10_OPENING,), S.S5_OPEN, Event.OPEN_REACHED, _always, "-",
               "end of stroke at the open target"),
    Transition(8, (S.S5_OPEN,), S.S9_CLOSING, Command.CLOSE, _target_below,
               "position source valid, target below position",
               "close (function 3), or GOTO a target below the position"),
    Transition(9, (S.S9_CLOSING,), S.S4_CLOSED, Event.CLOSE_REACHED, _always, "-",
               "end of stroke at the close target"),
    Transition(10, (S.S10_OPENING,), S.S6_HOLDING, Command.HOLD, _always, "-",
               "hold position (function 5) while opening; also an intermediate GOTO target "
               "reached (event 'hold_reached')"),
    Transition(11, (S.S9_CLOSING,), S.S6_HOLDING, Command.HOLD, _always, "-",
               "hold position while closing; also 'hold_reached'"),
    Transition(12, (S.S6_HOLDING,), S.S10_OPENING, Command.OPEN, _target_above,
               "position source valid, target above position", "resume opening from hold"),
    Transition(13, (S.S6_HOLDING,), S.S9_CLOSING, Command.CLOSE, _target_below,
               "position source valid, target below position", "resume closing from hold"),
    Transition(14, (S.S10_OPENING,), S.S9_CLOSING, Command.CLOSE, _target_below,
               "position source valid, target below position", "reverse: close while opening"),
    Transition(15, (S.S9_CLOSING,), S.S10_OPENING, Command.OPEN, _target_above,
               "position source valid, target above position", "reverse: open while closing"),
    Transition(16, _MOVING_OR_READY, S.S7_ESD, Command.ESD, _always, "-",
               "emergency shutdown (function 4): solenoid released, spring closes the valve"),
    Transition(17, (S.S7_ESD,), S.S8_SAFE, Event.CLOSED_BY_SPRING, _always, "-",
               "valve closed by the spring; ESD latched until PRELOAD"),
    Transition(18, (S.S9_CLOSING, S.S10_OPENING), S.S11_FAULT, Event.STROKE_FAULT, _always, "-",
               "stroke timeout, or no valid position source while moving"),
    Transition(19, (S.S11_FAULT,), S.S2_INITIALISING, Command.RESET, _always, "-",
               "fault acknowledged: re-initialise (the spring closes the valve)"),
)

# Events that reuse a command's transition (the same edge, a different trigger).
EVENT_ALIASES: dict[Event, Command] = {Event.HOLD_REACHED: Command.HOLD}

# Commands that are accepted without a transition in these states (idempotent requests).
# OPEN while opening and CLOSE while closing are accepted (a master may retry a command whose
# answer it lost); GOTO while moving towards the new target re-targets the stroke.
_NO_OP: dict[Command, tuple[State, ...]] = {
    Command.ESD: (S.S1_OFF, S.S2_INITIALISING, S.S7_ESD, S.S8_SAFE),
    Command.HOLD: (S.S6_HOLDING,),
    Command.OPEN: (S.S10_OPENING,),
    Command.CLOSE: (S.S9_CLOSING,),
    Command.GOTO: (S.S9_CLOSING, S.S10_OPENING),
}

_GOTO_AS = {True: Command.OPEN, False: Command.CLOSE}


def refusal_for(state: State, cmd: Command, ctx: GuardContext) -> Refusal:
    """The reason a command is refused in ``state`` (only called when no transition fires)."""
    if cmd not in Command.__members__.values() or cmd == Command.NONE:
        return Refusal.UNKNOWN_COMMAND
    if state == S.S1_OFF:
        return Refusal.POWER_OFF
    if state == S.S11_FAULT:
        return Refusal.FAULT_ACTIVE
    if state in (S.S7_ESD, S.S8_SAFE) and cmd in (Command.OPEN, Command.CLOSE, Command.GOTO,
                                                  Command.HOLD):
        return Refusal.ESD_LATCHED
    if cmd in (Command.OPEN, Command.CLOSE, Command.GOTO):
        if not ctx.position_source_ok:
            return Refusal.NO_POSITION_SOURCE
        if not ctx.close_target <= ctx.target <= ctx.open_target:
            return Refusal.TARGET_OUT_OF_RANGE
        # At an end position the state, not the noisy feedback, says where the valve is: a
        # stroke ends anywhere inside the end-of-stroke band.
        if state == S.S5_OPEN and ctx.target >= ctx.open_target - ctx.eos_tolerance:
            return Refusal.ALREADY_THERE
        if state == S.S4_CLOSED and ctx.target <= ctx.close_target + ctx.eos_tolerance:
            return Refusal.ALREADY_THERE
        if state == S.S4_CLOSED and not ctx.preloaded:
            return Refusal.NOT_PRELOADED
        if abs(ctx.target - ctx.position) <= ctx.eos_tolerance and state in (
                S.S4_CLOSED, S.S5_OPEN, S.S6_HOLDING):
            return Refusal.ALREADY_THERE
    return Refusal.NOT_ALLOWED_IN_STATE


class StateMachine:
    """Holds the present state; fires the table's transitions."""

    def __init__(self, initial: State = S.S1_OFF) -> None:
        self.state = initial
        self.since = 0.0  # time of the last transition
        self.last: Transition | None = None
        self.history: list[tuple[float, Transition]] = []

    def _fire(self, tr: Transition, now: float) -> Transition:
        self.state = tr.target
        self.since = now
        self.last = tr
        self.history.append((now, tr))
        return tr

    def find(self, trigger: Command | Event, ctx: GuardContext) -> Transition | None:
        for tr in TRANSITIONS:
            if tr.trigger == trigger and self.state in tr.sources and tr.guard(ctx):
                return tr
        return None

    def command(self, cmd: Command, ctx: GuardContext, now: float
                ) -> tuple[Refusal, Transition | None]:
        """Apply a command. Returns (Refusal.NONE, transition or None) if accepted."""
        trigger = cmd
        if cmd == Command.GOTO:
            trigger = _GOTO_AS[ctx.target > ctx.position]
        if cmd in (Command.OPEN, Command.CLOSE, Command.GOTO) and not (
                ctx.close_target <= ctx.target <= ctx.open_target):
            return Refusal.TARGET_OUT_OF_RANGE, None
        tr = self.find(trigger, ctx)
        if tr is not None:
            return Refusal.NONE, self._fire(tr, now)
        if self.state in _NO_OP.get(cmd, ()):
            return Refusal.NONE, None
        return refusal_for(self.state, cmd, ctx), None

    def event(self, event: Event, ctx: GuardContext, now: float) -> Transition | None:
        """Apply an event from the firmware's supervision; one that no transition takes in
        the present state does nothing. Anything but an :class:`Event` is a programming
        error (TypeError), never silently ignored."""
        if not isinstance(event, Event):
            raise TypeError(f"not an FSM event: {event!r}")
        trigger: Command | Event = EVENT_ALIASES.get(event, event)
        tr = self.find(trigger, ctx)
        return None if tr is None else self._fire(tr, now)

    def reset(self, state: State, now: float = 0.0) -> None:
        self.state = state
        self.since = now
        self.last = None


def markdown_table() -> str:
    """The transition table as Markdown (the docs are generated from this)."""
    lines = [
        "| T | from | to | trigger | guard | meaning |",
        "|---|---|---|---|---|---|",
    ]
    for tr in TRANSITIONS:
        src = ", ".join(s.name for s in tr.sources)
        trig = f"command {tr.trigger.name}" if isinstance(tr.trigger, Command) else \
            f"event `{tr.trigger.value}`"
        lines.append(f"| T{tr.tid} | {src} | {tr.target.name} | {trig} | {tr.guard_text} | "
                     f"{tr.description} |")
    states = ["| state | name |", "|---|---|"]
    states += [f"| S{s.value} | {s.name.split('_', 1)[1].replace('_', ' ').lower()} |"
               for s in State]
    return "\n".join(states) + "\n\n" + "\n".join(lines) + "\n"


if __name__ == "__main__":  # pragma: no cover - documentation generator
    sys.stdout.write(markdown_table())
