"""Fixtures: an in-process actuator node and an SvaMaster, each on its own python-can
``virtual`` bus on a channel unique to the test; every bus is shut down and every notifier
stopped at the end (a leak fails the test)."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable, Iterator

import can
import pytest
from can.interfaces import virtual

from sva.master import SvaMaster
from sva.node.app import ActuatorNode
from sva.node.od import default_eds_path
from sva.world import World

NODE_ID = 0x20
#: Simulated seconds per wall-clock second: a ~10 s stroke takes ~0.5 s.
SPEED = 20.0
TIMEOUT = 10.0
_numbers = itertools.count()

BusFactory = Callable[[], can.BusABC]


def wait_until(condition: Callable[[], bool], timeout: float = TIMEOUT) -> None:
    """Poll ``condition`` (waiting on an Event, not sleeping) until true, or fail."""
    event = threading.Event()
    waited = 0.0
    while not condition():
        if waited >= timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        event.wait(0.005)
        waited += 0.005


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    return f"sva-master-{next(_numbers)}-{request.node.name}"


def threads_on(channel: str) -> list[threading.Thread]:
    tag = f'"Virtual bus channel {channel}"'
    return [t for t in threading.enumerate() if tag in t.name and t.is_alive()]


@pytest.fixture
def buses(channel: str) -> Iterator[BusFactory]:
    """``buses()`` opens one more bus on the test's channel."""
    made: list[can.BusABC] = []

    def make() -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=channel)
        made.append(bus)
        return bus

    yield make
    leaked_threads = threads_on(channel)
    for bus in made:
        bus.shutdown()
    assert channel not in virtual.channels, "a bus on the test channel was not shut down"
    assert not leaked_threads, f"notifier threads still running: {leaked_threads}"


def make_node(buses: BusFactory, *, test_mode: bool = True, speed: float = SPEED
              ) -> ActuatorNode:
    return ActuatorNode(buses(), NODE_ID, default_eds_path(), io=World(), speed=speed,
                        test_mode=test_mode)


@pytest.fixture
def node(buses: BusFactory) -> Iterator[ActuatorNode]:
    """A started node (PRE-OPERATIONAL, actuator in S4), in test mode."""
    n = make_node(buses)
    n.start()
    try:
        yield n
    finally:
        n.stop()


@pytest.fixture
def master(buses: BusFactory, node: ActuatorNode) -> Iterator[SvaMaster]:
    """A connected master for ``node`` (the node is not started by it)."""
    m = SvaMaster(buses(), NODE_ID)
    m.connect()
    try:
        yield m
    finally:
        m.close()


@pytest.fixture
def operational(master: SvaMaster) -> SvaMaster:
    """``master`` with the node OPERATIONAL and every TPDO received once."""
    master.ensure_operational()
    master.wait_for_process_data()
    return master


#: CAN-ID of the marker frames of :meth:`FrameSpy.sync` (no service of the node uses it).
MARKER_ID = 0x7F0


class FrameSpy(can.Listener):
    """Counts the frames seen on a bus of its own (e.g. SDO requests of the master)."""

    def __init__(self, bus: can.BusABC, sender: can.BusABC) -> None:
        self._cond = threading.Condition()
        self._sender = sender
        self._markers = 0
        self.frames: list[can.Message] = []
        self.notifier = can.Notifier(bus, [self], timeout=0.02)

    def on_message_received(self, msg: can.Message) -> None:
        with self._cond:
            self.frames.append(msg)
            self._cond.notify_all()

    def sync(self) -> None:
        """Return once every frame sent on the channel before this call has been seen
        (a virtual channel delivers in order of sending: a marker frame is the barrier)."""
        self._markers += 1
        wanted = self._markers
        self._sender.send(can.Message(arbitration_id=MARKER_ID, data=b"", is_extended_id=False))
        with self._cond:
            seen = self._cond.wait_for(lambda: self.count(MARKER_ID) >= wanted, 5.0)
        assert seen, "marker frame not received"

    def count(self, can_id: int) -> int:
        with self._cond:
            return sum(m.arbitration_id == can_id for m in self.frames)

    def close(self) -> None:
        self.notifier.stop(timeout=2.0)


@pytest.fixture
def spy(buses: BusFactory) -> Iterator[FrameSpy]:
    s = FrameSpy(buses(), buses())
    try:
        yield s
    finally:
        s.close()
