"""Layer setting services (CiA 305): command specifiers, codes and the bit-timing table.

The node (:mod:`sva.node.lss`, the LSS slave) and the master (:mod:`sva.master.lss`) share
these numbers; the frames travel on :data:`sva.profile.cob.LSS_MASTER` (0x7E5, master to
slave) and :data:`sva.profile.cob.LSS_SLAVE` (0x7E4), always with 8 data bytes.
"""

from __future__ import annotations

from enum import IntEnum

#: Node-ID of a node that has none (CiA 305 "unconfigured"): it serves LSS only.
UNCONFIGURED = 0xFF
#: LSS frames always carry 8 data bytes (CiA 305); other lengths are not LSS.
FRAME_LENGTH = 8


class LssState(IntEnum):
    """The LSS slave states; also byte 1 of "switch state global"."""

    WAITING = 0
    CONFIGURATION = 1


class LssCommand(IntEnum):
    """Command specifiers (byte 0)."""

    SWITCH_GLOBAL = 0x04
    CONFIGURE_NODE_ID = 0x11
    CONFIGURE_BIT_TIMING = 0x13
    ACTIVATE_BIT_TIMING = 0x15
    STORE_CONFIGURATION = 0x17
    SWITCH_SELECTIVE_VENDOR = 0x40
    SWITCH_SELECTIVE_PRODUCT = 0x41
    SWITCH_SELECTIVE_REVISION = 0x42
    SWITCH_SELECTIVE_SERIAL = 0x43
    SWITCH_SELECTIVE_RESPONSE = 0x44
    IDENTIFY_VENDOR = 0x46
    IDENTIFY_PRODUCT = 0x47
    IDENTIFY_REVISION_LOW = 0x48
    IDENTIFY_REVISION_HIGH = 0x49
    IDENTIFY_SERIAL_LOW = 0x4A
    IDENTIFY_SERIAL_HIGH = 0x4B
    IDENTIFY_NON_CONFIGURED = 0x4C
    IDENTIFY_SLAVE = 0x4F
    IDENTIFY_NON_CONFIGURED_SLAVE = 0x50
    FASTSCAN = 0x51
    INQUIRE_VENDOR = 0x5A
    INQUIRE_PRODUCT = 0x5B
    INQUIRE_REVISION = 0x5C
    INQUIRE_SERIAL = 0x5D
    INQUIRE_NODE_ID = 0x5E


class LssError(IntEnum):
    """Error codes (byte 1) of the configure and store answers."""

    OK = 0
    #: configure node-ID: out of range; configure bit timing: not supported; store: no store.
    NOT_SUPPORTED = 1
    #: store configuration: the storage medium could not be written.
    STORAGE_ACCESS = 2


#: Fastscan BitChecked value that resets the scan (every unconfigured slave answers).
FASTSCAN_RESET = 0x80
#: The CiA 305 bit-timing table (selector 0): index -> kbit/s. Index 5 is reserved (an older
#: table had 100 kbit/s there) and 9 is automatic bit-rate detection.
BIT_TIMING_KBITS: dict[int, int] = {0: 1000, 1: 800, 2: 500, 3: 250, 4: 125, 6: 50, 7: 20, 8: 10}
#: The indices this device accepts: the bit rates its EDS lists (BaudRate_50/125/250 = 1).
SUPPORTED_BIT_TIMINGS = frozenset({3, 4, 6})
#: SIIS Level 2 runs at 50 kbit/s: the power-on bit timing without a stored one.
DEFAULT_BIT_TIMING = 6
