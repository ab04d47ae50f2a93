"""Values the SVA master hands out: process data, EMCY records, the status snapshot.

Objects, codes and flags are the device profile's (:mod:`sva.profile`; ``SensorFlags`` and
``ChannelStatus`` are re-exported from there). The TPDO mapping is never assumed: the master
reads it from the device and decodes whatever objects it carries (:class:`ProcessData`
looks them up by index/sub-index).
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from sva.profile import (
    EMCY_OF_SENSOR,
    ChannelStatus,
    EmcyCode,
    ErrorRegister,
    Refusal,
    SensorFlags,
    Source,
    State,
    Sva,
    emcy_description,
)
from sva.profile.emcy import EmcyDetail

__all__ = [
    "EMCY_ACTUATOR_FAULT",
    "EMCY_POSITION_SENSOR",
    "EMCY_TORQUE_SENSOR",
    "ChannelStatus",
    "EmcyRecord",
    "Estimate",
    "ObjectKey",
    "ProcessData",
    "Sample",
    "SensorFlags",
    "Status",
    "TpdoConfig",
    "TwinEstimates",
]

#: An object as ``(index, subindex)``, e.g. ``Sva.POSITION.value.key``.
ObjectKey = tuple[int, int]

# The process objects the master's records know by name (all in ``sva.profile``).
KEY_STATE: ObjectKey = Sva.STATE.key
KEY_REFUSAL: ObjectKey = Sva.REFUSAL.key
KEY_POSITION: ObjectKey = Sva.POSITION.value.key
KEY_POSITION_STATUS: ObjectKey = Sva.POSITION.status.key
KEY_TWIN_POSITION: ObjectKey = Sva.POSITION_TWIN.value.key
KEY_TORQUE: ObjectKey = Sva.TORQUE.value.key
KEY_TORQUE_STATUS: ObjectKey = Sva.TORQUE.status.key
KEY_TWIN_TORQUE: ObjectKey = Sva.TORQUE_TWIN.value.key
KEY_POSITION_FLAGS: ObjectKey = Sva.POSITION_FLAGS.key
KEY_TORQUE_FLAGS: ObjectKey = Sva.TORQUE_FLAGS.key

# Kept for the callers of the first master API; the codes are ``sva.profile.EmcyCode``.
EMCY_POSITION_SENSOR = EmcyCode.POSITION_SENSOR
EMCY_TORQUE_SENSOR = EmcyCode.TORQUE_SENSOR
EMCY_ACTUATOR_FAULT = EmcyCode.DEVICE_SPECIFIC

#: Sensor name (``SensorId.key``) of each sensor EMCY code.
_EMCY_SENSOR = {int(code): sensor.key for sensor, code in EMCY_OF_SENSOR.items()}
#: Every defined bit of a flag byte (undefined bits a device might set are masked off).
_SENSOR_FLAGS_ALL = SensorFlags(sum(SensorFlags))
_CHANNEL_STATUS_ALL = ChannelStatus(sum(ChannelStatus))


def _register_bit_names(register: int) -> list[str]:
    """Names of the set bits of the error register 0x1001 (bit 6 is reserved in CiA 301)."""
    names = []
    for bit in range(8):
        if register >> bit & 1:
            try:
                names.append((ErrorRegister(1 << bit).name or "").lower().replace("_", " "))
            except ValueError:
                names.append("reserved")
    return names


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
        return None if v is None else ChannelStatus(v) & _CHANNEL_STATUS_ALL

    @property
    def position_flags(self) -> SensorFlags | None:
        v = self._int(KEY_POSITION_FLAGS)
        return None if v is None else SensorFlags(v) & _SENSOR_FLAGS_ALL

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
        return None if v is None else ChannelStatus(v) & _CHANNEL_STATUS_ALL

    @property
    def torque_flags(self) -> SensorFlags | None:
        v = self._int(KEY_TORQUE_FLAGS)
        return None if v is None else SensorFlags(v) & _SENSOR_FLAGS_ALL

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
        return self.code == EmcyCode.ERROR_RESET

    @property
    def sensor(self) -> str | None:
        """``position`` / ``torque`` for the sensor EMCYs 0x5001 / 0x5002."""
        return _EMCY_SENSOR.get(self.code)

    @property
    def sensor_flags(self) -> SensorFlags | None:
        """The sensor's 0x2100 flags when the EMCY was raised (:class:`EmcyDetail`)."""
        if self.sensor is None:
            return None
        return SensorFlags(EmcyDetail.unpack(self.manufacturer).flags) & _SENSOR_FLAGS_ALL

    @property
    def register_bits(self) -> list[str]:
        return _register_bit_names(self.register)

    @property
    def description(self) -> str:
        return emcy_description(self.code)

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
