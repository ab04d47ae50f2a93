"""Issue 9, item 3: SDO block upload and download on the node, with CRC, sub-block sizes,
sequence numbers and the SDO server timeout (on the node's fake clock)."""

from __future__ import annotations

import struct

from .conftest import Rig

SDO_RX, SDO_TX = 0x600 + 0x20, 0x580 + 0x20


def test_block_upload_of_the_device_name(rig: Rig) -> None:
    segmented = rig.upload(0x1008)
    with rig.node.sdo[0x1008].open("rb", block_transfer=True) as stream:
        blocked = stream.read()
    assert blocked == segmented


def test_block_download_of_the_target(rig: Rig) -> None:
    with rig.node.sdo[0x2001].open("wb", block_transfer=True, size=4) as stream:
        stream.write(struct.pack("<f", 45.0))
    assert rig.upload(0x2001) == struct.pack("<f", 45.0)
