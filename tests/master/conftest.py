"""Fixtures: an in-process actuator node driven on a fake clock, and an SvaMaster, each on
its own python-can ``virtual`` bus on a channel unique to the test; every bus is shut down
and every notifier stopped at the end (a leak fails the test).

The node does not run in real time: a :class:`NodeDriver` thread calls ``node.step(now)``
with a :class:`FakeClock` moved by one control period per step, as fast as it can. The
simulation's own timing (strokes, timeouts, TPDO event timers, heartbeats) is therefore the
same on any machine; where a test must act at a given point of the simulation (an ESD
mid-stroke), it asks the driver to stand still there (:meth:`NodeDriver.hold_at`) until the
test has done so (:meth:`Hold.release`), instead of hoping the wall clock lands it there.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import can
import pytest
from can.interfaces import virtual

import canutil
from canutil import FakeClock
from sva.master import SvaMaster
from sva.node.app import ActuatorNode
from sva.node.od import default_eds_path
from sva.profile import State, Sva
from sva.world import World

NODE_ID = 0x20
#: Generous bound of every wait in the tests (wall clock; no test asserts durations).
TIMEOUT = 10.0
_numbers = itertools.count()

BusFactory = Callable[[], can.BusABC]
NodePredicate = Callable[[ActuatorNode], bool]


def wait_until(condition: Callable[[], bool], timeout: float = TIMEOUT) -> None:
    """:func:`canutil.wait_until` with this folder's bound."""
    canutil.wait_until(condition, timeout, interval=0.005)


#: The node's SDO server timeout in fake-clock seconds (see make_node).
SDO_TIMEOUT_ON_FAKE_CLOCK = 600.0


def make_node(buses: BusFactory, clock: FakeClock, *, test_mode: bool = True
              ) -> ActuatorNode:
    """The one place tests/master construct a node (its own bus, the fake clock).

    Its TPDO1 sends every change of the reported position and torque (no CiA 443 value
    difference, instead of the EDS's bus-saving 1 deg / 25 N m): the tests freeze the node at
    a position and expect the master to have seen it. Its SDO timeout is long: the driver
    runs it on the fake clock as fast as it goes, where 1 s is a few ms of wall time (a
    segmented upload on a loaded machine took longer)."""
    node = ActuatorNode(buses(), NODE_ID, default_eds_path(), io=World(), test_mode=test_mode,
                        clock=clock, sdo_timeout=SDO_TIMEOUT_ON_FAKE_CLOCK)
    for ch in (Sva.POSITION, Sva.TORQUE):
        node.device.set_value(*ch.value_difference.key, 0.0)
    return node


def node_position(node: ActuatorNode) -> float:
    """The reported position the node publishes (what its next TPDO1 carries)."""
    return float(node.device.get_value(*Sva.POSITION.value.key))


def node_state(node: ActuatorNode) -> State:
    return State(int(node.device.get_value(*Sva.STATE.key)))


class Hold:
    """A point where the driver stands still (see :meth:`NodeDriver.hold_at`)."""

    def __init__(self, driver: NodeDriver, predicate: NodePredicate) -> None:
        self._driver = driver
        self.predicate = predicate
        self.reached = False
        self.released = False

    def wait_reached(self, timeout: float = TIMEOUT) -> None:
        """Return once the driver stands at this point."""
        with self._driver.cond:
            ok = self._driver.cond.wait_for(lambda: self.reached, timeout)
        assert ok, "the node never reached the hold point"

    def release(self) -> None:
        """Let the driver go on (also before the point is reached: then it does not stop)."""
        with self._driver.cond:
            self.released = True
            self._driver.cond.notify_all()


class NodeDriver:
    """Steps a started node on its fake clock from a thread of its own, as fast as it can.

    After every step the pending holds are checked; at the first one whose predicate holds
    the thread waits (no step, no device timer: the node is frozen in simulated time, its
    SDO server still answers) until the test releases it. A hold never released ends after
    ``TIMEOUT`` and is reported at :meth:`close` (the test fails rather than hangs).
    """

    def __init__(self, node: ActuatorNode, clock: FakeClock) -> None:
        self.node = node
        self.clock = clock
        self.period = node.firmware.dt
        self.cond = threading.Condition()
        self.steps = 0
        self.errors: list[str] = []
        self._holds: list[Hold] = []
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="sva-node-driver", daemon=True)

    def start(self) -> NodeDriver:
        self._thread.start()
        return self

    def hold_at(self, predicate: NodePredicate) -> Hold:
        """Stop at the first step after which ``predicate(node)`` holds, until released."""
        hold = Hold(self, predicate)
        with self.cond:
            self._holds.append(hold)
        return hold

    def _run(self) -> None:
        while True:
            with self.cond:
                if self._stop:
                    return
            if not self.node.step(self.clock.advance(self.period)):
                self.errors.append(f"the node's application failed: {self.node.error!r}")
                return
            with self.cond:
                self.steps += 1
                holds = [h for h in self._holds if not h.released]
            for hold in holds:  # outside the lock: a predicate reads the node's dictionary
                if hold.predicate(self.node):
                    self._stand(hold)
                    break

    def _stand(self, hold: Hold) -> None:
        with self.cond:
            self._holds.remove(hold)
            hold.reached = True
            self.cond.notify_all()
            if not self.cond.wait_for(lambda: hold.released or self._stop, TIMEOUT):
                self.errors.append("a hold point was never released")

    def close(self) -> None:
        with self.cond:
            self._stop = True
            self.cond.notify_all()
        self._thread.join(TIMEOUT)
        assert not self._thread.is_alive(), "the node driver did not stop"
        assert not self.errors, self.errors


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


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@contextmanager
def driven(node: ActuatorNode, clock: FakeClock) -> Iterator[NodeDriver]:
    """Start ``node`` (PRE-OPERATIONAL) with a driver; stop both at the end."""
    node.start(thread=False)
    driver = NodeDriver(node, clock).start()
    try:
        yield driver
    finally:
        try:
            driver.close()
        finally:
            node.stop()


@pytest.fixture
def driver(buses: BusFactory, clock: FakeClock) -> Iterator[NodeDriver]:
    """A node in test mode, started (PRE-OPERATIONAL, actuator in S4) and driven."""
    with driven(make_node(buses, clock), clock) as d:
        yield d


@pytest.fixture
def node(driver: NodeDriver) -> ActuatorNode:
    """The driven node of ``driver``."""
    return driver.node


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
