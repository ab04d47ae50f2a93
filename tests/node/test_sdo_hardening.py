"""Issue 7, items 1-4: non-finite REAL32 values, restricted COB-IDs, the size a segmented
download announces and the SDO server timeout (on the node's fake clock)."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

import can
import pytest

from sva.node.device import CanopenDevice
from sva.node.sdo import DEFAULT_SDO_TIMEOUT
from sva.profile import ChannelStatus

from .conftest import EDS, NODE_ID, Rig, make_rig, wait_until

SDO_RX, SDO_TX = 0x600 + NODE_ID, 0x580 + NODE_ID
INVALID_VALUE = 0x06090030
NON_FINITE = [math.nan, math.inf, -math.inf]
#: CiA 301 restricted CAN-IDs, one or two of each range and the ends of every range.
RESTRICTED = [0x000, 0x001, 0x07F, 0x101, 0x180, 0x581, 0x5A0, 0x5FF, 0x601, 0x620, 0x67F,
              0x6E0, 0x6FF, 0x701, 0x720, 0x77F, 0x780, 0x7E4, 0x7E5, 0x7FF]
#: Neighbours of the restricted ranges CiA 301 leaves free (SYNC 0x080, EMCY 0x081-0x0FF,
#: TIME 0x100, the PDO range, 0x580, 0x600, 0x680-0x6DF, 0x700).
FREE = [0x080, 0x081, 0x0A0, 0x0FF, 0x100, 0x181, 0x1FF, 0x580, 0x600, 0x680, 0x6DF, 0x700]


def u32(v: int) -> bytes:
    return struct.pack("<L", v)


def r32(v: float) -> bytes:
    return struct.pack("<f", v)


def all_raw(rig: Rig) -> dict[tuple[int, int], bytes]:
    store = rig.device._store
    return {(e.index, e.subindex): store.raw(e.index, e.subindex)
            for e in rig.device.dictionary.entries()}


def sdo_exchange(rig: Rig, request: bytes) -> bytes:
    """Send one raw SDO request; the server's one answer."""
    mark = rig.log.mark()
    rig.send(SDO_RX, request)
    return rig.log.wait_count(SDO_TX, 1, since=mark)[0]


def abort_code(frame: bytes) -> int | None:
    return struct.unpack_from("<L", frame, 4)[0] if frame[0] == 0x80 else None


# -- item 1: NaN / inf on the CiA 443 channel parameters -------------------------------------
def _channel_reals(rig: Rig) -> list[tuple[int, int]]:
    return [(e.index, e.subindex) for e in rig.device.dictionary.entries()
            if 0x6100 <= e.index <= 0x6105 and e.is_float and e.writable]


@pytest.mark.parametrize("value", NON_FINITE, ids=["nan", "+inf", "-inf"])
def test_non_finite_channel_parameters_are_refused(rig: Rig, value: float) -> None:
    keys = _channel_reals(rig)
    # every channel's upper, lower limit and three difference objects
    assert len(keys) >= 5 and len(keys) % 5 == 0
    assert {k[0] for k in keys} == {e.index for e in rig.device.dictionary.entries()
                                    if 0x6100 <= e.index <= 0x6105}
    before = all_raw(rig)
    for index, subindex in keys:
        assert rig.download(index, subindex, r32(value)) == INVALID_VALUE, (index, subindex)
    assert all_raw(rig) == before


@pytest.mark.parametrize("value", NON_FINITE, ids=["nan", "+inf", "-inf"])
def test_non_finite_manufacturer_reals_are_refused(rig: Rig, value: float) -> None:
    before = all_raw(rig)
    for index, subindex in ((0x2001, 0), (0x2300, 2)):
        assert rig.download(index, subindex, r32(value)) == INVALID_VALUE
    assert all_raw(rig) == before


def test_a_nan_lower_limit_cannot_hide_the_below_lower_bit(rig: Rig) -> None:
    lower = (0x6103, 5)  # channel 1: 8*(1-1) + 5
    assert rig.download(*lower, r32(10.0)) is None
    assert rig.download(*lower, r32(math.nan)) == INVALID_VALUE
    status = rig.device.publish_channel(0x6103, 1, 5.0)
    assert status & ChannelStatus.BELOW_LOWER
    assert rig.upload(0x6103, 3)[0] & ChannelStatus.BELOW_LOWER


