"""CAN helpers shared by the test packages (tests/ is on sys.path: pytest rootdir insertion)."""

from __future__ import annotations

import os
import random
import socket
import struct
from collections.abc import Sequence

import can


def vcan_available(name: str) -> bool:
    """True where the SocketCAN interface exists and a raw CAN socket can bind to it."""
    if not os.path.exists(f"/sys/class/net/{name}") or not hasattr(socket, "AF_CAN"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((name,))
    except OSError:
        return False
    return True


def random_frame(rng: random.Random, node_id: int, indices: Sequence[int], *,
                 cobs: Sequence[int], sdo_commands: Sequence[int]) -> can.Message:
    """A seeded random frame on one of ``cobs``: mostly garbage, sometimes a plausible SDO
    request on a real object (``indices``) or a real NMT command, now and then a remote or a
    29-bit frame."""
    cob = rng.choice(list(cobs))
    if cob == 0x600 + node_id and rng.random() < 0.7:
        index = rng.choice(list(indices))
        command = rng.choice(list(sdo_commands))
        data = struct.pack("<BHB", command, index, rng.randrange(0, 0x30)) + rng.randbytes(4)
    elif cob == 0x000 and rng.random() < 0.3:
        data = bytes([rng.choice([0x01, 0x02, 0x80, 0x81, 0x82]), rng.choice([0, node_id])])
    else:
        data = rng.randbytes(rng.randrange(0, 9))
    remote = rng.random() < 0.02
    return can.Message(
        arbitration_id=cob,
        is_extended_id=rng.random() < 0.01,
        is_remote_frame=remote,
        dlc=rng.randrange(0, 9) if remote else len(data),
        data=None if remote else data,
    )
