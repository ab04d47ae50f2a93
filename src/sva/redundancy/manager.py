"""Digital redundancy: switch a sensor's consumers to the twin when it is declared faulty.

A sensor is declared faulty as soon as any of its detectors returns FAULT.  It is trusted again
only after every detector that tripped has given positive evidence (OK) continuously, with none
reporting FAULT, for ``recovery_time`` seconds: silence is not evidence.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from sva.profile import SensorFlags, Source
from sva.redundancy.detectors import Verdict

# The sensor flag bits of 0x2100 (the device profile's numbering).
FLAG_FAULTY = int(SensorFlags.FAULTY)
FLAG_STUCK = int(SensorFlags.STUCK)
FLAG_RANGE = int(SensorFlags.OUT_OF_RANGE)
FLAG_SUBSTITUTED = int(SensorFlags.SUBSTITUTED)


class Detector(Protocol):
    def update(self, t: float, value: float, reference: float = 0.0) -> Verdict: ...

    def reset(self) -> None: ...


@dataclass(frozen=True, slots=True)
class RedundancyEvent:
    t: float
    sensor: str
    kind: str  # "fault" or "recovered"
    detectors: tuple[str, ...]


class SensorChannel:
    """One redundant measurement: sensor + detectors + twin substitute."""

    def __init__(self, name: str, detectors: Sequence[tuple[str, int, Detector]],
                 recovery_time: float) -> None:
        """``detectors``: (name, flag bit, detector)."""
        self.name = name
        self.detectors = list(detectors)
        self.recovery_time = recovery_time
        self.faulty = False
        self.tripped: set[str] = set()
        self.healthy_for = 0.0
        self.active_flags = 0
        self.sample_ok = False  # every detector returned OK for the latest sample
        self.value = 0.0
        self.source = Source.SENSOR
        self.events: list[RedundancyEvent] = []

    @property
    def ok_now(self) -> bool:
        """No detector reports FAULT on the latest sample and the sensor is not declared faulty."""
        return not self.faulty and not (self.active_flags & (FLAG_STUCK | FLAG_RANGE))

    def update(self, t: float, dt: float, reading: float, twin: float,
               reference: float | None = None) -> float:
        """Run the detectors on ``reading``; returns the value to use (sensor or twin).

        ``twin`` substitutes the reading when the sensor is faulty; ``reference`` (default
        ``twin``) is what the detectors compare the reading's motion with.
        """
        flags = 0
        faults: list[str] = []
        evidence = True
        all_ok = True
        ref = twin if reference is None else reference
        for name, bit, det in self.detectors:
            verdict = det.update(t, reading, ref)
            if verdict != Verdict.OK:
                all_ok = False
            if verdict == Verdict.FAULT:
                flags |= bit
                faults.append(name)
            elif verdict == Verdict.UNKNOWN and name in self.tripped:
                evidence = False
        self.active_flags = flags
        self.sample_ok = all_ok and not self.faulty
        if faults:
            self.healthy_for = 0.0
            if not self.faulty:
                self.faulty = True
                self.events.append(RedundancyEvent(t, self.name, "fault", tuple(faults)))
            self.tripped.update(faults)
        elif self.faulty:
            self.healthy_for = self.healthy_for + dt if evidence else 0.0
            if self.healthy_for >= self.recovery_time:
                self.faulty = False
                self.events.append(RedundancyEvent(t, self.name, "recovered",
                                                   tuple(sorted(self.tripped))))
                self.tripped.clear()
                self.healthy_for = 0.0
        self.source = Source.TWIN if self.faulty else Source.SENSOR
        self.value = twin if self.faulty else reading
        return self.value

    def flags(self) -> int:
        """The 0x2100 flags as the firmware knows them (INJECTED is the test bench's)."""
        f = self.active_flags
        if self.faulty:
            f |= FLAG_FAULTY | FLAG_SUBSTITUTED
        return f
