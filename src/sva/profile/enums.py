"""The device's vocabulary: every code that travels in a CANopen object, frame or EMCY.

Numbers are part of the device interface (they travel on the bus): never renumber.
This module imports nothing of the project, so that every layer (plant, firmware, world,
node, master) can use it.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag


class State(IntEnum):
    """Actuator states S1-S11 (paper Figure 3 numbering where known: S9 closing, S10 opening);
    object 0x2002."""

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
    """Commands accepted by the actuator (object 0x2000)."""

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
    """Injectable sensor faults (object 0x2101 sub 3)."""

    NONE = 0
    STUCK = 1  # stuck at a given value
    ZERO_VOLT = 2  # 0 V / open circuit: reads the bottom of the range
    BIAS = 3
    DRIFT = 4  # bias growing linearly with time
    NOISE_BURST = 5
    SPIKE = 6  # a single-sample spike of the given amplitude
    FROZEN = 7  # holds the last value read before the fault


class SensorId(IntEnum):
    """The actuator's redundant sensors, numbered as in 0x2101 sub 2 (fault sensor select)."""

    POSITION = 1
    TORQUE = 2

    @property
    def key(self) -> str:
        """Lower-case name used in configuration, reports and the command line."""
        return self.name.lower()

    @classmethod
    def parse(cls, name: str | int | SensorId) -> SensorId:
        """``"position"``, ``"TORQUE"``, 1, 2 or a member; ValueError otherwise."""
        if isinstance(name, SensorId):
            return name
        if isinstance(name, int):
            return cls(name)
        try:
            return cls[name.strip().upper()]
        except KeyError:
            raise ValueError(f"unknown sensor {name!r} (one of "
                             f"{', '.join(s.key for s in cls)})") from None


class FaultAction(IntEnum):
    """0x2101 sub 5: what to do with the fault described by subs 2-4."""

    NONE = 0
    INJECT = 1
    CLEAR = 2


class SensorFlags(IntFlag):
    """0x2100 sub 1 (position) / sub 2 (torque): a sensor's health as the firmware sees it."""

    FAULTY = 0x01  # declared faulty
    STUCK = 0x02  # stuck-at detected
    OUT_OF_RANGE = 0x04  # out-of-range detected
    SUBSTITUTED = 0x08  # substituted by the twin
    INJECTED = 0x10  # fault injected (test mode)
    RESIDUAL = 0x20  # drifts at rest or disagrees with the twin beyond its variance
    NOISY = 0x40  # noisier than the sensor's own noise

    def names(self) -> list[str]:
        return [f.name or "" for f in SensorFlags if f in self]


class ChannelStatus(IntFlag):
    """Status byte of a CiA 443 process channel (sub-index 8(n-1)+3)."""

    INVALID = 0x01
    SUBSTITUTED = 0x02  # substituted by the twin
    ABOVE_UPPER = 0x04
    BELOW_LOWER = 0x08

    def names(self) -> list[str]:
        return [f.name or "" for f in ChannelStatus if f in self]


class EstimatorFlags(IntFlag):
    """0x2200 sub 9: estimation suspended because its sensor is not vouched for."""

    OPEN_FROZEN = 0x01
    CLOSE_FROZEN = 0x02
    FRICTION_FROZEN = 0x04


class ErrorRegister(IntFlag):
    """Bits of 0x1001 (CiA 301)."""

    GENERIC = 0x01
    CURRENT = 0x02
    VOLTAGE = 0x04
    TEMPERATURE = 0x08
    COMMUNICATION = 0x10
    DEVICE_PROFILE = 0x20
    MANUFACTURER = 0x80


class EmcyCode(IntEnum):
    """EMCY error codes the device sends (CiA 301 table 21, and the device's own)."""

    ERROR_RESET = 0x0000
    GENERIC = 0x1000
    DEVICE_HARDWARE = 0x5000
    POSITION_SENSOR = 0x5001  # position sensor declared faulty, substituted by the twin
    TORQUE_SENSOR = 0x5002  # torque sensor declared faulty, substituted by the twin
    DEVICE_SOFTWARE = 0x6000  # the application loop failed
    COMMUNICATION = 0x8100  # generic communication error: a CAN line failed (line switch)
    CAN_OVERRUN = 0x8110
    CAN_ERROR_PASSIVE = 0x8120
    HEARTBEAT = 0x8130  # life guard / heartbeat consumer timeout
    BUS_OFF_RECOVERED = 0x8140
    PDO_LENGTH = 0x8210  # PDO not processed: too short
    PDO_LENGTH_EXCEEDED = 0x8220
    RPDO_TIMEOUT = 0x8250
    DEVICE_SPECIFIC = 0xFF00  # the actuator's fault state S11
    EFFICIENCY_STEP = 0xFF01  # a step in a pump efficiency (sudden leak), twin re-converging


#: Which sensor an EMCY code reports, and the code of each sensor.
EMCY_OF_SENSOR: dict[SensorId, EmcyCode] = {
    SensorId.POSITION: EmcyCode.POSITION_SENSOR,
    SensorId.TORQUE: EmcyCode.TORQUE_SENSOR,
}

