"""The SVA master: a CANopen master for one actuator node, on :mod:`canopen`.

::

    with SvaMaster(bus, 0x20) as master:
        master.ensure_operational()
        master.command(Command.OPEN)            # raises CommandRefused with the reason
        master.wait_for(State.S5_OPEN, timeout=30, progress_callback=print)
        print(master.status())

:class:`SvaMaster` is a facade; each concern lives in a module of its own:

* :mod:`sva.master.connection`: the :class:`canopen.Network` and the
  :class:`canopen.RemoteNode` built from the EDS (the same file as the device's), on the bus
  the caller gives (:meth:`SvaMaster.close` does not shut it down);
* :mod:`sva.master.sdo`: typed SDO access, canopen's errors mapped to
  :class:`~sva.master.errors.SdoError`, transfers serialised by a lock;
* :mod:`sva.master.pdo`: process data from the TPDOs only. The mapping is checked against
  the EDS's default (17 SDO reads) and else read from the device (``node.tpdo.read()``)
  before the first use, after a boot-up of the node and after
  :meth:`SvaMaster.configure_pdos`; with ``pdo_mapping="eds"`` (``svamaster status`` and
  ``monitor``) the EDS's default is taken with no SDO read and checked by the frames;
  canopen's PDO maps decode the frames into a thread-safe process image (value, frame time
  stamp, receive time, frame number per object). Reported position and torque are never
  polled by SDO;
* :mod:`sva.master.commands`: commands, GOTO and fault injection by SDO, and the waits
  (:meth:`SvaMaster.wait_for` is driven by the state received by TPDO, with its stale-state
  window :data:`STALE_STATE_WINDOW`);
* :mod:`sva.master.watch`: EMCY records (also forwarded to canopen's ``node.emcy``),
  heartbeat and NMT;
* :mod:`sva.master.status`: the :class:`~sva.master.records.Status` snapshot;
  :mod:`sva.master.monitor`: the rows of ``svamaster monitor``, one per sample of the device;
* :mod:`sva.master.records`: the values handed out. Every object, code and enum comes from
  :mod:`sva.profile`.

Threading: frames are decoded on the notifier thread, which never blocks on SDO; callbacks
given to the master (EMCY callbacks) run there and must be quick. Progress callbacks of
:meth:`SvaMaster.wait_until` / :meth:`SvaMaster.wait_for` run in the waiting thread. SDO
transfers are serialised by a lock, so the master may be shared between threads.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Collection, Mapping
from os import PathLike
from types import TracebackType
from typing import Any

import can
import canopen

from sva.master.commands import (
    SENSORS,
    STALE_STATE_WINDOW,
    Commander,
    ProgressCallback,
    Waiter,
)
from sva.master.connection import Connection
from sva.master.pdo import ProcessImage, TpdoLayout, TpdoReceiver
from sva.master.records import (
    EmcyRecord,
    ObjectKey,
    ProcessData,
    Status,
    TpdoConfig,
    TwinEstimates,
)
from sva.master.sdo import SdoAccess
from sva.master.status import StatusReader
from sva.master.watch import (
    EMCY_HISTORY,
    NMT_COMMANDS,
    NMT_STATE_NAMES,
    EmcyCallback,
    EmcyWatch,
    HeartbeatWatch,
    NmtControl,
)
from sva.profile import Command, FaultKind, State

logger = logging.getLogger(__name__)

__all__ = ["EMCY_HISTORY", "NMT_COMMANDS", "NMT_STATE_NAMES", "SENSORS", "STALE_STATE_WINDOW",
           "SvaMaster"]


class SvaMaster:
    """CANopen master for one SVA actuator node.

    :param bus: the python-can bus to use (not shut down by :meth:`close`).
    :param node_id: node-ID of the actuator, 1..127.
    :param eds_path: the EDS of the device; default :func:`sva.node.od.default_eds_path`.
    :param sdo_timeout: SDO response timeout in seconds.
    :param notifier_cycle: receive timeout of the notifier thread (bounds :meth:`close`).
    :param pdo_mapping: how the TPDO mapping is known before the first use: ``"check"``
        (:meth:`~sva.master.pdo.TpdoReceiver.matches_defaults`, 17 SDO reads, else read in
        full) or ``"eds"`` (the EDS's default, no SDO read, installed before the notifier
        starts and checked by the frames: see
        :meth:`~sva.master.pdo.TpdoReceiver.assume_defaults`).
    """

    def __init__(self, bus: can.BusABC, node_id: int,
                 eds_path: str | PathLike[str] | None = None, *, sdo_timeout: float = 1.0,
                 notifier_cycle: float = 0.05, pdo_mapping: str = "check") -> None:
        if pdo_mapping not in ("check", "eds"):
            raise ValueError(f"pdo_mapping must be 'check' or 'eds', not {pdo_mapping!r}")
        if eds_path is None:
            from sva.profile import eds_path as packaged_eds  # not sva.node: 50 ms of imports

            eds_path = packaged_eds()
        self._pdo_mapping = pdo_mapping
        self._connection = Connection(bus, node_id, eds_path, sdo_timeout=sdo_timeout,
                                      notifier_cycle=notifier_cycle)
        self._sdo = SdoAccess(self._connection)
        self._image = ProcessImage()
        self._receiver = TpdoReceiver(self._connection, self._sdo, self._image)
        self._commander = Commander(self._sdo, self._image, node_id)
        self._waiter = Waiter(self._image, self._receiver, self._commander)
        self._emcy = EmcyWatch(node_id)
        self._heartbeat = HeartbeatWatch(node_id, on_boot=self._receiver.mark_stale)
        self._nmt = NmtControl(self._connection, self._heartbeat, self._receiver, self._image)
        self._status = StatusReader(self._sdo, self._receiver, self._image)

    @property
    def process_image(self) -> ProcessImage:
        """The TPDO process image (for frame listeners, see
        :meth:`~sva.master.pdo.ProcessImage.add_listener`)."""
        return self._image

    # -- life cycle ----------------------------------------------------------------------
    @property
    def bus(self) -> can.BusABC:
        return self._connection.bus

    @property
    def node_id(self) -> int:
        return self._connection.node_id

    @property
    def eds_path(self) -> str | PathLike[str]:
        return self._connection.eds_path

    @property
    def sdo_timeout(self) -> float:
        return self._connection.sdo_timeout

    @property
    def notifier_cycle(self) -> float:
        return self._connection.notifier_cycle

    def connect(self) -> SvaMaster:
        """Start listening on the bus (no frame is sent: the node may still be booting)."""
        if self._pdo_mapping == "eds":
            self._connection.open(self._emcy.attach, self._heartbeat.attach,
                                  self._receiver.assume_defaults)
        else:
            self._connection.open(self._emcy.attach, self._heartbeat.attach)
            self._receiver.mark_stale()
        return self

    def close(self) -> None:
        """Stop the notifier and forget the node; the bus stays open. Safe to call twice."""
        if not self._connection.connected:
            return
        network, node = self._connection.network, self._connection.node
        self._receiver.detach(network, node)
        self._emcy.detach(network)
        self._connection.close()

    def __enter__(self) -> SvaMaster:
        return self.connect()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._connection.connected

    @property
    def network(self) -> canopen.Network:
        return self._connection.network

    @property
    def node(self) -> canopen.RemoteNode:
        """The :class:`canopen.RemoteNode` (for what this class does not wrap)."""
        return self._connection.node

    # -- SDO -----------------------------------------------------------------------------
    def sdo_read(self, index: int, subindex: int = 0) -> Any:
        """Upload one object, decoded with the EDS data type."""
        return self._sdo.read(index, subindex)

    def sdo_write(self, index: int, subindex: int, value: int | float | str | bytes) -> None:
        """Download one object, encoded with the EDS data type."""
        self._sdo.write(index, subindex, value)

    # -- NMT and heartbeat ---------------------------------------------------------------
    @property
    def nmt_state(self) -> str:
        """The node's NMT state from its heartbeat (``UNKNOWN`` before the first one); a TPDO
        newer than the last heartbeat means OPERATIONAL."""
        return self._nmt.state

    def nmt(self, command: str | int, *, wait: bool = False, timeout: float = 5.0) -> None:
        """Send an NMT command to the node: ``start``, ``stop``, ``preop``, ``reset``,
        ``reset-comm`` (or the command specifier).

        NMT is unconfirmed; with ``wait`` the master waits for the boot-up (reset commands)
        or for a heartbeat showing the new state (needs the producer heartbeat 0x1017).

        :raises ValueError: unknown command.
        :raises Timeout: with ``wait``, no confirmation within ``timeout``.
        """
        self._nmt.nmt(command, wait=wait, timeout=timeout)

    def ensure_operational(self, timeout: float = 5.0) -> None:
        """Read the PDO configuration if needed, start the node and wait until it is
        OPERATIONAL: a TPDO received after the start command (or, with no TPDO enabled, a
        heartbeat showing OPERATIONAL)."""
        self._nmt.ensure_operational(timeout)

    # -- PDOs ----------------------------------------------------------------------------
    def read_pdo_configuration(self) -> dict[int, tuple[ObjectKey, ...]]:
        """Read the TPDO configuration by SDO and decode the enabled TPDOs with it.

        :returns: the mapping of each enabled TPDO, by TPDO number.
        """
        return self._receiver.read_configuration()

    @property
    def tpdo_mapping(self) -> dict[int, tuple[ObjectKey, ...]]:
        """Mapping of the enabled TPDOs as last read from the device, by TPDO number."""
        return self._receiver.mapping

    def mapped_objects(self) -> set[ObjectKey]:
        """The objects carried by the enabled TPDOs."""
        return self._receiver.mapped_objects()

    def tpdo_layouts(self) -> list[TpdoLayout]:
        """The enabled TPDOs as decoded now (canopen's maps, with their inhibit times)."""
        return self._receiver.layouts()

    def request_tpdos(self) -> list[int]:
        """Ask the device to send its enabled TPDOs now, by remote request (CiA 301 RTR, one
        frame each, in TPDO-number order); the COB-IDs asked (a TPDO whose COB-ID forbids
        RTR is not asked)."""
        return self._receiver.remote_request(self._receiver.layouts())

    def configure_tpdo(self, number: int, config: TpdoConfig) -> None:
        """Reconfigure one TPDO by SDO, as CiA 301 asks (disable, parameters, mapping,
        enable). Call :meth:`read_pdo_configuration` afterwards (:meth:`configure_pdos`
        does)."""
        self._receiver.configure_tpdo(number, config)

    def configure_pdos(self, tpdos: Mapping[int, TpdoConfig]) -> dict[int, tuple[ObjectKey, ...]]:
        """Reconfigure TPDOs (by number) with :meth:`configure_tpdo`, then re-read the
        configuration from the device; returns it like :meth:`read_pdo_configuration`."""
        return self._receiver.configure(tpdos)

    # -- process data and waits ----------------------------------------------------------
    @property
    def process_data(self) -> ProcessData:
        """Everything received by TPDO so far (a consistent snapshot)."""
        return self._image.snapshot()

    def snapshot(self, *, fill_missing: bool = True) -> ProcessData:
        """The process image plus, read by SDO now, the status objects no enabled TPDO
        carries and (``fill_missing``) those whose TPDO has not come yet (sample number 0)."""
        return self._status.process_data(fill_missing=fill_missing)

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
        return self._waiter.wait_until(predicate, timeout, progress_callback)

    def wait_for(self, states: State | Collection[State], timeout: float = 60.0,
                 progress_callback: ProgressCallback | None = None, *,
                 unexpected: Collection[State] = (), fresh: bool = True) -> State:
        """Wait until the actuator state (``Sva.STATE``, received by TPDO) is one of
        ``states``.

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
        :raises MasterError: the state is not mapped in an enabled TPDO.
        """
        return self._waiter.wait_for(states, timeout, progress_callback,
                                     unexpected=unexpected, fresh=fresh)

    def wait_for_process_data(self, timeout: float = 2.0) -> ProcessData:
        """Wait until every enabled TPDO was received at least once since the mapping was
        read.

        :raises Timeout: if one of them did not come within ``timeout``.
        """
        return self._waiter.wait_for_process_data(timeout)

    # -- commands and fault injection ----------------------------------------------------
    def command(self, command: Command | int, target: float | None = None) -> None:
        """Send an actuator command; ``target`` (deg) is written first and is required for
        ``GOTO``.

        :raises CommandRefused: the device refused it (with the device's reason).
        :raises SdoError: any other SDO failure.
        """
        self._commander.command(command, target)

    def goto(self, degrees: float) -> None:
        """Move to ``degrees`` (GOTO with that target)."""
        self._commander.command(Command.GOTO, degrees)

    def inject_fault(self, sensor: str, kind: FaultKind | str | int, value: float = 0.0
                     ) -> None:
        """Inject a sensor fault (the node must run in test mode).

        :param sensor: ``position`` or ``torque``.
        :param kind: a :class:`~sva.profile.FaultKind` (or its name / number).
        :param value: the fault's value (stuck value, bias, amplitude...).
        :raises TestModeRefused: the node does not allow fault injection.
        """
        self._commander.inject_fault(sensor, kind, value)

    def clear_fault(self, sensor: str) -> None:
        """Clear an injected fault on ``sensor`` (the twin substitution ends after the
        device's recovery time, ``Sva.RECOVERY_TIME_MS``)."""
        self._commander.clear_fault(sensor)

    # -- EMCY ----------------------------------------------------------------------------
    @property
    def emcy_history(self) -> tuple[EmcyRecord, ...]:
        """EMCY frames received (oldest first; at most :data:`EMCY_HISTORY`)."""
        return self._emcy.history

    def add_emcy_callback(self, callback: EmcyCallback) -> None:
        """``callback(record)`` for every EMCY frame (on the notifier thread: be quick)."""
        self._emcy.add_callback(callback)

    def remove_emcy_callback(self, callback: EmcyCallback) -> None:
        self._emcy.remove_callback(callback)

    def wait_for_emcy(self, code: int, timeout: float, *, after: float | None = None
                      ) -> EmcyRecord:
        """Wait for an EMCY with ``code`` (``EmcyCode.ERROR_RESET``: the error reset)
        received after ``after`` (a :func:`time.monotonic` time; ``None``: any in the
        history).

        :raises Timeout: none within ``timeout``.
        """
        return self._emcy.wait_for(code, timeout, after=after)

    # -- status --------------------------------------------------------------------------
    def estimates(self) -> TwinEstimates:
        """The twin's parameter estimates (by SDO)."""
        return self._status.estimates()

    def error_history(self) -> tuple[int, ...]:
        """The device's pre-defined error field 0x1003 (newest first; code in bits 0-15)."""
        return self._status.error_history()

    def status(self, *, parameters: bool = True, estimates: bool | None = None,
               pdo_window: float | None = None) -> Status:
        """A status snapshot (see :class:`~sva.master.records.Status`); with
        ``parameters=False`` nothing is read by SDO except unmapped status objects;
        ``estimates`` (default: as ``parameters``) adds the twin's estimates (9 SDO reads);
        with ``pdo_window`` (s) the TPDOs that come within it are waited for, the others asked
        for by remote request, and the objects of those that neither came nor answered are
        read by SDO (see :meth:`sva.master.status.StatusReader.status`)."""
        if not self._receiver.assumed:
            self._receiver.refresh()  # a boot-up re-reads the mapping
        return self._status.status(self.node_id, lambda: self.nmt_state, self.emcy_history,
                                   parameters=parameters, estimates=estimates,
                                   pdo_window=pdo_window)

    @property
    def pdo_mapping_assumed(self) -> bool:
        """The TPDOs are decoded with the EDS's default mapping, checked by the frames only
        (``pdo_mapping="eds"``, until they showed otherwise)."""
        return self._receiver.assumed

    @property
    def pdo_mapping_mismatch(self) -> str | None:
        """Why the frames said the device has another mapping than the EDS's (or None)."""
        return self._receiver.mismatch

    def verify_pdo_mapping(self) -> bool:
        """The full check of an assumed mapping (17 SDO reads with the SVA's EDS): True if
        the device has the EDS's default mapping, else its configuration is read."""
        if self._receiver.matches_defaults():
            self._receiver.confirm_defaults()
            return True
        self._receiver.read_configuration()
        return False
