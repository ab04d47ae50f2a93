"""The device's object dictionary as one typed table, by name.

Every object the application, the node's CiA 301 services or the master reads or writes is
named here once, with its index, sub-index, data type and access; code elsewhere uses these
names, never an index literal (``tests/profile`` checks both that this table and
``eds/sva.eds`` agree, both ways, and that no index literal appears outside this package).

CiA 443 process channels (0x6100-0x6105) have eight sub-indices each; :class:`Channel` gives
them by name instead of by arithmetic on positions.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import Any

__all__ = [
    "ALL_INDICES",
    "APPLICATION_RANGE",
    "CHANNELS",
    "CHANNEL_FIELDS",
    "COMMUNICATION_INDICES",
    "COMMUNICATION_RANGE",
    "OBJECTS",
    "PDO_COUNT",
    "SETTINGS",
    "Access",
    "Channel",
    "Cia301",
    "DataType",
    "Obj",
    "PdoParameter",
    "Setting",
    "Sva",
    "channel_of",
    "mapping_entry",
    "pdo_communication",
    "pdo_mapping",
]


class DataType(IntEnum):
    """CiA 301 data types used by the device (the EDS ``DataType`` codes)."""

    BOOLEAN = 0x01
    INTEGER8 = 0x02
    INTEGER16 = 0x03
    INTEGER32 = 0x04
    UNSIGNED8 = 0x05
    UNSIGNED16 = 0x06
    UNSIGNED32 = 0x07
    REAL32 = 0x08
    VISIBLE_STRING = 0x09
    OCTET_STRING = 0x0A
    DOMAIN = 0x0F


class Access(str, Enum):
    """EDS ``AccessType``."""

    RO = "ro"
    RW = "rw"
    WO = "wo"
    CONST = "const"


U8, U16, U32, R32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32, DataType.REAL32


@dataclass(frozen=True, slots=True)
class Obj:
    """One entry of the object dictionary (a VAR object has sub-index 0)."""

    name: str
    index: int
    subindex: int
    data_type: DataType
    access: Access = Access.RO

    @property
    def key(self) -> tuple[int, int]:
        return (self.index, self.subindex)

    def __str__(self) -> str:
        return f"0x{self.index:04X}:{self.subindex:02X} ({self.name})"


#: The eight sub-objects of a CiA 443 process channel, in sub-index order.
CHANNEL_FIELDS = ("value", "unit", "status", "upper_limit", "lower_limit",
                  "value_difference", "negative_difference", "positive_difference")
_CHANNEL_TYPES = (R32, U32, U8, R32, R32, R32, R32, R32)
_CHANNEL_ACCESS = (Access.RO, Access.RW, Access.RO, Access.RW, Access.RW, Access.RW, Access.RW,
                   Access.RW)


@dataclass(frozen=True, slots=True)
class Channel:
    """A CiA 443 process channel: ``number`` (1-based) of the record at ``index``.

    Its sub-objects sit at ``8*(number-1) + k``: k = 1 value, 2 SI unit, 3 status,
    4 upper limit, 5 lower limit, 6 value difference, 7 negative, 8 positive difference.
    """

    name: str
    index: int
    number: int

    def field(self, which: str) -> Obj:
        k = CHANNEL_FIELDS.index(which)
        return Obj(f"{self.name}.{which}", self.index, 8 * (self.number - 1) + k + 1,
                   _CHANNEL_TYPES[k], _CHANNEL_ACCESS[k])

    @property
    def value(self) -> Obj:
        return self.field("value")

    @property
    def unit(self) -> Obj:
        return self.field("unit")

    @property
    def status(self) -> Obj:
        return self.field("status")

    @property
    def upper_limit(self) -> Obj:
        return self.field("upper_limit")

    @property
    def lower_limit(self) -> Obj:
        return self.field("lower_limit")

    @property
    def value_difference(self) -> Obj:
        return self.field("value_difference")

    @property
    def negative_difference(self) -> Obj:
        return self.field("negative_difference")

    @property
    def positive_difference(self) -> Obj:
        return self.field("positive_difference")

    def fields(self) -> tuple[Obj, ...]:
        return tuple(self.field(f) for f in CHANNEL_FIELDS)


class Sva:
    """The application's objects (manufacturer 0x2000-0x5FFF and CiA 443 0x6000-0x9FFF)."""

    COMMAND = Obj("command", 0x2000, 0, U8, Access.RW)
    TARGET = Obj("target", 0x2001, 0, R32, Access.RW)
    STATE = Obj("state", 0x2002, 0, U8)
    REFUSAL = Obj("refusal", 0x2003, 0, U8)
    LAST_COMMAND = Obj("last_command", 0x2004, 0, U8)

    LOOP_PERIOD_US = Obj("loop_period_us", 0x2010, 1, U32)
    LOOP_STEPS = Obj("loop_steps", 0x2010, 2, U32)
    LOOP_OVERRUNS = Obj("loop_overruns", 0x2010, 3, U32)
    LOOP_MAX_STEP_US = Obj("loop_max_step_us", 0x2010, 4, U32)
    LOOP_TIME_MS = Obj("loop_time_ms", 0x2010, 5, U32)

    POSITION_FLAGS = Obj("position_flags", 0x2100, 1, U8)
    TORQUE_FLAGS = Obj("torque_flags", 0x2100, 2, U8)

    TEST_MODE = Obj("test_mode", 0x2101, 1, U8, Access.RW)
    FAULT_SENSOR = Obj("fault_sensor", 0x2101, 2, U8, Access.RW)
    FAULT_KIND = Obj("fault_kind", 0x2101, 3, U8, Access.RW)
    FAULT_VALUE = Obj("fault_value", 0x2101, 4, R32, Access.RW)
    FAULT_ACTION = Obj("fault_action", 0x2101, 5, U8, Access.RW)

    ETA_OPEN = Obj("eta_open", 0x2200, 1, R32)
    ETA_OPEN_VAR = Obj("eta_open_var", 0x2200, 2, R32)
    ETA_CLOSE = Obj("eta_close", 0x2200, 3, R32)
    ETA_CLOSE_VAR = Obj("eta_close_var", 0x2200, 4, R32)
    COULOMB = Obj("coulomb", 0x2200, 5, R32)
    COULOMB_VAR = Obj("coulomb_var", 0x2200, 6, R32)
    PROCESS_TORQUE = Obj("process_torque", 0x2200, 7, R32)
    PROCESS_TORQUE_VAR = Obj("process_torque_var", 0x2200, 8, R32)
    ESTIMATOR_FLAGS = Obj("estimator_flags", 0x2200, 9, U8)

    # Twin wear and trends: per 100 strokes, openings and closings counted.
    ETA_OPEN_TREND = Obj("eta_open_trend", 0x2201, 1, R32)
    ETA_CLOSE_TREND = Obj("eta_close_trend", 0x2201, 2, R32)
    COULOMB_TREND = Obj("coulomb_trend", 0x2201, 3, R32)
    STROKES = Obj("strokes", 0x2201, 4, U32)
    WEAR_FLAGS = Obj("wear_flags", 0x2201, 5, U8)
    OPEN_STEPS = Obj("open_steps", 0x2201, 6, U16)
    CLOSE_STEPS = Obj("close_steps", 0x2201, 7, U16)
    LAST_OPEN_STEP = Obj("last_open_step", 0x2201, 8, R32)
    LAST_CLOSE_STEP = Obj("last_close_step", 0x2201, 9, R32)
    SEAT_FRICTION = Obj("seat_friction", 0x2201, 10, R32)
    SEAT_FRICTION_VAR = Obj("seat_friction_var", 0x2201, 11, R32)

    MAX_SPEED_RPM = Obj("max_speed_rpm", 0x2300, 1, U16, Access.RW)
    EOS_TOLERANCE_DEG = Obj("eos_tolerance_deg", 0x2300, 2, R32, Access.RW)
    STROKE_TIMEOUT_S = Obj("stroke_timeout_s", 0x2300, 3, U16, Access.RW)
    STUCK_WINDOW_MS = Obj("stuck_window_ms", 0x2301, 1, U16, Access.RW)
    RECOVERY_TIME_MS = Obj("recovery_time_ms", 0x2301, 2, U32, Access.RW)
    RANGE_DEBOUNCE = Obj("range_debounce", 0x2301, 3, U8, Access.RW)

    MOTOR_SPEED_RPM = Obj("motor_speed_rpm", 0x2400, 1, R32)
    MOTOR_CURRENT_A = Obj("motor_current_a", 0x2400, 2, R32)

    # Master supervision: a heartbeat consumer for the master, armed from power-on, and the
    # application's reaction when it is lost (docs/master-supervision.md).
    MASTER_NODE_ID = Obj("master_node_id", 0x2500, 1, U8, Access.RW)  # 0 = none
    MASTER_HEARTBEAT_MS = Obj("master_heartbeat_ms", 0x2500, 2, U16, Access.RW)  # 0 = off
    MASTER_LOSS_REACTION = Obj("master_loss_reaction", 0x2500, 3, U8, Access.RW)
    MASTER_STATE = Obj("master_state", 0x2500, 4, U8)  # MasterState
    MASTER_LOSSES = Obj("master_losses", 0x2500, 5, U16)  # since power-on / reset node
    MASTER_REACTION_COMMAND = Obj("master_reaction_command", 0x2500, 6, U8)  # Command applied

    # The last strokes, newest last, as one read-only DOMAIN (docs/block-transfer.md for its
    # layout); long enough that a block upload is the transfer to read it with.
    STROKE_LOG = Obj("stroke_log", 0x2600, 0, DataType.DOMAIN)
    # The last completed stroke's torque against angle (docs/block-transfer.md), read-only.
    VALVE_SIGNATURE = Obj("valve_signature", 0x2601, 0, DataType.DOMAIN)

    HARDWARE_MODULE_VERSION = Obj("hardware_module_version", 0x6001, 1, U32)

    # CiA 443 0x6012 CAN error counters, two lines (layout assumed: docs/line-redundancy.md).
    LINE_A_TX_ERRORS = Obj("line_a_tx_errors", 0x6012, 1, U32)
    LINE_A_RX_ERRORS = Obj("line_a_rx_errors", 0x6012, 2, U32)
    LINE_A_BUS_OFF = Obj("line_a_bus_off", 0x6012, 3, U32)
    LINE_B_TX_ERRORS = Obj("line_b_tx_errors", 0x6012, 4, U32)
    LINE_B_RX_ERRORS = Obj("line_b_rx_errors", 0x6012, 5, U32)
    LINE_B_BUS_OFF = Obj("line_b_bus_off", 0x6012, 6, U32)
    ACTIVE_LINE = Obj("active_line", 0x6012, 7, U8)  # Line: 0 = A (default), 1 = B
    LINE_SWITCHES = Obj("line_switches", 0x6012, 8, U16)

    # CiA 443 process channels.
    P_A = Channel("p_a", 0x6100, 1)  # chamber A, bar abs
    P_B = Channel("p_b", 0x6100, 2)  # chamber B
    P_SPRING = Channel("p_spring", 0x6100, 3)  # spring cylinder
    P_COMP = Channel("p_comp", 0x6100, 4)  # compensator
    OIL_TEMPERATURE = Channel("oil_temperature", 0x6101, 1)  # degC
    POSITION = Channel("position", 0x6103, 1)  # reported: sensor, or twin when substituted
    POSITION_SENSOR = Channel("position_sensor", 0x6103, 2)  # raw sensor reading
    POSITION_TWIN = Channel("position_twin", 0x6103, 3)
    TORQUE = Channel("torque", 0x6105, 1)  # reported, N m
    TORQUE_SENSOR = Channel("torque_sensor", 0x6105, 2)
    TORQUE_TWIN = Channel("torque_twin", 0x6105, 3)