EMCY_TEXT: dict[int, str] = {
    EmcyCode.ERROR_RESET: "error reset / no error",
    EmcyCode.POSITION_SENSOR: "position sensor faulty (substituted by the twin)",
    EmcyCode.TORQUE_SENSOR: "torque sensor faulty (substituted by the twin)",
    EmcyCode.DEVICE_SOFTWARE: "device software: application loop failed",
    EmcyCode.DEVICE_SPECIFIC: "actuator fault (S11)",
    EmcyCode.EFFICIENCY_STEP: "pump efficiency step (sudden leak), twin re-converging",
    EmcyCode.CAN_OVERRUN: "CAN overrun",
    EmcyCode.CAN_ERROR_PASSIVE: "CAN error passive",
    EmcyCode.HEARTBEAT: "life guard / heartbeat error",
    EmcyCode.BUS_OFF_RECOVERED: "recovered from bus-off",
    EmcyCode.COMMUNICATION: "communication: a CAN line failed, the node switched lines",
    EmcyCode.PDO_LENGTH: "PDO not processed: length error",
    EmcyCode.PDO_LENGTH_EXCEEDED: "PDO length exceeded",
    EmcyCode.RPDO_TIMEOUT: "RPDO timeout",
}

#: CiA 301 error code classes: (value, mask, text); the first match wins.
EMCY_CLASSES: tuple[tuple[int, int, str], ...] = (
    (0x1000, 0xFF00, "generic error"),
    (0x2000, 0xF000, "current"),
    (0x3000, 0xF000, "voltage"),
    (0x4000, 0xF000, "temperature"),
    (0x5000, 0xFF00, "device hardware"),
    (0x6000, 0xF000, "device software"),
    (0x7000, 0xFF00, "additional modules"),
    (0x8000, 0xF000, "monitoring"),
    (0x9000, 0xFF00, "external error"),
    (0xF000, 0xFF00, "additional functions"),
    (0xFF00, 0xFF00, "device specific"),
)
#: The class of the communication errors (0x8xxx): they belong to the communication objects.
EMCY_MONITORING_CLASS = (0x8000, 0xF000)


def emcy_description(code: int) -> str:
    """Text for an EMCY code: the device's own, else its CiA 301 class."""
    text = EMCY_TEXT.get(code)
    if text is not None:
        return text
    for value, mask, name in EMCY_CLASSES:
        if code & mask == value:
            return name
    return "unknown"


class NmtState(IntEnum):
    """NMT states, numbered as in the heartbeat / boot-up byte (CiA 301)."""

    INITIALISING = 0x00  # the boot-up message
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class ErrorBehaviour(IntEnum):
    """0x1029 sub 1: the NMT state to enter on a communication error (CiA 301)."""

    PRE_OPERATIONAL = 0  # only from OPERATIONAL
    NO_CHANGE = 1
    STOPPED = 2


class MasterLossReaction(IntEnum):
    """0x2500 sub 3: what the actuator does when the master's heartbeat is lost.

    Each reaction is a command the firmware receives from the node (the same path as a
    command from the bus): HOLD stops a stroke where it is; FAIL_SAFE closes the valve with the
    drive (the fail-safe position of this spring-return, fail-close actuator), and ESD if the
    firmware cannot close under control (no position source, actuator fault); ESD releases the
    spring (latched until PRELOAD). The default is FAIL_SAFE (docs/master-supervision.md).
    """

    NONE = 0
    HOLD = 1
    FAIL_SAFE = 2
    ESD = 3


class MasterState(IntEnum):
    """0x2500 sub 4: the master heartbeat consumer's view of the master."""

    NOT_MONITORED = 0  # no master configured (0x2500 sub 1 or sub 2 is 0)
    WAITING = 1  # armed (from power-on or from the configuration), no heartbeat seen yet
    ALIVE = 2
    LOST = 3  # timed out; ALIVE again with the next heartbeat


#: 0x1010 / 0x1011 signatures: "save" and "load" as little-endian ASCII (CiA 301).
STORE_SIGNATURE = 0x65766173
RESTORE_SIGNATURE = 0x64616F6C


class NmtCommand(IntEnum):
    """NMT command specifiers (CiA 301)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class WearFlags(IntFlag):
    """0x2201 sub 5: a step (sudden change, e.g. a leak) detected in a pump efficiency; set from
    the detection to the end of the next complete stroke of that direction (re-converging)."""

    OPEN_STEP = 0x01
    CLOSE_STEP = 0x02


# -- bus-line redundancy (docs/line-redundancy.md) ---------------------------------------------
class Line(IntEnum):
    """A CAN line of a two-line (CiA 302-6) node: 0x6012 sub 7, the EMCY line-fault bytes."""

    A = 0  # the default line (the first --bus)
    B = 1  # the redundant line

    @property
    def other(self) -> Line:
        return Line.B if self is Line.A else Line.A


class LineFault(IntEnum):
    """Byte 3 (first manufacturer byte) of the line-fault EMCY 0x8100: why the line was left."""

    TX_ERRORS = 1  # the channel error counter reached 0x1F60 sub 4 (sends failing)
    SILENT = 2  # heartbeats heard on the other line only, for a whole evaluation window
    EVALUATION = 3  # the power-on / reset-communication evaluation chose the other line
