"""Digital redundancy: switch a sensor's consumers to the twin when it is declared faulty.

A sensor is declared faulty as soon as any of its detectors returns FAULT.  It is trusted again
only after every detector that tripped has given positive evidence (OK) continuously, with none
reporting FAULT, for ``recovery_time`` seconds: silence is not evidence.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

from sva.profile import SensorFlags, Source
from sva.redundancy.detectors import FAULT, OK, UNKNOWN, Detector, Observation, Verdict

# The sensor flag bits of 0x2100 (the device profile's numbering).
FLAG_FAULTY = int(SensorFlags.FAULTY)
FLAG_STUCK = int(SensorFlags.STUCK)
FLAG_RANGE = int(SensorFlags.OUT_OF_RANGE)
FLAG_SUBSTITUTED = int(SensorFlags.SUBSTITUTED)
FLAG_RESIDUAL = int(SensorFlags.RESIDUAL)
FLAG_NOISY = int(SensorFlags.NOISY)
# (enum members on their class cost ~75 ns; Final: C statics in a compiled build)
_SENSOR: Final = Source.SENSOR
_TWIN: Final = Source.TWIN


@dataclass(frozen=True, slots=True)
class RedundancyEvent:
    t: float
    sensor: str
    kind: str  # "fault" or "recovered"
    detectors: tuple[str, ...]
    onset: float | None = None  # faults: the earliest onset the tripped detectors estimate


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
        #: The fault declared by the latest update (None if none was).
        self.new_fault: RedundancyEvent | None = None
        #: The latest verdict of each detector, by name.
        self.verdicts: dict[str, Verdict] = {}
        #: While set, a fault is not recovered on evidence: the firmware decides it.
        self.hold = False

    @property
    def ok_now(self) -> bool:
        """No detector reports FAULT on the latest sample and the sensor is not declared faulty."""
        return not self.faulty and not self.active_flags

    def update(self, obs: Observation, dt: float) -> float:
        """Run the detectors on ``obs``; returns the value to use (sensor or twin).

        ``obs.twin`` substitutes the reading while the sensor is declared faulty.
        """
        flags = 0
        faults: list[str] | None = None  # allocated only when a detector objects
        onsets: list[float] = []
        evidence = True
        all_ok = True
        verdicts = self.verdicts
        tripped = self.tripped
        for name, bit, det in self.detectors:
            verdict = det.update(obs)
            verdicts[name] = verdict
            if verdict == OK:
                continue
            if verdict == FAULT:
                flags |= bit
                if faults is None:
                    faults = []
                faults.append(name)
                onsets.append(det.onset)
                all_ok = False
            elif verdict == UNKNOWN:
                all_ok = False
                if name in tripped:
                    evidence = False
            elif name in tripped:  # IDLE
                evidence = False  # no opinion is not evidence that the sensor works again
        if faults:
            # A reference a detector is still building must not take in samples another
            # detector objects to (a rest level measured while the reading is 0 V).
            for name, _, det in self.detectors:
                if name not in faults and hasattr(det, "objection"):
                    det.objection()
        t = obs.t
        self.active_flags = flags
        self.sample_ok = all_ok and not self.faulty
        self.new_fault = None
        if faults:
            self.healthy_for = 0.0
            if not self.faulty:
                self.faulty = True
                self.sample_ok = False
                event = RedundancyEvent(t, self.name, "fault", tuple(faults), min(onsets))
                self.events.append(event)
                self.new_fault = event
            self.tripped.update(faults)
        elif self.faulty and self.hold:
            self.healthy_for = 0.0  # the firmware decides this one itself
        elif self.faulty:
            self.healthy_for = self.healthy_for + dt if evidence else 0.0
            if self.healthy_for >= self.recovery_time:
                self.faulty = False
                self.events.append(RedundancyEvent(t, self.name, "recovered",
                                                   tuple(sorted(self.tripped))))
                self.tripped.clear()
                self.healthy_for = 0.0
        if self.faulty:
            self.source, value = _TWIN, obs.twin
        else:
            self.source, value = _SENSOR, obs.value
        self.value = value
        return value

    def vouched_except(self, *names: str) -> bool:
        """Every detector but ``names`` gave OK (or had no opinion) on the latest sample."""
        return all(v in (Verdict.OK, Verdict.IDLE) for n, v in self.verdicts.items()
                   if n not in names) and any(
            v == Verdict.OK for n, v in self.verdicts.items() if n not in names)

    def declare(self, t: float, why: str, onset: float) -> RedundancyEvent | None:
        """A fault seen by the firmware outside the detectors (e.g. an estimator's step test):
        substitute the sensor now."""
        if self.faulty:
            return None
        self.faulty = True
        self.sample_ok = False
        self.tripped.add(why)
        event = RedundancyEvent(t, self.name, "fault", (why,), onset)
        self.events.append(event)
        self.source = Source.TWIN
        return event

    def exonerate(self, t: float, why: str) -> None:
        """Take back a fault declaration: the sensor was right, the reference was wrong."""
        if not self.faulty:
            return
        self.faulty = False
        self.events.append(RedundancyEvent(t, self.name, "recovered",
                                           (*sorted(self.tripped), why)))
        self.tripped.clear()
        self.healthy_for = 0.0
        self.source = Source.SENSOR
        for _, _, det in self.detectors:
            if hasattr(det, "forget"):
                det.forget()

    def flags(self) -> int:
        """The 0x2100 flags as the firmware knows them (INJECTED is the test bench's)."""
        f = self.active_flags
        if self.faulty:
            f |= FLAG_FAULTY | FLAG_SUBSTITUTED
        return f
