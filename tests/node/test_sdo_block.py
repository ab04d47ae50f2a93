"""Issue 9, item 3: SDO block upload and download on the node (CiA 301 block transfer), with
CRC, sub-block sizes, sequence numbers and the SDO server timeout on the node's fake clock;
python canopen's block client for the good cases, raw frames for the bad ones."""

from __future__ import annotations

import random
import struct

import pytest
from canopen.sdo.base import CrcXmodem
from canopen.sdo.exceptions import SdoAbortedError

from sva.node import strokelog
from sva.node.errors import SdoAbort
from sva.node.sdo import DEFAULT_SDO_TIMEOUT
from sva.node.sdo_block import BlockDownload, BlockUpload, Phase, crc16_ccitt
from sva.node.strokelog import StrokeRecord
from sva.profile import Sva

from .conftest import NODE_ID, Rig, wait_until

SDO_RX, SDO_TX = 0x600 + NODE_ID, 0x580 + NODE_ID
LOG = Sva.STROKE_LOG.index
TARGET = Sva.TARGET.index
TIMEOUT, INVALID_COMMAND, BLOCK_SIZE, SEQUENCE, CRC = (
    0x05040000, 0x05040001, 0x05040002, 0x05040003, 0x05040004)


def records(n: int, seed: int = 9) -> list[StrokeRecord]:
    rng = random.Random(seed)
    return [StrokeRecord(1000 * i, rng.uniform(5, 30), rng.choice([0.0, 90.0]),
                         rng.uniform(0, 90), rng.uniform(0.5, 1.0), rng.uniform(0, 300),
                         rng.choice(["open", "close"]), 4 + i % 2, i % 2) for i in range(n)]


def set_log(rig: Rig, n: int) -> bytes:
    data = strokelog.encode(records(n))
    rig.device.set_value(LOG, 0, data)
    return data


def frames_after(rig: Rig, request: bytes, count: int) -> list[bytes]:
    mark = rig.log.mark()
    rig.send(SDO_RX, request)
    return rig.log.wait_count(SDO_TX, count, since=mark)


def exchange(rig: Rig, request: bytes) -> bytes:
    return frames_after(rig, request, 1)[0]


def abort_code(frame: bytes) -> int | None:
    return struct.unpack_from("<L", frame, 4)[0] if frame[0] == 0x80 else None


def up_initiate(index: int, blksize: int, crc: bool = True) -> bytes:
    return bytes([0xA4 if crc else 0xA0]) + struct.pack("<HBBB", index, 0, blksize, 0) + bytes(2)


def down_initiate(index: int, size: int | None, crc: bool = True) -> bytes:
    command = 0xC0 | (0x04 if crc else 0) | (0x02 if size is not None else 0)
    return bytes([command]) + struct.pack("<HBL", index, 0, size or 0)


def f32(v: float) -> bytes:
    return struct.pack("<f", v)


# -- CRC ------------------------------------------------------------------------------------
def test_crc_is_ccitt_with_init_zero() -> None:
    assert crc16_ccitt(b"123456789") == 0x31C3  # the XMODEM check value
    data = bytes(random.Random(1).randrange(256) for _ in range(300))
    reference = CrcXmodem()
    reference.process(data)
    assert crc16_ccitt(data) == reference.final()  # what canopen's client computes
    assert crc16_ccitt(data[100:], crc16_ccitt(data[:100])) == crc16_ccitt(data)


# -- upload with canopen's client -----------------------------------------------------------
def test_block_upload_of_the_device_name_matches_the_segmented_upload(rig: Rig) -> None:
    with rig.node.sdo[0x1008].open("rb", block_transfer=True) as stream:
        assert stream.read() == rig.upload(0x1008)