def test_finite_channel_limits_are_stored(rig: Rig) -> None:
    for index, subindex in _channel_reals(rig)[:5]:
        assert rig.download(index, subindex, r32(12.5)) is None
        assert rig.upload(index, subindex) == r32(12.5)


# -- item 2: restricted CAN-IDs in the COB-ID objects -----------------------------------------
@pytest.mark.parametrize("can_id", RESTRICTED, ids=[f"0x{c:03X}" for c in RESTRICTED])
def test_sync_cob_id_refuses_restricted_can_ids(rig: Rig, can_id: int) -> None:
    before = all_raw(rig)
    assert rig.write_u32(0x1005, 0, can_id) == INVALID_VALUE
    # bit 31 is "do not care" for SYNC: the consumer would listen there anyway
    assert rig.write_u32(0x1005, 0, 0x80000000 | can_id) == INVALID_VALUE
    assert all_raw(rig) == before
    assert rig.device._sync.cob_id == 0x080


def test_sync_cob_id_accepts_unrestricted_can_ids(rig: Rig) -> None:
    for can_id in FREE:
        assert rig.write_u32(0x1005, 0, can_id) is None, hex(can_id)
        assert rig.upload(0x1005) == u32(can_id)
        assert rig.device._sync.cob_id == can_id


@pytest.mark.parametrize("can_id", RESTRICTED, ids=[f"0x{c:03X}" for c in RESTRICTED])
def test_valid_pdo_cob_ids_refuse_restricted_can_ids(rig: Rig, can_id: int) -> None:
    for comm in (0x1400, 0x1800):
        assert rig.write_u32(comm, 1, 0x80000000 | can_id) is None  # invalid: not used
        assert rig.write_u32(comm, 1, can_id) == INVALID_VALUE
        assert rig.upload(comm, 1) == u32(0x80000000 | can_id)


def test_emcy_cob_id_check(rig: Rig) -> None:
    """0x1014 is read-only here; its check still holds for a writable 0x1014."""
    device = rig.device
    entry = device.entry(0x1014)
    assert rig.write_u32(0x1014, 0, 0x85) == 0x06010002
    own = 0x80 + NODE_ID
    checks = device._store._checks[0x1014]
    for value, code in [(own, None), (0x80000000 | 0x7E5, None), (0x7E5, INVALID_VALUE),
                        (0x000, INVALID_VALUE), (0x90, INVALID_VALUE),  # CAN-ID change, valid
                        (0x20000000 | own, INVALID_VALUE), (0x40000000 | own, INVALID_VALUE)]:
        assert [check(entry, value) for check in checks] == [code], hex(value)
    device._store.set(0x1014, 0, 0x80000000 | own)  # EMCY invalid: its CAN-ID may change
    for value, code in [(0x90, None), (0x7E5, INVALID_VALUE), (0x80000000 | 0x7E5, None)]:
        assert [check(entry, value) for check in checks] == [code], hex(value)


# -- item 3: the size a segmented download announces ------------------------------------------
@pytest.mark.parametrize(("announced", "code"), [(5, 0x06070012), (3, 0x06070013),
                                                  (0, 0x06070013), (2000, 0x06070012)])
def test_segmented_download_announcing_the_wrong_size_is_refused(
    rig: Rig, announced: int, code: int
) -> None:
    before = all_raw(rig)
    answer = sdo_exchange(rig, bytes([0x21, 0x01, 0x20, 0x00]) + u32(announced))  # 0x2001 REAL32
    assert abort_code(answer) == code
    assert answer[1:4] == bytes([0x01, 0x20, 0x00])
    # the transfer is not open: its segment is refused as one without an initiate
    assert abort_code(sdo_exchange(rig, bytes([0x09]) + r32(45.0) + bytes(3))) == 0x05040001
    assert all_raw(rig) == before


