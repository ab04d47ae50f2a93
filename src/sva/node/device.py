"""The virtual CANopen device: object dictionary, object store and the CiA 301 services.

Threading: frames are handled on the python-can Notifier thread, the application calls
:meth:`CanopenDevice.process`, :meth:`~CanopenDevice.set_value` and friends from its own
thread; one re-entrant lock serialises both. Every frame handler runs guarded
(:mod:`sva.node.dispatch`): an exception is logged and counted
(:attr:`DeviceStats.handler_errors`) and the node goes on.
Callbacks given by the application (veto, write listeners, reset hooks, state listeners)
run with the lock held, on whichever thread caused them: they must be quick and not block.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike

import can
import canopen

from sva.node.dispatch import FrameDispatcher
from sva.node.emcy import ActiveError, EmcyProducer
from sva.node.errors import NodeError, SdoAbort
from sva.node.heartbeat import HeartbeatConsumer, HeartbeatProducer, ReceiveWatch
from sva.node.lines import LineObjects, NodeLines
from sva.node.lss import LssSlave, LssStore, rebase_node_id, set_serial_number, valid_node_id
from sva.node.nmt import NmtSlave, StateListener
from sva.node.objects import LiveReader, ObjectStore, Origin, WriteVeto
from sva.node.od import DeviceDictionary, Entry, Value, load_object_dictionary
from sva.node.pdo import PdoService
from sva.node.program import ProgramControl, software_identification
from sva.node.sdo import DEFAULT_SDO_TIMEOUT, SdoService
from sva.node.storage import ParameterStorage
from sva.node.supervision import HeartbeatSupervision
from sva.node.sync import SyncConsumer, check_cob_id
from sva.profile import ChannelStatus, Cia301, ErrorRegister, NmtState, cob
from sva.profile.enums import EMCY_MONITORING_CLASS
from sva.profile.lss import DEFAULT_BIT_TIMING
from sva.profile.objects import (
    ALL_INDICES,
    APPLICATION_RANGE,
    CHANNEL_FIELDS,
    COMMUNICATION_RANGE,
)

logger = logging.getLogger(__name__)

#: Re-exported for tests/node/test_app.py (owned elsewhere): use ChannelStatus.SUBSTITUTED.
STATUS_SUBSTITUTED = ChannelStatus.SUBSTITUTED
#: Offsets of a CiA 443 channel's sub-objects from 8*(n-1) (the profile's channel layout).
_VALUE, _STATUS, _UPPER, _LOWER = (
    CHANNEL_FIELDS.index(name) + 1 for name in ("value", "status", "upper_limit", "lower_limit")
)

#: ``(index, subindex, value)`` after a remote (SDO or RPDO) write was stored.
WriteListener = Callable[[int, int, Value], None]


@dataclass
class DeviceStats:
    """Counters of the device (read them with :attr:`CanopenDevice.stats`)."""

    frames_received: int = 0
    frames_ignored: int = 0
    handler_errors: int = 0
    tx_errors: int = 0
    bus_errors: int = 0
    sdo_dropped: int = 0
    sdo_timeouts: int = 0
    rpdo_refused: int = 0
    rpdo_length_errors: int = 0
    tpdo_sent: int = 0
    emcy_overflows: int = 0
    observer_errors: int = 0


def channel_status(value: float, lower: float, upper: float, *, invalid: bool = False,
                   substituted: bool = False) -> ChannelStatus:
    """The CiA 443 channel status byte of ``value`` against its limits."""
    return ChannelStatus(channel_status_bits(value, lower, upper, invalid=invalid,
                                             substituted=substituted))


_INVALID, _SUBSTITUTED, _ABOVE, _BELOW = (int(f) for f in (
    ChannelStatus.INVALID, ChannelStatus.SUBSTITUTED, ChannelStatus.ABOVE_UPPER,
    ChannelStatus.BELOW_LOWER))


def channel_status_bits(value: float, lower: float, upper: float, *, invalid: bool = False,
                        substituted: bool = False) -> int:
    """:func:`channel_status` as a plain int (served live, on every TPDO comparison)."""
    bits = 0
    if invalid:
        bits |= _INVALID
    if substituted:
        bits |= _SUBSTITUTED
    if value > upper:
        bits |= _ABOVE
    if value < lower:
        bits |= _BELOW
    return bits


class CanopenDevice:
    """A CANopen device (CiA 301 slave, CiA 443 objects) on a python-can bus.

    :param bus: the bus to use; the device does not shut it down.
    :param node_id: 1..127, or 0xFF: unconfigured, LSS only until a master gives it one.
    :param eds_path: the EDS (normally ``eds/sva.eds``).
    :param clock: monotonic time source in seconds, used for events raised from the
        Notifier thread and as the default ``now`` of :meth:`process`.
    :param parameter_file: JSON file for the parameters saved with 0x1010; without one a
        "save" is refused with 0x08000020 (nothing would survive a restart).
    :param sdo_timeout: seconds after which the SDO server aborts a segmented transfer whose
        client went silent (0x05040000), measured on ``clock``.
    :param write_veto: the application's veto (:meth:`set_write_veto`), given here so that the
        replay of the saved parameters in the constructor runs it too.
    :param serial_number: 0x1018 sub 4 (default: the EDS's); ``lss_store``: see sva.node.lss.
    :param use_notifier: if False, no Notifier is started: feed received frames to
        :attr:`listener` yourself (e.g. from a redundancy layer).
    :param autostart: False: SIIS power-up in bootloader mode (:mod:`sva.node.program`).
    """

    def __init__(
        self,
        bus: can.BusABC,
        node_id: int,
        eds_path: str | PathLike[str],
        *,
        clock: Callable[[], float] = time.monotonic,
        parameter_file: str | PathLike[str] | None = None,
        use_notifier: bool = True,
        sdo_timeout: float = DEFAULT_SDO_TIMEOUT,
        write_veto: WriteVeto | None = None,
        serial_number: int | None = None, lss_store: LssStore | None = None,
        autostart: bool = True,
    ) -> None:
        if not valid_node_id(node_id):
            raise ValueError(f"node-ID must be 1..127 or 0xFF (unconfigured), not {node_id}")
        self.bus = bus
        self.node_id = node_id
        self._clock = clock
        self._use_notifier = use_notifier
        self._lock = threading.RLock()
        self._running = False
        self._notifier: can.Notifier | None = None
        self._dispatcher = FrameDispatcher(self._lock, lambda: self._running)
        self._batch = _Batch(self)
        self._stats = DeviceStats()
        self._write_listeners: list[WriteListener] = []
        self._reset_hooks: list[Callable[[], None]] = []

        self.dictionary: DeviceDictionary = load_object_dictionary(eds_path, node_id)
        self._store = ObjectStore(self.dictionary)
        self._storage = ParameterStorage(self._store, parameter_file)
        self._network = canopen.Network(bus)  # used to send (and by LocalNode's SDO server)
        self._sdo_timeout = sdo_timeout
        self._lss = _lss_slave(self, node_id, lss_store, serial_number)

        self._nmt = NmtSlave(
            node_id,
            self._send,
            reset_node=self._reset_node,
            reset_communication=self._reset_communication,
        )
        self._nmt.add_listener(self._on_state_change)
        self._sdo = SdoService(
            node_id, self._store, self._network, self._sdo_served, clock, sdo_timeout
        )
        self._heartbeat = HeartbeatProducer(node_id, self._send)
        self._emcy = EmcyProducer(self._store, self._send, self._emcy_allowed)
        self._supervision = HeartbeatSupervision(
            self._store,
            self._emcy,
            self._nmt,
            clock,
            subscribe=self._dispatcher.subscribe,
            unsubscribe=self._dispatcher.unsubscribe,
            receive=_receive_watch(self) if use_notifier else None)
        self._sync = SyncConsumer(self._on_sync, clock)
        self._pdo = PdoService(
            self._store,
            self._send,
            raise_error=lambda code, reg, data: self._emcy.raise_error(
                code, reg, data, now=self._clock()
            ),
            clear_error=lambda code: self._emcy.clear_error(code, now=self._clock()),
            subscribe=lambda can_id: self._dispatcher.subscribe(can_id, self._pdo.on_rpdo),
            unsubscribe=lambda can_id: self._dispatcher.unsubscribe(can_id, self._pdo.on_rpdo),
            remote=self._dispatcher, clock=clock)
        self._store.add_check((Cia301.SYNC_COB_ID.index,), lambda entry, value: check_cob_id(
            int(value), taken=self._pdo.valid_cob_ids()))
        self._store.set_veto(write_veto)
        # Every check is registered now, the application's veto included: the saved values
        # pass them as SDO writes would.
        # (Before the observer, which would reconfigure services the start configures anyway.)
        self._storage.load()
        self._store.reload(ALL_INDICES, self._storage.saved)  # power-on values
        self._store.add_observer(self._on_object_written)
        # Two CAN lines (CiA 302-6): 0x1F60 / 0x6012 and the line-fault EMCY, in sva.node.lines.
        self.lines = LineObjects(self, bus) if isinstance(bus, NodeLines) else None
        # After the replay: in bootloader mode it refuses writes to the application objects.
        self.program = _program_control(self, eds_path, autostart)

    # -- lifecycle -----------------------------------------------------------------------
    def start(self) -> None:
        """Connect to the bus, send the boot-up message and enter PRE-OPERATIONAL."""
        with self._lock:
            if self._running:
                raise NodeError("device already started")
            self._running = True
            self._dispatcher.clear()
            self._pdo.forget_subscriptions()
            self._supervision.forget()
            self._dispatcher.subscribe(cob.LSS_MASTER, self._lss.on_request)
            if self._use_notifier:
                self._notifier = can.Notifier(_receive_bus(self), [self._dispatcher], 0.02)
            self._configure_services(self._clock())
            _go_online(self, self._clock())  # NMT, SDO, boot-up, heartbeat: configured only

    def stop(self) -> None:
        """Stop all services and listeners; the bus stays open. Safe to call twice."""
        with self._lock:
            if not self._running:
                return
            self._running = False
            self._dispatcher.clear()
            self._heartbeat.stop()
            notifier, self._notifier = self._notifier, None
            self._pdo.set_operational(False)
            self._nmt.halt()
        if notifier is not None:
            notifier.stop(timeout=2.0)

    def __enter__(self) -> CanopenDevice:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._running

    @property
    def listener(self) -> FrameDispatcher:
        """The receiver of the device, for ``use_notifier=False``."""
        return self._dispatcher

    @property
    def nmt_state(self) -> NmtState:
        return self._nmt.state

    @property
    def stats(self) -> DeviceStats:
        with self._lock:
            return _collect_stats(self)

    # -- periodic ------------------------------------------------------------------------
    def process(self, now: float | None = None) -> None:
        """Run the timers (heartbeat, heartbeat consumer, EMCY inhibit, TPDO timers)."""
        with self._lock:
            if not self._running or not self._lss.configured:  # unconfigured: LSS only
                return
            if now is None:
                now = self._clock()
            self._sdo.process(now)
            if not self.program.process(now):  # bootloader mode: no heartbeat, consumer, PDO
                return
            self._heartbeat.process(now, self._nmt.state)
            self._supervision.process(now)
            self._emcy.process(now)
            self._pdo.process(now)

    # -- values --------------------------------------------------------------------------
    def batch(self) -> contextlib.AbstractContextManager[None]:
        """Hold the device lock and defer change-of-state TPDOs while the application updates
        several objects: a TPDO then never carries half of an update. (Nestable; one object
        per device, as the loop enters it every period.)"""
        return self._batch

    def set_value(self, index: int, subindex: int, value: Value) -> None:
        """Publish a value (no access or limit check): TPDOs mapping it see the change."""
        with self._lock:
            self._store.set(index, subindex, value, Origin.APPLICATION)

    def set_live_value(self, index: int, subindex: int, reader: LiveReader | None) -> None:
        """Serve a read-only object from ``reader()`` when read (:meth:`ObjectStore.set_live`)."""
        with self._lock:
            self._store.set_live(index, subindex, reader)

    @property
    def store_generation(self) -> int:
        """Counts the values stored (:attr:`ObjectStore.generation`): a reader that keeps
        stored values it reads every period compares it."""
        return self._store.generation

    def get_value(self, index: int, subindex: int = 0) -> Value:
        """The present value of an object."""
        with self._lock:
            try:
                return self._store.value(index, subindex)
            except SdoAbort as exc:
                raise NodeError(f"no object 0x{index:04X}:{subindex:02X}") from exc

    def pending_values(self) -> dict[tuple[int, int], Value]:
        """During a multi-object remote write (an RPDO): the values it brings, by (index, sub).
        Empty otherwise. For a veto that needs the frame's other objects."""
        return dict(self._store.pending)

    def is_saved(self, index: int, subindex: int) -> bool:
        """Whether the object's power-on value comes from the parameters saved with 0x1010."""
        with self._lock:
            return (index, subindex) in self._storage.saved

    def entry(self, index: int, subindex: int = 0) -> Entry:
        try:
            return self.dictionary.entry(index, subindex)
        except SdoAbort as exc:
            raise NodeError(f"no object 0x{index:04X}:{subindex:02X}") from exc

    def publish_channel(
        self,
        index: int,
        channel: int,
        value: float,
        *,
        invalid: bool = False,
        substituted: bool = False,
    ) -> int:
        """Set a CiA 443 channel value and its status byte; return the status.

        Bits 2/3 (above upper / below lower limit) come from the channel's limit objects.
        """
        if channel < 1:
            raise ValueError(f"channels are numbered from 1, not {channel}")
        base = len(CHANNEL_FIELDS) * (channel - 1)
        with self._lock:
            status = channel_status(value, float(self._store.value(index, base + _LOWER)),
                                    float(self._store.value(index, base + _UPPER)),
                                    invalid=invalid, substituted=substituted)
            self._store.set(index, base + _VALUE, float(value), Origin.APPLICATION)
            self._store.set(index, base + _STATUS, int(status), Origin.APPLICATION)
            return int(status)

    # -- errors --------------------------------------------------------------------------
    def raise_error(self, code: int, register_bits: int = ErrorRegister.GENERIC,
                    manufacturer_bytes: bytes = b"") -> bool:
        """Make an EMCY error active (frame, 0x1001, 0x1003); False if already active."""
        with self._lock:
            return self._emcy.raise_error(
                code, register_bits, manufacturer_bytes, now=self._clock()
            )

    def clear_error(self, code: int) -> bool:
        """Clear an active error; the last one to clear sends the 0x0000 reset frame."""
        with self._lock:
            return self._emcy.clear_error(code, now=self._clock())

    @property
    def active_errors(self) -> dict[int, ActiveError]:
        with self._lock:
            return self._emcy.active_errors

    # -- application hooks ---------------------------------------------------------------
    def set_write_veto(self, veto: WriteVeto | None) -> None:
        """``veto(index, subindex, value)`` returns an abort code (e.g. 0x08000022) to refuse
        a remote write (SDO or RPDO), or None to accept it. It runs after all other checks
        (not on the saved parameters, replayed in the constructor: see ``write_veto``)."""
        with self._lock:
            self._store.set_veto(veto)

    def add_write_listener(self, listener: WriteListener) -> None:
        """Called after a remote write was stored (e.g. a command in 0x2000)."""
        with self._lock:
            self._write_listeners.append(listener)

    def add_batch_write_listener(
        self, listener: Callable[[list[tuple[int, int, Value]]], None]
    ) -> None:
        """Called once after an RPDO's objects were all stored, with (index, sub, value)s."""
        with self._lock:
            self._store.add_batch_observer(lambda writes, _origin: listener(writes))

    def remove_write_listener(self, listener: WriteListener) -> None:
        with self._lock:
            if listener in self._write_listeners:
                self._write_listeners.remove(listener)

    def add_reset_hook(self, hook: Callable[[], None]) -> None:
        """Called on NMT reset node, after the application objects were reloaded."""
        with self._lock:
            self._reset_hooks.append(hook)

    def add_master_loss_listener(self, listener: Callable[[int], None]) -> None:
        """``listener(master_node_id)`` when the master consumer of 0x2500 times out (0x2500
        sub 4-5 show it already), in :meth:`process`, with the device lock held."""
        with self._lock:
            self._supervision.add_loss_listener(listener)

    @property
    def heartbeat_consumer(self) -> HeartbeatConsumer:
        """The heartbeat consumer (0x1016, 0x2500), to read remote states for diagnostics."""
        return self._supervision.consumer

    def add_state_listener(self, listener: StateListener) -> None:
        """``listener(old, new)`` on every NMT state change."""
        with self._lock:
            self._nmt.add_listener(listener)

    # -- frames --------------------------------------------------------------------------
    def _send(self, can_id: int, data: bytes) -> None:
        if self._lss.muted(self._clock()):  # LSS bit-timing switch: silent meanwhile
            return
        try:
            self._network.send_message(can_id, data)
        except Exception as exc:  # can.CanError, or a bus shut down under us
            self._stats.tx_errors += 1
            logger.warning("Cannot send 0x%03X: %s", can_id, exc)

    # -- service glue --------------------------------------------------------------------
    def _sdo_served(self) -> bool:
        return self._nmt.state in (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL)

    def _emcy_allowed(self) -> bool:
        return self._running and self._sdo_served()  # the same states: PRE-OP., OPERATIONAL

    def _configure_services(self, now: float) -> None:
        self._heartbeat.configure(int(self._store.value(Cia301.HEARTBEAT_PRODUCER.index)), now)
        self._supervision.configure()
        self._configure_sync()
        self._emcy.configure()
        self._pdo.configure_all()

    def _configure_sync(self) -> None:
        old = self._sync.cob_id
        self._dispatcher.unsubscribe(old, self._sync.on_message)
        self._sync.configure(int(self._store.value(Cia301.SYNC_COB_ID.index)))
        self._dispatcher.subscribe(self._sync.cob_id, self._sync.on_message)

    def _on_object_written(self, index: int, subindex: int, value: Value, origin: Origin) -> None:
        now = self._clock()
        if index in self._pdo.parameter_indices:
            self._pdo.on_parameter_written(index)
            if self._pdo.operational:
                self._pdo.process(now)
        elif index == Cia301.HEARTBEAT_PRODUCER.index:
            self._heartbeat.configure(int(value), now)
        elif index == Cia301.HEARTBEAT_CONSUMER:
            self._supervision.configure()
        elif index == Cia301.SYNC_COB_ID.index:
            self._configure_sync()
        elif index in (Cia301.EMCY_COB_ID.index, Cia301.EMCY_INHIBIT.index):
            self._emcy.configure()
        if self._running:
            self._pdo.on_value_changed(index, subindex, now)
        if origin.remote:
            for listener in list(self._write_listeners):
                try:
                    listener(index, subindex, value)
                except Exception:
                    self._stats.handler_errors += 1
                    logger.exception("Write listener failed for 0x%04X:%02X", index, subindex)

    def _on_state_change(self, old: NmtState, new: NmtState) -> None:
        operational = new == NmtState.OPERATIONAL and self.program.started  # no PDO in boot
        if operational != self._pdo.operational:
            self._pdo.set_operational(operational)
            if operational:
                self._pdo.process(self._clock())

    def _on_sync(self, counter: int | None, now: float) -> None:
        self._pdo.on_sync(now)

    # -- resets --------------------------------------------------------------------------
    def _reset_node(self) -> None:
        logger.info("Node %d: reset node", self.node_id)
        self._store.reload(APPLICATION_RANGE, self._storage.saved)
        self._emcy.forget(lambda code: True)
        for hook in list(self._reset_hooks):
            try:
                hook()
            except Exception:
                self._stats.handler_errors += 1
                logger.exception("Reset hook failed")
        self._reset_communication()

    def _reset_communication(self) -> None:
        _bind_node_id(self, self._lss.reset_communication())
        logger.info("Node %d: reset communication", self.node_id)
        now = self._clock()
        self._sdo.reset()
        self._store.reload(COMMUNICATION_RANGE, self._storage.saved)
        # Communication errors belong to the communication objects that were just reset.
        value, mask = EMCY_MONITORING_CLASS
        self._emcy.forget(lambda code: code & mask == value)
        self._emcy.reset_communication()
        self._configure_services(now)
        _go_online(self, now)


# -- LSS (CiA 305): the node-ID can change at reset communication ------------------------------
def _lss_slave(
    device: CanopenDevice, node_id: int, store: LssStore | None, serial_number: int | None
) -> LssSlave:
    """The device's LSS slave; the serial number is set before the power-on reload."""
    if serial_number is not None:
        set_serial_number(device.dictionary, serial_number)
    stored = store.load() if store is not None else None

    def identity() -> tuple[int, int, int, int]:
        vendor, product, revision, serial = (
            int(device._store.value(o.index, o.subindex)) for o in
            (Cia301.VENDOR_ID, Cia301.PRODUCT_CODE, Cia301.REVISION, Cia301.SERIAL_NUMBER))
        return vendor, product, revision, serial

    lss = LssSlave(
        identity,
        device._send,
        device._clock,
        node_id=node_id,
        bit_timing=stored.bit_timing if stored is not None else DEFAULT_BIT_TIMING,
        store=store,
        on_configured=device._reset_communication,
    )
    device._reset_hooks.append(lss.reset_node)  # NMT reset node: back to the stored values
    return lss


def _bind_node_id(device: CanopenDevice, node_id: int) -> None:
    """Move the node-ID dependent services to ``node_id`` (before reset communication reloads
    the communication objects, which then take the new ``$NODEID`` defaults)."""
    if node_id == device.node_id:
        return
    logger.info("Node-ID 0x%02X -> 0x%02X", device.node_id, node_id)
    device._dispatcher.unsubscribe(device._sdo.rx_cobid, device._sdo.on_request)
    device.node_id = node_id
    device._nmt.node_id = node_id
    device._heartbeat.cob_id = cob.heartbeat(node_id)
    rebase_node_id(device.dictionary, node_id)
    device._sdo = SdoService(node_id, device._store, device._network, device._sdo_served,
                             device._clock, device._sdo_timeout)
    # An unconfigured node stayed INITIALISING, so the supervision never restarted: do it now.
    device._supervision.forget()


# -- program control and the receive watch (sva.node.program, sva.node.heartbeat) ---------------
def _program_control(device: CanopenDevice, eds_path: str | PathLike[str],
                     autostart: bool) -> ProgramControl:
    return ProgramControl(
        device._store, lambda: device._nmt.state, device._clock,
        software_identification(eds_path), started=autostart, on_start=device._reset_node,
        on_stop=lambda: device._pdo.set_operational(False))


def _receive_watch(device: CanopenDevice) -> ReceiveWatch:
    return ReceiveWatch(on_caught_up=lambda: _recheck_timeouts(device))


def _receive_bus(device: CanopenDevice) -> can.BusABC:
    """The bus as the Notifier reads it: through the heartbeat consumer's receive watch."""
    watch = device._supervision.receive
    return watch.wrap(device.bus) if watch is not None else device.bus


def _recheck_timeouts(device: CanopenDevice) -> None:
    """The receive thread caught up after the heartbeat consumer held a timeout back."""
    with device._lock:
        if device.running and device._lss.configured and device.program.started:
            device._supervision.process(device._clock())


def _go_online(device: CanopenDevice, now: float) -> None:
    """End of a start or reset: a configured node serves NMT and SDO, sends its boot-up and
    its heartbeat; an unconfigured one (0xFF) sends nothing and answers LSS only."""
    nmt, sdo, dispatcher = device._nmt, device._sdo, device._dispatcher
    if device._lss.configured:
        dispatcher.subscribe(cob.NMT, nmt.on_command)
        dispatcher.subscribe(sdo.rx_cobid, sdo.on_request)
        nmt.boot()
        device._heartbeat.restart(now)
    else:
        dispatcher.unsubscribe(cob.NMT, nmt.on_command)
        dispatcher.unsubscribe(sdo.rx_cobid, sdo.on_request)
        nmt.halt()
        device._heartbeat.stop()
        logger.info("Node unconfigured (node-ID 0xFF): waiting for LSS")


def _collect_stats(device: CanopenDevice) -> DeviceStats:
    """The device's own counters with those its services keep (lock held by the caller)."""
    stats = dataclasses.replace(device._stats)  # (no vars(): a compiled one has no __dict__)
    stats.frames_received = device._dispatcher.frames_received
    stats.frames_ignored = device._dispatcher.frames_ignored
    stats.handler_errors += device._dispatcher.handler_errors
    stats.bus_errors = device._dispatcher.bus_errors
    stats.sdo_dropped = device._sdo.dropped
    stats.sdo_timeouts = device._sdo.timeouts
    stats.rpdo_refused = device._pdo.rpdo_refused
    stats.rpdo_length_errors = device._pdo.rpdo_length_errors
    stats.tpdo_sent = device._pdo.tpdo_sent
    stats.emcy_overflows = device._emcy.overflows
    stats.observer_errors = device._store.observer_errors
    return stats


class _Batch:
    """:meth:`CanopenDevice.batch`: a plain context manager (a generator-based one costs a
    generator and its frame every period, on every node)."""

    def __init__(self, device: CanopenDevice) -> None:
        self._device = device

    def __enter__(self) -> None:
        device = self._device
        device._lock.acquire()
        try:
            device._pdo.begin_batch()
        except BaseException:
            device._lock.release()
            raise

    def __exit__(self, *exc: object) -> None:
        device = self._device
        try:
            device._pdo.end_batch(device._clock())
        finally:
            device._lock.release()
