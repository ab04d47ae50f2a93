"""TPDO transmission types, PDO remapping by SDO, RPDO reception."""

from __future__ import annotations

import struct

import pytest

from sva.profile import Command

from .conftest import NODE_ID, Rig, wait_until

TPDO1, TPDO2, TPDO3, TPDO4 = (0x180 + NODE_ID, 0x280 + NODE_ID, 0x380 + NODE_ID, 0x480 + NODE_ID)
RPDO1 = 0x200 + NODE_ID
EMCY = 0x80 + NODE_ID
SYNC = 0x080


def f32(*values: float) -> bytes:
    return struct.pack(f"<{len(values)}f", *values)


def u32(value: int) -> bytes:
    return struct.pack("<L", value)


def operational(rig: Rig, expect: tuple[int, ...] = (TPDO1, TPDO2, TPDO3)) -> None:
    """Start the node and wait for the initial transmission of the event-driven TPDOs."""
    rig.start_operational()
    for cob in expect:
        rig.log.wait_count(cob, 1)


def barrier(rig: Rig) -> None:
    """An SDO round trip: every frame the device sent before it has arrived."""
    rig.upload(0x1000)


def test_no_pdo_outside_operational(rig: Rig) -> None:
    rig.device.publish_channel(0x6103, 1, 12.0)
    rig.device.set_value(0x2002, 0, 4)
    for _ in range(10):
        rig.tick(0.1)  # every event timer elapses
    rig.send(SYNC, b"")
    rig.send(RPDO1, bytes([Command.CLOSE]) + f32(30.0))
    barrier(rig)
    assert [m for m in rig.log.frames() if 0x180 <= m.arbitration_id < 0x580] == []
    assert rig.device.get_value(0x2000) == 0  # RPDO not processed in PRE-OPERATIONAL
    operational(rig)
    rig.nmt(0x80)
    wait_until(lambda: rig.device.nmt_state == 0x7F)
    barrier(rig)
    rig.log.clear()
    rig.device.publish_channel(0x6103, 1, 13.0)
    rig.tick(0.5)
    barrier(rig)
    assert [m for m in rig.log.frames() if 0x180 <= m.arbitration_id < 0x580] == []


def test_initial_transmission_and_default_content(rig: Rig) -> None:
    rig.device.publish_channel(0x6103, 1, 45.0, substituted=True)
    rig.device.publish_channel(0x6105, 1, -120.5)
    rig.device.publish_channel(0x6103, 3, 44.5)
    rig.device.set_value(0x2002, 0, 5)
    rig.device.set_value(0x2100, 1, 0x09)
    operational(rig)
    assert rig.log.data(TPDO1) == [f32(45.0, -120.5)]
    assert rig.log.data(TPDO2) == [bytes([5, 0, 0x02, 0, 0x09, 0])]
    assert rig.log.data(TPDO3)[0][:4] == f32(44.5)
    barrier(rig)
    assert rig.log.frames(TPDO4) == []  # disabled by default (COB-ID bit 31)


def test_change_of_state_inhibit_and_event_timer(rig: Rig) -> None:
    # set a 10 ms inhibit time and a 100 ms event timer: disable, set, enable (CiA 301)
    cob = 0x180 + rig.device.node_id
    assert rig.download(0x1800, 1, (cob | 0x80000000).to_bytes(4, "little")) is None
    assert rig.download(0x1800, 3, (100).to_bytes(2, "little")) is None
    assert rig.download(0x1800, 5, (100).to_bytes(2, "little")) is None
    assert rig.download(0x1800, 1, cob.to_bytes(4, "little")) is None
    assert rig.download(0x6103, 6, f32(0.0)) is None  # every change of the position counts
    operational(rig)
    rig.log.clear()
    rig.device.publish_channel(0x6103, 1, 10.0)  # within the 10 ms inhibit time
    rig.device.publish_channel(0x6103, 1, 11.0)
    barrier(rig)
    assert rig.log.frames(TPDO1) == []
    rig.tick(0.005)
    barrier(rig)
    assert rig.log.frames(TPDO1) == []
    rig.tick(0.005)  # inhibit elapsed: the latest value goes out once
    assert rig.log.wait_count(TPDO1, 1) == [f32(11.0, 0.0)]
    rig.tick(0.02)
    rig.device.publish_channel(0x6103, 1, 12.0)  # inhibit long elapsed: sent at once
    assert rig.log.wait_count(TPDO1, 2)[1] == f32(12.0, 0.0)
    rig.device.publish_channel(0x6103, 1, 12.0)  # no change, nothing sent
    rig.tick(0.05)
    barrier(rig)
    assert len(rig.log.frames(TPDO1)) == 2
    rig.tick(0.05)  # 100 ms event timer since the last transmission
    assert rig.log.wait_count(TPDO1, 3)[2] == f32(12.0, 0.0)
    for _ in range(3):
        rig.tick(0.1)
    assert len(rig.log.wait_count(TPDO1, 6)) == 6


