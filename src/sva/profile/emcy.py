"""The manufacturer bytes of the device's own EMCY frames (one layout, used by both ends).

Bytes 3-7 of a sensor or actuator EMCY: low byte of the code, the sensor's 0x2100 flags (the
actuator's state for 0xFF00), 1 if the value is now substituted by the twin, and the
actuator's time in seconds (UNSIGNED16, wraps).
"""

from __future__ import annotations

import struct
from typing import NamedTuple

_LAYOUT = struct.Struct("<BBBH")


class EmcyDetail(NamedTuple):
    code_low: int
    flags: int  # SensorFlags of the sensor EMCYs; the State for 0xFF00; WearFlags for 0xFF01
    substituted: bool
    t_s: int

    def pack(self) -> bytes:
        return _LAYOUT.pack(self.code_low & 0xFF, self.flags & 0xFF, int(self.substituted),
                            self.t_s & 0xFFFF)

    @classmethod
    def unpack(cls, manufacturer: bytes) -> EmcyDetail:
        raw = bytes(manufacturer[:5]).ljust(5, b"\x00")
        low, flags, sub, t = _LAYOUT.unpack(raw)
        return cls(low, flags, bool(sub), t)