@pytest.mark.parametrize("n", [0, 1, 5, strokelog.CAPACITY])
@pytest.mark.parametrize("crc", [True, False])
def test_block_upload_of_the_stroke_log(rig: Rig, n: int, crc: bool) -> None:
    data = set_log(rig, n)
    with rig.node.sdo[LOG].open("rb", block_transfer=True, request_crc_support=crc) as stream:
        got = stream.read()
    assert got == data
    decoded = strokelog.decode(got)
    assert strokelog.encode(decoded) == data
    assert [(r.t_end_ms, r.kind, r.end_state) for r in decoded] == [
        (r.t_end_ms, r.kind, r.end_state) for r in records(n)]
    wait_until(lambda: not rig.device._sdo._server.transfer_open)  # the client's end arrived


def test_a_full_stroke_log_takes_more_than_one_sub_block(rig: Rig) -> None:
    data = set_log(rig, strokelog.CAPACITY)
    assert len(data) > 127 * 7
    first = exchange(rig, up_initiate(LOG, 127))
    assert first[0] == 0xC6 and struct.unpack_from("<L", first, 4)[0] == len(data)
    sub_block = frames_after(rig, bytes([0xA3]) + bytes(7), 127)
    assert [f[0] for f in sub_block] == list(range(1, 128))
    segments = -(-len(data) // 7)
    rest = frames_after(rig, bytes([0xA2, 127, 127]) + bytes(5), segments - 127)
    assert [f[0] for f in rest] == [*range(1, segments - 127), 0x80 | segments - 127]
    end = exchange(rig, bytes([0xA2, segments - 127, 127]) + bytes(5))
    unused = (end[0] >> 2) & 7
    assert end[0] & 0xE3 == 0xC1
    assert b"".join(f[1:] for f in sub_block + rest)[:len(data)] == data
    assert len(data) == segments * 7 - unused
    assert struct.unpack_from("<H", end, 1)[0] == crc16_ccitt(data)
    mark = rig.log.mark()
    rig.send(SDO_RX, bytes([0xA1]) + bytes(7))  # the client's end: not answered
    assert rig.upload(0x1000) == struct.pack("<L", 0x1BB)
    assert len(rig.log.frames(SDO_TX, mark)) == 1


def test_segments_after_the_acknowledged_ones_are_sent_again(rig: Rig) -> None:
    data = set_log(rig, 2)  # 60 bytes: 9 segments
    assert exchange(rig, up_initiate(LOG, 4))[0] == 0xC6
    first = frames_after(rig, bytes([0xA3]) + bytes(7), 4)
    again = frames_after(rig, bytes([0xA2, 2, 4]) + bytes(5), 4)  # lost segments 3 and 4
    assert [f[1:] for f in again[:2]] == [f[1:] for f in first[2:]]
    assert [f[0] for f in again] == [1, 2, 3, 4]
    last = frames_after(rig, bytes([0xA2, 4, 10]) + bytes(5), 3)
    assert [f[0] for f in last] == [1, 2, 0x80 | 3]
    payload = b"".join(f[1:] for f in first[:2] + again + last)
    assert payload[:len(data)] == data


@pytest.mark.parametrize("blksize", [0, 128, 255])
def test_a_block_size_out_of_range_is_refused(rig: Rig, blksize: int) -> None:
    set_log(rig, 3)
    assert abort_code(exchange(rig, up_initiate(LOG, blksize))) == BLOCK_SIZE
    assert exchange(rig, up_initiate(LOG, 1))[0] == 0xC6
    assert len(frames_after(rig, bytes([0xA3]) + bytes(7), 1)) == 1
    answer = exchange(rig, bytes([0xA2, 1, blksize]) + bytes(5))  # in the client's ack
    assert abort_code(answer) == BLOCK_SIZE and answer[1:4] == bytes([0x00, 0x26, 0x00])
    assert not rig.device._sdo._server.transfer_open


def test_an_ack_of_more_segments_than_sent_is_refused(rig: Rig) -> None:
    set_log(rig, 3)
    assert exchange(rig, up_initiate(LOG, 2))[0] == 0xC6
    assert len(frames_after(rig, bytes([0xA3]) + bytes(7), 2)) == 2
    assert abort_code(exchange(rig, bytes([0xA2, 3, 2]) + bytes(5))) == SEQUENCE


@pytest.mark.parametrize("request_", [bytes([0xA1]) + bytes(7),  # end before the start
                                      bytes([0xA2, 0, 5]) + bytes(5),  # ack before the start
                                      up_initiate(LOG, 5)])  # a second initiate
def test_a_block_upload_request_out_of_turn_is_refused(rig: Rig, request_: bytes) -> None:
    set_log(rig, 3)
    assert exchange(rig, up_initiate(LOG, 5))[0] == 0xC6
    assert abort_code(exchange(rig, request_)) == INVALID_COMMAND
    assert not rig.device._sdo._server.transfer_open


def test_block_upload_of_a_write_only_or_missing_object_is_refused(rig: Rig) -> None:
    assert abort_code(exchange(rig, up_initiate(0x5FFE, 5))) == 0x06020000
    assert not rig.device._sdo._server.transfer_open


# -- download -------------------------------------------------------------------------------
@pytest.mark.parametrize("crc", [True, False])
def test_block_download_of_the_target(rig: Rig, crc: bool) -> None:
    with rig.node.sdo[TARGET].open("wb", block_transfer=True, size=4,
                                   request_crc_support=crc) as stream:
        stream.write(f32(45.0))
    assert rig.upload(TARGET) == f32(45.0)  # the end was answered: the transfer is over
    assert not rig.device._sdo._server.transfer_open


def _download_target(rig: Rig, value: float, crc: int | None = None) -> bytes:
    """A block download of ``value`` to the target by raw frames; the answer to the end."""
    assert exchange(rig, down_initiate(TARGET, 4))[0:5] == bytes([0xA4, 0x01, 0x20, 0, 127])
    ack = exchange(rig, bytes([0x81]) + f32(value) + bytes(3))
    assert ack[:3] == bytes([0xA2, 1, 127])
    return _end_target(rig, value, crc)


def _end_target(rig: Rig, value: float, crc: int | None = None) -> bytes:
    crc = crc16_ccitt(f32(value)) if crc is None else crc
    return exchange(rig, bytes([0xC1 | 3 << 2]) + struct.pack("<H", crc) + bytes(5))


def test_a_wrong_crc_is_refused_and_nothing_is_stored(rig: Rig) -> None:
    before = rig.upload(TARGET)
    good = crc16_ccitt(f32(45.0))
    answer = _download_target(rig, 45.0, good ^ 0x0001)
    assert abort_code(answer) == CRC and answer[1:4] == bytes([0x01, 0x20, 0x00])
    assert rig.upload(TARGET) == before
    assert _download_target(rig, 45.0)[0] == 0xA1  # the right CRC is accepted
    assert rig.upload(TARGET) == f32(45.0)


def test_sequence_number_zero_is_refused(rig: Rig) -> None:
    before = rig.upload(TARGET)
    assert exchange(rig, down_initiate(TARGET, 4))[0] == 0xA4
    assert abort_code(exchange(rig, bytes([0x00]) + f32(45.0) + bytes(3))) == SEQUENCE
    assert rig.upload(TARGET) == before
    assert not rig.device._sdo._server.transfer_open


def test_a_sub_block_out_of_order_is_acknowledged_as_nothing_received(rig: Rig) -> None:
    before = rig.upload(TARGET)
    assert exchange(rig, down_initiate(TARGET, 4))[0] == 0xA4
    # The sub-block's last sequence number, the first lost: the ack asks for all of it again.
    assert exchange(rig, bytes([0x7F]) + f32(45.0) + bytes(3))[:3] == bytes([0xA2, 0, 127])
    assert exchange(rig, bytes([0x81]) + f32(45.0) + bytes(3))[:3] == bytes([0xA2, 1, 127])
    assert rig.device._store.raw(TARGET, 0) == before  # nothing stored before the end
    assert _end_target(rig, 45.0)[0] == 0xA1
    assert rig.upload(TARGET) == f32(45.0)


def test_a_client_abort_in_a_sub_block_closes_the_transfer_silently(rig: Rig) -> None:
    before = rig.upload(TARGET)
    assert exchange(rig, down_initiate(TARGET, 4))[0] == 0xA4
    mark = rig.log.mark()
    rig.send(SDO_RX, bytes([0x80, 0x01, 0x20, 0x00]) + struct.pack("<L", 0x05040000))
    wait_until(lambda: not rig.device._sdo._server.transfer_open)
    assert rig.upload(TARGET) == before
    assert len(rig.log.frames(SDO_TX, mark)) == 1  # only the answer to that upload


def test_block_download_announcing_the_wrong_size_is_refused(rig: Rig) -> None:
    assert abort_code(exchange(rig, down_initiate(TARGET, 5))) == 0x06070012
    assert abort_code(exchange(rig, down_initiate(TARGET, 3))) == 0x06070013
    assert not rig.device._sdo._server.transfer_open


def test_block_download_carrying_less_than_announced_is_refused(rig: Rig) -> None:
    before = rig.upload(TARGET)
    assert exchange(rig, down_initiate(TARGET, 4))[0] == 0xA4
    assert exchange(rig, bytes([0x81]) + f32(45.0) + bytes(3))[0] == 0xA2
    end = bytes([0xC1 | 4 << 2]) + struct.pack("<H", crc16_ccitt(f32(45.0)[:3])) + bytes(5)
    assert abort_code(exchange(rig, end)) == 0x06070010
    assert rig.upload(TARGET) == before


def test_block_download_to_a_read_only_object_is_refused(rig: Rig) -> None:
    data = set_log(rig, 1)
    with pytest.raises(SdoAbortedError) as exc:  # at the initiate: open() raises
        rig.node.sdo[LOG].open("wb", block_transfer=True, size=4)
    assert exc.value.code == 0x06010002
    assert rig.upload(LOG) == data


def test_an_unknown_request_in_a_block_download_is_refused(rig: Rig) -> None:
    assert exchange(rig, down_initiate(TARGET, 4))[0] == 0xA4
    assert exchange(rig, bytes([0x81]) + f32(45.0) + bytes(3))[0] == 0xA2
    # all segments in: now only the client's end is expected
    assert abort_code(exchange(rig, bytes([0xA3]) + bytes(7))) == INVALID_COMMAND
    assert not rig.device._sdo._server.transfer_open


# -- the protocol state machines on their own (objects larger than the node has) --------------
def test_download_gap_is_acknowledged_up_to_the_last_segment_in_order() -> None:
    data = bytes(range(40))  # 6 segments
    block = BlockDownload(down_initiate(LOG, len(data)), None)
    segments = [data[i:i + 7].ljust(7, b"\0") for i in range(0, len(data), 7)]
    assert block.on_request(bytes([1]) + segments[0]) == []
    assert block.on_request(bytes([3]) + segments[2]) == []  # 2 lost: ignored
    (ack,) = block.on_request(bytes([0x80 | 6]) + segments[5])
    assert ack[:3] == bytes([0xA2, 1, 127]) and block.phase is Phase.DOWNLOAD_SUB_BLOCK
    for seqno, segment in enumerate(segments[1:5], start=1):
        assert block.on_request(bytes([seqno]) + segment) == []
    (ack,) = block.on_request(bytes([0x80 | 5]) + segments[5])
    assert ack[:3] == bytes([0xA2, 5, 127]) and block.phase is Phase.DOWNLOAD_END
    (end,) = block.on_request(bytes([0xC1 | 2 << 2]) + struct.pack("<H", crc16_ccitt(data))
                              + bytes(5))
    assert end[0] == 0xA1 and block.data == data


def test_download_larger_than_the_limit_is_refused() -> None:
    block = BlockDownload(down_initiate(LOG, None), 10)
    block.on_request(bytes([1]) + bytes(7))
    block.on_request(bytes([2]) + bytes(7))
    with pytest.raises(SdoAbort) as exc:
        block.on_request(bytes([3]) + bytes(7))
    assert exc.value.code == 0x05040005


def test_upload_of_nothing_is_one_empty_segment() -> None:
    block = BlockUpload(up_initiate(LOG, 10), b"")
    (segment,) = block.on_request(bytes([0xA3]) + bytes(7))
    assert segment == bytes([0x81]) + bytes(7)
    (end,) = block.on_request(bytes([0xA2, 1, 10]) + bytes(5))
    assert end[0] == 0xC1 | 7 << 2 and block.phase is Phase.UPLOAD_END
    assert block.on_request(bytes([0xA1]) + bytes(7)) == []


# -- the SDO server timeout -----------------------------------------------------------------
def test_a_stalled_block_upload_is_aborted_by_the_timers(rig: Rig) -> None:
    set_log(rig, 3)
    assert exchange(rig, up_initiate(LOG, 127))[0] == 0xC6
    assert len(frames_after(rig, bytes([0xA3]) + bytes(7), 13)) == 13  # no ack follows
    mark = rig.log.mark()
    rig.tick(DEFAULT_SDO_TIMEOUT * 0.9)
    assert rig.log.frames(SDO_TX, mark) == []
    rig.tick(DEFAULT_SDO_TIMEOUT * 0.2)
    (answer,) = rig.log.wait_count(SDO_TX, 1, since=mark)
    assert abort_code(answer) == TIMEOUT and answer[1:4] == bytes([0x00, 0x26, 0x00])
    assert rig.device.stats.sdo_timeouts == 1
    # the late ack finds no transfer open
    assert abort_code(exchange(rig, bytes([0xA2, 13, 127]) + bytes(5))) == INVALID_COMMAND


def test_a_stalled_block_download_is_aborted_and_nothing_is_stored(rig: Rig) -> None:
    before = rig.upload(TARGET)
    assert exchange(rig, down_initiate(TARGET, 4))[0] == 0xA4
    mark = rig.log.mark()
    rig.tick(DEFAULT_SDO_TIMEOUT * 1.01)
    (answer,) = rig.log.wait_count(SDO_TX, 1, since=mark)
    assert abort_code(answer) == TIMEOUT
    assert rig.device.stats.sdo_timeouts == 1
    assert rig.upload(TARGET) == before


def test_a_late_block_segment_gets_the_timeout_without_the_timers(rig: Rig) -> None:
    before = rig.upload(TARGET)
    assert exchange(rig, down_initiate(TARGET, 4))[0] == 0xA4
    rig.clock.advance(DEFAULT_SDO_TIMEOUT * 2)
    assert abort_code(exchange(rig, bytes([0x81]) + f32(45.0) + bytes(3))) == TIMEOUT
    assert rig.upload(TARGET) == before  # nor written later
    assert rig.device.stats.sdo_timeouts == 1


def test_every_block_frame_restarts_the_timeout(rig: Rig) -> None:
    data = set_log(rig, 10)  # 284 bytes, 41 segments of 10 per sub-block
    assert exchange(rig, up_initiate(LOG, 10))[0] == 0xC6
    got = frames_after(rig, bytes([0xA3]) + bytes(7), 10)
    while got[-1][0] & 0x80 == 0:
        rig.tick(DEFAULT_SDO_TIMEOUT * 0.8)
        got += frames_after(rig, bytes([0xA2, 10, 10]) + bytes(5), 10 if len(got) < 40 else 1)
    rig.tick(DEFAULT_SDO_TIMEOUT * 0.8)
    end = exchange(rig, bytes([0xA2, 1, 10]) + bytes(5))
    assert end[0] & 0xE3 == 0xC1
    assert b"".join(f[1:] for f in got)[:len(data)] == data
    assert rig.device.stats.sdo_timeouts == 0


def test_a_stopped_node_drops_its_block_transfer(rig: Rig) -> None:
    set_log(rig, 3)
    assert exchange(rig, up_initiate(LOG, 127))[0] == 0xC6
    rig.nmt(0x02)  # stop
    wait_until(lambda: rig.device.nmt_state == 0x04)
    mark = rig.log.mark()
    rig.tick(DEFAULT_SDO_TIMEOUT * 2)
    assert not rig.device._sdo._server.transfer_open
    assert rig.log.frames(SDO_TX, mark) == []