def test_status_bits_from_limits(rig: Rig) -> None:
    assert rig.device.publish_channel(0x6103, 1, 95.0) == 0x04
    assert rig.device.publish_channel(0x6103, 1, -3.0, invalid=True) == 0x09
    assert rig.device.publish_channel(0x6103, 1, 3.0, substituted=True) == 0x02
    assert rig.download(0x6103, 4, f32(2.0)) is None  # lower the upper limit
    assert rig.device.publish_channel(0x6103, 1, 3.0) == 0x04
    assert rig.upload(0x6103, 3) == b"\x04"


def test_sync_acyclic_type_0(rig: Rig) -> None:
    assert rig.download(0x1800, 2, b"\x00") is None
    operational(rig, expect=(TPDO2, TPDO3))
    rig.log.clear()
    rig.send(SYNC, b"")
    assert rig.log.wait_count(TPDO1, 1) == [f32(0.0, 0.0)]  # first SYNC: sent once
    rig.send(SYNC, b"")
    rig.send(SYNC, b"\x07")  # with a counter byte
    barrier(rig)
    assert len(rig.log.frames(TPDO1)) == 1  # no change, nothing sent
    rig.device.publish_channel(0x6105, 1, 5.0)  # within the torque's value difference
    rig.send(SYNC, b"")
    barrier(rig)
    assert len(rig.log.frames(TPDO1)) == 1
    rig.device.publish_channel(0x6105, 1, 50.0)
    rig.tick(1.0)  # not event-driven: the event timer does not apply
    barrier(rig)
    assert len(rig.log.frames(TPDO1)) == 1
    rig.send(SYNC, b"")
    assert rig.log.wait_count(TPDO1, 2)[1] == f32(0.0, 50.0)


def test_sync_every_third(rig: Rig) -> None:
    assert rig.download(0x1800, 2, b"\x03") is None
    operational(rig, expect=(TPDO2, TPDO3))
    rig.log.clear()
    for _ in range(7):
        rig.send(SYNC, b"")
    assert len(rig.log.wait_count(TPDO1, 2)) == 2
    barrier(rig)
    assert len(rig.log.frames(TPDO1)) == 2
    rig.send(SYNC, b"\x00\x00")  # wrong SYNC length: ignored
    rig.send(SYNC, b"")
    barrier(rig)
    assert len(rig.log.frames(TPDO1)) == 2
    rig.send(SYNC, b"")
    assert len(rig.log.wait_count(TPDO1, 3)) == 3


def test_sync_cob_id_change(rig: Rig) -> None:
    assert rig.download(0x1800, 2, b"\x01") is None
    assert rig.download(0x1005, 0, u32(0x81)) is None
    operational(rig, expect=(TPDO2, TPDO3))
    rig.send(SYNC, b"")
    rig.send(0x081, b"")
    assert len(rig.log.wait_count(TPDO1, 1)) == 1
    barrier(rig)
    assert len(rig.log.frames(TPDO1)) == 1


