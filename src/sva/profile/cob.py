"""CAN identifiers of the CANopen services (CiA 301 pre-defined connection set, CiA 305)."""

from __future__ import annotations

NMT = 0x000
SYNC = 0x080
EMCY_BASE = 0x080  # + node-ID
TPDO_BASE = (0x180, 0x280, 0x380, 0x480)  # + node-ID
RPDO_BASE = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE = 0x580  # server -> client
SDO_RX_BASE = 0x600  # client -> server
HEARTBEAT_BASE = 0x700  # + node-ID: boot-up and heartbeat
LSS_SLAVE = 0x7E4  # slave -> master
LSS_MASTER = 0x7E5  # master -> slave
#: COB-ID bits (CiA 301): bit 31 "valid" (set = not valid / disabled), bit 30, bit 29.
COB_ID_INVALID = 1 << 31
COB_ID_NO_RTR = 1 << 30
COB_ID_EXTENDED = 1 << 29
#: In the SYNC COB-ID (0x1005) bit 30 means "this device generates SYNC" instead.
COB_ID_SYNC_GENERATE = 1 << 30
#: The 11-bit CAN-ID in a COB-ID, and the bits 11-28 a 29-bit CAN-ID would use.
CAN_ID_MASK = 0x7FF
EXTENDED_ID_BITS = 0x1FFFF800
#: CAN-IDs CiA 301 restricts (its table "restricted CAN-IDs"): a valid PDO may not use them.
RESTRICTED_CAN_IDS: tuple[range, ...] = (
    range(0x000, 0x080),
    range(0x101, 0x181),
    range(0x581, 0x600),
    range(0x601, 0x680),
    range(0x6E0, 0x700),
    range(0x701, 0x800),
)


def emcy(node_id: int) -> int:
    return EMCY_BASE + node_id


def heartbeat(node_id: int) -> int:
    return HEARTBEAT_BASE + node_id


def sdo_rx(node_id: int) -> int:
    return SDO_RX_BASE + node_id


def sdo_tx(node_id: int) -> int:
    return SDO_TX_BASE + node_id


#: CiA 302-6 "indicate active interface": no data; a node takes the line it arrived on as its
#: active line, and announces its own line switches with it (docs/line-redundancy.md).
INDICATE_ACTIVE_INTERFACE = 0x07F
#: CiA 301 TIME (only from the active line, like SYNC).
TIME = 0x100
