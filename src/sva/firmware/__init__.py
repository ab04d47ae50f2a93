"""The actuator's firmware: what runs inside the SVA's controller.

:class:`Firmware` (``step(readings, dt) -> (drive, status)``) composes the redundancy
channels (:mod:`sva.redundancy`), the digital twin and its estimators (:mod:`sva.twin`), the
state machine and the position controller (:mod:`sva.control`). Its I/O contract is
:mod:`sva.firmware.io`; what it publishes is :mod:`sva.firmware.status`. It imports nothing of
the simulated world, the CANopen node or the master.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sva.firmware.io import ActuatorIO, DriveCommand, FaultInjector, Readings
from sva.firmware.status import Status, StrokeSummary

if TYPE_CHECKING:
    from sva.firmware.firmware import Firmware, StrokeStart

__all__ = ["ActuatorIO", "DriveCommand", "FaultInjector", "Firmware", "Readings", "Status",
           "StrokeStart", "StrokeSummary"]


def __getattr__(name: str) -> Any:
    # The components (control, twin) import sva.firmware.io; importing the Firmware class
    # here eagerly would make that a cycle, so it is loaded on first use.
    if name in ("Firmware", "StrokeStart"):
        from sva.firmware import firmware

        return getattr(firmware, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
