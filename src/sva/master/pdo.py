"""TPDO reception: canopen's PDO maps decode, the master keeps a thread-safe process image.

The mapping is never assumed blindly. :meth:`TpdoReceiver.refresh` first makes a quick check
(:meth:`TpdoReceiver.matches_defaults`: each TPDO's COB-ID and mapping entries, one SDO read
each, not the communication parameters) and, when the device has the EDS's defaults, has
canopen take the mapping from the EDS (``node.tpdo.read(from_od=True)``); otherwise, and
always in :meth:`TpdoReceiver.read_configuration`, canopen reads it from the device
(``node.tpdo.read()``, by SDO). Both subscribe each enabled :class:`canopen.pdo.PdoMap` to
its COB-ID; the receiver adds one callback to every map.
canopen's ``PdoMap.on_message`` stores the frame and calls it on the notifier thread, and
the callback reads the mapped :class:`canopen.pdo.PdoVariable` values (canopen's own bit
unpacking) into the :class:`ProcessImage`: value, frame time stamp, receive time and the
master's frame number per object.

:meth:`TpdoReceiver.assume_defaults` (``svamaster status`` and ``monitor``) installs the EDS's
default mapping with no SDO read at all, before the notifier starts (so that the frames the
bus queued while the EDS was parsed are decoded too), and lets the frames check it: every
frame must have exactly the length of its default mapping, and no frame may come on the
default COB-ID of a TPDO the EDS disables (TPDO4 0x480 + node-ID). Either sign marks the
mapping stale (:attr:`TpdoReceiver.mismatch` says why) and its frames are no longer decoded;
the caller then reads the device's configuration. What this check cannot see: a remapping
that keeps a TPDO's COB-ID and its length (e.g. TPDO1 as TORQUE, POSITION instead of
POSITION, TORQUE); :meth:`TpdoReceiver.matches_defaults` (17 SDO reads) does.

What canopen 2.4 leaves to us, and the callback adds:

* a length check: ``PdoMap.on_message`` stores any frame, and decoding a short one raises
  ``struct.error``. A frame shorter than its mapping is counted (``bad_frames``) and
  dropped; the callback never raises, so canopen's ``Network.notify`` goes on to the other
  subscribers of the COB-ID and the notifier thread is never stopped by one bad frame;
* the frame numbers, and one consistent update of all objects of a frame (the callback
  runs under the map's ``receive_condition``, while ``map.data`` is that frame);
* a frozen layout per map: ``PdoMap.read()`` rebuilds ``map.map`` in place, so the
  receiver takes a tuple of the variables after each read and ignores frames while a read
  is under way (their mapping is unknown).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass

import can
import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.pdo.base import PdoMap, PdoVariable

from sva.master.connection import Connection
from sva.master.errors import MasterError
from sva.master.records import ObjectKey, ProcessData, Sample, TpdoConfig
from sva.master.sdo import SdoAccess, key_text
from sva.profile import PdoParameter
from sva.profile.cob import COB_ID_INVALID
from sva.profile.objects import mapping_entry, pdo_communication, pdo_mapping

logger = logging.getLogger(__name__)

__all__ = ["FrameListener", "ProcessImage", "TpdoFrame", "TpdoLayout", "TpdoReceiver"]

_CAN_ID_MASK = 0x7FF  # 11-bit identifiers only


@dataclass(frozen=True)
class TpdoFrame:
    """One decoded TPDO frame, as :meth:`ProcessImage.add_listener`'s listeners get it.

    :ivar number: the TPDO number (1..4).
    :ivar timestamp: the CAN frame's timestamp (python-can's clock; the hub's time stamp).
    :ivar received: :func:`time.monotonic` when the master decoded it.
    :ivar seq: the master's frame number (as :attr:`Sample.seq`).
    """

    number: int
    cob_id: int
    timestamp: float
    received: float
    seq: int
    values: Mapping[ObjectKey, int | float]


FrameListener = Callable[[TpdoFrame], None]


class ProcessImage:
    """Latest values of the TPDO-mapped objects; written on the notifier thread, read by
    any thread. ``cond`` is notified after every decoded frame."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self._samples: dict[ObjectKey, Sample] = {}
        self._frames: dict[int, int] = {}
        self._listeners: list[FrameListener] = []
        self.seq = 0
        self.received: float | None = None
        self.bad_frames = 0

    def add_listener(self, listener: FrameListener) -> None:
        """``listener(frame)`` after every decoded frame (on the notifier thread: be quick)."""
        self._listeners.append(listener)

    def remove_listener(self, listener: FrameListener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)

    def update(self, cob_id: int, values: list[tuple[ObjectKey, int | float]],
               timestamp: float, number: int = 0) -> None:
        now = time.monotonic()
        with self.cond:
            self.seq += 1
            for key, value in values:
                self._samples[key] = Sample(value, timestamp, now, self.seq, cob_id)
            self._frames[cob_id] = self._frames.get(cob_id, 0) + 1
            self.received = now
            frame = TpdoFrame(number, cob_id, timestamp, now, self.seq, dict(values))
            self.cond.notify_all()
        for listener in list(self._listeners):
            try:
                listener(frame)
            except Exception:  # one listener must not stop the decoding of the others
                logger.exception("TPDO frame listener failed")

    def bad_frame(self) -> None:
        with self.cond:
            self.bad_frames += 1

    def snapshot(self) -> ProcessData:
        with self.cond:
            return ProcessData(dict(self._samples), self.seq, self.received)

    def frames(self, cob_id: int) -> int:
        """Frames decoded from ``cob_id`` since the mapping was last installed."""
        with self.cond:
            return self._frames.get(cob_id, 0)

    def keep_only(self, keys: Collection[ObjectKey]) -> None:
        """Forget the objects that are no longer mapped (their values would go stale)."""
        with self.cond:
            for key in [k for k in self._samples if k not in keys]:
                del self._samples[key]
            self._frames.clear()