@pytest.mark.parametrize(("segment", "what"), [
    (bytes([0x09]) + r32(45.0)[:3] + bytes(4), "3 bytes where 4 were announced"),
    (bytes([0x01]) + r32(45.0) + b"\x01\x02\x03", "7 bytes where 4 were announced"),
])
def test_segmented_download_carrying_other_than_announced_is_refused(
    rig: Rig, segment: bytes, what: str
) -> None:
    before = all_raw(rig)
    # 0x1008 is const, so use a writable fixed-size object: 0x2001 (REAL32)
    assert sdo_exchange(rig, bytes([0x21, 0x01, 0x20, 0x00]) + u32(4))[0] == 0x60
    assert abort_code(sdo_exchange(rig, segment)) == 0x06070010, what
    assert all_raw(rig) == before


def test_segmented_download_without_size_is_checked_at_the_end(rig: Rig) -> None:
    assert sdo_exchange(rig, bytes([0x20, 0x01, 0x20, 0x00]) + bytes(4))[0] == 0x60
    assert abort_code(sdo_exchange(rig, bytes([0x01]) + bytes(7))) == 0x06070012


def test_segmented_download_of_the_announced_size_is_stored(rig: Rig) -> None:
    assert sdo_exchange(rig, bytes([0x21, 0x01, 0x20, 0x00]) + u32(4))[0] == 0x60
    assert sdo_exchange(rig, bytes([0x07]) + r32(45.0) + bytes(3))[0] == 0x20  # n=3, c=1
    assert rig.upload(0x2001) == r32(45.0)


# -- item 4: the SDO server timeout -----------------------------------------------------------
def _open_download(rig: Rig) -> None:
    """A segmented download of 0x2001, size not indicated: its first segment of 2 bytes."""
    assert sdo_exchange(rig, bytes([0x20, 0x01, 0x20, 0x00]) + bytes(4))[0] == 0x60
    assert sdo_exchange(rig, bytes([0x0A]) + r32(45.0)[:2] + bytes(5))[0] == 0x20


def test_a_stalled_download_is_aborted_by_the_timers(rig: Rig) -> None:
    before = all_raw(rig)
    assert sdo_exchange(rig, bytes([0x21, 0x01, 0x20, 0x00]) + u32(4))[0] == 0x60
    mark = rig.log.mark()
    rig.tick(DEFAULT_SDO_TIMEOUT * 0.9)
    assert rig.log.frames(SDO_TX, mark) == []  # not yet
    rig.tick(DEFAULT_SDO_TIMEOUT * 0.2)
    (answer,) = rig.log.wait_count(SDO_TX, 1, since=mark)
    assert abort_code(answer) == 0x05040000
    assert answer[1:4] == bytes([0x01, 0x20, 0x00])
    rig.tick(5.0)
    # 5 s later the rest of the transfer is not accepted, nor written
    assert abort_code(sdo_exchange(rig, bytes([0x07]) + r32(45.0) + bytes(3))) == 0x05040001
    assert all_raw(rig) == before
    assert rig.device.stats.sdo_timeouts == 1


def test_a_late_segment_is_answered_with_the_timeout_without_the_timers(rig: Rig) -> None:
    """The device's timers did not run (a busy loop): the late segment still is not written."""
    before = all_raw(rig)
    assert sdo_exchange(rig, bytes([0x21, 0x01, 0x20, 0x00]) + u32(4))[0] == 0x60
    rig.clock.advance(5.0)
    mark = rig.log.mark()
    rig.send(SDO_RX, bytes([0x07]) + r32(45.0) + bytes(3))
    (answer,) = rig.log.wait_count(SDO_TX, 1, since=mark)
    assert abort_code(answer) == 0x05040000
    assert rig.upload(0x1000) == u32(0x1BB)  # barrier: no second answer to the late segment
    assert len(rig.log.frames(SDO_TX, mark)) == 2
    assert all_raw(rig) == before


def test_every_segment_restarts_the_timeout(rig: Rig) -> None:
    _open_download(rig)
    mark = rig.log.mark()
    rig.tick(DEFAULT_SDO_TIMEOUT * 0.8)
    assert sdo_exchange(rig, bytes([0x1B]) + r32(45.0)[2:] + bytes(5))[0] == 0x30  # last
    rig.tick(DEFAULT_SDO_TIMEOUT * 2)
    assert [abort_code(f) for f in rig.log.data(SDO_TX, mark)] == [None]
    assert rig.upload(0x2001) == r32(45.0)