class Cia301:
    """Communication objects (0x1000-0x1FFF) the node's services and the master use."""

    DEVICE_TYPE = Obj("device_type", 0x1000, 0, U32)
    ERROR_REGISTER = Obj("error_register", 0x1001, 0, U8)
    ERROR_HISTORY = 0x1003  # ARRAY: sub 0 count, sub 1.. newest first
    SYNC_COB_ID = Obj("sync_cob_id", 0x1005, 0, U32, Access.RW)
    DEVICE_NAME = Obj("device_name", 0x1008, 0, DataType.VISIBLE_STRING, Access.CONST)
    HARDWARE_VERSION = Obj("hardware_version", 0x1009, 0, DataType.VISIBLE_STRING,
                           Access.CONST)
    SOFTWARE_VERSION = Obj("software_version", 0x100A, 0, DataType.VISIBLE_STRING,
                           Access.CONST)
    STORE_PARAMETERS = 0x1010  # ARRAY: sub 1 all, 2 communication, 3 application
    RESTORE_DEFAULTS = 0x1011
    EMCY_COB_ID = Obj("emcy_cob_id", 0x1014, 0, U32)
    EMCY_INHIBIT = Obj("emcy_inhibit", 0x1015, 0, U16, Access.RW)
    HEARTBEAT_CONSUMER = 0x1016  # ARRAY of UNSIGNED32: node-ID << 16 | time ms
    HEARTBEAT_PRODUCER = Obj("heartbeat_producer", 0x1017, 0, U16, Access.RW)
    IDENTITY = 0x1018  # RECORD: 1 vendor-ID, 2 product code, 3 revision, 4 serial number
    VENDOR_ID = Obj("vendor_id", 0x1018, 1, U32)
    PRODUCT_CODE = Obj("product_code", 0x1018, 2, U32)
    REVISION = Obj("revision", 0x1018, 3, U32)
    SERIAL_NUMBER = Obj("serial_number", 0x1018, 4, U32)
    ERROR_BEHAVIOUR = Obj("error_behaviour", 0x1029, 1, U8, Access.RW)
    RPDO_COMMUNICATION = 0x1400  # + n-1
    RPDO_MAPPING = 0x1600
    TPDO_COMMUNICATION = 0x1800
    TPDO_MAPPING = 0x1A00
    # -- program control (CiA 302-3, used by CiA 443): sva.node.program, docs/siis-startup.md
    PROGRAM_CONTROL_ARRAY = 0x1F51  # ARRAY: sub 1 program 1
    PROGRAM_CONTROL = Obj("program_control", 0x1F51, 1, U8, Access.RW)
    PROGRAM_IDENTIFICATION = 0x1F56  # ARRAY (CiA 302-3)
    PROGRAM_SOFTWARE_ID = Obj("program_software_id", 0x1F56, 1, U32)
    FLASH_STATUS = 0x1F57
    PROGRAM_FLASH_STATUS = Obj("program_flash_status", 0x1F57, 1, U32)
    # -- end of program control
    # -- bus-line redundancy (CiA 302-6 as [BG] codes it; units: docs/line-redundancy.md) --
    REDUNDANCY = 0x1F60  # RECORD
    MAX_TX_DELAY_MS = Obj("max_tx_delay_ms", 0x1F60, 1, U16, Access.RW)
    EVALUATION_POWER_ON_MS = Obj("evaluation_power_on_ms", 0x1F60, 2, U16, Access.RW)
    EVALUATION_RESET_MS = Obj("evaluation_reset_ms", 0x1F60, 3, U16, Access.RW)
    CHANNEL_ERROR_THRESHOLD = Obj("channel_error_threshold", 0x1F60, 4, U8, Access.RW)
    CHANNEL_ERROR_COUNTER = Obj("channel_error_counter", 0x1F60, 5, U8)