@dataclass(frozen=True)
class TpdoLayout:
    """An enabled TPDO as read from the device: canopen's map and its variables then."""

    number: int
    cob_id: int
    pdo_map: PdoMap
    fields: tuple[tuple[ObjectKey, PdoVariable], ...]
    trans_type: int | None
    event_timer: int | None

    @property
    def keys(self) -> tuple[ObjectKey, ...]:
        return tuple(key for key, _ in self.fields)

    @property
    def length(self) -> int:
        """Bits the mapping needs."""
        return sum(var.length for _, var in self.fields)


def _value(key: ObjectKey, var: PdoVariable) -> int | float:
    value = var.raw
    if not isinstance(value, int | float):
        raise TypeError(f"{key_text(key)} is not numeric")
    return value


def _tpdo_maps(node: canopen.RemoteNode) -> Mapping[int, PdoMap]:
    maps = node.tpdo.map
    if maps is None:
        raise MasterError("the EDS defines no TPDO")
    return maps


def _default(od: canopen.ObjectDictionary, index: int, subindex: int) -> int | None:
    """The EDS's default value of an integer sub-object (None when it has none)."""
    try:
        record = od[index]
        var = record[subindex] if isinstance(record, ODRecord | ODArray) else None
    except KeyError:
        return None
    return var.default if isinstance(var, ODVariable) and isinstance(var.default, int) \
        else None


