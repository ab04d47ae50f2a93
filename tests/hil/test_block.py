"""HIL: SDO block transfer against a running ActuatorNode (issue 9, item 3).

python canopen's block client reads the stroke log (0x2600) after real strokes and writes the
target; raw frames bring a wrong CRC and a stalled transfer, which the node's SDO timeout ends
with 0x05040000 on its own (real-time) clock. ``svamaster log`` prints the log.
"""

from __future__ import annotations

import json
import struct

import pytest

from sva.cli import svamaster
from sva.node import strokelog
from sva.node.sdo_block import crc16_ccitt
from sva.profile import Command, State, Sva

from .conftest import NODE_ID, TRANSPORTS, Hil, poll_until

pytestmark = pytest.mark.parametrize("transport", TRANSPORTS, indirect=True)

SDO_RX, SDO_TX = 0x600 + NODE_ID, 0x580 + NODE_ID
STROKE = 20.0  # simulated seconds a full stroke may take
LOG = Sva.STROKE_LOG.index


def read_log(hil: Hil) -> list[strokelog.StrokeRecord]:
    with hil.remote.sdo[LOG].open("rb", block_transfer=True) as stream:
        return strokelog.decode(stream.read())


def test_the_stroke_log_is_read_by_block_upload_after_two_strokes(hil: Hil) -> None:
    hil.start_operational()
    hil.wait_state(State.S4_CLOSED)
    assert read_log(hil) == []
    for count, command, end in ((1, Command.OPEN, State.S5_OPEN),
                                (2, Command.CLOSE, State.S4_CLOSED)):
        mark = hil.tpdo.mark()
        assert hil.command(command) is None
        hil.wait_state(end, STROKE, since=mark)
        poll_until(lambda n=count: len(read_log(hil)) == n, hil.timeout(), "stroke logged")
    opened, closed = read_log(hil)
    assert (opened.kind, State(opened.end_state)) == ("open", State.S5_OPEN)
    assert (closed.kind, State(closed.end_state)) == ("close", State.S4_CLOSED)
    assert opened.end_position == pytest.approx(90.0, abs=2.0)
    assert closed.end_position == pytest.approx(0.0, abs=2.0)
    assert opened.peak_torque > 20.0  # the motor worked against the load
    assert closed.t_end_ms > opened.t_end_ms
    assert hil.emcy() == []


def _exchange(hil: Hil, request: bytes) -> bytes:
    mark = hil.log.mark()
    hil.send(SDO_RX, request)
    return hil.log.wait_count(SDO_TX, 1, hil.timeout(), since=mark)[0]


def test_block_download_of_the_target_and_a_wrong_crc(hil: Hil) -> None:
    value = struct.pack("<f", 30.0)
    with hil.remote.sdo[Sva.TARGET.index].open("wb", block_transfer=True, size=4) as stream:
        stream.write(value)
    assert hil.read(Sva.TARGET.index) == pytest.approx(30.0)
    other = struct.pack("<f", 60.0)
    initiate = bytes([0xC6]) + struct.pack("<HBL", Sva.TARGET.index, 0, 4)
    assert _exchange(hil, initiate)[0] == 0xA4
    assert _exchange(hil, bytes([0x81]) + other + bytes(3))[:2] == bytes([0xA2, 1])
    bad_crc = crc16_ccitt(other) ^ 0xFFFF
    answer = _exchange(hil, bytes([0xC1 | 3 << 2]) + struct.pack("<H", bad_crc) + bytes(5))
    assert answer[0] == 0x80 and struct.unpack_from("<L", answer, 4)[0] == 0x05040004
    assert hil.read(Sva.TARGET.index) == pytest.approx(30.0)  # unchanged


def test_a_stalled_block_upload_is_ended_by_the_node(hil: Hil) -> None:
    initiate = bytes([0xA4]) + struct.pack("<HBBB", LOG, 0, 127, 0) + bytes(2)
    assert _exchange(hil, initiate)[0] == 0xC6
    mark = hil.log.mark()
    hil.send(SDO_RX, bytes([0xA3]) + bytes(7))  # start; the master then goes silent
    frames = hil.log.wait_count(SDO_TX, 2, hil.timeout(), since=mark)  # the segment, the abort
    assert frames[0][0] == 0x81
    assert frames[1][0] == 0x80 and struct.unpack_from("<L", frames[1], 4)[0] == 0x05040000
    assert hil.node.device.stats.sdo_timeouts == 1


def test_svamaster_log_prints_the_strokes(hil: Hil, capsys: pytest.CaptureFixture[str]) -> None:
    if hil.transport != "virtual":
        pytest.skip("svamaster joins the test's in-process virtual channel by name")
    channel = hil.network.bus.channel_id  # type: ignore[union-attr]
    argv = ["--bus", f"virtual:{channel}", "--node-id", hex(NODE_ID), "log"]
    assert svamaster.main(argv) == svamaster.EXIT_OK
    assert capsys.readouterr().out.startswith("0 stroke(s), oldest first (4 bytes)")
    hil.start_operational()
    hil.wait_state(State.S4_CLOSED)
    mark = hil.tpdo.mark()
    assert hil.command(Command.OPEN) is None
    hil.wait_state(State.S5_OPEN, STROKE, since=mark)
    poll_until(lambda: len(read_log(hil)) == 1, hil.timeout(), "stroke logged")
    assert svamaster.main(argv) == svamaster.EXIT_OK
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "1 stroke(s), oldest first (32 bytes)"
    assert " open " in out[2] and out[2].endswith("S5_OPEN")
    assert svamaster.main([*argv, "--json"]) == svamaster.EXIT_OK
    (record,) = json.loads(capsys.readouterr().out)
    assert record["kind"] == "open" and record["end_state"] == int(State.S5_OPEN)
