"""SDO server: every refused download gets its CiA 301 abort code and changes nothing."""

from __future__ import annotations

import json
import logging
import math
import struct

import pytest

from sva.node.device import CanopenDevice
from sva.profile import Command

from .conftest import EDS, NODE_ID, Rig, make_rig, wait_until

SDO_RX, SDO_TX = 0x600 + NODE_ID, 0x580 + NODE_ID
SAVE, LOAD = 0x65766173, 0x64616F6C


def u8(v: int) -> bytes:
    return struct.pack("<B", v)


def u16(v: int) -> bytes:
    return struct.pack("<H", v)


def u32(v: int) -> bytes:
    return struct.pack("<L", v)


def r32(v: float) -> bytes:
    return struct.pack("<f", v)


def veto_open(index: int, subindex: int, value: object) -> int | None:
    """The application refuses OPEN: as an actuator in the wrong state would."""
    if (index, subindex) == (0x2000, 0) and value == Command.OPEN:
        return 0x08000022
    return None


BAD_WRITES = [
    pytest.param(0x3000, 0, u8(1), 0x06020000, id="unknown index"),
    pytest.param(0x5FFF, 3, u8(1), 0x06020000, id="unknown index with sub"),
    pytest.param(0x2300, 9, u16(1), 0x06090011, id="unknown sub of a record"),
    pytest.param(0x1003, 9, u32(1), 0x06090011, id="unknown sub of an array"),
    pytest.param(0x1017, 1, u16(1), 0x06090011, id="sub of a plain variable"),
    pytest.param(0x1000, 0, u32(0x1BB), 0x06010002, id="read-only device type"),
    pytest.param(0x2002, 0, u8(4), 0x06010002, id="read-only state"),
    pytest.param(0x6103, 1, r32(10.0), 0x06010002, id="read-only process value"),
    pytest.param(0x1018, 1, u32(1), 0x06010002, id="read-only identity"),
    pytest.param(0x1008, 0, b"new device name", 0x06010002, id="const string"),
    pytest.param(0x1017, 0, u32(100), 0x06070012, id="length too high"),
    pytest.param(0x2300, 2, u16(1), 0x06070013, id="length too low"),
    pytest.param(0x2001, 0, b"\x00\x00\x00\x00\x00", 0x06070012, id="length too high segmented"),
    pytest.param(0x2000, 0, u8(9), 0x06090031, id="command above HighLimit"),
    pytest.param(0x2001, 0, r32(90.5), 0x06090031, id="target above HighLimit"),
    pytest.param(0x2300, 1, u16(3001), 0x06090031, id="U16 above HighLimit"),
    pytest.param(0x2300, 2, r32(5.01), 0x06090031, id="REAL32 above HighLimit"),
    pytest.param(0x2301, 2, u32(600001), 0x06090031, id="U32 above HighLimit"),
    pytest.param(0x2101, 3, u8(8), 0x06090031, id="fault kind above HighLimit"),
    pytest.param(0x2001, 0, r32(-0.5), 0x06090032, id="target below LowLimit"),
    pytest.param(0x2300, 1, u16(99), 0x06090032, id="U16 below LowLimit"),
    pytest.param(0x2300, 2, r32(0.01), 0x06090032, id="REAL32 below LowLimit"),
    pytest.param(0x2301, 3, u8(0), 0x06090032, id="U8 below LowLimit"),
    pytest.param(0x2101, 2, u8(0), 0x06090032, id="sensor select below LowLimit"),
    pytest.param(0x2001, 0, r32(math.nan), 0x06090030, id="NaN target"),
    pytest.param(0x2000, 0, u8(Command.OPEN), 0x08000022, id="application veto"),
    pytest.param(0x1010, 1, u32(0x12345678), 0x08000020, id="bad save signature"),
    pytest.param(0x1011, 1, u32(SAVE), 0x08000020, id="save signature on restore"),
    pytest.param(0x1003, 0, u8(3), 0x06090030, id="non-zero error count"),
    pytest.param(0x1005, 0, u32(0x40000080), 0x06090030, id="SYNC producer bit"),
    pytest.param(0x1005, 0, u32(0x20000080), 0x06090030, id="SYNC 29-bit"),
    pytest.param(0x1400, 2, u8(250), 0x06090030, id="reserved transmission type"),
    pytest.param(0x1800, 2, u8(252), 0x06090030, id="RTR-only transmission type"),
    pytest.param(0x1800, 1, u32(0x186), 0x06090030, id="COB-ID change of a valid PDO"),
    pytest.param(0x1801, 3, u16(5), 0x06090030, id="inhibit of a valid PDO"),
    pytest.param(0x1A00, 0, u8(1), 0x06010000, id="mapping count of a valid PDO"),
    pytest.param(0x1A00, 1, u32(0x61030120), 0x06010000, id="mapping entry of a valid PDO"),
    pytest.param(0x1029, 1, u8(3), 0x06090031, id="error behaviour above HighLimit"),
]


