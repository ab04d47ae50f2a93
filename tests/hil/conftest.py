"""HIL-style rig: a plain canopen master drives an in-process ``ActuatorNode`` through a bus.

The master is ``canopen.Network`` + ``canopen.RemoteNode`` loaded from ``eds/sva.eds`` (not the
project's own master); the node is :class:`sva.node.app.ActuatorNode` with its real-time loop
in a thread. Master and node always have their own ``can.Bus`` instance:

* ``virtual`` (default): python-can's in-process virtual bus, one channel unique to each test;
* ``socketcan``: the SocketCAN interface ``$SVA_HIL_VCAN`` (default ``vcan0``), for tests
  parametrised with :data:`TRANSPORTS`; marked ``socketcan`` and skipped where the interface
  does not exist (run them in the vcan VM with ``scripts/hil_vm.sh``).

Environment (for slow hosts such as the emulated VM):

* ``SVA_HIL_SPEED``: simulation speed of the node (default 20: a ~10 s stroke takes ~0.5 s);
* ``SVA_HIL_TIMEOUT_SCALE``: factor on every wall-clock timeout (default 1).

Nothing here sleeps to synchronise: every wait is on a condition with a timeout.
"""

from __future__ import annotations

import functools
import itertools
import os
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import canopen
import pytest
from can.interfaces import virtual
from canopen.pdo.base import PdoMap
from canopen.sdo import SdoVariable
from canopen.sdo.exceptions import SdoAbortedError

from canutil import FrameLog, vcan_available
from sva.node.app import ActuatorNode
from sva.profile import Command, State
from sva.world import World

EDS = Path(__file__).resolve().parents[2] / "eds" / "sva.eds"
NODE_ID = 0x20
SPEED = float(os.environ.get("SVA_HIL_SPEED", "20"))
TIMEOUT_SCALE = float(os.environ.get("SVA_HIL_TIMEOUT_SCALE", "1"))
VCAN = os.environ.get("SVA_HIL_VCAN", "vcan0")
#: Base wall-clock timeout (s) of one bus exchange, before scaling.
BASE_TIMEOUT = 3.0

COB_EMCY = 0x080 + NODE_ID
COB_TPDO1 = 0x180 + NODE_ID
COB_TPDO2 = 0x280 + NODE_ID
COB_SDO_TX = 0x580 + NODE_ID
COB_SDO_RX = 0x600 + NODE_ID
COB_HEARTBEAT = 0x700 + NODE_ID

#: Heartbeat state bytes (CiA 301).
HB_BOOTUP, HB_STOPPED, HB_OPERATIONAL, HB_PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F

#: CiA 443 channel status bits (EDS comments).
STATUS_INVALID = 0x01
STATUS_SUBSTITUTED = 0x02
#: 0x2100 sensor flag bits (EDS comments).
FLAG_FAULTY, FLAG_STUCK, FLAG_RANGE, FLAG_SUBSTITUTED, FLAG_INJECTED = 1, 2, 4, 8, 16

# Objects the tests read from the TPDOs (default mapping of the EDS).
POSITION = (0x6103, 1)
POSITION_STATUS = (0x6103, 3)
TORQUE = (0x6105, 1)
STATE = (0x2002, 0)
REFUSAL = (0x2003, 0)
POSITION_FLAGS = (0x2100, 1)
TORQUE_FLAGS = (0x2100, 2)

_channel_numbers = itertools.count()


#: Parametrise a test (or a module, with ``pytestmark``) over both transports.
TRANSPORTS = [
    pytest.param("virtual", id="virtual"),
    pytest.param(
        "socketcan",
        id=VCAN,
        marks=[
            pytest.mark.socketcan,
            pytest.mark.skipif(not vcan_available(VCAN), reason=f"no SocketCAN {VCAN} here"),
        ],
    ),
]


def scaled(seconds: float) -> float:
    return seconds * TIMEOUT_SCALE


@functools.cache
def master_dictionary() -> canopen.ObjectDictionary:
    return canopen.import_od(str(EDS), NODE_ID)


def poll_until(condition: Callable[[], bool], timeout: float, what: str = "condition") -> None:
    """Poll ``condition`` (waiting on an Event between polls, never sleeping) or fail."""
    event = threading.Event()
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() >= deadline:
            raise AssertionError(f"{what} not met within {timeout:.1f} s")
        event.wait(0.005)


@dataclass(frozen=True)
class Sample:
    """One TPDO as the master decoded it with its PDO map."""

    t: float
    pdo: int
    values: dict[tuple[int, int], Any]


