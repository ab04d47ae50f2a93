"""PDO service (CiA 301): TPDO transmission and RPDO reception from the live dictionary.

Communication (0x1400+n / 0x1800+n) and mapping (0x1600+n / 0x1A00+n) parameters are read
from the object store and re-read whenever an SDO write (or a reset) changes them.

Writes to PDO parameters are checked as CiA 301 asks (the abort codes follow CANopenNode
where CiA 301 leaves the choice open):

* COB-ID (sub 1): the CAN-ID may change only while the PDO is invalid (bit 31 = 1), a valid
  PDO may not use a restricted CAN-ID, 29-bit IDs are not supported -> 0x06090030.
* transmission type (sub 2): TPDO 0-240, 254, 255 (252/253 RTR-only are not supported),
  RPDO 0-240, 254, 255; others -> 0x06090030.
* inhibit time (sub 3, TPDO): only while the PDO is invalid -> 0x06090030.
* mapping sub 0: only while the PDO is invalid -> 0x06010000; every entry 1..n must be
  mappable (0x06040041) and together at most 64 bits (0x06040042).
* mapping entries: only while the PDO is invalid and sub 0 = 0 -> 0x06010000; the object must
  exist, be PDO-mappable, readable (TPDO) / writable (RPDO) and the length must be its own
  -> 0x06040041.

Transmission types: 0 acyclic synchronous (on SYNC, when the mapped data changed since the
last transmission), 1-240 every n-th SYNC, 254/255 event-driven: change of state of the
mapped data (subject to the inhibit time, sub 3 in 100 us) and the event timer (sub 5, ms).

Change of state (types 0, 254, 255) follows CiA 443's value differences: a mapped channel
value (0x61xx sub 8(n-1)+1) counts as changed only when it moved, since the last
transmission, by more than its channel's difference: the positive difference (sub +7) for
a rise and the negative difference (sub +6) for a fall when those are set (> 0), else the
value difference (sub +5); a difference of 0 means any change. Every other mapped object
(status bytes, states, flags) counts at any change. The payload is taken from the store at
transmission time: values the application serves live (:meth:`ObjectStore.set_live`) are
read then, and the end of every application batch (:meth:`PdoService.end_batch`) has the
TPDOs mapping them compare.
Remote requests (CiA 301): a remote frame on the CAN-ID of a valid TPDO whose COB-ID allows
RTR (bit 30 = 0) is answered in OPERATIONAL by sending that TPDO with its payload taken then,
whatever its transmission type (0-240, 254, 255). The request's DLC is to be the PDO's
length (CAN: a remote frame carries the DLC of the data frame it asks for), but DLC 0 is
taken too, because masters send that (python canopen's ``PdoMap.remote_request``); another
DLC is ignored. The inhibit time holds: a request inside it is answered once when it ends,
and several requests inside it make that one frame. A request on a TPDO with bit 30 set, an
invalid one, or outside OPERATIONAL is ignored (the dispatcher counts it). RTR-only types
252/253 are not supported (the write check refuses them).
TPDOs are sent only in OPERATIONAL; on entering OPERATIONAL every TPDO sends once (at the
first SYNC for the synchronous types). RPDOs are processed only in OPERATIONAL, through the
same validation as an SDO download, all objects or none; a frame shorter than the mapping
raises EMCY 0x8210, a longer one EMCY 0x8220, and is not applied; the error clears with the
next RPDO of the right length.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from sva.node.errors import AbortCode, SdoAbort
from sva.node.objects import ObjectStore, Origin
from sva.node.od import Entry, Value
from sva.profile import Cia301, EmcyCode, ErrorRegister
from sva.profile.cob import (
    CAN_ID_MASK,
    COB_ID_EXTENDED,
    COB_ID_INVALID,
    COB_ID_NO_RTR,
    EXTENDED_ID_BITS,
    RESTRICTED_CAN_IDS,
)
from sva.profile.objects import PDO_COUNT, channel_of, pdo_communication, pdo_mapping

logger = logging.getLogger(__name__)

MAX_PDO_BITS = 64
MAX_SYNC_TYPE = 240
EVENT_TYPES = (254, 255)
#: Slack on time comparisons (float sums of periods are not exact).
TIME_TOLERANCE = 1e-6

Send = Callable[[int, bytes], None]
Subscribe = Callable[[int], None]


class RemoteRequests(Protocol):
    """Where remote frames are subscribed (:class:`sva.node.dispatch.FrameDispatcher`)."""

    def subscribe_remote(self, can_id: int,
                         handler: Callable[[int, int, float], bool]) -> None: ...

    def unsubscribe_remote(self, can_id: int) -> None: ...


def is_restricted_can_id(can_id: int) -> bool:
    """Whether CiA 301 forbids ``can_id`` to every configurable COB-ID (SYNC, TIME, EMCY, PDO,
    SDO): 0x000, 0x001-0x07F, 0x101-0x180, 0x581-0x5FF, 0x601-0x67F, 0x6E0-0x6FF,
    0x701-0x77F and 0x780-0x7FF (its table "restricted CAN-IDs"). 0x080 (SYNC), the EMCY
    range 0x081-0x0FF, 0x100 (TIME) and the default PDO IDs are not restricted."""
    return can_id > CAN_ID_MASK or any(can_id in ids for ids in RESTRICTED_CAN_IDS)


def decode_mapping(value: int) -> tuple[int, int, int]:
    """Mapping entry -> (index, sub-index, bit length)."""
    return (value >> 16) & 0xFFFF, (value >> 8) & 0xFF, value & 0xFF


@dataclass
class _Pdo:
    number: int  # 1..4
    is_tpdo: bool
    comm_index: int
    map_index: int
    cob_id: int = 0
    valid: bool = False
    rtr_allowed: bool = False  # COB-ID bit 30 clear
    tx_type: int = 255
    inhibit: float = 0.0
    event_timer: float = 0.0
    mapped: list[Entry] = field(default_factory=list)
    #: Per mapped entry: its channel's (value, negative, positive) difference objects, or None.
    differences: list[tuple[Entry, Entry, Entry] | None] = field(default_factory=list)
    #: Maps an object the application serves live.
    live: bool = False
    # TPDO run-time state
    last_tx: float | None = None
    last_payload: bytes | None = None
    pending: bool = False
    #: A remote request came inside the inhibit time: answered when it ends.
    rtr_pending: bool = False
    sync_count: int = 0
    # RPDO run-time state
    sync_buffer: bytes | None = None

    @property
    def name(self) -> str:
        return f"{'TPDO' if self.is_tpdo else 'RPDO'}{self.number}"

    @property
    def length(self) -> int:
        return sum(entry.bit_length for entry in self.mapped) // 8

    @property
    def event_driven(self) -> bool:
        return self.tx_type in EVENT_TYPES

    @property
    def active(self) -> bool:
        return self.valid and bool(self.mapped)


def _pdos_in(store: ObjectStore, kind: str, count: int) -> list[_Pdo]:
    """The ``kind`` ("tpdo"/"rpdo") PDOs 1..count whose communication object the EDS has."""
    pdos = [
        _Pdo(n, kind == "tpdo", pdo_communication(kind, n), pdo_mapping(kind, n))
        for n in range(1, count + 1)
    ]
    return [pdo for pdo in pdos if store.dictionary.has_index(pdo.comm_index)]


class _ChangeOfState:
    """CiA 443 change of state: whether a TPDO's new payload moved enough from the last one
    sent (see the module doc).

    The difference objects' values are read at every comparison (each period, for TPDOs of
    live values): they are kept while the store has stored nothing since
    (:attr:`ObjectStore.generation`).
    """

    def __init__(self, store: ObjectStore) -> None:
        self._store = store
        self._thresholds: dict[tuple[int, int], tuple[float, float, float]] = {}
        self._generation = -1

    def worth_sending(self, pdo: _Pdo, payload: bytes) -> bool:
        """Whether ``payload`` differs from the last transmitted one enough to be sent."""
        last = pdo.last_payload
        if last is None:
            return True
        if payload == last:
            return False
        offset = 0
        for entry, differences in zip(pdo.mapped, pdo.differences, strict=True):
            end = offset + entry.bit_length // 8
            new, old = payload[offset:end], last[offset:end]
            offset = end
            if new == old:
                continue
            if differences is None or self._moved_enough(entry, differences, new, old):
                return True
        return False

    def _moved_enough(self, entry: Entry, differences: tuple[Entry, Entry, Entry],
                      new: bytes, old: bytes) -> bool:
        change = float(entry.decode(new)) - float(entry.decode(old))
        any_way, negative, positive = self._thresholds_of(entry, differences)
        if change > 0 and positive > 0:
            threshold = positive
        elif change < 0 and negative > 0:
            threshold = negative
        else:
            threshold = any_way
        # NaN (a change from or to an invalid reading) compares false: it is sent
        return not abs(change) <= threshold

    def _thresholds_of(self, entry: Entry, differences: tuple[Entry, Entry, Entry]
                       ) -> tuple[float, float, float]:
        store = self._store
        if self._generation != store.generation:
            self._thresholds = {}
            self._generation = store.generation
        key = (entry.index, entry.subindex)
        found = self._thresholds.get(key)
        if found is None:
            a, n, p = (float(store.value(e.index, e.subindex)) for e in differences)
            found = self._thresholds[key] = (a, n, p)
        return found


class PdoService:
    """The TPDOs and RPDOs of the device."""

    def __init__(
        self,
        store: ObjectStore,
        send: Send,
        *,
        raise_error: Callable[[int, int, bytes], object],
        clear_error: Callable[[int], object],
        subscribe: Subscribe,
        unsubscribe: Subscribe,
        count: int = PDO_COUNT,
        remote: RemoteRequests | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self._batch_depth = 0
        self._store = store
        self._send = send
        self._raise_error = raise_error
        self._clear_error = clear_error
        self._subscribe = subscribe
        self._unsubscribe = unsubscribe
        self.operational = False
        self.tpdos = _pdos_in(store, "tpdo", count)
        self.rpdos = _pdos_in(store, "rpdo", count)
        self._by_index: dict[int, _Pdo] = {}
        for pdo in self.tpdos + self.rpdos:
            self._by_index[pdo.comm_index] = pdo
            self._by_index[pdo.map_index] = pdo
        self._rpdo_by_cob: dict[int, _Pdo] = {}
        # (without a clock, no remote request is served: they need "now" for the inhibit)
        self._remote = remote if clock is not None else None
        self._clock = clock
        self._rtr_by_cob: dict[int, _Pdo] = {}
        self._tpdo_by_object: dict[tuple[int, int], list[_Pdo]] = {}
        #: The active event-driven TPDOs (types 254/255), which the timers and every
        #: application batch look at: kept with the configuration, not found each time.
        self._event_tpdos: tuple[_Pdo, ...] = ()
        #: Every TPDO in order, with whether it is one of those (process() keeps the order).
        self._timed_tpdos: tuple[tuple[_Pdo, bool], ...] = ()
        #: RPDOs refused by validation (limits, veto, ...).
        self.rpdo_refused = 0
        #: RPDOs with a wrong length.
        self.rpdo_length_errors = 0
        self.tpdo_sent = 0
        self._live_generation = -1
        self._change = _ChangeOfState(store)
        store.add_check(self._by_index, self._check_write)

    # -- configuration -------------------------------------------------------------------
    @property
    def parameter_indices(self) -> frozenset[int]:
        return frozenset(self._by_index)

    def forget_subscriptions(self) -> None:
        """The receiver dropped every subscription (device stopped)."""
        self._rpdo_by_cob = {}
        self._rtr_by_cob = {}

    def configure_all(self) -> None:
        for pdo in self.tpdos + self.rpdos:
            self._load(pdo)
        self._rebuild_indexes()

    def on_parameter_written(self, index: int) -> None:
        pdo = self._by_index.get(index)
        if pdo is None:
            return
        self._load(pdo)
        self._rebuild_indexes()
        if pdo.is_tpdo and self.operational:
            pdo.last_payload = None
            pdo.pending = pdo.event_driven
            pdo.rtr_pending = False
            pdo.sync_count = 0

    def _load(self, pdo: _Pdo) -> None:
        value = self._store.value
        cob = int(value(pdo.comm_index, 1))
        pdo.cob_id = cob & CAN_ID_MASK
        pdo.valid = not cob & COB_ID_INVALID
        pdo.rtr_allowed = pdo.is_tpdo and not cob & COB_ID_NO_RTR
        pdo.tx_type = int(value(pdo.comm_index, 2))
        if pdo.is_tpdo:
            pdo.inhibit = self._optional(pdo.comm_index, 3) * 100e-6
            pdo.event_timer = self._optional(pdo.comm_index, 5) / 1000.0
        mapped: list[Entry] = []
        for sub in range(1, int(value(pdo.map_index, 0)) + 1):
            index, subindex, _bits = decode_mapping(int(value(pdo.map_index, sub)))
            try:
                mapped.append(self._store.entry(index, subindex))
            except SdoAbort:
                logger.error("%s maps missing object 0x%04X:%02X", pdo.name, index, subindex)
                mapped = []
                break
        pdo.mapped = mapped
        pdo.differences = [self._differences_of(entry) for entry in mapped]
        pdo.live = any(self._store.is_live(e.index, e.subindex) for e in mapped)
        pdo.sync_buffer = None

    def _differences_of(self, entry: Entry) -> tuple[Entry, Entry, Entry] | None:
        """The CiA 443 difference objects of a mapped channel value, if it is one."""
        found = channel_of(entry.index, entry.subindex)
        if found is None or found[1] != "value":
            return None
        ch = found[0]
        try:
            return tuple(self._store.entry(*obj.key) for obj in (  # type: ignore[return-value]
                ch.value_difference, ch.negative_difference, ch.positive_difference))
        except SdoAbort:  # an EDS without them: any change counts
            return None

    def _refresh_live(self) -> None:
        """Which TPDOs map a live object, if that changed since the last look."""
        if self._live_generation != self._store.live_generation:
            self._live_generation = self._store.live_generation
            for pdo in self.tpdos:
                pdo.live = any(self._store.is_live(e.index, e.subindex) for e in pdo.mapped)

    def _optional(self, index: int, subindex: int) -> int:
        if (index, subindex) in self._store.dictionary:
            return int(self._store.value(index, subindex))
        return 0

    def _rebuild_indexes(self) -> None:
        wanted = {pdo.cob_id: pdo for pdo in self.rpdos if pdo.valid}
        for cob in set(self._rpdo_by_cob) - set(wanted):
            self._unsubscribe(cob)
        for cob in set(wanted) - set(self._rpdo_by_cob):
            self._subscribe(cob)
        self._rpdo_by_cob = wanted
        if self._remote is not None:
            rtr = {pdo.cob_id: pdo for pdo in self.tpdos if pdo.valid and pdo.rtr_allowed}
            for cob in set(self._rtr_by_cob) - set(rtr):
                self._remote.unsubscribe_remote(cob)
            for cob in set(rtr) - set(self._rtr_by_cob):
                self._remote.subscribe_remote(cob, self.on_remote_request)
            self._rtr_by_cob = rtr
        by_object: dict[tuple[int, int], list[_Pdo]] = {}
        for pdo in self.tpdos:
            for entry in pdo.mapped:
                by_object.setdefault((entry.index, entry.subindex), []).append(pdo)
        self._tpdo_by_object = by_object
        self._event_tpdos = tuple(p for p in self.tpdos if p.active and p.event_driven)
        self._timed_tpdos = tuple((p, p in self._event_tpdos) for p in self.tpdos)

    @property
    def rpdo_cob_ids(self) -> set[int]:
        return set(self._rpdo_by_cob)

    def sync_cob_id(self) -> int:
        """The CAN-ID the SYNC consumer listens on (0x1005)."""
        return int(self._store.value(Cia301.SYNC_COB_ID.index)) & CAN_ID_MASK

    def valid_cob_ids(self) -> set[int]:
        """The CAN-IDs of the valid PDOs, receive and transmit (from the dictionary: also
        right while the saved parameters are replayed, before the PDOs are configured)."""
        ids = set()
        for pdo in self.tpdos + self.rpdos:
            cob_id = int(self._store.value(pdo.comm_index, 1))
            if not cob_id & COB_ID_INVALID:
                ids.add(cob_id & CAN_ID_MASK)
        return ids

    # -- write checks --------------------------------------------------------------------
    def _check_write(self, entry: Entry, value: Value) -> int | None:
        pdo = self._by_index[entry.index]
        assert isinstance(value, int)
        valid = not int(self._store.value(pdo.comm_index, 1)) & COB_ID_INVALID
        if entry.index == pdo.comm_index:
            return self._check_comm(pdo, entry.subindex, value, valid)
        return self._check_mapping(pdo, entry.subindex, value, valid)

    def _check_comm(self, pdo: _Pdo, subindex: int, value: int, valid: bool) -> int | None:
        if subindex == 1:
            if value & COB_ID_EXTENDED or value & EXTENDED_ID_BITS:
                return AbortCode.INVALID_VALUE
            new_valid = not value & COB_ID_INVALID
            old_id = int(self._store.value(pdo.comm_index, 1)) & CAN_ID_MASK
            if valid and new_valid and value & CAN_ID_MASK != old_id:
                return AbortCode.INVALID_VALUE
            if new_valid and is_restricted_can_id(value & CAN_ID_MASK):
                return AbortCode.INVALID_VALUE
            if new_valid and value & CAN_ID_MASK == self.sync_cob_id():
                # One CAN-ID, one service: an RPDO there would be applied in the order the
                # handlers subscribed (history-dependent), a TPDO would look like a SYNC.
                return AbortCode.PARAMETER_INCOMPATIBLE
        elif subindex == 2:
            if not (value <= MAX_SYNC_TYPE or value in EVENT_TYPES):
                return AbortCode.INVALID_VALUE
        elif subindex == 3 and valid:
            return AbortCode.INVALID_VALUE
        return None

    def _check_mapping(self, pdo: _Pdo, subindex: int, value: int, valid: bool) -> int | None:
        if valid:
            return AbortCode.UNSUPPORTED_ACCESS
        if subindex == 0:
            bits = 0
            for sub in range(1, value + 1):
                mapping = int(self._store.value(pdo.map_index, sub))
                code = self._check_mapping_entry(pdo, mapping)
                if code is not None or mapping == 0:
                    return code or AbortCode.NOT_MAPPABLE
                bits += mapping & 0xFF
            if bits > MAX_PDO_BITS:
                return AbortCode.PDO_LENGTH_EXCEEDED
            return None
        if int(self._store.value(pdo.map_index, 0)) != 0:
            return AbortCode.UNSUPPORTED_ACCESS
        if value == 0:
            return None
        return self._check_mapping_entry(pdo, value)

    def _check_mapping_entry(self, pdo: _Pdo, mapping: int) -> int | None:
        if mapping == 0:
            return None
        index, subindex, bits = decode_mapping(mapping)
        if (index, subindex) not in self._store.dictionary:
            return AbortCode.NOT_MAPPABLE
        entry = self._store.entry(index, subindex)
        usable = entry.readable if pdo.is_tpdo else entry.writable
        if not entry.mappable or not usable or entry.size is None or bits != entry.bit_length:
            return AbortCode.NOT_MAPPABLE
        return None

    # -- NMT -----------------------------------------------------------------------------
    def set_operational(self, operational: bool) -> None:
        self.operational = operational
        for pdo in self.tpdos:
            pdo.last_payload = None
            pdo.last_tx = None
            pdo.sync_count = 0
            pdo.pending = operational and pdo.event_driven
            pdo.rtr_pending = False
        for pdo in self.rpdos:
            pdo.sync_buffer = None

    # -- TPDO ----------------------------------------------------------------------------
    def begin_batch(self) -> None:
        """Defer change-of-state transmissions until :meth:`end_batch` (nestable), so that a
        TPDO mapping several objects the application updates together is sent consistent."""
        self._batch_depth += 1

    def end_batch(self, now: float) -> None:
        """The end of an application update: the TPDOs with a written object, and those
        mapping live objects (their values are read, never written), compare and send."""
        self._batch_depth -= 1
        if self._batch_depth == 0 and self.operational:
            self._refresh_live()
            for pdo in self._event_tpdos:
                if pdo.pending or pdo.live:
                    pdo.pending = True
                    self._try_event_send(pdo, now)

    def on_value_changed(self, index: int, subindex: int, now: float) -> None:
        pdos = self._tpdo_by_object.get((index, subindex))
        if not pdos or not self.operational:
            return
        for pdo in pdos:
            if pdo.active and pdo.event_driven:
                pdo.pending = True
                if not self._batch_depth:
                    self._try_event_send(pdo, now)

    def on_sync(self, now: float) -> None:
        if not self.operational:
            return
        for rpdo in self.rpdos:
            if rpdo.sync_buffer is not None:
                data, rpdo.sync_buffer = rpdo.sync_buffer, None
                self._apply_rpdo(rpdo, data)
        for pdo in self.tpdos:
            if not pdo.active or pdo.event_driven:
                continue
            payload = self._payload(pdo)
            if pdo.tx_type == 0:
                if self._changed(pdo, payload):
                    self._transmit(pdo, payload, now)
            else:
                pdo.sync_count += 1
                if pdo.sync_count >= pdo.tx_type:
                    pdo.sync_count = 0
                    self._transmit(pdo, payload, now)

    def on_remote_request(self, can_id: int, dlc: int, timestamp: float) -> bool:
        """A remote frame on ``can_id``: whether it was taken (answered now or when the
        inhibit time ends); the dispatcher counts the others as ignored."""
        pdo = self._rtr_by_cob.get(can_id)
        if (pdo is None or self._clock is None or not self.operational or not pdo.active
                or not pdo.rtr_allowed or dlc not in (0, pdo.length)):
            return False
        now = self._clock()
        if self._inhibit_elapsed(pdo, now):
            self._transmit(pdo, self._payload(pdo), now)
        else:
            pdo.rtr_pending = True  # one answer when the inhibit time ends, however many
        return True

    def process(self, now: float) -> None:
        if not self.operational:
            return
        for pdo, event_driven in self._timed_tpdos:
            if pdo.rtr_pending and pdo.active and self._inhibit_elapsed(pdo, now):
                self._transmit(pdo, self._payload(pdo), now)
            if not event_driven:  # (active and event-driven: see _rebuild_indexes)
                continue
            if pdo.pending:
                self._try_event_send(pdo, now)
            last = pdo.last_tx
            if (
                pdo.event_timer > 0
                and last is not None
                and now - last >= pdo.event_timer - TIME_TOLERANCE
                and now - last >= pdo.inhibit - TIME_TOLERANCE
            ):
                self._transmit(pdo, self._payload(pdo), now)

    def _try_event_send(self, pdo: _Pdo, now: float) -> None:
        if not self._inhibit_elapsed(pdo, now):
            return
        pdo.pending = False
        payload = self._payload(pdo)
        if self._changed(pdo, payload):
            self._transmit(pdo, payload, now)

    def _changed(self, pdo: _Pdo, payload: bytes) -> bool:
        return self._change.worth_sending(pdo, payload)

    @staticmethod
    def _inhibit_elapsed(pdo: _Pdo, now: float) -> bool:
        return pdo.last_tx is None or now - pdo.last_tx >= pdo.inhibit - TIME_TOLERANCE

    def _payload(self, pdo: _Pdo) -> bytes:
        return self._store.payload(pdo.mapped)

    def _transmit(self, pdo: _Pdo, payload: bytes, now: float) -> None:
        pdo.last_tx = now
        pdo.last_payload = payload
        pdo.pending = False
        pdo.rtr_pending = False  # this frame answers a request waiting for the inhibit time
        self.tpdo_sent += 1
        self._send(pdo.cob_id, payload)

    # -- RPDO ----------------------------------------------------------------------------
    def on_rpdo(self, can_id: int, data: bytes, timestamp: float) -> None:
        pdo = self._rpdo_by_cob.get(can_id)
        if pdo is None or not self.operational:
            return
        length = pdo.length
        if len(data) != length:
            self.rpdo_length_errors += 1
            code = EmcyCode.PDO_LENGTH if len(data) < length else EmcyCode.PDO_LENGTH_EXCEEDED
            logger.warning("%s: %d bytes received, %d mapped", pdo.name, len(data), length)
            self._raise_error(code, ErrorRegister.COMMUNICATION, bytes([pdo.number, len(data)]))
            return
        self._clear_error(EmcyCode.PDO_LENGTH)
        self._clear_error(EmcyCode.PDO_LENGTH_EXCEEDED)
        if pdo.tx_type <= MAX_SYNC_TYPE:
            pdo.sync_buffer = bytes(data)
        else:
            self._apply_rpdo(pdo, bytes(data))

    def _apply_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        writes = []
        offset = 0
        for entry in pdo.mapped:
            size = entry.bit_length // 8
            writes.append((entry.index, entry.subindex, data[offset : offset + size]))
            offset += size
        try:
            self._store.download_many(writes, Origin.RPDO)
        except SdoAbort as exc:
            self.rpdo_refused += 1
            logger.warning("%s not applied: %s", pdo.name, exc)