def remap_tpdo1(rig: Rig, entries: list[int]) -> None:
    assert rig.download(0x1800, 1, u32(0x80000000 | TPDO1)) is None  # 1. disable
    assert rig.download(0x1A00, 0, b"\x00") is None  # 2. mapping off
    for n, entry in enumerate(entries, start=1):  # 3. entries
        assert rig.download(0x1A00, n, u32(entry)) is None
    assert rig.download(0x1A00, 0, bytes([len(entries)])) is None  # 4. mapping on
    assert rig.download(0x1800, 1, u32(TPDO1)) is None  # 5. enable


def test_remap_tpdo_by_sdo(rig: Rig) -> None:
    remap_tpdo1(rig, [0x20020008, 0x61031120, 0x20040008])
    rig.device.set_value(0x2002, 0, 6)
    rig.device.publish_channel(0x6103, 3, 33.0)
    rig.device.set_value(0x2004, 0, 2)
    operational(rig)
    assert rig.log.data(TPDO1) == [bytes([6]) + f32(33.0) + bytes([2])]
    rig.tick(0.06)  # past the 10 ms inhibit time
    rig.device.set_value(0x2004, 0, 4)
    assert rig.log.wait_count(TPDO1, 2)[1] == bytes([6]) + f32(33.0) + bytes([4])
    rig.tick(0.06)  # past the 10 ms inhibit time
    rig.device.publish_channel(0x6105, 1, 1.0)  # no longer mapped
    barrier(rig)
    assert len(rig.log.frames(TPDO1)) == 2


def test_change_pdo_cob_id_while_disabled(rig: Rig) -> None:
    assert rig.download(0x1800, 1, u32(0x80000000 | TPDO1)) is None
    assert rig.download(0x1800, 1, u32(0x80000000 | 0x190)) is None
    assert rig.download(0x1800, 1, u32(0x190)) is None
    assert rig.download(0x1800, 1, u32(0x80000000 | 0x190)) is None
    assert rig.download(0x1800, 1, u32(0x581)) == 0x06090030  # restricted CAN-ID (SDO)
    assert rig.download(0x1800, 1, u32(0x190)) is None
    rig.start_operational()
    rig.log.wait_count(0x190, 1)
    barrier(rig)
    assert rig.log.frames(TPDO1) == []


@pytest.mark.parametrize(
    ("index", "subindex", "value", "code"),
    [
        (0x1A00, 1, 0x23000110, 0x06040041),  # controller setting: not mappable
        (0x1A00, 1, 0x30000008, 0x06040041),  # no such object
        (0x1A00, 1, 0x20020010, 0x06040041),  # wrong length
        (0x1A00, 1, 0x10080008, 0x06040041),  # string
        (0x1600, 1, 0x20020008, 0x06040041),  # RPDO of a read-only object
    ],
)
def test_mapping_entry_refused(rig: Rig, index: int, subindex: int, value: int, code: int) -> None:
    comm = 0x1800 if index == 0x1A00 else 0x1400
    cob = rig.device.get_value(comm, 1)
    assert rig.download(comm, 1, u32(0x80000000 | int(cob))) is None
    assert rig.download(index, 0, b"\x00") is None
    before = rig.upload(index, subindex)
    assert rig.download(index, subindex, u32(value)) == code
    assert rig.upload(index, subindex) == before


def test_mapping_length_and_order_rules(rig: Rig) -> None:
    assert rig.download(0x1A00, 0, b"\x00") == 0x06010000  # PDO still valid
    assert rig.download(0x1800, 1, u32(0x80000000 | TPDO1)) is None
    assert rig.download(0x1A00, 1, u32(0x61030120)) == 0x06010000  # sub0 still 2
    assert rig.download(0x1A00, 0, b"\x00") is None
    for n, entry in enumerate([0x61030120, 0x61050120, 0x61031120], start=1):
        assert rig.download(0x1A00, n, u32(entry)) is None
    assert rig.download(0x1A00, 0, b"\x03") == 0x06040042  # 96 bits
    assert rig.download(0x1A00, 0, b"\x09") == 0x06090031  # more than 8 entries
    assert rig.download(0x1A00, 3, u32(0)) is None
    assert rig.download(0x1A00, 0, b"\x03") == 0x06040041  # entry 3 empty
    assert rig.download(0x1A00, 0, b"\x02") is None
    assert rig.upload(0x1A00, 0) == b"\x02"