class TpdoRecorder:
    """Collects the node's TPDOs through canopen's PdoMap callbacks."""

    def __init__(self) -> None:
        self._samples: list[Sample] = []
        self._cond = threading.Condition()

    def attach(self, number: int, pdo_map: PdoMap) -> None:
        def on_pdo(m: PdoMap) -> None:
            values = {(v.index, v.subindex): v.raw for v in m.map}
            with self._cond:
                self._samples.append(Sample(time.monotonic(), number, values))
                self._cond.notify_all()

        pdo_map.add_callback(on_pdo)

    def mark(self) -> int:
        with self._cond:
            return len(self._samples)

    def samples(self, pdo: int | None = None, since: int = 0) -> list[Sample]:
        with self._cond:
            return [s for s in self._samples[since:] if pdo is None or s.pdo == pdo]

    def values(self, key: tuple[int, int], since: int = 0) -> list[Any]:
        return [s.values[key] for s in self.samples(since=since) if key in s.values]

    def latest(self, key: tuple[int, int]) -> Any:
        found = self.values(key)
        if not found:
            raise AssertionError(f"no TPDO carried 0x{key[0]:04X}:{key[1]:02X} yet")
        return found[-1]

    def wait(
        self,
        key: tuple[int, int],
        predicate: Callable[[Any], bool],
        timeout: float,
        since: int = 0,
        what: str = "",
    ) -> Sample:
        """The first TPDO (after ``since``) carrying ``key`` with a value matching."""

        def find() -> Sample | None:
            for s in self._samples[since:]:
                if key in s.values and predicate(s.values[key]):
                    return s
            return None

        with self._cond:
            found = self._cond.wait_for(find, timeout)
            if found is None:
                last = [s.values[key] for s in self._samples[since:] if key in s.values][-8:]
                raise AssertionError(
                    f"no TPDO with 0x{key[0]:04X}:{key[1]:02X} {what} within {timeout:.1f} s; "
                    f"last values: {last}"
                )
            return found


@dataclass
class Hil:
    """One node under test and the master driving it."""

    transport: str
    node: ActuatorNode
    network: canopen.Network
    remote: canopen.RemoteNode
    log: FrameLog
    tpdo: TpdoRecorder
    speed: float
    expected_handler_errors: int = 0
    closed: bool = field(default=False)

    # -- timeouts ------------------------------------------------------------------------
    def timeout(self, sim_seconds: float = 0.0) -> float:
        """Wall-clock timeout for ``sim_seconds`` of simulated time plus one bus exchange."""
        return scaled(BASE_TIMEOUT + sim_seconds / self.speed * 2.0)

    # -- raw frames and NMT --------------------------------------------------------------
    def send(self, can_id: int, data: bytes) -> None:
        self.network.send_message(can_id, data)

    def nmt(self, command: int, node_id: int = NODE_ID) -> None:
        self.send(0x000, bytes([command, node_id]))

    def wait_heartbeat(self, state: int, since: int | None = None) -> None:
        self.log.wait_data(
            COB_HEARTBEAT,
            lambda d: d == bytes([state]),
            self.timeout(),
            since=self.log.mark() if since is None else since,
        )

    def start_operational(self) -> None:
        """NMT start; waits for a heartbeat (or TPDO) showing OPERATIONAL."""
        mark = self.log.mark()
        self.remote.nmt.state = "OPERATIONAL"
        self.wait_heartbeat(HB_OPERATIONAL, since=mark)

    # -- SDO -----------------------------------------------------------------------------
    def _var(self, index: int, subindex: int) -> SdoVariable:
        obj = self.remote.sdo[index]
        if isinstance(obj, SdoVariable):
            assert subindex == 0, f"0x{index:04X} has no sub-indices"
            return obj
        return obj[subindex]

    def read(self, index: int, subindex: int = 0) -> Any:
        return self._var(index, subindex).raw

    def write(self, index: int, subindex: int, value: Any) -> int | None:
        """SDO download of ``value`` (encoded by the EDS type); the abort code or None."""
        try:
            self._var(index, subindex).raw = value
        except SdoAbortedError as exc:
            return int(exc.code)
        return None

    def download(self, index: int, subindex: int, data: bytes) -> int | None:
        try:
            self.remote.sdo.download(index, subindex, data)
        except SdoAbortedError as exc:
            return int(exc.code)
        return None

    def upload_abort(self, index: int, subindex: int = 0) -> int | None:
        try:
            self.remote.sdo.upload(index, subindex)
        except SdoAbortedError as exc:
            return int(exc.code)
        return None

    def command(self, cmd: Command, target: float | None = None) -> int | None:
        if target is not None:
            code = self.write(0x2001, 0, float(target))
            if code is not None:
                return code
        return self.write(0x2000, 0, int(cmd))

    def sim_time(self) -> float:
        """Simulated time of the node (s), from 0x2010 sub 5."""
        return float(self.read(0x2010, 5)) / 1000.0

    def wait_sim_time(self, seconds: float) -> None:
        """Wait until ``seconds`` of simulated time have passed (polling the node by SDO)."""
        end = self.sim_time() + seconds
        poll_until(
            lambda: self.sim_time() >= end, self.timeout(seconds), f"simulated time +{seconds} s"
        )

    # -- TPDO-based observation ----------------------------------------------------------
    def wait_state(self, state: State, sim_seconds: float = 0.0, since: int = 0) -> Sample:
        return self.tpdo.wait(
            STATE,
            lambda v: v == int(state),
            self.timeout(sim_seconds),
            since=since,
            what=f"state {state.name}",
        )

    def wait_position(
        self,
        predicate: Callable[[float], bool],
        sim_seconds: float = 0.0,
        since: int = 0,
        what: str = "",
    ) -> Sample:
        return self.tpdo.wait(
            POSITION, predicate, self.timeout(sim_seconds), since=since, what=f"position {what}"
        )

    def states_seen(self, since: int = 0) -> list[int]:
        """Distinct consecutive states reported by TPDO2 after ``since``."""
        out: list[int] = []
        for v in self.tpdo.values(STATE, since):
            if not out or out[-1] != v:
                out.append(int(v))
        return out

    def emcy(self, since: int = 0) -> list[tuple[int, int, bytes]]:
        """EMCY frames after ``since`` as (code, error register, manufacturer bytes)."""
        out = []
        for d in self.log.data(COB_EMCY, since):
            code, register = struct.unpack_from("<HB", d)
            out.append((code, register, d[3:8]))
        return out

    def wait_emcy(self, code: int, timeout: float, since: int = 0) -> bytes:
        return self.log.wait_data(
            COB_EMCY,
            lambda d: len(d) == 8 and d[:2] == code.to_bytes(2, "little"),
            timeout,
            since=since,
        )

    # -- teardown ------------------------------------------------------------------------
    def loop_alive(self) -> bool:
        steps = self.node.stats.steps
        try:
            poll_until(lambda: self.node.stats.steps > steps, self.timeout(0.1), "loop steps")
        except AssertionError:
            return False
        return True

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        alive = self.loop_alive() if self.node.device.running else True
        self.node.stop()
        self.network.disconnect()
        assert alive, "the actuator loop stopped stepping during the test"
        stats = self.node.device.stats
        assert stats.handler_errors == self.expected_handler_errors, stats