class PdoParameter(IntEnum):
    """Sub-indices of a PDO communication parameter record (0x1400+n / 0x1800+n, CiA 301).

    The mapping record (0x1600+n / 0x1A00+n) has the number of entries at sub 0 and entry k
    at sub k, each ``index << 16 | subindex << 8 | bit length`` (:func:`mapping_entry`).
    """

    COB_ID = 1
    TRANSMISSION_TYPE = 2
    INHIBIT_TIME = 3  # 100 us units
    EVENT_TIMER = 5  # ms


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry (UNSIGNED32) for ``bits`` of object ``index:subindex``."""
    return index << 16 | subindex << 8 | bits


#: Number of RPDOs and TPDOs the device has.
PDO_COUNT = 4
#: The index ranges of the CiA 301 areas: communication objects, application objects
#: (manufacturer-specific and device profile), and the whole dictionary.
COMMUNICATION_RANGE = range(0x1000, 0x2000)
APPLICATION_RANGE = range(0x2000, 0xA000)
ALL_INDICES = range(0x0000, 0x10000)
#: Every communication index the EDS holds (the profile-vs-EDS test checks this both ways).
COMMUNICATION_INDICES: frozenset[int] = frozenset({
    Cia301.DEVICE_TYPE.index, Cia301.ERROR_REGISTER.index, Cia301.ERROR_HISTORY,
    Cia301.SYNC_COB_ID.index, Cia301.DEVICE_NAME.index, Cia301.HARDWARE_VERSION.index,
    Cia301.SOFTWARE_VERSION.index, Cia301.STORE_PARAMETERS, Cia301.RESTORE_DEFAULTS,
    Cia301.EMCY_COB_ID.index, Cia301.EMCY_INHIBIT.index, Cia301.HEARTBEAT_CONSUMER,
    Cia301.HEARTBEAT_PRODUCER.index, Cia301.IDENTITY, Cia301.ERROR_BEHAVIOUR.index,
    *(Cia301.RPDO_COMMUNICATION + n for n in range(PDO_COUNT)),
    *(Cia301.RPDO_MAPPING + n for n in range(PDO_COUNT)),
    *(Cia301.TPDO_COMMUNICATION + n for n in range(PDO_COUNT)),
    *(Cia301.TPDO_MAPPING + n for n in range(PDO_COUNT)),
    Cia301.PROGRAM_CONTROL_ARRAY, Cia301.PROGRAM_IDENTIFICATION, Cia301.FLASH_STATUS,
    Cia301.REDUNDANCY,  # bus-line redundancy (docs/line-redundancy.md)
})


def pdo_communication(kind: str, number: int) -> int:
    """Index of the communication parameter of RPDO/TPDO ``number`` (1-based)."""
    if not 1 <= number <= PDO_COUNT:
        raise ValueError(f"PDO number must be 1..{PDO_COUNT}, not {number}")
    base = {"rpdo": Cia301.RPDO_COMMUNICATION, "tpdo": Cia301.TPDO_COMMUNICATION}[kind]
    return base + number - 1


def pdo_mapping(kind: str, number: int) -> int:
    """Index of the mapping parameter of RPDO/TPDO ``number`` (1-based)."""
    if not 1 <= number <= PDO_COUNT:
        raise ValueError(f"PDO number must be 1..{PDO_COUNT}, not {number}")
    base = {"rpdo": Cia301.RPDO_MAPPING, "tpdo": Cia301.TPDO_MAPPING}[kind]
    return base + number - 1


def _members(cls: type, kind: type) -> tuple[Any, ...]:
    return tuple(v for k, v in vars(cls).items() if not k.startswith("_") and isinstance(v, kind))


#: Every plain application object, and every process channel.
OBJECTS: tuple[Obj, ...] = _members(Sva, Obj)
CHANNELS: tuple[Channel, ...] = _members(Sva, Channel)


def channel_of(index: int, subindex: int) -> tuple[Channel, str] | None:
    """The channel and field name a sub-index of a CiA 443 record belongs to."""
    for ch in CHANNELS:
        if ch.index == index and 8 * (ch.number - 1) < subindex <= 8 * ch.number:
            return ch, CHANNEL_FIELDS[(subindex - 1) % 8]
    return None


@dataclass(frozen=True, slots=True)
class Setting:
    """A live setting: an object and the configuration key it sets.

    The object holds ``config value / scale`` (e.g. milliseconds for a time configured in
    seconds: ``scale = 1e-3``); ``integer`` says the object's type is an integer.
    """

    obj: Obj
    section: str  # "controller" or "detector"
    key: str
    scale: float = 1.0

    @property
    def integer(self) -> bool:
        return self.obj.data_type != DataType.REAL32

    def to_config(self, raw: float) -> float:
        return float(raw) * self.scale

    def to_object(self, value: float) -> float | int:
        v = value / self.scale
        return round(v) if self.integer else v


SETTINGS: tuple[Setting, ...] = (
    Setting(Sva.MAX_SPEED_RPM, "controller", "max_speed_rpm"),
    Setting(Sva.EOS_TOLERANCE_DEG, "controller", "eos_tolerance_deg"),
    Setting(Sva.STROKE_TIMEOUT_S, "controller", "stroke_timeout"),
    Setting(Sva.STUCK_WINDOW_MS, "detector", "stuck_window", 1e-3),
    Setting(Sva.RECOVERY_TIME_MS, "detector", "recovery_time", 1e-3),
    Setting(Sva.RANGE_DEBOUNCE, "detector", "range_debounce"),
)
