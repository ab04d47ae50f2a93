"""Vocabulary shared by the state machine, the actuator loop, the CANopen node and the master.

Numbers are part of the device interface (they travel in CANopen objects): never renumber.
"""

from __future__ import annotations

from enum import IntEnum


class State(IntEnum):
    """Actuator states S1-S11 (paper Figure 3 numbering where known: S9 closing, S10 opening)."""

    S1_OFF = 1
    S2_INITIALISING = 2
    S3_PRELOADING = 3
    S4_CLOSED = 4
    S5_OPEN = 5
    S6_HOLDING = 6
    S7_ESD = 7
    S8_SAFE = 8
    S9_CLOSING = 9
    S10_OPENING = 10
    S11_FAULT = 11


class Command(IntEnum):
    """Commands accepted by the actuator (object 0x2000 on the bus)."""

    NONE = 0
    OPEN = 1
    CLOSE = 2
    ESD = 3
    HOLD = 4
    PRELOAD = 5
    RESET = 6
    POWER_ON = 7
    GOTO = 8  # move to the target position object (0x2001)


class Refusal(IntEnum):
    """Why a command was refused (object 0x2003); NONE = accepted."""

    NONE = 0
    NOT_ALLOWED_IN_STATE = 1
    ESD_LATCHED = 2
    NOT_PRELOADED = 3
    FAULT_ACTIVE = 4
    NO_POSITION_SOURCE = 5
    ALREADY_THERE = 6
    TARGET_OUT_OF_RANGE = 7
    POWER_OFF = 8
    UNKNOWN_COMMAND = 9


REFUSAL_TEXT: dict[Refusal, str] = {
    Refusal.NONE: "accepted",
    Refusal.NOT_ALLOWED_IN_STATE: "command not allowed in the present state",
    Refusal.ESD_LATCHED: "ESD latched: preload the fail-safe spring first",
    Refusal.NOT_PRELOADED: "fail-safe spring not preloaded",
    Refusal.FAULT_ACTIVE: "actuator fault active: reset first",
    Refusal.NO_POSITION_SOURCE: "no valid position source (sensor faulty and twin unavailable)",
    Refusal.ALREADY_THERE: "valve already at the requested position",
    Refusal.TARGET_OUT_OF_RANGE: "target position outside the valve travel",
    Refusal.POWER_OFF: "actuator is off: power on first",
    Refusal.UNKNOWN_COMMAND: "unknown command code",
}


class Source(IntEnum):
    """Where a reported value comes from."""

    SENSOR = 0
    TWIN = 1


class FaultKind(IntEnum):
    """Injectable sensor faults (object 0x2101 sub 'kind')."""

    NONE = 0
    STUCK = 1  # stuck at a given value
    ZERO_VOLT = 2  # 0 V / open circuit: reads the bottom of the range
    BIAS = 3
    DRIFT = 4  # bias growing linearly with time
    NOISE_BURST = 5
    SPIKE = 6  # a single-sample spike of the given amplitude
    FROZEN = 7  # holds the last value read before the fault