@pytest.mark.parametrize(("index", "subindex", "data", "code"), BAD_WRITES)
def test_bad_download_is_refused_and_changes_nothing(
    rig: Rig, index: int, subindex: int, data: bytes, code: int
) -> None:
    rig.device.set_write_veto(veto_open)
    exists = (index, subindex) in rig.device.dictionary
    before = rig.device._store.raw(index, subindex) if exists else None
    before_all = {
        (e.index, e.subindex): rig.device._store.raw(e.index, e.subindex)
        for e in rig.device.dictionary.entries()
    }
    assert rig.download(index, subindex, data) == code
    if exists:
        assert rig.device._store.raw(index, subindex) == before
        if rig.device.entry(index, subindex).readable and index not in (0x1003, 0x1010):
            assert rig.upload(index, subindex) == before
    after_all = {
        (e.index, e.subindex): rig.device._store.raw(e.index, e.subindex)
        for e in rig.device.dictionary.entries()
    }
    assert after_all == before_all


@pytest.mark.parametrize(
    ("index", "subindex", "data"),
    [
        (0x2000, 0, u8(Command.CLOSE)),
        (0x2001, 0, r32(45.0)),
        (0x2300, 2, r32(5.0)),
        (0x2300, 1, u16(100)),
        (0x1017, 0, u16(0)),
        (0x1029, 1, u8(2)),
        (0x6103, 4, r32(95.0)),  # channel upper limit is writable
    ],
)
def test_good_download_is_stored(rig: Rig, index: int, subindex: int, data: bytes) -> None:
    rig.device.set_write_veto(veto_open)
    assert rig.download(index, subindex, data) is None
    assert rig.upload(index, subindex) == data


def test_write_listener_sees_remote_writes(rig: Rig) -> None:
    seen: list[tuple[int, int, object]] = []
    rig.device.add_write_listener(lambda i, s, v: seen.append((i, s, v)))
    rig.device.set_value(0x2002, 0, 5)  # the application's own writes are not reported
    assert rig.download(0x2000, 0, u8(Command.CLOSE)) is None
    assert seen == [(0x2000, 0, Command.CLOSE)]


def test_failing_listener_does_not_stop_the_node(rig: Rig) -> None:
    def boom(index: int, subindex: int, value: object) -> None:
        raise RuntimeError("application bug")

    rig.device.add_write_listener(boom)
    assert rig.download(0x2000, 0, u8(Command.CLOSE)) is None
    assert rig.upload(0x2000) == u8(Command.CLOSE)
    rig.expected_handler_errors = 1
    assert rig.device.stats.handler_errors == 1


def test_uploads(rig: Rig) -> None:
    assert rig.upload(0x1000) == u32(0x1BB)
    assert rig.upload(0x1008).decode() == "SVA-Twin virtual subsea valve actuator"
    assert rig.upload(0x1014) == u32(0x80 + NODE_ID)
    assert rig.upload(0x1010, 1) == u32(0)  # no parameter file: does not save
    assert rig.upload(0x1011, 3) == u32(1)
    assert rig.upload_abort(0x3000) == 0x06020000
    assert rig.upload_abort(0x1018, 7) == 0x06090011
    assert rig.upload_abort(0x1003, 1) == 0x08000024  # no error recorded


def test_read_of_write_only_object(idle_rig: Rig) -> None:
    rig = idle_rig
    rig.device.entry(0x2101, 5).var.access_type = "wo"
    rig.device.start()
    assert rig.upload_abort(0x2101, 5) == 0x06010001
    assert rig.download(0x2101, 5, u8(1)) is None


def test_sdo_dropped_in_stopped(rig: Rig) -> None:
    rig.nmt(0x02)
    wait_until(lambda: rig.device.nmt_state == 0x04)
    rig.log.clear()
    rig.send(SDO_RX, bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]))  # upload 0x1000
    rig.send(SDO_RX, bytes([0x2F, 0x00, 0x20, 0x00, 2, 0, 0, 0]))  # download 0x2000 = 2
    rig.nmt(0x80)
    wait_until(lambda: rig.device.nmt_state == 0x7F)
    assert rig.upload(0x2000) == u8(0)  # not written, and this answer is the barrier
    assert len(rig.log.frames(SDO_TX)) == 1
    assert rig.device.stats.sdo_dropped == 2


