"""Values the SVA master hands out: process data, EMCY records, the status snapshot.

Object numbers are the device's (``docs/object-dictionary.md``, generated from
``eds/sva.eds``); the TPDO mapping is never assumed: the master reads it from the device and
decodes whatever objects it carries (:class:`ProcessData` looks them up by index/sub-index).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntFlag
from typing import Any, NamedTuple

from sva.profile import Refusal, Source, State

__all__ = [
    "EMCY_ACTUATOR_FAULT",
    "EMCY_POSITION_SENSOR",
    "EMCY_TORQUE_SENSOR",
    "ChannelStatus",
    "EmcyRecord",
    "Estimate",
    "ProcessData",
    "Sample",
    "SensorFlags",
    "Status",
    "TpdoConfig",
    "TwinEstimates",
]

ObjectKey = tuple[int, int]

# Manufacturer objects.
OD_COMMAND = 0x2000
OD_TARGET = 0x2001
OD_STATE = 0x2002
OD_REFUSAL = 0x2003
OD_SENSOR_STATUS = 0x2100
OD_FAULT_INJECTION = 0x2101
OD_TWIN_PARAMETERS = 0x2200
OD_DETECTOR = 0x2301
# CiA 443 channels: channel n at sub-indices 8(n-1)+1 (value) and 8(n-1)+3 (status).
OD_ROTATIONAL = 0x6103
OD_ANALOGUE = 0x6105
# CiA 301.
OD_ERROR_REGISTER = 0x1001
OD_ERROR_HISTORY = 0x1003

KEY_STATE: ObjectKey = (OD_STATE, 0)
KEY_REFUSAL: ObjectKey = (OD_REFUSAL, 0)
KEY_POSITION: ObjectKey = (OD_ROTATIONAL, 1)
KEY_POSITION_STATUS: ObjectKey = (OD_ROTATIONAL, 3)
KEY_TWIN_POSITION: ObjectKey = (OD_ROTATIONAL, 17)
KEY_TORQUE: ObjectKey = (OD_ANALOGUE, 1)
KEY_TORQUE_STATUS: ObjectKey = (OD_ANALOGUE, 3)
KEY_TWIN_TORQUE: ObjectKey = (OD_ANALOGUE, 17)
KEY_POSITION_FLAGS: ObjectKey = (OD_SENSOR_STATUS, 1)
KEY_TORQUE_FLAGS: ObjectKey = (OD_SENSOR_STATUS, 2)

EMCY_RESET = 0x0000
EMCY_POSITION_SENSOR = 0x5001
EMCY_TORQUE_SENSOR = 0x5002
EMCY_ACTUATOR_FAULT = 0xFF00

_EMCY_SENSOR = {EMCY_POSITION_SENSOR: "position", EMCY_TORQUE_SENSOR: "torque"}
_EMCY_TEXT = {
    EMCY_RESET: "error reset / no error",
    EMCY_POSITION_SENSOR: "position sensor faulty (substituted by the twin)",
    EMCY_TORQUE_SENSOR: "torque sensor faulty (substituted by the twin)",
    EMCY_ACTUATOR_FAULT: "actuator fault (S11)",
    0x8110: "CAN overrun",
    0x8120: "CAN error passive",
    0x8130: "life guard / heartbeat error",
    0x8140: "recovered from bus-off",
    0x8210: "PDO not processed: length error",
    0x8220: "PDO length exceeded",
    0x8250: "RPDO timeout",
}
# CiA 301 error code classes: (value, mask, text), the first match wins.
_EMCY_CLASSES = (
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
_ERROR_REGISTER_BITS = ("generic", "current", "voltage", "temperature", "communication",
                        "device profile", "reserved", "manufacturer")


class SensorFlags(IntFlag):
    """0x2100 sub 1 (position) / sub 2 (torque) sensor flags."""

    FAULTY = 0x01  # declared faulty
    STUCK = 0x02  # stuck-at detected
    OUT_OF_RANGE = 0x04  # out-of-range detected
    SUBSTITUTED = 0x08  # substituted by the twin
    INJECTED = 0x10  # fault injected (test mode)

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


@dataclass(frozen=True)
class Sample:
    """One value of a TPDO-mapped object as last received.

    :ivar value: decoded value.
    :ivar timestamp: the CAN frame's timestamp (python-can's clock).
    :ivar received: :func:`time.monotonic` when the master decoded the frame.
    :ivar seq: the master's frame counter at that frame (later frames have larger numbers).
    :ivar cob_id: the TPDO it came in.
    """

    value: int | float
    timestamp: float
    received: float
    seq: int
    cob_id: int


def _source(status: int | float | None, flags: int | float | None) -> Source | None:
    """The source of a reported value: status byte bit 1, else the 0x2100 SUBSTITUTED flag."""
    if status is not None:
        return Source.TWIN if int(status) & ChannelStatus.SUBSTITUTED else Source.SENSOR
    if flags is not None:
        return Source.TWIN if int(flags) & SensorFlags.SUBSTITUTED else Source.SENSOR
    return None


@dataclass(frozen=True)
class ProcessData:
    """A consistent snapshot of everything received by TPDO (``None``: not received / not
    mapped in any enabled TPDO)."""

    samples: Mapping[ObjectKey, Sample] = field(default_factory=dict)
    #: Number of TPDO frames decoded so far.
    seq: int = 0
    #: :func:`time.monotonic` of the newest frame, or ``None``.
    received: float | None = None

    def sample(self, index: int, subindex: int = 0) -> Sample | None:
        return self.samples.get((index, subindex))

    def value(self, index: int, subindex: int = 0) -> int | float | None:
        s = self.samples.get((index, subindex))
        return None if s is None else s.value

    def _float(self, key: ObjectKey) -> float | None:
        v = self.value(*key)
        return None if v is None else float(v)

    def _int(self, key: ObjectKey) -> int | None:
        v = self.value(*key)
        return None if v is None else int(v)

    @property
    def state(self) -> State | None:
        v = self._int(KEY_STATE)
        try:
            return None if v is None else State(v)
        except ValueError:
            return None

    @property
    def state_seq(self) -> int | None:
        """Frame number of the last state sample (see :attr:`Sample.seq`)."""
        s = self.samples.get(KEY_STATE)
        return None if s is None else s.seq

    @property
    def last_refusal(self) -> Refusal | None:
        v = self._int(KEY_REFUSAL)
        try:
            return None if v is None else Refusal(v)
        except ValueError:
            return None

    @property
    def position(self) -> float | None:
        """Reported position (deg), sensor or twin-substituted (0x6103 sub 1)."""
        return self._float(KEY_POSITION)

    @property
    def position_status(self) -> ChannelStatus | None:
        v = self._int(KEY_POSITION_STATUS)
        return None if v is None else ChannelStatus(v & 0xFF)

    @property
    def position_flags(self) -> SensorFlags | None:
        v = self._int(KEY_POSITION_FLAGS)
        return None if v is None else SensorFlags(v & 0x1F)

    @property
    def position_source(self) -> Source | None:
        return _source(self.value(*KEY_POSITION_STATUS), self.value(*KEY_POSITION_FLAGS))

    @property
    def torque(self) -> float | None:
        """Reported torque (N m), sensor or twin-substituted (0x6105 sub 1)."""
        return self._float(KEY_TORQUE)

    @property
    def torque_status(self) -> ChannelStatus | None:
        v = self._int(KEY_TORQUE_STATUS)
        return None if v is None else ChannelStatus(v & 0xFF)

    @property
    def torque_flags(self) -> SensorFlags | None:
        v = self._int(KEY_TORQUE_FLAGS)
        return None if v is None else SensorFlags(v & 0x1F)

    @property
    def torque_source(self) -> Source | None:
        return _source(self.value(*KEY_TORQUE_STATUS), self.value(*KEY_TORQUE_FLAGS))

    @property
    def twin_position(self) -> float | None:
        return self._float(KEY_TWIN_POSITION)

    @property
    def twin_torque(self) -> float | None:
        return self._float(KEY_TWIN_TORQUE)


@dataclass(frozen=True)
class EmcyRecord:
    """One EMCY frame received from the node (CiA 301: code, error register, 5 bytes)."""

    code: int
    register: int
    manufacturer: bytes
    timestamp: float
    received: float
    #: Length of the frame (a conforming EMCY has 8 bytes; shorter ones are zero-padded).
    length: int = 8

    @classmethod
    def decode(cls, data: bytes, timestamp: float, received: float) -> EmcyRecord:
        padded = bytes(data[:8]).ljust(8, b"\x00")
        code, register, manufacturer = struct.unpack("<HB5s", padded)
        return cls(code, register, manufacturer, timestamp, received, len(data))

    @property
    def is_reset(self) -> bool:
        """Error reset / no error (code 0x0000)."""
        return self.code == EMCY_RESET

    @property
    def sensor(self) -> str | None:
        """``position`` / ``torque`` for the sensor EMCYs 0x5001 / 0x5002."""
        return _EMCY_SENSOR.get(self.code)

    @property
    def sensor_flags(self) -> SensorFlags | None:
        """The sensor's 0x2100 flags when the EMCY was raised (manufacturer byte 1)."""
        if self.sensor is None:
            return None
        return SensorFlags(self.manufacturer[1] & 0x1F)

    @property
    def register_bits(self) -> list[str]:
        return [name for bit, name in enumerate(_ERROR_REGISTER_BITS) if self.register >> bit & 1]

    @property
    def description(self) -> str:
        text = _EMCY_TEXT.get(self.code)
        if text is not None:
            return text
        for value, mask, name in _EMCY_CLASSES:
            if self.code & mask == value:
                return name
        return "unknown"

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "code": f"0x{self.code:04X}",
            "description": self.description,
            "register": self.register,
            "register_bits": self.register_bits,
            "manufacturer": self.manufacturer.hex(),
            "timestamp": self.timestamp,
        }
        if self.sensor is not None:
            flags = self.sensor_flags
            out["sensor"] = self.sensor
            out["sensor_flags"] = flags.names() if flags is not None else []
        return out

    def __str__(self) -> str:
        return f"EMCY 0x{self.code:04X} {self.description} (register 0x{self.register:02X}, " \
               f"data {self.manufacturer.hex()})"