def _open_virtual(channel: str) -> can.BusABC:
    return can.Bus(interface="virtual", channel=channel)


def open_transport(transport: str, channel: str) -> can.BusABC:
    """A new bus on ``channel`` (virtual) or on the SocketCAN interface :data:`VCAN`."""
    return _open_virtual(channel) if transport == "virtual" else _open_socketcan()


def bus_spec(transport: str, channel: str) -> str:
    """The ``--bus`` of a tool on the same bus as :func:`open_transport`."""
    return f"virtual:{channel}" if transport == "virtual" else VCAN


def _open_socketcan() -> can.BusABC:
    return can.Bus(interface="socketcan", channel=VCAN)


@pytest.fixture
def transport(request: pytest.FixtureRequest) -> str:
    """``virtual`` unless the test is parametrised (indirectly) with :data:`TRANSPORTS`."""
    return str(getattr(request, "param", "virtual"))


@pytest.fixture
def hil_factory(transport: str, request: pytest.FixtureRequest) -> Iterator[Callable[..., Hil]]:
    """``make(test_mode=True, speed=SPEED, heartbeat_ms=100, parameter_file=None)`` -> a
    started :class:`Hil`; call it again for a second node (a restart), after closing the
    first with :meth:`Hil.close`."""
    channel = f"sva-hil-{next(_channel_numbers)}"
    buses: list[can.BusABC] = []
    rigs: list[Hil] = []

    def open_bus() -> can.BusABC:
        bus = open_transport(transport, channel)
        buses.append(bus)
        return bus

    def make(
        *,
        test_mode: bool = True,
        speed: float = SPEED,
        heartbeat_ms: int = 100,
        parameter_file: Path | None = None,
    ) -> Hil:
        node_bus, master_bus = open_bus(), open_bus()
        log = FrameLog()
        network = canopen.Network(master_bus)
        network.listeners.append(log)  # before connect(): the Notifier copies the list
        network.NOTIFIER_CYCLE = 0.02
        network.connect()
        remote = canopen.RemoteNode(NODE_ID, master_dictionary())
        network.add_node(remote)
        remote.sdo.RESPONSE_TIMEOUT = scaled(BASE_TIMEOUT)
        node = ActuatorNode(
            node_bus, NODE_ID, EDS, io=World(), speed=speed, test_mode=test_mode,
            parameter_file=parameter_file
        )
        rig = Hil(transport, node, network, remote, log, TpdoRecorder(), speed)
        rigs.append(rig)
        node.start()
        log.wait_data(COB_HEARTBEAT, lambda d: d == bytes([HB_BOOTUP]), rig.timeout())
        if heartbeat_ms:
            assert rig.write(0x1017, 0, heartbeat_ms) is None
        # What a plain canopen master does: read the PDO configuration from the node.
        remote.tpdo.read()
        for number in (1, 2):
            rig.tpdo.attach(number, remote.tpdo[number])
        return rig

    try:
        yield make
    finally:
        try:
            for rig in rigs:
                rig.close()
        finally:
            for bus in buses:
                bus.shutdown()
    if transport == "virtual":
        assert channel not in virtual.channels, "a bus on the test channel was not shut down"


@pytest.fixture
def hil(hil_factory: Callable[..., Hil]) -> Hil:
    """A started node (test mode allowed, PRE-OPERATIONAL) and its master."""
    return hil_factory()
