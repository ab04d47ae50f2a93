"""Two CAN lines on the node (sva.node.lines): the selector's rules, the routing, the objects."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
import pytest
from can.interfaces import virtual
from canopen.sdo.exceptions import SdoAbortedError

from canutil import FakeClock, FrameLog
from sva.bus.lines import BABBLE_ID, FaultyBus
from sva.node.device import CanopenDevice
from sva.node.lines import LineConfig, LineSelector, NodeLines
from sva.profile import Cia301, EmcyCode, Line, LineFault, Sva, cob

from .conftest import wait_until

EDS = Path(__file__).resolve().parents[2] / "eds" / "sva.eds"
NODE_ID = 5
MASTER = 1
_numbers = itertools.count()
CONFIG = LineConfig(max_tx_delay=0.02, evaluation_power_on=2.0, evaluation_reset=1.0,
                    threshold=16)


# -- the selector's rules (no CAN) ---------------------------------------------------------------
def _heartbeats(sel: LineSelector, line: Line, node: int, count: int, now: float) -> None:
    for _ in range(count):
        sel.on_heartbeat(line, node, now)


def _booted(now: float = 0.0) -> LineSelector:
    sel = LineSelector(CONFIG)
    sel.on_boot(now)
    assert sel.window == "power-on"
    return sel


def test_power_on_window_heard_on_b_only_switches_to_b() -> None:
    sel = _booted()
    _heartbeats(sel, Line.B, MASTER, 3, 0.5)
    assert sel.process(1.9) == []  # the window is not over yet
    events = sel.process(2.0)
    assert [(e.kind, e.new, e.reason, e.announce) for e in events] == [
        ("switch", Line.B, LineFault.EVALUATION, True)]
    assert sel.active == Line.B and sel.faulty == {Line.A} and sel.window == "supervise"


@pytest.mark.parametrize("a, b", [(3, 3), (0, 0), (0, 2)], ids=["both", "silent", "weak-b"])
def test_power_on_window_stays_on_the_default_line(a: int, b: int) -> None:
    sel = _booted()
    _heartbeats(sel, Line.A, MASTER, a, 0.5)
    _heartbeats(sel, Line.B, MASTER, b, 0.5)
    assert sel.process(2.0) == []
    assert sel.active == Line.A  # a node alone on both lines keeps its default


def test_supervision_switches_when_a_node_is_heard_on_the_other_line_only() -> None:
    sel = _booted()
    sel.process(2.0)  # -> supervise windows of 0x1F60 sub 3 (1 s)
    _heartbeats(sel, Line.A, MASTER, 1, 2.5)  # heard once on A: A still reaches it
    _heartbeats(sel, Line.B, MASTER, 5, 2.5)
    assert sel.process(3.0) == [] and sel.active == Line.A
    _heartbeats(sel, Line.B, MASTER, 5, 3.5)
    (event,) = sel.process(4.0)
    assert (event.old, event.new, event.reason) == (Line.A, Line.B, LineFault.SILENT)
    # No automatic way back in operation: heard on A again -> recovered, stays on B.
    _heartbeats(sel, Line.A, MASTER, 3, 4.5)
    _heartbeats(sel, Line.B, MASTER, 3, 4.5)
    (event,) = sel.process(5.0)
    assert (event.kind, event.old) == ("recovered", Line.A)
    assert sel.active == Line.B and sel.faulty == set()


def test_tx_errors_count_four_up_one_down_and_switch_at_the_threshold() -> None:
    sel = _booted()
    assert sel.on_tx(Line.A, False) == [] and sel.lines[Line.A].channel_errors == 4
    assert sel.on_tx(Line.A, True) == [] and sel.lines[Line.A].channel_errors == 3
    for _ in range(3):
        assert sel.on_tx(Line.A, False) == []
    assert sel.lines[Line.A].channel_errors == 15
    (event,) = sel.on_tx(Line.A, False)
    assert (event.new, event.reason) == (Line.B, LineFault.TX_ERRORS)
    assert sel.lines[Line.A].channel_errors == 16  # capped at the threshold
    assert sel.lines[Line.A].tx_errors == 5
    assert sel.heartbeat_lines() == (Line.B,)  # [BG]: heartbeat stopped on the failed line
    # Both lines failing: stays where it is (nowhere better to go), heartbeat on the active.
    for _ in range(4):
        assert sel.on_tx(Line.B, False) == []
    assert sel.active == Line.B and sel.heartbeat_lines() == (Line.B,)


def test_indicate_active_interface_moves_without_announcing_and_clears_the_fault() -> None:
    sel = _booted()
    for _ in range(4):
        sel.on_tx(Line.A, False)
    assert sel.active == Line.B
    events = sel.on_indicate(Line.A)
    assert [(e.kind, e.new, e.announce) for e in events] == [
        ("recovered", Line.B, False), ("switch", Line.A, False)]
    assert sel.active == Line.A and sel.lines[Line.A].channel_errors == 0
    assert sel.on_indicate(Line.A) == []  # already there: nothing


def test_reset_window_returns_to_the_default_line_when_it_is_heard() -> None:
    sel = _booted()
    _heartbeats(sel, Line.B, MASTER, 3, 0.5)
    sel.process(2.0)
    assert sel.active == Line.B
    sel.on_boot(10.0)  # reset communication
    assert sel.window == "reset"
    _heartbeats(sel, Line.A, MASTER, 3, 10.5)
    events = sel.process(11.0)
    assert [(e.kind, e.new, e.reason) for e in events] == [
        ("recovered", Line.B, None), ("switch", Line.A, None)]


# -- the node on two virtual lines ---------------------------------------------------------------
@dataclass
class Lines:
    device: CanopenDevice
    lines: NodeLines
    faulty_a: FaultyBus
    master: tuple[can.BusABC, can.BusABC]
    logs: tuple[FrameLog, FrameLog]
    node: canopen.RemoteNode  # the master's SDO client on line A
    network: canopen.Network
    clock: FakeClock

    def send(self, line: Line, can_id: int, data: bytes = b"") -> None:
        self.master[line].send(can.Message(arbitration_id=can_id, data=data,
                                           is_extended_id=False))

    def heartbeats(self, line: Line, count: int) -> None:
        """``count`` master heartbeats on ``line``, all counted by the node when this returns."""
        before = self.lines.window_counts(line).get(MASTER, 0)
        for _ in range(count):
            self.send(line, cob.heartbeat(MASTER), b"\x05")
        wait_until(lambda: self.lines.window_counts(line).get(MASTER, 0) >= before + count)

    def end_window(self, seconds: float) -> None:
        self.clock.advance(seconds)
        self.lines.tick()


@pytest.fixture
def two_lines() -> Iterator[Lines]:
    n = next(_numbers)
    channels = (f"sva-lines-{n}-A", f"sva-lines-{n}-B")
    clock = FakeClock()
    faulty_a = FaultyBus(can.Bus(interface="virtual", channel=channels[0]), send_fails=True)
    lines = NodeLines([faulty_a, can.Bus(interface="virtual", channel=channels[1])],
                      clock=clock)
    master = (can.Bus(interface="virtual", channel=channels[0]),
              can.Bus(interface="virtual", channel=channels[1]))
    logs = (FrameLog(), FrameLog())
    notifiers = [can.Notifier(master[1], [logs[1]], timeout=0.02)]
    device = CanopenDevice(lines, NODE_ID, EDS, clock=clock)
    network = canopen.Network(master[0])  # its notifier feeds line A's log
    network.listeners.append(logs[0])
    network.NOTIFIER_CYCLE = 0.02
    node = canopen.RemoteNode(NODE_ID, canopen.import_od(str(EDS), NODE_ID))
    node.sdo.RESPONSE_TIMEOUT = 1.0
    network.add_node(node)
    network.connect()
    device.start()
    rig = Lines(device, lines, faulty_a, master, logs, node, network, clock)
    try:
        yield rig
    finally:
        device.stop()
        network.disconnect()
        for notifier in notifiers:
            notifier.stop(1.0)
        lines.shutdown()
        for bus in master:
            bus.shutdown()
        assert not set(channels) & set(virtual.channels), "a line was not shut down"


def test_boot_up_and_heartbeat_go_on_both_lines(two_lines: Lines) -> None:
    r = two_lines
    for log in r.logs:
        log.wait_data(cob.heartbeat(NODE_ID), lambda d: d == b"\x00")  # boot-up
    r.device.set_value(Cia301.HEARTBEAT_PRODUCER.index, 0, 100)
    marks = [log.mark() for log in r.logs]
    r.clock.advance(0.1)
    r.device.process()
    for log, mark in zip(r.logs, marks, strict=True):
        log.wait_data(cob.heartbeat(NODE_ID), lambda d: d == b"\x7f", since=mark)


def test_sdo_answers_on_the_line_of_the_request(two_lines: Lines) -> None:
    r = two_lines
    upload = bytes([0x40]) + Sva.ACTIVE_LINE.index.to_bytes(2, "little") + bytes(
        [Sva.ACTIVE_LINE.subindex, 0, 0, 0, 0])
    mark_a = r.logs[0].mark()
    r.send(Line.B, cob.sdo_rx(NODE_ID), upload)
    answer = r.logs[1].wait_data(cob.sdo_tx(NODE_ID), lambda d: d[0] == 0x4F)
    assert answer[4] == Line.A  # still active on A, answered on B
    assert r.logs[0].frames(cob.sdo_tx(NODE_ID), since=mark_a) == []


def test_pdo_and_sync_are_taken_from_the_active_line_only(two_lines: Lines) -> None:
    r = two_lines
    r.send(Line.A, cob.NMT, bytes([0x01, NODE_ID]))  # NMT: from either line
    wait_until(lambda: r.device.nmt_state.name == "OPERATIONAL")
    before = r.device.stats.frames_received
    r.send(Line.B, cob.SYNC)
    r.send(Line.B, cob.RPDO_BASE[0] + NODE_ID, bytes(8))
    r.send(Line.A, cob.SYNC)  # a frame behind them on the active line, to wait for
    wait_until(lambda: r.device.stats.frames_received > before)
    assert r.device.stats.frames_received == before + 1  # the two on B never reached it


def test_indicate_active_interface_from_the_master(two_lines: Lines) -> None:
    r = two_lines
    mark = r.logs[1].mark()
    r.send(Line.B, cob.INDICATE_ACTIVE_INTERFACE)
    wait_until(lambda: r.lines.active == Line.B)
    r.lines.tick()
    wait_until(lambda: r.device.get_value(Sva.ACTIVE_LINE.index, Sva.ACTIVE_LINE.subindex) == 1)
    # Taken, not re-announced (no 0x07F echo), and no fault: no EMCY.
    assert r.logs[1].frames(cob.INDICATE_ACTIVE_INTERFACE, since=mark) == []
    assert EmcyCode.COMMUNICATION not in r.device.active_errors


def test_a_dead_line_is_left_announced_and_reported_on_the_other(two_lines: Lines) -> None:
    r = two_lines
    r.device.set_value(Cia301.HEARTBEAT_PRODUCER.index, 0, 10)
    r.faulty_a.fail("drop")  # sends on A raise (no acknowledge), nothing arrives
    mark = r.logs[1].mark()
    for _ in range(4):  # four failed heartbeats: 4 x 4 = the threshold 16
        r.clock.advance(0.01)
        r.device.process()
    wait_until(lambda: r.lines.active == Line.B)
    emcy = r.logs[1].wait_data(cob.emcy(NODE_ID), lambda d: d[:2] == b"\x00\x81", since=mark)
    assert emcy[3:6] == bytes([LineFault.TX_ERRORS, Line.A, Line.B])
    assert r.logs[1].frames(cob.INDICATE_ACTIVE_INTERFACE, since=mark)  # announced on B
    r.lines.tick()
    counters = canopen_upload(r, Line.B, Sva.LINE_A_TX_ERRORS)
    assert counters >= 4
    assert canopen_upload(r, Line.B, Cia301.CHANNEL_ERROR_COUNTER) == 16


def test_a_silent_line_is_left_after_an_evaluation_window(two_lines: Lines) -> None:
    r = two_lines
    r.end_window(2.0)  # the power-on window (nobody heard: stays on A)
    assert r.lines.active == Line.A and r.lines.selector.window == "supervise"
    r.faulty_a.fail("drop")
    r.heartbeats(Line.B, 3)
    mark = r.logs[1].mark()
    r.end_window(1.0)
    assert r.lines.active == Line.B
    emcy = r.logs[1].wait_data(cob.emcy(NODE_ID), lambda d: d[:2] == b"\x00\x81", since=mark)
    assert emcy[3] == LineFault.SILENT


def test_a_jammed_line_counts_rx_errors_and_is_left(two_lines: Lines) -> None:
    r = two_lines
    r.device.set_value(Cia301.HEARTBEAT_PRODUCER.index, 0, 10)
    r.faulty_a.fail("jam")  # a flood of 0x001 frames; sends lose arbitration
    wait_until(lambda: r.lines.counters()[1].rx_errors >= 20)
    for _ in range(4):
        r.clock.advance(0.01)
        r.device.process()
    wait_until(lambda: r.lines.active == Line.B)
    assert r.device.stats.frames_received < 20  # the flood never reached the services
    assert all(m.arbitration_id != BABBLE_ID for m in r.logs[1].frames())


def test_a_corrupting_line_counts_error_frames(two_lines: Lines) -> None:
    r = two_lines
    r.faulty_a.fail("corrupt")
    for _ in range(3):
        r.send(Line.A, cob.SYNC)
    wait_until(lambda: r.lines.counters()[1].rx_errors >= 3)
    assert r.lines.counters()[2].rx_errors == 0


def canopen_upload(r: Lines, line: Line, obj: object) -> int:
    """An expedited SDO upload on ``line`` (raw frames: the fixture's client is on A)."""
    index, sub = obj.index, obj.subindex  # type: ignore[attr-defined]
    mark = r.logs[line].mark()
    r.send(line, cob.sdo_rx(NODE_ID), bytes([0x40]) + index.to_bytes(2, "little")
           + bytes([sub, 0, 0, 0, 0]))
    data = r.logs[line].wait_data(cob.sdo_tx(NODE_ID), lambda d: d[0] & 0xE0 == 0x40,
                                  since=mark)
    return int.from_bytes(data[4:8], "little")


# -- bad input: 0x1F60 and 0x6012 -------------------------------------------------------------
@pytest.mark.parametrize("obj, value, size, abort", [
    (Cia301.MAX_TX_DELAY_MS, 0, 2, 0x06090032),
    (Cia301.MAX_TX_DELAY_MS, 5000, 2, 0x06090031),
    (Cia301.EVALUATION_POWER_ON_MS, 50, 2, 0x06090032),
    (Cia301.EVALUATION_RESET_MS, 60001, 2, 0x06090031),
    (Cia301.CHANNEL_ERROR_THRESHOLD, 3, 1, 0x06090032),
    (Cia301.CHANNEL_ERROR_COUNTER, 0, 1, 0x06010002),
    (Sva.ACTIVE_LINE, 1, 1, 0x06010002),
    (Sva.LINE_A_TX_ERRORS, 0, 4, 0x06010002),
], ids=lambda v: str(v) if not isinstance(v, int) else None)
def test_bad_writes_are_refused_and_change_nothing(two_lines: Lines, obj: object, value: int,
                                                   size: int, abort: int) -> None:
    r = two_lines
    index, sub = obj.index, obj.subindex  # type: ignore[attr-defined]
    before = r.device.get_value(index, sub)
    config = r.lines.selector.config
    with pytest.raises(SdoAbortedError) as exc:
        r.node.sdo.download(index, sub, value.to_bytes(size, "little"))
    assert exc.value.code == abort
    assert r.device.get_value(index, sub) == before
    assert r.lines.selector.config == config


def test_a_good_write_reconfigures_the_lines(two_lines: Lines) -> None:
    r = two_lines
    r.node.sdo.download(Cia301.EVALUATION_RESET_MS.index, Cia301.EVALUATION_RESET_MS.subindex,
                        (300).to_bytes(2, "little"))
    assert r.lines.selector.config.evaluation_reset == pytest.approx(0.3)
    r.node.sdo.download(Cia301.MAX_TX_DELAY_MS.index, Cia301.MAX_TX_DELAY_MS.subindex,
                        (1000).to_bytes(2, "little"))  # the high limit itself is taken
    assert r.lines.selector.config.max_tx_delay == pytest.approx(1.0)