def test_rpdo_write(rig: Rig) -> None:
    seen: list[tuple[int, int, object]] = []
    rig.device.add_write_listener(lambda i, s, v: seen.append((i, s, v)))
    operational(rig)
    rig.send(RPDO1, bytes([Command.GOTO]) + f32(45.0))
    barrier(rig)
    assert rig.device.get_value(0x2000) == Command.GOTO
    assert rig.device.get_value(0x2001) == 45.0
    assert seen == [(0x2000, 0, Command.GOTO), (0x2001, 0, 45.0)]


def test_rpdo_wrong_length_raises_emcy_and_applies_nothing(rig: Rig) -> None:
    operational(rig)
    for data in (bytes([Command.CLOSE]) + f32(30.0)[:3], bytes([Command.CLOSE])):
        rig.send(RPDO1, data)
    frames = rig.log.wait_count(EMCY, 1)
    code, register = struct.unpack_from("<HB", frames[0])
    assert code == 0x8210 and register & 0x11 == 0x11
    assert frames[0][3:5] == bytes([1, 4])  # RPDO number, received length
    rig.send(RPDO1, bytes([Command.CLOSE]) + f32(30.0) + b"\x00\x00")
    frames = rig.log.wait_count(EMCY, 2)
    assert struct.unpack_from("<H", frames[1])[0] == 0x8220
    barrier(rig)
    assert rig.device.get_value(0x2000) == 0
    assert rig.device.get_value(0x2001) == 0.0
    assert rig.device.stats.rpdo_length_errors == 3
    rig.send(RPDO1, bytes([Command.CLOSE]) + f32(30.0))
    frames = rig.log.wait_count(EMCY, 3)
    assert frames[2] == bytes(8)  # both length errors gone: error reset
    assert rig.device.get_value(0x2000) == Command.CLOSE


def test_rpdo_goes_through_validation(rig: Rig) -> None:
    rig.device.set_write_veto(
        lambda i, s, v: 0x08000022 if (i, v) == (0x2000, Command.ESD) else None
    )
    operational(rig)
    rig.send(RPDO1, bytes([Command.OPEN]) + f32(95.0))  # target above HighLimit
    rig.send(RPDO1, bytes([12]) + f32(10.0))  # command above HighLimit
    rig.send(RPDO1, bytes([Command.ESD]) + f32(10.0))  # vetoed
    barrier(rig)
    assert rig.device.get_value(0x2000) == 0  # all or nothing
    assert rig.device.get_value(0x2001) == 0.0
    assert rig.device.stats.rpdo_refused == 3


def test_synchronous_rpdo_applies_on_sync(rig: Rig) -> None:
    assert rig.download(0x1400, 2, b"\x00") is None
    operational(rig)
    rig.send(RPDO1, bytes([Command.HOLD]) + f32(20.0))
    barrier(rig)
    assert rig.device.get_value(0x2000) == 0
    rig.send(SYNC, b"")
    barrier(rig)
    assert rig.device.get_value(0x2000) == Command.HOLD


def test_remap_rpdo(rig: Rig) -> None:
    assert rig.download(0x1401, 1, u32(0x80000300 + NODE_ID)) is None
    assert rig.download(0x1601, 1, u32(0x20010020)) is None
    assert rig.download(0x1601, 0, b"\x01") is None
    assert rig.download(0x1401, 1, u32(0x300 + NODE_ID)) is None
    operational(rig)
    rig.send(0x300 + NODE_ID, f32(12.5))
    barrier(rig)
    assert rig.device.get_value(0x2001) == 12.5


def test_tpdo_follows_reset_communication(rig: Rig) -> None:
    remap_tpdo1(rig, [0x20020008])
    rig.nmt(0x82)
    rig.log.wait_count(0x700 + NODE_ID, 2)
    assert rig.upload(0x1A00, 0) == b"\x02"
    rig.log.clear()
    operational(rig)
    assert len(rig.log.data(TPDO1)[0]) == 8
