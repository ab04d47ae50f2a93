"""Fixtures: a device and a canopen master on separate python-can virtual buses."""

from __future__ import annotations

import functools
import itertools
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import canopen
import pytest
from can.interfaces import virtual
from canopen.sdo.exceptions import SdoAbortedError

import canutil
from canutil import FakeClock, FrameLog
from sva.node.device import CanopenDevice

EDS = Path(__file__).resolve().parents[2] / "eds" / "sva.eds"
NODE_ID = 5
TIMEOUT = 3.0
_channel_numbers = itertools.count()


@functools.cache
def _master_dictionary() -> canopen.ObjectDictionary:
    """The master's view of the EDS, parsed once (the device parses its own copy)."""
    return canopen.import_od(str(EDS), NODE_ID)


def wait_until(condition: Callable[[], bool], timeout: float = TIMEOUT) -> None:
    """:func:`canutil.wait_until` with this folder's bound."""
    canutil.wait_until(condition, timeout, interval=0.002)


@dataclass
class Rig:
    device: CanopenDevice
    network: canopen.Network
    node: canopen.RemoteNode
    log: FrameLog
    clock: FakeClock
    expected_handler_errors: int = 0

    def send(self, can_id: int, data: bytes) -> None:
        self.network.send_message(can_id, data)

    def nmt(self, command: int, node_id: int = NODE_ID) -> None:
        self.send(0x000, bytes([command, node_id]))

    def tick(self, seconds: float) -> float:
        """Advance the fake clock and run the device timers."""
        now = self.clock.advance(seconds)
        self.device.process(now)
        return now

    def download(self, index: int, subindex: int, data: bytes) -> int | None:
        """SDO download; the abort code, or None when accepted."""
        try:
            self.node.sdo.download(index, subindex, data)
        except SdoAbortedError as exc:
            return int(exc.code)
        return None

    def upload(self, index: int, subindex: int = 0) -> bytes:
        return bytes(self.node.sdo.upload(index, subindex))

    def upload_abort(self, index: int, subindex: int = 0) -> int | None:
        try:
            self.node.sdo.upload(index, subindex)
        except SdoAbortedError as exc:
            return int(exc.code)
        return None

    def write_u32(self, index: int, subindex: int, value: int) -> int | None:
        return self.download(index, subindex, struct.pack("<L", value))

    def start_operational(self) -> None:
        self.nmt(0x01)
        wait_until(lambda: self.device.nmt_state == 0x05)


@pytest.fixture
def bus_factory(request: pytest.FixtureRequest) -> Iterator[Callable[[], can.BusABC]]:
    """Buses on one virtual channel unique to the test; all shut down, leaks fail the test."""
    channel = f"sva-node-{next(_channel_numbers)}-{request.node.name}"
    buses: list[can.BusABC] = []

    def make() -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=channel)
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        bus.shutdown()
    assert channel not in virtual.channels, "a bus on the test channel was not shut down"


def make_rig(
    bus_factory: Callable[[], can.BusABC],
    *,
    start: bool = True,
    device_clock: Callable[[], float] | None = None,
    **device_kwargs: object,
) -> Iterator[Rig]:
    """A started (or not) device and its master; a generator, so that cleanup always runs."""
    clock = FakeClock()
    device_bus = bus_factory()
    master_bus = bus_factory()
    log = FrameLog()
    network = canopen.Network(master_bus)
    network.listeners.append(log)
    network.NOTIFIER_CYCLE = 0.02  # quicker disconnect
    network.connect()
    node = canopen.RemoteNode(NODE_ID, _master_dictionary())
    network.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = TIMEOUT
    device = CanopenDevice(
        device_bus,
        NODE_ID,
        EDS,
        clock=device_clock or clock,
        **device_kwargs,  # type: ignore[arg-type]
    )
    rig = Rig(device, network, node, log, clock)
    try:
        if start:
            device.start()
            log.wait_count(0x700 + NODE_ID, 1)
        yield rig
    finally:
        device.stop()
        network.disconnect()
        assert device.stats.handler_errors == rig.expected_handler_errors, device.stats


@pytest.fixture
def rig(bus_factory: Callable[[], can.BusABC]) -> Iterator[Rig]:
    yield from make_rig(bus_factory)


@pytest.fixture
def saving_rig(bus_factory: Callable[[], can.BusABC], tmp_path: Path) -> Iterator[Rig]:
    """Like ``rig``, with a parameter file (in the test's tmp_path) for 0x1010 "save"."""
    yield from make_rig(bus_factory, parameter_file=tmp_path / "params.json")


@pytest.fixture
def idle_rig(bus_factory: Callable[[], can.BusABC]) -> Iterator[Rig]:
    """Like ``rig`` but the device is not started."""
    yield from make_rig(bus_factory, start=False)
