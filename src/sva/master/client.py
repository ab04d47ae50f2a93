"""The SVA master: a CANopen master for one actuator node, on :mod:`canopen`.

::

    with SvaMaster(bus, 0x20) as master:
        master.ensure_operational()
        master.command(Command.OPEN)            # raises CommandRefused with the reason
        master.wait_for(State.S5_OPEN, timeout=30, progress_callback=print)
        print(master.status())

How the master talks to the device:

* The EDS (the same file as the device's) gives a :class:`canopen.RemoteNode`; the master runs
  the :class:`canopen.Network` notifier on the bus it is given (the caller owns the bus:
  :meth:`SvaMaster.close` does not shut it down).
* Process data comes from the TPDOs only. The mapping is never assumed: it is read from the
  device by SDO (``node.tpdo.read()``) before the first use, after a boot-up of the node and
  after :meth:`SvaMaster.configure_pdos`; every enabled TPDO is decoded with that mapping
  into a thread-safe process image (latest value, frame time stamp, receive time, frame
  number per object). Reported position and torque are never polled by SDO.
* :meth:`SvaMaster.wait_for` is driven by the state object 0x2002 received by TPDO (TPDO2 by
  default), not by SDO polling; by default only states received after the last accepted
  command count, so a stale state from before the command cannot end the wait. A sample
  that still shows the state from before the command is also ignored for
  :data:`STALE_STATE_WINDOW` s after it was accepted: the device's loop may publish one
  snapshot it took just before the command was applied.
* Commands are SDO downloads to 0x2000 (GOTO: target 0x2001 first). A refusal is the abort
  0x08000022; the master then reads the reason from 0x2003 and raises
  :class:`~sva.master.errors.CommandRefused`. A target outside the travel is refused by the
  range check of 0x2001 (aborts 0x06090030-32): that is reported as a refusal with
  ``Refusal.TARGET_OUT_OF_RANGE`` too.
* :meth:`SvaMaster.status` takes every process value from the newest TPDO sample. Objects
  that no enabled TPDO carries (e.g. the twin values 0x6103/0x6105 sub 17 when TPDO3 is
  disabled) are read by SDO for that call; the master does not change the device's PDO
  configuration on its own. Reported position and torque are the exception: they stay
  ``None`` when unmapped. The twin parameter estimates (0x2200), the error register (0x1001)
  and the device's error history (0x1003) are parameters and always read by SDO.
* EMCY frames (COB-ID 0x80 + node-ID) are decoded and kept (the last
  :data:`EMCY_HISTORY` frames) and passed to callbacks; the frames are also forwarded to
  canopen's own consumer ``node.emcy``.

Threading: frames are decoded on the notifier thread, which never blocks on SDO; callbacks
given to the master (EMCY callbacks) run there and must be quick. Progress callbacks of
:meth:`SvaMaster.wait_until` / :meth:`SvaMaster.wait_for` run in the waiting thread. SDO
transfers are serialised by a lock, so the master may be shared between threads.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Collection, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from os import PathLike
from types import TracebackType
from typing import Any, NamedTuple

import can
import canopen
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError, SdoCommunicationError, SdoVariable

from sva.master.errors import (
    ABORT_DEVICE_STATE,
    ABORT_LOCAL_CONTROL,
    CommandRefused,
    MasterError,
    SdoError,
    TestModeRefused,
    Timeout,
    UnexpectedState,
)
from sva.master.records import (
    KEY_POSITION,
    KEY_POSITION_FLAGS,
    KEY_POSITION_STATUS,
    KEY_REFUSAL,
    KEY_STATE,
    KEY_TORQUE,
    KEY_TORQUE_FLAGS,
    KEY_TORQUE_STATUS,
    KEY_TWIN_POSITION,
    KEY_TWIN_TORQUE,
    OD_COMMAND,
    OD_ERROR_HISTORY,
    OD_ERROR_REGISTER,
    OD_FAULT_INJECTION,
    OD_REFUSAL,
    OD_TARGET,
    OD_TWIN_PARAMETERS,
    EmcyRecord,
    Estimate,
    ObjectKey,
    ProcessData,
    Sample,
    Status,
    TpdoConfig,
    TwinEstimates,
)
from sva.profile import REFUSAL_TEXT, Command, FaultKind, Refusal, State

logger = logging.getLogger(__name__)

__all__ = ["EMCY_HISTORY", "NMT_COMMANDS", "SENSORS", "STALE_STATE_WINDOW", "SvaMaster"]

#: NMT command words of :meth:`SvaMaster.nmt` and their CiA 301 command specifiers.
NMT_COMMANDS: Mapping[str, int] = {
    "start": 0x01,
    "stop": 0x02,
    "preop": 0x80,
    "reset": 0x81,
    "reset-comm": 0x82,
}
#: Heartbeat state each NMT command leads to (reset commands: boot-up, 0x00).
_NMT_EXPECTED = {0x01: 0x05, 0x02: 0x04, 0x80: 0x7F, 0x81: 0x00, 0x82: 0x00}
NMT_STATE_NAMES: Mapping[int, str] = {
    0x00: "BOOT-UP",
    0x04: "STOPPED",
    0x05: "OPERATIONAL",
    0x7F: "PRE-OPERATIONAL",
}
#: Sensor names for 0x2101 sub 2 (fault sensor select).
SENSORS: Mapping[str, int] = {"position": 1, "torque": 2}
#: EMCY frames kept by the master.
EMCY_HISTORY = 1000
#: Seconds after an accepted command during which a state sample equal to the state before
#: the command is taken as stale (see :meth:`SvaMaster.wait_for`).
STALE_STATE_WINDOW = 0.2

_PDO_INVALID = 1 << 31
_RANGE_ABORTS = (0x06090030, 0x06090031, 0x06090032)
_FAULT_TEST_MODE, _FAULT_SENSOR, _FAULT_KIND, _FAULT_VALUE, _FAULT_ACTION = 1, 2, 3, 4, 5
_ACTION_INJECT, _ACTION_CLEAR = 1, 2
#: What :meth:`SvaMaster.status` shows, and whether it may be read by SDO when unmapped.
_STATUS_KEYS: tuple[tuple[ObjectKey, bool], ...] = (
    (KEY_STATE, True),
    (KEY_REFUSAL, True),
    (KEY_POSITION, False),
    (KEY_POSITION_STATUS, True),
    (KEY_POSITION_FLAGS, True),
    (KEY_TORQUE, False),
    (KEY_TORQUE_STATUS, True),
    (KEY_TORQUE_FLAGS, True),
    (KEY_TWIN_POSITION, True),
    (KEY_TWIN_TORQUE, True),
)

ProgressCallback = Callable[[ProcessData], None]
EmcyCallback = Callable[[EmcyRecord], None]


class _Field(NamedTuple):
    key: ObjectKey
    offset: int  # bits
    length: int  # bits
    var: ODVariable

    def decode(self, data: bytes) -> int | float:
        if self.offset % 8 == 0 and self.length % 8 == 0:
            raw = data[self.offset // 8:(self.offset + self.length) // 8]
        else:
            bits = int.from_bytes(data, "little") >> self.offset & ((1 << self.length) - 1)
            raw = bits.to_bytes(max(1, len(self.var) // 8), "little")
        value = self.var.decode_raw(raw)
        if not isinstance(value, int | float):
            raise TypeError(f"0x{self.key[0]:04X}:{self.key[1]:02X} is not numeric")
        return value


@dataclass(frozen=True)
class _Layout:
    """An enabled TPDO as read from the device."""

    number: int
    cob_id: int
    fields: tuple[_Field, ...]
    trans_type: int | None
    event_timer: int | None

    @property
    def length(self) -> int:
        return sum(f.length for f in self.fields)


class _ProcessImage:
    """Latest values of the TPDO-mapped objects; written on the notifier thread."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self._samples: dict[ObjectKey, Sample] = {}
        self._frames: dict[int, int] = {}
        self.seq = 0
        self.received: float | None = None
        self.bad_frames = 0

    def update(self, cob_id: int, values: list[tuple[ObjectKey, int | float]],
               timestamp: float) -> None:
        now = time.monotonic()
        with self.cond:
            self.seq += 1
            for key, value in values:
                self._samples[key] = Sample(value, timestamp, now, self.seq, cob_id)
            self._frames[cob_id] = self._frames.get(cob_id, 0) + 1
            self.received = now
            self.cond.notify_all()

    def bad_frame(self) -> None:
        with self.cond:
            self.bad_frames += 1

    def snapshot(self) -> ProcessData:
        with self.cond:
            return ProcessData(dict(self._samples), self.seq, self.received)

    def frames(self, cob_id: int) -> int:
        with self.cond:
            return self._frames.get(cob_id, 0)

    def keep_only(self, keys: Collection[ObjectKey]) -> None:
        """Forget the objects that are no longer mapped (their values would go stale)."""
        with self.cond:
            for key in [k for k in self._samples if k not in keys]:
                del self._samples[key]
            self._frames.clear()