class Estimate(NamedTuple):
    """A twin parameter estimate and its variance (0x2200)."""

    value: float
    variance: float


@dataclass(frozen=True)
class TwinEstimates:
    """The twin's parameter estimates, read by SDO from 0x2200 (parameters, not process
    data). ``frozen_flags`` is sub 9: bit 0 open, bit 1 close, bit 2 friction estimation
    frozen."""

    eta_open: Estimate
    eta_close: Estimate
    coulomb_friction: Estimate
    process_torque_bias: Estimate
    frozen_flags: int

    def to_dict(self) -> dict[str, Any]:
        def est(e: Estimate) -> dict[str, float]:
            return {"value": e.value, "variance": e.variance}

        return {
            "eta_open": est(self.eta_open),
            "eta_close": est(self.eta_close),
            "coulomb_friction_nm": est(self.coulomb_friction),
            "process_torque_bias_nm": est(self.process_torque_bias),
            "frozen_flags": self.frozen_flags,
        }


@dataclass(frozen=True)
class Status:
    """What :meth:`SvaMaster.status() <sva.master.client.SvaMaster.status>` reports.

    Process values (state, position, torque, flags, twin values) come from the TPDOs;
    ``twin_via`` tells whether the twin values came by TPDO or (not mapped) by SDO.
    ``estimates``, ``error_register`` and ``error_history`` (0x1003, newest first) are read
    by SDO. ``emcy`` lists the EMCY frames this master received, oldest first.
    """

    node_id: int
    nmt_state: str
    state: State | None
    last_refusal: Refusal | None
    position: float | None
    position_source: Source | None
    position_status: ChannelStatus | None
    position_flags: SensorFlags | None
    torque: float | None
    torque_source: Source | None
    torque_status: ChannelStatus | None
    torque_flags: SensorFlags | None
    twin_position: float | None
    twin_torque: float | None
    twin_via: str | None
    estimates: TwinEstimates | None
    error_register: int | None
    error_history: tuple[int, ...]
    emcy: tuple[EmcyRecord, ...]
    #: Seconds since the newest TPDO frame (``None``: none received).
    pdo_age: float | None
    #: Status objects read by SDO because no enabled TPDO carries them.
    read_by_sdo: tuple[ObjectKey, ...] = ()

    @property
    def active_emcy(self) -> tuple[EmcyRecord, ...]:
        """The EMCYs received since the last error reset frame."""
        active: list[EmcyRecord] = []
        for rec in self.emcy:
            if rec.is_reset:
                active.clear()
            else:
                active.append(rec)
        return tuple(active)

    def to_dict(self) -> dict[str, Any]:
        def name(e: State | Refusal | Source | None) -> str | None:
            return None if e is None else (e.name or "").lower() if isinstance(e, Source) \
                else e.name

        def flags(f: SensorFlags | ChannelStatus | None) -> dict[str, Any] | None:
            return None if f is None else {"raw": int(f), "names": f.names()}

        return {
            "node_id": self.node_id,
            "nmt_state": self.nmt_state,
            "state": name(self.state),
            "state_code": None if self.state is None else int(self.state),
            "last_refusal": name(self.last_refusal),
            "position": {
                "value": self.position,
                "source": name(self.position_source),
                "status": flags(self.position_status),
                "flags": flags(self.position_flags),
            },
            "torque": {
                "value": self.torque,
                "source": name(self.torque_source),
                "status": flags(self.torque_status),
                "flags": flags(self.torque_flags),
            },
            "twin": {"position": self.twin_position, "torque": self.twin_torque,
                     "via": self.twin_via},
            "estimates": None if self.estimates is None else self.estimates.to_dict(),
            "error_register": self.error_register,
            "error_history": [f"0x{v:08X}" for v in self.error_history],
            "emcy": [rec.to_dict() for rec in self.emcy],
            "active_emcy": [f"0x{rec.code:04X}" for rec in self.active_emcy],
            "pdo_age": self.pdo_age,
            "read_by_sdo": [f"0x{i:04X}:{s:02X}" for i, s in self.read_by_sdo],
        }


@dataclass(frozen=True)
class TpdoConfig:
    """A TPDO configuration for :meth:`SvaMaster.configure_pdos()
    <sva.master.client.SvaMaster.configure_pdos>`.

    :ivar mapping: objects to map, in order, as ``(index, subindex)``; the bit length is the
        object's own (from the EDS). Empty: nothing mapped (the TPDO stays disabled).
    :ivar enabled: clear bit 31 of the COB-ID at the end.
    :ivar cob_id: new CAN-ID (11 bit), or ``None`` to keep the present one.
    :ivar trans_type: transmission type (0-240, 254, 255), ``None`` keeps it.
    :ivar inhibit_time: inhibit time in 100 us units, ``None`` keeps it.
    :ivar event_timer: event timer in ms, ``None`` keeps it.
    """

    mapping: tuple[ObjectKey, ...]
    enabled: bool = True
    cob_id: int | None = None
    trans_type: int | None = None
    inhibit_time: int | None = None
    event_timer: int | None = None
