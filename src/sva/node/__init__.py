"""Virtual SIIS Level 2 (CiA 443) CANopen device on python-can and canopen's LocalNode.

One module per CiA 301 service: :mod:`~sva.node.sdo`, :mod:`~sva.node.nmt`,
:mod:`~sva.node.heartbeat` (with :mod:`~sva.node.supervision` for what a lost heartbeat
does), :mod:`~sva.node.emcy`, :mod:`~sva.node.sync`, :mod:`~sva.node.pdo`,
:mod:`~sva.node.storage` (0x1010/0x1011), composed by
:class:`~sva.node.device.CanopenDevice`, which receives frames through
:mod:`~sva.node.dispatch`. The EDS (``eds/sva.eds``) is the single source of truth for the
object dictionary (:mod:`~sva.node.od`, :mod:`~sva.node.objects`); the indices, codes and
COB-IDs the services use are named in :mod:`sva.profile` (``EmcyCode``, ``ErrorRegister``,
``NmtState``, ``NmtCommand`` live there, not here).
"""

from sva.node.device import CanopenDevice, DeviceStats
from sva.node.errors import AbortCode, NodeError, ObjectDictionaryError, SdoAbort

__all__ = [
    "AbortCode",
    "CanopenDevice",
    "DeviceStats",
    "NodeError",
    "ObjectDictionaryError",
    "SdoAbort",
]
