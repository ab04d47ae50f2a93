"""SocketCAN path of open_bus() on a real vcan0 (skipped where there is none).

On a Linux host with CAN support: ``sudo scripts/setup-vcan.sh``; without one (as on the dev
machines): ``/work/shared/tools/vcan-vm/run -t 600 .venv/bin/pytest -m socketcan tests/bus``.
"""

from __future__ import annotations

import can
import pytest

from canutil import vcan_available
from sva.bus import open_bus, parse_bus_spec

from .conftest import assert_nothing_more, frame, recv_exactly

CHANNEL = "vcan0"


pytestmark = [
    pytest.mark.socketcan,
    pytest.mark.skipif(not vcan_available(CHANNEL), reason=f"no SocketCAN {CHANNEL} here"),
]


def test_spec_is_socketcan() -> None:
    spec = parse_bus_spec(CHANNEL)
    assert (spec.interface, spec.channel, spec.bitrate) == ("socketcan", CHANNEL, None)


def test_two_buses_exchange_frames() -> None:
    with open_bus(CHANNEL) as a, open_bus(interface="socketcan", channel=CHANNEL) as b:
        assert CHANNEL in a.channel_info
        a.send(frame(0x181, [1, 2, 3]))
        (got,) = recv_exactly(b, 1)
        assert (got.arbitration_id, bytes(got.data)) == (0x181, b"\x01\x02\x03")
        b.send(can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\xff"))
        (got,) = recv_exactly(a, 1)
        assert (got.arbitration_id, got.is_extended_id) == (0x1ABCDEF0, True)
        assert_nothing_more(a)
        assert_nothing_more(b)


def test_burst_in_order() -> None:
    count = 200
    with open_bus(CHANNEL) as a, open_bus(CHANNEL) as b:
        for i in range(count):
            a.send(frame(0x2A0, i.to_bytes(2, "big")))
        got = recv_exactly(b, count, timeout=30)
        assert [int.from_bytes(m.data, "big") for m in got] == list(range(count))


def test_missing_interface_is_a_clear_error() -> None:
    with pytest.raises(can.CanError, match="vcan-missing"):
        open_bus("vcan-missing")