class TpdoReceiver:
    """The TPDO side of the master: configuration (read and write by SDO) and decoding."""

    def __init__(self, connection: Connection, sdo: SdoAccess, image: ProcessImage) -> None:
        self._connection = connection
        self._sdo = sdo
        self._image = image
        self._layouts: dict[int, TpdoLayout] = {}  # by id(map); replaced, never mutated
        self._stale = True
        self._assumed = False
        self._mismatch: str | None = None
        self._watched: list[int] = []  # default COB-IDs of the TPDOs the EDS disables
        self._installed_at = 0.0

    # -- configuration state ---------------------------------------------------------------
    @property
    def stale(self) -> bool:
        """The mapping must be read (again) before the next use."""
        return self._stale

    def mark_stale(self) -> None:
        """The device may have changed its PDO configuration (boot-up, reset, remapping)."""
        self._stale = True

    @property
    def assumed(self) -> bool:
        """The mapping in use is the EDS's default, checked by the frames only (see
        :meth:`assume_defaults`)."""
        return self._assumed and not self._stale

    def confirm_defaults(self) -> None:
        """:meth:`matches_defaults` said yes: the assumed mapping is the device's."""
        self._assumed = False

    @property
    def mismatch(self) -> str | None:
        """Why the frames said the device does not have the EDS's default mapping (``None``:
        they did not)."""
        return self._mismatch

    def refresh(self) -> None:
        """Install the mapping if it is stale: the EDS's default mapping when a quick check
        says the device still has it, else the full configuration read by SDO."""
        if self._stale:
            self.read_configuration(quick=True)

    @property
    def installed_at(self) -> float:
        """:func:`time.monotonic` when the mapping in use was installed: the frames
        :meth:`ProcessImage.frames` counts came since (or queued on the bus before)."""
        return self._installed_at

    def layouts(self) -> list[TpdoLayout]:
        return sorted(self._layouts.values(), key=lambda lay: lay.number)

    @property
    def mapping(self) -> dict[int, tuple[ObjectKey, ...]]:
        """Mapping of the enabled TPDOs as last read from the device, by TPDO number."""
        return {lay.number: lay.keys for lay in self.layouts()}

    def mapped_objects(self) -> set[ObjectKey]:
        return {key for lay in self._layouts.values() for key in lay.keys}

    # -- reading the configuration ---------------------------------------------------------
    def matches_defaults(self) -> bool:
        """The quick check: does the device have the EDS's default TPDO mapping? By SDO, each
        TPDO's COB-ID (0x1800+n sub 1) and, for the enabled ones, its number of mapped
        objects (0x1A00+n sub 0) and each entry, compared with the EDS's default values, up
        to the first difference: 17 reads with the SVA's EDS (TPDO4 is disabled by default),
        instead of the 32-44 of canopen's full read, which also reads the communication
        parameters the decoding does not need. The entries are read too because a remapping
        may keep the number and the length of the objects (TORQUE, POSITION for POSITION,
        TORQUE): with the number alone, such a TPDO would be decoded wrongly."""
        od = self._connection.node.object_dictionary
        for number in sorted(_tpdo_maps(self._connection.node)):
            comm, mapping = pdo_communication("tpdo", number), pdo_mapping("tpdo", number)
            cob_default = _default(od, comm, PdoParameter.COB_ID)
            count_default = _default(od, mapping, 0)
            if cob_default is None or count_default is None:
                return False  # the EDS gives no default to compare with
            if int(self._sdo.read(comm, PdoParameter.COB_ID)) != cob_default:
                return False
            if cob_default & COB_ID_INVALID:
                continue  # disabled as by default: its mapping does not matter
            if int(self._sdo.read(mapping, 0)) != count_default:
                return False
            for sub in range(1, count_default + 1):
                entry = _default(od, mapping, sub)
                if entry is None or int(self._sdo.read(mapping, sub)) != entry:
                    return False
        return True

    def read_configuration(self, *, quick: bool = False) -> dict[int, tuple[ObjectKey, ...]]:
        """Read the TPDO configuration by SDO and decode the enabled TPDOs with it; with
        ``quick``, take the EDS's default mapping when :meth:`matches_defaults`."""
        self._stale = True  # until the read is through (it may fail half-way)
        self._layouts = {}  # frames during the read have an unknown mapping: ignored
        with self._sdo.mapped_errors("upload of the TPDO configuration",
                                     pdo_communication("tpdo", 1)):
            from_od = quick and self.matches_defaults()
            self._connection.node.tpdo.read(from_od=from_od)
        logger.info("TPDO mapping %s", "of the EDS (the device has its defaults)" if from_od
                    else "read from the device")
        self._install(self._connection.node)
        self._assumed = False
        return self.mapping

    def assume_defaults(self, network: canopen.Network, node: canopen.RemoteNode) -> None:
        """Decode with the EDS's default mapping, no SDO read; the frames check it (see the
        module's docstring). Meant as a :class:`~sva.master.connection.Connection` attach
        hook: before the notifier starts, so that no queued frame is missed."""
        node.tpdo.read(from_od=True)  # from the object dictionary: no SDO transfer
        self._mismatch = None
        self._install(node)
        self._assumed = True
        od = node.object_dictionary
        for number in sorted(_tpdo_maps(node)):
            cob = _default(od, pdo_communication("tpdo", number), PdoParameter.COB_ID)
            if cob is not None and cob & COB_ID_INVALID and (cob & _CAN_ID_MASK):
                can_id = cob & _CAN_ID_MASK
                network.subscribe(can_id, self._on_unexpected)
                self._watched.append(can_id)
        logger.info("TPDO mapping of the EDS, checked by the frames")

    def _install(self, node: canopen.RemoteNode) -> None:
        """Build the layouts from canopen's maps as they are now (canopen subscribed them)."""
        layouts: dict[int, TpdoLayout] = {}
        for number, pdo_map in _tpdo_maps(node).items():
            if self._on_map not in pdo_map.callbacks:
                pdo_map.add_callback(self._on_map)
            if not pdo_map.enabled or not pdo_map.map or pdo_map.cob_id is None:
                continue
            fields = tuple(((var.index, var.subindex), var) for var in pdo_map.map
                           if var.length)
            layouts[id(pdo_map)] = TpdoLayout(number, pdo_map.cob_id, pdo_map, fields,
                                              pdo_map.trans_type, pdo_map.event_timer)
            logger.info("TPDO%d 0x%03X: %s", number, pdo_map.cob_id,
                        ", ".join(key_text(key) for key, _ in fields))
        self._image.keep_only({key for lay in layouts.values() for key in lay.keys})
        self._layouts = layouts
        self._installed_at = time.monotonic()
        self._stale = False

    def detach(self, network: canopen.Network, node: canopen.RemoteNode) -> None:
        """Remove the callbacks and the maps' subscriptions (the master closes)."""
        self._layouts = {}
        self._stale = True
        for can_id in self._watched:
            network.unsubscribe(can_id, self._on_unexpected)
        self._watched = []
        maps: Mapping[int, PdoMap] = node.tpdo.map or {}
        for pdo_map in maps.values():
            if self._on_map in pdo_map.callbacks:
                pdo_map.callbacks.remove(self._on_map)
            subscribers = network.subscribers.get(pdo_map.cob_id or 0, [])
            if pdo_map.on_message in subscribers:
                network.unsubscribe(pdo_map.cob_id, pdo_map.on_message)

    # -- remote requests -------------------------------------------------------------------
    def remote_request(self, layouts: Collection[TpdoLayout]) -> list[int]:
        """Ask the device to send these TPDOs now: a CiA 301 remote frame on the COB-ID of
        each one whose COB-ID allows it (bit 30 clear), with the DLC of the TPDO's data
        frame (CAN asks a remote frame to carry that DLC; canopen's
        ``PdoMap.remote_request`` sends 0). The COB-IDs asked; a send that fails ends the
        requests (the caller reads what did not come by SDO)."""
        network = self._connection.network
        bus = network.bus
        asked: list[int] = []
        if bus is None:
            return asked
        for lay in layouts:
            if not lay.pdo_map.rtr_allowed:
                continue
            msg = can.Message(arbitration_id=lay.cob_id, is_extended_id=False,
                              is_remote_frame=True, dlc=(lay.length + 7) // 8)
            try:
                with network.send_lock:
                    bus.send(msg)
            except (can.CanError, OSError) as exc:
                logger.warning("remote request for TPDO%d 0x%03X not sent: %s",
                               lay.number, lay.cob_id, exc)
                break
            asked.append(lay.cob_id)
        return asked

    # -- reception (notifier thread) -------------------------------------------------------
    def _on_map(self, pdo_map: PdoMap) -> None:
        """canopen's callback for a received TPDO: ``pdo_map.data`` is the frame."""
        try:
            layout = self._layouts.get(id(pdo_map))
            if layout is None or layout.cob_id != pdo_map.cob_id:
                return
            if self._assumed and len(pdo_map.data) != (layout.length + 7) // 8:
                self._differs(f"TPDO{layout.number} 0x{layout.cob_id:03X} came with "
                              f"{len(pdo_map.data)} bytes, the EDS's mapping has "
                              f"{(layout.length + 7) // 8}")
                return
            if len(pdo_map.data) * 8 < layout.length:
                self._image.bad_frame()
                logger.warning("TPDO%d 0x%03X: %d bytes, the mapping needs %d: ignored",
                               layout.number, layout.cob_id, len(pdo_map.data),
                               (layout.length + 7) // 8)
                return
            values = [(key, _value(key, var)) for key, var in layout.fields]
            self._image.update(layout.cob_id, values, pdo_map.timestamp or 0.0, layout.number)
        except Exception:  # never let one frame stop canopen's other subscribers
            logger.exception("cannot decode TPDO 0x%03X %s", pdo_map.cob_id or 0,
                             bytes(pdo_map.data).hex())

    def _on_unexpected(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """A frame on the default COB-ID of a TPDO the EDS disables (notifier thread)."""
        if self._assumed and not self._stale:
            self._differs(f"a frame came on 0x{can_id:03X}, the COB-ID of a TPDO the EDS "
                          "disables")

    def _differs(self, reason: str) -> None:
        """The frames say the device does not have the EDS's mapping: stop decoding."""
        logger.warning("TPDO mapping: %s: the device's configuration will be read", reason)
        self._mismatch = reason
        self._layouts = {}
        self._stale = True

    # -- writing the configuration ---------------------------------------------------------
    def configure_tpdo(self, number: int, config: TpdoConfig) -> None:
        """Reconfigure one TPDO by SDO as CiA 301 asks: disable it (COB-ID bit 31), set the
        communication parameters, clear the mapping (sub 0 = 0), write the entries, set the
        number of entries, enable it (if ``config.enabled`` and something is mapped)."""
        node = self._connection.node
        if number not in _tpdo_maps(node):
            raise ValueError(f"the EDS has no TPDO{number}")
        comm, mapping = pdo_communication("tpdo", number), pdo_mapping("tpdo", number)
        sdo = self._sdo
        self._stale = True
        cob = int(sdo.read(comm, PdoParameter.COB_ID))
        present = cob & _CAN_ID_MASK
        can_id = present if config.cob_id is None else config.cob_id & _CAN_ID_MASK
        sdo.write(comm, PdoParameter.COB_ID, present | COB_ID_INVALID)
        if can_id != present:
            sdo.write(comm, PdoParameter.COB_ID, can_id | COB_ID_INVALID)
        for param, value in ((PdoParameter.TRANSMISSION_TYPE, config.trans_type),
                             (PdoParameter.INHIBIT_TIME, config.inhibit_time),
                             (PdoParameter.EVENT_TIMER, config.event_timer)):
            if value is not None:
                sdo.write(comm, param, value)
        sdo.write(mapping, 0, 0)
        for entry, (index, subindex) in enumerate(config.mapping, start=1):
            obj = node.object_dictionary[index]
            var = obj if isinstance(obj, ODVariable) else obj[subindex]
            sdo.write(mapping, entry, mapping_entry(index, subindex, len(var)))
        sdo.write(mapping, 0, len(config.mapping))
        enable = config.enabled and bool(config.mapping)
        if enable:
            sdo.write(comm, PdoParameter.COB_ID, can_id)
        logger.info("TPDO%d configured: 0x%03X %s %s", number, can_id,
                    "enabled" if enable else "disabled",
                    ", ".join(key_text(k) for k in config.mapping))

    def configure(self, tpdos: Mapping[int, TpdoConfig]) -> dict[int, tuple[ObjectKey, ...]]:
        """Reconfigure TPDOs (by number), then re-read the configuration from the device."""
        try:
            for number, config in sorted(tpdos.items()):
                self.configure_tpdo(number, config)
        finally:
            result = self.read_configuration()
        return result

