"""EMCY producer: 0x1001, 0x1003, inhibit time 0x1015, COB-ID 0x1014, reset frame."""

from __future__ import annotations

import struct

import pytest

from .conftest import NODE_ID, Rig, wait_until

EMCY = 0x80 + NODE_ID


def frame(code: int, register: int, manufacturer: bytes = b"") -> bytes:
    return struct.pack("<HB5s", code, register, manufacturer.ljust(5, b"\x00"))


def history(rig: Rig) -> list[int]:
    count = rig.upload(0x1003, 0)[0]
    return [struct.unpack("<L", rig.upload(0x1003, k))[0] for k in range(1, count + 1)]


def test_register_history_and_reset_frame(rig: Rig) -> None:
    assert rig.device.raise_error(0x5000, 0x80, b"\x01\x02\x03")
    assert rig.log.wait_count(EMCY, 1) == [frame(0x5000, 0x81, b"\x01\x02\x03")]
    assert rig.upload(0x1001) == b"\x81"  # generic bit is always set with an error
    assert not rig.device.raise_error(0x5000, 0x80)  # already active: no new frame
    assert rig.device.raise_error(0x4200, 0x08)
    frames = rig.log.wait_count(EMCY, 2)
    assert frames[1] == frame(0x4200, 0x89)
    assert history(rig) == [0x4200, 0x0201_5000]  # newest first, manufacturer info on top
    assert rig.device.clear_error(0x5000)
    assert rig.upload(0x1001) == b"\x09"
    assert not rig.device.clear_error(0x5000)
    assert rig.device.clear_error(0x4200)
    frames = rig.log.wait_count(EMCY, 3)
    assert len(frames) == 3  # one reset frame, only when the last error cleared
    assert frames[2] == frame(0x0000, 0x00)
    assert rig.upload(0x1001) == b"\x00"
    assert history(rig) == [0x4200, 0x0201_5000]  # history is kept until cleared


def test_history_keeps_eight_and_clears_on_zero(rig: Rig) -> None:
    for n in range(10):
        rig.device.raise_error(0xFF00 + n, 0x80)
    assert history(rig) == [0xFF00 + n for n in range(9, 1, -1)]
    assert rig.download(0x1003, 0, b"\x01") == 0x06090030
    assert rig.download(0x1003, 1, b"\x00\x00\x00\x00") == 0x06010002
    assert rig.download(0x1003, 0, b"\x00") is None
    assert rig.upload(0x1003, 0) == b"\x00"
    assert rig.upload_abort(0x1003, 1) == 0x08000024
    assert rig.upload(0x1001) == b"\x81"  # the errors are still active


def test_inhibit_time_queues_frames(rig: Rig) -> None:
    assert rig.download(0x1015, 0, struct.pack("<H", 1000)) is None  # 100 ms
    rig.device.raise_error(0x1000)
    rig.device.raise_error(0x2000, 0x02)
    rig.device.raise_error(0x3000, 0x04)
    rig.log.wait_count(EMCY, 1)
    rig.tick(0.05)
    assert rig.download(0x1015, 0, struct.pack("<H", 1000)) is None  # barrier round trip
    assert len(rig.log.frames(EMCY)) == 1
    rig.tick(0.05)
    assert rig.log.wait_count(EMCY, 2)[1][:2] == b"\x00\x20"
    rig.tick(0.1)
    assert rig.log.wait_count(EMCY, 3)[2][:2] == b"\x00\x30"


def test_disabled_cob_id_keeps_register(rig: Rig) -> None:
    rig.device.set_value(0x1014, 0, 0x80000000 | EMCY)  # 0x1014 is ro on the bus
    rig.device.raise_error(0x5000)
    assert rig.upload(0x1001) == b"\x01"  # the upload is the barrier too
    assert rig.log.frames(EMCY) == []
    rig.device.set_value(0x1014, 0, EMCY)
    rig.device.clear_error(0x5000)
    assert rig.log.wait_count(EMCY, 1) == [frame(0, 0)]


def test_no_emcy_in_stopped(rig: Rig) -> None:
    rig.nmt(0x02)
    wait_until(lambda: rig.device.nmt_state == 0x04)
    rig.device.raise_error(0x5000)
    rig.nmt(0x80)
    wait_until(lambda: rig.device.nmt_state == 0x7F)
    assert rig.upload(0x1001) == b"\x01"
    assert rig.log.frames(EMCY) == []


def test_reset_communication_keeps_active_application_errors(rig: Rig) -> None:
    rig.device.raise_error(0x5000, 0x80)
    rig.device.raise_error(0x8130, 0x10)  # communication error: reset with the comm objects
    rig.log.wait_count(EMCY, 2)
    rig.nmt(0x82)
    rig.log.wait_count(0x700 + NODE_ID, 2)
    assert rig.upload(0x1001) == b"\x81"
    assert rig.upload(0x1003, 0) == b"\x00"
    assert set(rig.device.active_errors) == {0x5000}


def test_invalid_code(rig: Rig) -> None:
    with pytest.raises(ValueError):
        rig.device.raise_error(0)
