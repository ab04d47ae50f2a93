"""The SVA device profile: the device's interface as data.

* :mod:`sva.profile.enums`: every code that travels on the bus (states, commands, refusal
  reasons, sensor flags, EMCY codes, fault kinds and sensors, NMT);
* :mod:`sva.profile.objects`: the object dictionary entries by name (:class:`Sva`,
  :class:`Cia301`), the CiA 443 channel layout, the live settings;
* :mod:`sva.profile.cob`: the CANopen service CAN-IDs;
* :mod:`sva.profile.emcy`: the layout of the device's EMCY manufacturer bytes;
* :func:`eds_path`: the EDS shipped with the package.

This package imports nothing else of the project: the node, the master, the firmware, the
world and the docs all build on it.
"""

from __future__ import annotations

from sva.profile.eds import eds_path
from sva.profile.enums import (
    EMCY_OF_SENSOR,
    REFUSAL_TEXT,
    ChannelStatus,
    Command,
    EmcyCode,
    ErrorBehaviour,
    ErrorRegister,
    EstimatorFlags,
    FaultAction,
    FaultKind,
    Line,
    LineFault,
    MasterLossReaction,
    MasterState,
    NmtCommand,
    NmtState,
    Refusal,
    SensorFlags,
    SensorId,
    Source,
    State,
    WearFlags,
    emcy_description,
)
from sva.profile.objects import (
    CHANNELS,
    OBJECTS,
    SETTINGS,
    Access,
    Channel,
    Cia301,
    DataType,
    Obj,
    PdoParameter,
    Setting,
    Sva,
)

__all__ = [
    "CHANNELS",
    "EMCY_OF_SENSOR",
    "OBJECTS",
    "REFUSAL_TEXT",
    "SETTINGS",
    "Access",
    "Channel",
    "ChannelStatus",
    "Cia301",
    "Command",
    "DataType",
    "EmcyCode",
    "ErrorBehaviour",
    "ErrorRegister",
    "EstimatorFlags",
    "FaultAction",
    "FaultKind",
    "Line",
    "LineFault",
    "MasterLossReaction",
    "MasterState",
    "NmtCommand",
    "NmtState",
    "Obj",
    "PdoParameter",
    "Refusal",
    "SensorFlags",
    "SensorId",
    "Setting",
    "Source",
    "State",
    "Sva",
    "WearFlags",
    "eds_path",
    "emcy_description",
]