def test_a_stalled_upload_is_aborted(rig: Rig) -> None:
    first = sdo_exchange(rig, bytes([0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0]))  # device name
    assert first[0] == 0x41
    assert sdo_exchange(rig, bytes([0x60]) + bytes(7))[0] & 0xE0 == 0x00
    mark = rig.log.mark()
    rig.tick(DEFAULT_SDO_TIMEOUT * 1.01)
    (answer,) = rig.log.wait_count(SDO_TX, 1, since=mark)
    assert abort_code(answer) == 0x05040000
    assert abort_code(sdo_exchange(rig, bytes([0x70]) + bytes(7))) == 0x05040001


def test_the_timeout_is_configurable(bus_factory: Callable[[], can.BusABC]) -> None:
    rigs = make_rig(bus_factory, sdo_timeout=0.2)
    rig = next(rigs)
    assert sdo_exchange(rig, bytes([0x21, 0x01, 0x20, 0x00]) + u32(4))[0] == 0x60
    mark = rig.log.mark()
    rig.tick(0.25)
    assert abort_code(rig.log.wait_count(SDO_TX, 1, since=mark)[0]) == 0x05040000
    for _ in rigs:
        pass
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="timeout"):
            CanopenDevice(bus_factory(), NODE_ID, EDS, sdo_timeout=bad)


def test_a_stopped_node_drops_its_transfer_silently(rig: Rig) -> None:
    assert sdo_exchange(rig, bytes([0x21, 0x01, 0x20, 0x00]) + u32(4))[0] == 0x60
    rig.nmt(0x02)
    wait_until(lambda: rig.device.nmt_state == 0x04)
    mark = rig.log.mark()
    rig.tick(DEFAULT_SDO_TIMEOUT * 2)
    assert rig.log.frames(SDO_TX, mark) == []  # no SDO frame in STOPPED
    rig.nmt(0x80)
    wait_until(lambda: rig.device.nmt_state == 0x7F)
    assert abort_code(sdo_exchange(rig, bytes([0x07]) + r32(45.0) + bytes(3))) == 0x05040001


def test_a_new_request_after_a_stale_transfer_gets_its_own_answer(rig: Rig) -> None:
    """Timers not run: a client starting afresh must not get the old transfer's abort."""
    assert sdo_exchange(rig, bytes([0x21, 0x01, 0x20, 0x00]) + u32(4))[0] == 0x60
    rig.clock.advance(DEFAULT_SDO_TIMEOUT * 2)
    mark = rig.log.mark()
    assert rig.download(0x2001, 0, r32(30.0)) is None
    assert rig.upload(0x2001) == r32(30.0)
    assert [abort_code(f) for f in rig.log.data(SDO_TX, mark)] == [None, None]
    assert rig.device.stats.sdo_timeouts == 1


# -- one CAN-ID, one service: no PDO on the SYNC COB-ID (a history-dependent RPDO/SYNC order) --
def test_a_pdo_on_the_sync_cob_id_is_refused(rig: Rig) -> None:
    before = all_raw(rig)
    for comm in (0x1400, 0x1800):
        assert rig.write_u32(comm, 1, 0x80000000 | 0x080) is None  # invalid: not used
        assert rig.write_u32(comm, 1, 0x080) == 0x06040043
        assert rig.upload(comm, 1) == u32(0x80000000 | 0x080)
    assert {k: v for k, v in all_raw(rig).items() if k[0] not in (0x1400, 0x1800)} == \
        {k: v for k, v in before.items() if k[0] not in (0x1400, 0x1800)}


def test_sync_cannot_move_onto_a_valid_pdo(rig: Rig) -> None:
    rpdo1 = int.from_bytes(rig.upload(0x1400, 1), "little")
    assert not rpdo1 & 0x80000000  # RPDO1 is valid by default
    assert rig.write_u32(0x1005, 0, rpdo1 & 0x7FF) == 0x06040043
    assert rig.upload(0x1005) == u32(0x080) and rig.device._sync.cob_id == 0x080
    assert rig.write_u32(0x1400, 1, 0x80000000 | rpdo1) is None  # RPDO1 off: now it may
    assert rig.write_u32(0x1005, 0, rpdo1 & 0x7FF) is None