def _key_text(key: ObjectKey) -> str:
    return f"0x{key[0]:04X}:{key[1]:02X}"


class SvaMaster:
    """CANopen master for one SVA actuator node.

    :param bus: the python-can bus to use (not shut down by :meth:`close`).
    :param node_id: node-ID of the actuator, 1..127.
    :param eds_path: the EDS of the device; default :func:`sva.node.od.default_eds_path`.
    :param sdo_timeout: SDO response timeout in seconds.
    :param notifier_cycle: receive timeout of the notifier thread (bounds :meth:`close`).
    """

    def __init__(self, bus: can.BusABC, node_id: int,
                 eds_path: str | PathLike[str] | None = None, *, sdo_timeout: float = 1.0,
                 notifier_cycle: float = 0.05) -> None:
        if not 1 <= node_id <= 127:
            raise ValueError(f"node-ID must be 1..127, not {node_id}")
        if eds_path is None:
            from sva.node.od import default_eds_path

            eds_path = default_eds_path()
        self.bus = bus
        self.node_id = node_id
        self.eds_path = eds_path
        self.sdo_timeout = sdo_timeout
        self.notifier_cycle = notifier_cycle
        self._network: canopen.Network | None = None
        self._node: canopen.RemoteNode | None = None
        self._sdo_lock = threading.RLock()
        self._image = _ProcessImage()
        self._layouts: dict[int, _Layout] = {}  # by COB-ID; replaced, never mutated
        self._subscribed: set[int] = set()
        self._pdo_stale = True
        self._command_seq = 0
        self._command_time: float | None = None
        self._command_pre_state: State | None = None
        self._emcy: deque[EmcyRecord] = deque(maxlen=EMCY_HISTORY)
        self._emcy_cond = threading.Condition()
        self._emcy_callbacks: list[EmcyCallback] = []
        self._hb_cond = threading.Condition()
        self._hb_state: int | None = None
        self._hb_seq = 0
        self._hb_received: float | None = None

    # -- life cycle ----------------------------------------------------------------------
    def connect(self) -> SvaMaster:
        """Start listening on the bus (no frame is sent: the node may still be booting)."""
        if self._network is not None:
            raise MasterError("already connected")
        network = canopen.Network(self.bus)
        network.NOTIFIER_CYCLE = self.notifier_cycle
        node = canopen.RemoteNode(self.node_id, canopen.import_od(str(self.eds_path),
                                                                  self.node_id))
        node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout
        network.add_node(node)
        # Our EMCY consumer is robust to short frames and forwards to canopen's (node.emcy).
        network.unsubscribe(0x80 + self.node_id, node.emcy.on_emcy)
        network.subscribe(0x80 + self.node_id, self._on_emcy)
        node.nmt.add_heartbeat_callback(self._on_heartbeat)
        network.connect()
        self._network, self._node = network, node
        self._pdo_stale = True
        logger.info("master for node 0x%02X on %s", self.node_id, self.bus.channel_info)
        return self

    def close(self) -> None:
        """Stop the notifier and forget the node; the bus stays open. Safe to call twice."""
        network, self._network = self._network, None
        if network is None:
            return
        for cob in list(self._subscribed):
            network.unsubscribe(cob, self._on_tpdo)
        self._subscribed.clear()
        self._layouts = {}
        network.unsubscribe(0x80 + self.node_id, self._on_emcy)
        if network.notifier is not None:
            network.notifier.stop(max(1.0, 10 * self.notifier_cycle))
            network.notifier = None
        network.bus = None  # ours to forget, the caller's to shut down
        self._node = None
        logger.info("master for node 0x%02X closed", self.node_id)

    def __enter__(self) -> SvaMaster:
        return self.connect()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._network is not None

    @property
    def network(self) -> canopen.Network:
        if self._network is None:
            raise MasterError("not connected: call connect() first")
        return self._network

    @property
    def node(self) -> canopen.RemoteNode:
        """The :class:`canopen.RemoteNode` (for what this class does not wrap)."""
        if self._node is None:
            raise MasterError("not connected: call connect() first")
        return self._node

    # -- SDO -----------------------------------------------------------------------------
    @contextmanager
    def _sdo(self, index: int, subindex: int, what: str) -> Iterator[SdoVariable]:
        node = self.node
        where = _key_text((index, subindex))
        try:
            obj = node.sdo[index]
            var = obj if isinstance(obj, SdoVariable) else obj[subindex]
        except KeyError:
            raise SdoError(f"{where} is not in the EDS", None, index, subindex) from None
        with self._sdo_lock:
            try:
                yield var
            except SdoAbortedError as exc:
                raise SdoError(f"SDO {what} {where} aborted: {exc}", int(exc.code), index,
                               subindex) from exc
            except SdoCommunicationError as exc:
                raise SdoError(f"SDO {what} {where}: {exc} from node 0x{self.node_id:02X}",
                               None, index, subindex) from exc

    def sdo_read(self, index: int, subindex: int = 0) -> Any:
        """Upload one object, decoded with the EDS data type."""
        with self._sdo(index, subindex, "upload") as var:
            return var.raw

    def sdo_write(self, index: int, subindex: int, value: int | float | str | bytes) -> None:
        """Download one object, encoded with the EDS data type."""
        with self._sdo(index, subindex, "download") as var:
            var.raw = value

    # -- NMT and heartbeat ---------------------------------------------------------------
    def _on_heartbeat(self, state: int) -> None:
        with self._hb_cond:
            self._hb_state = state
            self._hb_seq += 1
            self._hb_received = time.monotonic()
            if state == 0x00:
                self._pdo_stale = True  # the node reloaded its communication parameters
            self._hb_cond.notify_all()
        if state == 0x00:
            logger.info("node 0x%02X booted", self.node_id)

    @property
    def nmt_state(self) -> str:
        """The node's NMT state from its heartbeat (``UNKNOWN`` before the first one); a TPDO
        newer than the last heartbeat means OPERATIONAL."""
        with self._hb_cond:
            state, received = self._hb_state, self._hb_received
        pdo = self._image.received
        if pdo is not None and (received is None or pdo > received):
            return "OPERATIONAL"
        if state is None:
            return "UNKNOWN"
        if state == 0x00:
            return "PRE-OPERATIONAL"
        return NMT_STATE_NAMES.get(state, f"0x{state:02X}")

    def nmt(self, command: str | int, *, wait: bool = False, timeout: float = 5.0) -> None:
        """Send an NMT command to the node: ``start``, ``stop``, ``preop``, ``reset``,
        ``reset-comm`` (or the command specifier).

        NMT is unconfirmed; with ``wait`` the master waits for the boot-up (reset commands)
        or for a heartbeat showing the new state (needs the producer heartbeat 0x1017).

        :raises ValueError: unknown command.
        :raises Timeout: with ``wait``, no confirmation within ``timeout``.
        """
        code = NMT_COMMANDS.get(command) if isinstance(command, str) else command
        if code is None or code not in _NMT_EXPECTED:
            raise ValueError(f"unknown NMT command {command!r} "
                             f"(one of {', '.join(NMT_COMMANDS)})")
        with self._hb_cond:
            mark = self._hb_seq
        logger.info("NMT 0x%02X to node 0x%02X", code, self.node_id)
        self.node.nmt.send_command(code)
        if code in (0x81, 0x82):
            self._pdo_stale = True
        if not wait:
            return
        expected = _NMT_EXPECTED[code]
        with self._hb_cond:
            ok = self._hb_cond.wait_for(
                lambda: self._hb_seq > mark and self._hb_state == expected, timeout)
        if not ok:
            what = "boot-up" if expected == 0 else f"heartbeat {NMT_STATE_NAMES[expected]}"
            raise Timeout(f"no {what} from node 0x{self.node_id:02X} within {timeout:g} s")

    def ensure_operational(self, timeout: float = 5.0) -> None:
        """Read the PDO configuration if needed, start the node and wait until it is
        OPERATIONAL: a TPDO received after the start command (or, with no TPDO enabled, a
        heartbeat showing OPERATIONAL)."""
        if self._pdo_stale:
            try:
                self.read_pdo_configuration()
            except SdoError as exc:
                if exc.code is not None:
                    raise
                logger.info("no SDO answer (node STOPPED?): starting it first")
                self.nmt("start")
                self.read_pdo_configuration()
        with self._image.cond:
            mark = self._image.seq
        with self._hb_cond:
            hb_mark = self._hb_seq
        self.nmt("start")
        if self._layouts:
            with self._image.cond:
                ok = self._image.cond.wait_for(lambda: self._image.seq > mark, timeout)
            what = "no TPDO"
        else:
            with self._hb_cond:
                ok = self._hb_cond.wait_for(
                    lambda: self._hb_seq > hb_mark and self._hb_state == 0x05, timeout)
            what = "no TPDO enabled and no OPERATIONAL heartbeat"
        if not ok:
            raise Timeout(f"node 0x{self.node_id:02X} not OPERATIONAL: {what} within "
                          f"{timeout:g} s")

    # -- PDOs ----------------------------------------------------------------------------
    def read_pdo_configuration(self) -> dict[int, tuple[ObjectKey, ...]]:
        """Read the TPDO configuration by SDO and decode the enabled TPDOs with it.

        :returns: the mapping of each enabled TPDO, by TPDO number.
        """
        node = self.node
        with self._sdo(0x1800, 0, "upload of the TPDO configuration"):
            node.tpdo.read()
        layouts: dict[int, _Layout] = {}
        for number, pdo_map in _tpdo_maps(node).items():
            if not pdo_map.enabled or not pdo_map.map or pdo_map.cob_id is None:
                continue
            fields = []
            for var in pdo_map.map:
                if not var.length:
                    continue
                fields.append(_Field((var.index, var.subindex), int(var.offset or 0),
                                     var.length, var.od))
            layouts[pdo_map.cob_id] = _Layout(number, pdo_map.cob_id, tuple(fields),
                                              pdo_map.trans_type, pdo_map.event_timer)
            logger.info("TPDO%d 0x%03X: %s", number, pdo_map.cob_id,
                        ", ".join(_key_text(f.key) for f in fields))
        self._install(layouts)
        return {lay.number: tuple(f.key for f in lay.fields)
                for lay in sorted(layouts.values(), key=lambda lay: lay.number)}

    def _install(self, layouts: dict[int, _Layout]) -> None:
        network = self.network
        self._image.keep_only({f.key for lay in layouts.values() for f in lay.fields})
        self._layouts = layouts
        for cob in self._subscribed - set(layouts):
            network.unsubscribe(cob, self._on_tpdo)
        for cob in set(layouts) - self._subscribed:
            network.subscribe(cob, self._on_tpdo)
        self._subscribed = set(layouts)
        self._pdo_stale = False

    def _refresh_pdos(self) -> None:
        if self._pdo_stale:
            self.read_pdo_configuration()

    @property
    def tpdo_mapping(self) -> dict[int, tuple[ObjectKey, ...]]:
        """Mapping of the enabled TPDOs as last read from the device, by TPDO number."""
        return {lay.number: tuple(f.key for f in lay.fields)
                for lay in sorted(self._layouts.values(), key=lambda lay: lay.number)}

    def mapped_objects(self) -> set[ObjectKey]:
        """The objects carried by the enabled TPDOs."""
        return {f.key for lay in self._layouts.values() for f in lay.fields}

    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        try:
            layout = self._layouts.get(can_id)
            if layout is None:
                return
            if len(data) * 8 < layout.length:
                self._image.bad_frame()
                logger.warning("TPDO%d 0x%03X: %d bytes, the mapping needs %d: ignored",
                               layout.number, can_id, len(data), layout.length // 8)
                return
            payload = bytes(data)
            values = [(f.key, f.decode(payload)) for f in layout.fields]
            self._image.update(can_id, values, timestamp)
        except Exception:  # never let one frame stop the notifier's other subscribers
            logger.exception("cannot decode TPDO 0x%03X %s", can_id, bytes(data).hex())

    def configure_tpdo(self, number: int, config: TpdoConfig) -> None:
        """Reconfigure one TPDO by SDO, as CiA 301 asks: disable it (COB-ID bit 31), set
        the communication parameters, clear the mapping (sub 0 = 0), write the entries,
        set the number of entries, enable it (if ``config.enabled`` and something is
        mapped). Call :meth:`read_pdo_configuration` afterwards (:meth:`configure_pdos`
        does)."""
        node = self.node
        if number not in _tpdo_maps(node):
            raise ValueError(f"the EDS has no TPDO{number}")
        comm, mapping = 0x1800 + number - 1, 0x1A00 + number - 1
        self._pdo_stale = True
        cob = int(self.sdo_read(comm, 1))
        can_id = (cob & 0x7FF) if config.cob_id is None else config.cob_id & 0x7FF
        self.sdo_write(comm, 1, (cob & 0x7FF) | _PDO_INVALID)
        if can_id != cob & 0x7FF:
            self.sdo_write(comm, 1, can_id | _PDO_INVALID)
        for sub, value in ((2, config.trans_type), (3, config.inhibit_time),
                           (5, config.event_timer)):
            if value is not None:
                self.sdo_write(comm, sub, value)
        self.sdo_write(mapping, 0, 0)
        for sub, (index, subindex) in enumerate(config.mapping, start=1):
            obj = node.object_dictionary[index]
            var = obj if isinstance(obj, ODVariable) else obj[subindex]
            self.sdo_write(mapping, sub, index << 16 | subindex << 8 | len(var))
        self.sdo_write(mapping, 0, len(config.mapping))
        if config.enabled and config.mapping:
            self.sdo_write(comm, 1, can_id)
        logger.info("TPDO%d configured: 0x%03X %s %s", number, can_id,
                    "enabled" if config.enabled and config.mapping else "disabled",
                    ", ".join(_key_text(k) for k in config.mapping))

    def configure_pdos(self, tpdos: Mapping[int, TpdoConfig]) -> dict[int, tuple[ObjectKey, ...]]:
        """Reconfigure TPDOs (by number) with :meth:`configure_tpdo`, then re-read the
        configuration from the device; returns it like :meth:`read_pdo_configuration`."""
        try:
            for number, config in sorted(tpdos.items()):
                self.configure_tpdo(number, config)
        finally:
            result = self.read_pdo_configuration()
        return result

    # -- process data --------------------------------------------------------------------
    @property
    def process_data(self) -> ProcessData:
        """Everything received by TPDO so far (a consistent snapshot)."""
        return self._image.snapshot()

    @property
    def bad_pdo_frames(self) -> int:
        """TPDO frames ignored because they were shorter than their mapping."""
        return self._image.bad_frames

    def wait_until(self, predicate: Callable[[ProcessData], bool], timeout: float,
                   progress_callback: ProgressCallback | None = None) -> ProcessData:
        """Wait until ``predicate(process_data)`` holds; it is checked now and after every
        TPDO frame. ``progress_callback(process_data)`` is called (in this thread) at each
        check.

        :raises Timeout: not within ``timeout`` seconds.
        """
        self._refresh_pdos()
        deadline = time.monotonic() + timeout
        image = self._image
        while True:
            data = image.snapshot()
            if progress_callback is not None:
                progress_callback(data)
            if predicate(data):
                return data
            left = deadline - time.monotonic()
            if left <= 0:
                raise Timeout(f"condition not met within {timeout:g} s (last: state "
                              f"{_state_name(data.state)}, position {_fmt(data.position)})")
            seen = data.seq
            with image.cond:
                image.cond.wait_for(lambda: image.seq != seen, left)  # noqa: B023

    def wait_for(self, states: State | Collection[State], timeout: float = 60.0,
                 progress_callback: ProgressCallback | None = None, *,
                 unexpected: Collection[State] = (), fresh: bool = True) -> State:
        """Wait until the actuator state (0x2002, received by TPDO) is one of ``states``.

        :param fresh: count only states received after the last accepted :meth:`command`
            (a state from before it cannot end the wait); a sample showing the state from
            before the command is also ignored for :data:`STALE_STATE_WINDOW` seconds after
            it was accepted (the device may publish one snapshot taken just before it applied
            the command). After a command that changes nothing (ESD in S8, HOLD in S6) the
            wait ends with the next state sample after that window (TPDO2 event timer).
        :param unexpected: states that end the wait with :class:`UnexpectedState`.
        :returns: the state reached.
        :raises Timeout: not within ``timeout`` seconds.
        :raises UnexpectedState: an ``unexpected`` state was received first.
        :raises MasterError: 0x2002 is not mapped in an enabled TPDO.
        """
        targets = frozenset([states] if isinstance(states, State) else states)
        stop = frozenset(unexpected) - targets
        self._refresh_pdos()
        if KEY_STATE not in self.mapped_objects():
            raise MasterError("the actuator state 0x2002 is not mapped in an enabled TPDO")
        after = self._command_seq if fresh else 0
        since = self._command_time if fresh else None
        pre_state = self._command_pre_state

        def reached(data: ProcessData) -> bool:
            sample, state = data.sample(*KEY_STATE), data.state
            if sample is None or sample.seq <= after or state is None:
                return False
            if since is not None and state == pre_state and \
                    sample.received - since < STALE_STATE_WINDOW:
                return False
            if state in stop:
                raise UnexpectedState(state, targets)
            return state in targets

        try:
            data = self.wait_until(reached, timeout, progress_callback)
        except Timeout:
            wanted = " or ".join(s.name for s in sorted(targets))
            last = self.process_data
            raise Timeout(f"actuator not in {wanted} within {timeout:g} s (last state "
                          f"{_state_name(last.state)}, position {_fmt(last.position)})"
                          ) from None
        state = data.state
        assert state is not None
        return state

    def wait_for_process_data(self, timeout: float = 2.0) -> ProcessData:
        """Wait until every enabled TPDO was received at least once since the mapping was
        read.

        :raises Timeout: if one of them did not come within ``timeout``.
        """
        self._refresh_pdos()
        layouts = list(self._layouts.values())
        try:
            return self.wait_until(
                lambda _: all(self._image.frames(lay.cob_id) for lay in layouts), timeout)
        except Timeout:
            missing = [f"TPDO{lay.number}" for lay in layouts
                       if not self._image.frames(lay.cob_id)]
            raise Timeout(f"no {', '.join(missing)} within {timeout:g} s") from None

    # -- commands ------------------------------------------------------------------------
    def command(self, command: Command | int, target: float | None = None) -> None:
        """Send an actuator command (0x2000); ``target`` (deg) goes to 0x2001 first and is
        required for ``GOTO``.

        :raises CommandRefused: the device refused it (reason from 0x2003).
        :raises SdoError: any other SDO failure.
        """
        if command in Command.__members__.values():
            command = Command(command)  # other numbers are sent as they are
        if command == Command.GOTO and target is None:
            raise ValueError("GOTO needs a target position")
        pre_state = self._image.snapshot().state
        if target is not None:
            try:
                self.sdo_write(OD_TARGET, 0, float(target))
            except SdoError as exc:
                if exc.code in _RANGE_ABORTS:
                    raise CommandRefused(command, Refusal.TARGET_OUT_OF_RANGE) from exc
                raise
        try:
            self.sdo_write(OD_COMMAND, 0, int(command))
        except SdoError as exc:
            if exc.code != ABORT_DEVICE_STATE:
                raise
            raw = int(self.sdo_read(OD_REFUSAL, 0))
            try:
                reason = Refusal(raw)
            except ValueError:
                raise CommandRefused(command, Refusal.NONE,
                                     f"refused, unknown reason code {raw}") from exc
            raise CommandRefused(command, reason, REFUSAL_TEXT.get(reason)) from exc
        with self._image.cond:
            self._command_seq = self._image.seq
            self._command_time = time.monotonic()
            self._command_pre_state = pre_state
        logger.info("command %s accepted", getattr(command, "name", command))

    def goto(self, degrees: float) -> None:
        """Move to ``degrees`` (GOTO with target 0x2001)."""
        self.command(Command.GOTO, degrees)

    # -- fault injection (test mode) -----------------------------------------------------
    def _fault_object(self) -> None:
        try:
            self.sdo_write(OD_FAULT_INJECTION, _FAULT_TEST_MODE, 1)
        except SdoError as exc:
            if exc.code == ABORT_LOCAL_CONTROL:
                raise TestModeRefused(
                    f"node 0x{self.node_id:02X} refuses fault injection: it does not run in "
                    "test mode (start it with --test-mode)", exc.code, exc.index,
                    exc.subindex) from exc
            raise

    def inject_fault(self, sensor: str, kind: FaultKind | str | int, value: float = 0.0
                     ) -> None:
        """Inject a sensor fault through 0x2101 (the node must run in test mode).

        :param sensor: ``position`` or ``torque``.
        :param kind: a :class:`~sva.profile.FaultKind` (or its name / number).
        :param value: the fault's value (stuck value, bias, amplitude...).
        :raises TestModeRefused: the node does not allow fault injection.
        """
        select = _sensor_select(sensor)
        fault = FaultKind[kind.upper()] if isinstance(kind, str) else FaultKind(kind)
        if fault == FaultKind.NONE:
            raise ValueError("fault kind NONE: use clear_fault()")
        self._fault_object()
        self.sdo_write(OD_FAULT_INJECTION, _FAULT_SENSOR, select)
        self.sdo_write(OD_FAULT_INJECTION, _FAULT_KIND, int(fault))
        self.sdo_write(OD_FAULT_INJECTION, _FAULT_VALUE, float(value))
        self.sdo_write(OD_FAULT_INJECTION, _FAULT_ACTION, _ACTION_INJECT)
        logger.info("fault %s (%g) injected on the %s sensor", fault.name, value, sensor)

    def clear_fault(self, sensor: str) -> None:
        """Clear an injected fault on ``sensor`` (the twin substitution ends after the
        device's recovery time, 0x2301 sub 2)."""
        select = _sensor_select(sensor)
        self._fault_object()
        self.sdo_write(OD_FAULT_INJECTION, _FAULT_SENSOR, select)
        self.sdo_write(OD_FAULT_INJECTION, _FAULT_ACTION, _ACTION_CLEAR)
        logger.info("fault cleared on the %s sensor", sensor)

    # -- EMCY ----------------------------------------------------------------------------
    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        try:
            record = EmcyRecord.decode(bytes(data), timestamp, time.monotonic())
            if record.is_reset:
                logger.info("node 0x%02X: EMCY error reset", self.node_id)
            else:
                logger.warning("node 0x%02X: %s", self.node_id, record)
            for callback in list(self._emcy_callbacks):
                try:
                    callback(record)
                except Exception:
                    logger.exception("EMCY callback failed")
            # after the callbacks: whoever waits for this record finds them done
            with self._emcy_cond:
                self._emcy.append(record)
                self._emcy_cond.notify_all()
            node = self._node
            if node is not None and len(data) == 8:
                node.emcy.on_emcy(can_id, data, timestamp)
        except Exception:
            logger.exception("cannot handle EMCY frame %s", bytes(data).hex())

    @property
    def emcy_history(self) -> tuple[EmcyRecord, ...]:
        """EMCY frames received (oldest first; at most :data:`EMCY_HISTORY`)."""
        with self._emcy_cond:
            return tuple(self._emcy)

    def add_emcy_callback(self, callback: EmcyCallback) -> None:
        """``callback(record)`` for every EMCY frame (on the notifier thread: be quick)."""
        self._emcy_callbacks.append(callback)

    def remove_emcy_callback(self, callback: EmcyCallback) -> None:
        if callback in self._emcy_callbacks:
            self._emcy_callbacks.remove(callback)

    def wait_for_emcy(self, code: int, timeout: float, *, after: float | None = None
                      ) -> EmcyRecord:
        """Wait for an EMCY with ``code`` (0x0000: the error reset) received after
        ``after`` (a :func:`time.monotonic` time; ``None``: any in the history).

        :raises Timeout: none within ``timeout``.
        """
        def find() -> EmcyRecord | None:
            for rec in self._emcy:
                if rec.code == code and (after is None or rec.received > after):
                    return rec
            return None

        with self._emcy_cond:
            if not self._emcy_cond.wait_for(lambda: find() is not None, timeout):
                raise Timeout(f"no EMCY 0x{code:04X} from node 0x{self.node_id:02X} within "
                              f"{timeout:g} s")
            found = find()
        assert found is not None
        return found

    # -- status --------------------------------------------------------------------------
    def estimates(self) -> TwinEstimates:
        """The twin's parameter estimates (0x2200, by SDO)."""
        v = [float(self.sdo_read(OD_TWIN_PARAMETERS, sub)) for sub in range(1, 9)]
        return TwinEstimates(Estimate(v[0], v[1]), Estimate(v[2], v[3]), Estimate(v[4], v[5]),
                             Estimate(v[6], v[7]), int(self.sdo_read(OD_TWIN_PARAMETERS, 9)))

    def error_history(self) -> tuple[int, ...]:
        """The device's pre-defined error field 0x1003 (newest first; code in bits 0-15)."""
        count = int(self.sdo_read(OD_ERROR_HISTORY, 0))
        return tuple(int(self.sdo_read(OD_ERROR_HISTORY, sub)) for sub in range(1, count + 1))

    def status(self, *, parameters: bool = True) -> Status:
        """A status snapshot (see :class:`~sva.master.records.Status`); with
        ``parameters=False`` nothing is read by SDO except unmapped status objects."""
        self._refresh_pdos()
        data = self.process_data
        mapped = self.mapped_objects()
        samples = dict(data.samples)
        by_sdo: list[ObjectKey] = []
        for key, may_read in _STATUS_KEYS:
            if key in mapped or not may_read:
                continue
            samples[key] = Sample(self.sdo_read(*key), time.time(), time.monotonic(), 0, 0)
            by_sdo.append(key)
        merged = ProcessData(samples, data.seq, data.received)
        twin_via: str | None = None
        if KEY_TWIN_POSITION in by_sdo or KEY_TWIN_TORQUE in by_sdo:
            twin_via = "sdo"
        elif merged.twin_position is not None:
            twin_via = "tpdo"
        received = data.received
        return Status(
            node_id=self.node_id,
            nmt_state=self.nmt_state,
            state=merged.state,
            last_refusal=merged.last_refusal,
            position=merged.position,
            position_source=merged.position_source,
            position_status=merged.position_status,
            position_flags=merged.position_flags,
            torque=merged.torque,
            torque_source=merged.torque_source,
            torque_status=merged.torque_status,
            torque_flags=merged.torque_flags,
            twin_position=merged.twin_position,
            twin_torque=merged.twin_torque,
            twin_via=twin_via,
            estimates=self.estimates() if parameters else None,
            error_register=int(self.sdo_read(OD_ERROR_REGISTER, 0)) if parameters else None,
            error_history=self.error_history() if parameters else (),
            emcy=self.emcy_history,
            pdo_age=None if received is None else time.monotonic() - received,
            read_by_sdo=tuple(by_sdo),
        )


def _tpdo_maps(node: canopen.RemoteNode) -> Mapping[int, Any]:
    maps = node.tpdo.map
    if maps is None:
        raise MasterError("the EDS defines no TPDO")
    return maps


def _sensor_select(sensor: str) -> int:
    try:
        return SENSORS[sensor.lower()]
    except KeyError:
        raise ValueError(f"unknown sensor {sensor!r} (position or torque)") from None


def _state_name(state: State | None) -> str:
    return "unknown" if state is None else state.name


def _fmt(value: float | None) -> str:
    return "unknown" if value is None else f"{value:.2f}"
