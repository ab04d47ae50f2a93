"""Failing a line on purpose: Hub.fail_line and FaultyBus (sva.bus.lines), and TwoLineBus."""

from __future__ import annotations

from collections.abc import Callable

import can
import pytest

from cli.toolproc import HubProcess
from sva.bus import Hub
from sva.bus.lines import BABBLE_ID, FaultyBus, LineFaultMode, TwoLineBus

from .conftest import assert_nothing_more, frame, recv_exactly

OpenClient = Callable[..., can.BusABC]


def test_hub_drop_delivers_nothing_until_restored(hub: Hub, open_client: OpenClient) -> None:
    a, b = open_client(hub.url), open_client(hub.url)
    hub.fail_line("drop")
    assert hub.line_fault == "drop"
    a.send(frame(0x123, b"\x01"))  # the sender does not notice (no CAN controller here)
    assert_nothing_more(b)
    hub.fail_line("none")
    a.send(frame(0x124, b"\x02"))
    (msg,) = recv_exactly(b, 1)
    assert msg.arbitration_id == 0x124


def test_hub_corrupt_delivers_error_frames(hub: Hub, open_client: OpenClient) -> None:
    a, b = open_client(hub.url), open_client(hub.url)
    hub.fail_line("corrupt")
    a.send(frame(0x181, b"\x01\x02"))
    (msg,) = recv_exactly(b, 1)
    assert msg.is_error_frame
    hub.fail_line("none")


def test_hub_jam_floods_high_priority_frames_and_loses_the_rest(
        hub: Hub, open_client: OpenClient) -> None:
    a, b = open_client(hub.url), open_client(hub.url)
    hub.fail_line("jam")
    a.send(frame(0x701, b"\x05"))
    got = recv_exactly(b, 20)
    assert {m.arbitration_id for m in got} == {BABBLE_ID}
    hub.fail_line("none")
    a.send(frame(0x702, b"\x05"))
    later = recv_exactly(b, 1, timeout=5.0)
    while later[-1].arbitration_id == BABBLE_ID:  # the flood still in flight, then the frame
        later += recv_exactly(b, 1)
    assert later[-1].arbitration_id == 0x702


def test_a_bad_fault_mode_is_refused_and_changes_nothing(hub: Hub) -> None:
    with pytest.raises(ValueError, match="drop, corrupt, jam"):
        hub.fail_line("cut")
    assert hub.line_fault == "none"


def _pair(name: str) -> tuple[FaultyBus, can.BusABC]:
    return (FaultyBus(can.Bus(interface="virtual", channel=name), send_fails=True),
            can.Bus(interface="virtual", channel=name))


@pytest.mark.parametrize("mode", ["drop", "corrupt", "jam"])
def test_faulty_bus_sends_raise_in_every_fault_mode(mode: str) -> None:
    faulty, other = _pair(f"faulty-send-{mode}")
    try:
        faulty.fail(mode)
        with pytest.raises(can.CanOperationError, match=mode):
            faulty.send(frame(0x100))
        assert other.recv(0.05) is None
        faulty.restore()
        faulty.send(frame(0x101))
        msg = other.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x101
        assert faulty.mode == LineFaultMode.NONE and faulty.dropped == 1
    finally:
        faulty.shutdown()
        other.shutdown()


def test_faulty_bus_receive_side() -> None:
    faulty, other = _pair("faulty-recv")
    try:
        faulty.fail("corrupt")
        other.send(frame(0x180, b"\x01"))
        msg = faulty.recv(1.0)
        assert msg is not None and msg.is_error_frame
        faulty.fail("drop")
        other.send(frame(0x181))
        assert faulty.recv(0.1) is None
        faulty.fail("jam")
        msg = faulty.recv(1.0)
        assert msg is not None and msg.arbitration_id == BABBLE_ID
    finally:
        faulty.shutdown()
        other.shutdown()


def test_two_line_bus_tags_frames_with_their_line() -> None:
    line_a, line_b = (can.Bus(interface="virtual", channel=f"two-line-{x}") for x in "AB")
    peer_a, peer_b = (can.Bus(interface="virtual", channel=f"two-line-{x}") for x in "AB")
    bus = TwoLineBus([line_a, line_b])
    try:
        peer_b.send(frame(0x222))
        msg = bus.recv(2.0)
        assert msg is not None and (msg.arbitration_id, msg.channel) == (0x222, "B")
        bus.send_on(1, frame(0x333))
        got = peer_b.recv(2.0)
        assert got is not None and got.arbitration_id == 0x333
        assert peer_a.recv(0.05) is None
    finally:
        bus.shutdown()
        peer_a.shutdown()
        peer_b.shutdown()
    with pytest.raises(ValueError, match="two lines"):
        TwoLineBus([peer_a])


def test_svahub_fail_after_fails_its_line(svahub_process: Callable[..., HubProcess],
                                          open_client: OpenClient) -> None:
    hub = svahub_process("--port", "0", "--fail-after", "0", "--fail-mode", "drop")
    url = hub.url()
    hub.wait_log("line fault drop")
    a, b = open_client(url), open_client(url)
    a.send(frame(0x123, b"\x01"))
    assert_nothing_more(b)
    assert hub.stop() == 0