def test_malformed_requests_get_defined_answers(rig: Rig,
                                               caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO)
    rig.send(SDO_RX, bytes([0x00, 1, 2, 3, 4, 5, 6, 7]))  # segment, no transfer open
    rig.send(SDO_RX, bytes([0x60, 0, 0, 0, 0, 0, 0, 0]))  # upload segment, no transfer
    rig.send(SDO_RX, bytes([0xC1, 0x00, 0x10, 0x00, 0, 0, 0, 0]))  # block download end: none open
    rig.send(SDO_RX, bytes([0xA3, 0x00, 0x10, 0x00, 0, 0, 0, 0]))  # block upload start, none open
    rig.send(SDO_RX, bytes([0xE0, 0, 0, 0, 0, 0, 0, 0]))  # reserved command
    rig.send(SDO_RX, bytes([0x40, 0x00, 0x10]))  # short frame: not an SDO, dropped
    frames = rig.log.wait_count(SDO_TX, 5)
    for frame in frames:
        assert frame[0] == 0x80
        assert struct.unpack_from("<L", frame, 4)[0] == 0x05040001
    assert rig.upload(0x1000) == u32(0x1BB)
    # A request the node refuses with an abort frame is the client's doing: no ERROR line
    # (canopen logs one for each block download request; block transfers themselves are
    # served since issue 9, tests/node/test_sdo_block.py).
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR] == []


def test_store_and_restore_signatures(saving_rig: Rig) -> None:
    rig = saving_rig
    assert rig.upload(0x1010, 1) == u32(1)  # saves on command
    assert rig.download(0x2300, 1, u16(2000)) is None
    assert rig.download(0x1017, 0, u16(300)) is None
    assert rig.write_u32(0x1010, 2, SAVE) is None  # communication only
    assert rig.upload(0x1010, 2) == u32(1)  # the signature is not stored
    saved = rig.device._storage.saved
    assert saved[(0x1017, 0)] == u16(300)
    assert (0x2300, 1) not in saved
    assert rig.write_u32(0x1010, 3, SAVE) is None
    assert rig.device._storage.saved[(0x2300, 1)] == u16(2000)
    assert (0x2000, 0) not in rig.device._storage.saved  # commands are not parameters
    assert rig.write_u32(0x1011, 2, LOAD) is None  # drop the saved communication values
    assert (0x1017, 0) not in rig.device._storage.saved
    assert rig.upload(0x1017) == u16(300)  # defaults apply only after a reset
    rig.nmt(0x81)
    wait_until(lambda: rig.device.get_value(0x1017) == 1000)
    assert rig.upload(0x2300, 1) == u16(2000)  # still saved


def test_parameter_file_survives_power_cycle(bus_factory, tmp_path) -> None:
    path = tmp_path / "params.json"
    rig_iter = make_rig(bus_factory, parameter_file=path)
    rig = next(rig_iter)
    assert rig.download(0x2301, 1, u16(700)) is None
    assert rig.write_u32(0x1010, 1, SAVE) is None
    document = json.loads(path.read_text())
    assert document["parameters"]["2301:01"] == u16(700).hex()
    for _ in rig_iter:
        pass
    second = CanopenDevice(bus_factory(), NODE_ID, EDS, parameter_file=path)
    assert second.get_value(0x2301, 1) == 700  # power-on value from the file
    path.write_text("not json")
    third = CanopenDevice(bus_factory(), NODE_ID, EDS, parameter_file=path)
    assert third.get_value(0x2301, 1) == 300  # unreadable file: defaults


def test_store_failure_is_refused(bus_factory, tmp_path) -> None:
    (tmp_path / "a-file").write_text("not a directory")
    path = tmp_path / "a-file" / "params.json"
    rig_iter = make_rig(bus_factory, parameter_file=path)
    rig = next(rig_iter)
    assert rig.write_u32(0x1010, 1, SAVE) == 0x08000020
    assert rig.device._storage.saved == {}
    for _ in rig_iter:
        pass


def test_expedited_download_without_size(rig: Rig) -> None:
    """Size not indicated: the object's own size applies."""
    rig.send(SDO_RX, bytes([0x22, 0x00, 0x23, 0x03, 90, 0, 0xAA, 0xBB]))  # 0x2300:03 = 90
    frames = rig.log.wait_count(SDO_TX, 1)
    assert frames[0][0] == 0x60
    assert rig.upload(0x2300, 3) == u16(90)
