"""CANopen master for the SVA actuator node: commands, waits driven by TPDOs, status, EMCY.

:class:`SvaMaster` (in :mod:`sva.master.client`) wraps a :class:`canopen.RemoteNode` built
from the device's EDS; it composes the parts in :mod:`~sva.master.connection`,
:mod:`~sva.master.sdo`, :mod:`~sva.master.pdo`, :mod:`~sva.master.commands`,
:mod:`~sva.master.watch` and :mod:`~sva.master.status`. ``svamaster``
(:mod:`sva.cli.svamaster`) is its command line.
"""

from sva.master.client import EMCY_HISTORY, NMT_COMMANDS, SENSORS, SvaMaster
from sva.master.errors import (
    CommandRefused,
    MasterError,
    SdoError,
    TestModeRefused,
    Timeout,
    UnexpectedState,
)
from sva.master.records import (
    EMCY_ACTUATOR_FAULT,
    EMCY_POSITION_SENSOR,
    EMCY_TORQUE_SENSOR,
    ChannelStatus,
    EmcyRecord,
    Estimate,
    ProcessData,
    Sample,
    SensorFlags,
    Status,
    TpdoConfig,
    TwinEstimates,
)

__all__ = [
    "EMCY_ACTUATOR_FAULT",
    "EMCY_HISTORY",
    "EMCY_POSITION_SENSOR",
    "EMCY_TORQUE_SENSOR",
    "NMT_COMMANDS",
    "SENSORS",
    "ChannelStatus",
    "CommandRefused",
    "EmcyRecord",
    "Estimate",
    "MasterError",
    "ProcessData",
    "Sample",
    "SdoError",
    "SensorFlags",
    "Status",
    "SvaMaster",
    "TestModeRefused",
    "Timeout",
    "TpdoConfig",
    "TwinEstimates",
    "UnexpectedState",
]
