"""Virtual SIIS Level 2 (CiA 443) CANopen device on python-can and canopen's LocalNode.

One module per CiA 301 service: :mod:`~sva.node.sdo`, :mod:`~sva.node.nmt`,
:mod:`~sva.node.heartbeat`, :mod:`~sva.node.emcy`, :mod:`~sva.node.sync`,
:mod:`~sva.node.pdo`, :mod:`~sva.node.storage` (0x1010/0x1011), composed by
:class:`~sva.node.device.CanopenDevice`. The EDS (``eds/sva.eds``) is the single source of
truth for the object dictionary (:mod:`~sva.node.od`, :mod:`~sva.node.objects`).
"""

from sva.node.device import CanopenDevice, DeviceStats
from sva.node.emcy import EmcyCode, ErrorRegister
from sva.node.errors import AbortCode, NodeError, ObjectDictionaryError, SdoAbort
from sva.node.nmt import NmtCommand, NmtState

__all__ = [
    "AbortCode",
    "CanopenDevice",
    "DeviceStats",
    "EmcyCode",
    "ErrorRegister",
    "NmtCommand",
    "NmtState",
    "NodeError",
    "ObjectDictionaryError",
    "SdoAbort",
]
