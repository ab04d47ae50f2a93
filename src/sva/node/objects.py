"""Object store: the values of the object dictionary and the write pipeline.

Every remote write (SDO download, RPDO) goes through :meth:`ObjectStore.download`, which
checks, in CiA 301 order: object exists (0x06020000), sub-index exists (0x06090011), access
(0x06010002), length (0x06070012 too long / 0x06070013 too short), LowLimit/HighLimit
(0x06090032 / 0x06090031), the checks registered by the protocol services for their objects,
then the application veto (typically 0x08000022). Only when every check passed is the value
stored; on any refusal nothing changes.

The store is not locked itself: the device calls it with its lock held.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterable, Mapping
from enum import Enum

from sva.node.errors import AbortCode, NodeError, SdoAbort
from sva.node.od import DeviceDictionary, Entry, Value
from sva.profile.objects import ALL_INDICES

logger = logging.getLogger(__name__)


class Origin(Enum):
    """Who changed an object."""

    SDO = "sdo"
    RPDO = "rpdo"
    APPLICATION = "application"
    DEVICE = "device"  # the protocol stack itself (EMCY, NMT reset, ...)

    @property
    def remote(self) -> bool:
        return self in (Origin.SDO, Origin.RPDO)


#: Protocol check for a remote write: return an abort code to refuse, ``None`` to accept.
WriteCheck = Callable[[Entry, Value], "int | None"]
#: Replaces storing for an object (e.g. 0x1010 "save"): may raise :class:`SdoAbort`.
WriteAction = Callable[[Entry, Value], None]
#: Application veto: ``(index, subindex, value) -> abort code or None``.
WriteVeto = Callable[[int, int, Value], "int | None"]
#: Called after a value was stored: ``(index, subindex, value, origin)``.
WriteObserver = Callable[[int, int, Value, Origin], None]
#: Read override: return raw data, ``None`` for the stored value, or raise SdoAbort.
ReadHook = Callable[[Entry], "bytes | None"]
#: A live value's source: called on every read of the object.
LiveReader = Callable[[], Value]


class ObjectStore:
    """Raw values of every entry of a :class:`DeviceDictionary`."""

    def __init__(self, dictionary: DeviceDictionary) -> None:
        self.dictionary = dictionary
        self._data: dict[tuple[int, int], bytes] = {}
        self._checks: dict[int, list[WriteCheck]] = {}
        self._actions: dict[int, WriteAction] = {}
        self._read_hooks: dict[int, ReadHook] = {}
        # Objects whose value is the application's present one, taken when read (SDO upload,
        # TPDO payload, get_value) instead of written into the store every period.
        self._live: dict[tuple[int, int], LiveReader] = {}
        #: Counts the changes of which objects are live (users that cache it compare).
        self.live_generation = 0
        self._observers: list[WriteObserver] = []
        self._veto: WriteVeto | None = None
        #: Decoded values of a multi-object write while it is being checked and committed.
        self.pending: dict[tuple[int, int], Value] = {}
        self._batch_observers: list[Callable[[list[tuple[int, int, Value]], Origin], None]] = []
        #: Number of observers that raised (the write itself stood).
        self.observer_errors = 0
        #: Counts the stores of values (any write or reload): a cache of stored values read
        #: every period (TPDO difference objects, channel limits) is good while it stands.
        self.generation = 0
        self.reload(ALL_INDICES)

    def add_batch_observer(
        self, observer: Callable[[list[tuple[int, int, Value]], Origin], None]
    ) -> None:
        """Called once after a multi-object remote write (RPDO) was stored completely."""
        self._batch_observers.append(observer)

    # -- configuration -------------------------------------------------------------------
    def add_check(self, indices: Iterable[int], check: WriteCheck) -> None:
        for index in indices:
            self._checks.setdefault(index, []).append(check)

    def set_action(self, index: int, action: WriteAction) -> None:
        self._actions[index] = action

    def set_read_hook(self, index: int, hook: ReadHook) -> None:
        self._read_hooks[index] = hook

    def set_live(self, index: int, subindex: int, reader: LiveReader | None) -> None:
        """Serve the object's value from ``reader()`` on every read (None: the stored value
        again). For read-only process values the application would otherwise write into the
        store every period whether anyone reads them or not. A local :meth:`set` of a live
        object still stores and notifies, but reads keep coming from the reader."""
        try:
            entry = self.dictionary.entry(index, subindex)
        except SdoAbort as exc:
            raise NodeError(f"no object 0x{index:04X}:{subindex:02X}") from exc
        if reader is None:
            self._live.pop((index, subindex), None)
        elif entry.writable:
            # a remote write would be stored and then never read back
            raise NodeError(f"{entry.name} is writable: it cannot be served live")
        else:
            self._live[(index, subindex)] = reader
        self.live_generation += 1

    def is_live(self, index: int, subindex: int) -> bool:
        return (index, subindex) in self._live

    def add_observer(self, observer: WriteObserver) -> None:
        self._observers.append(observer)

    def remove_observer(self, observer: WriteObserver) -> None:
        if observer in self._observers:
            self._observers.remove(observer)

    def set_veto(self, veto: WriteVeto | None) -> None:
        self._veto = veto

    # -- reading -------------------------------------------------------------------------
    def entry(self, index: int, subindex: int = 0) -> Entry:
        return self.dictionary.entry(index, subindex)

    def raw(self, index: int, subindex: int = 0) -> bytes:
        """Present raw data: the live value if the object is live, else the stored one (no
        access check, no read hook)."""
        entry = self.dictionary.entry(index, subindex)
        reader = self._live.get((index, subindex))
        if reader is not None:
            return entry.encode(reader())
        return self._data[(index, subindex)]

    def payload(self, entries: Iterable[Entry]) -> bytes:
        """The raw data of ``entries`` one after the other (a TPDO's payload): :meth:`raw` of
        each, in one pass."""
        live, data = self._live, self._data
        parts = []
        for entry in entries:
            key = (entry.index, entry.subindex)
            reader = live.get(key)
            parts.append(entry.encode(reader()) if reader is not None else data[key])
        return b"".join(parts)

    def value(self, index: int, subindex: int = 0) -> Value:
        """Present value, decoded (a live value goes through its encoding, as if stored)."""
        entry = self.dictionary.entry(index, subindex)
        reader = self._live.get((index, subindex))
        if reader is not None:
            return entry.decode(entry.encode(reader()))
        return entry.decode(self._data[(index, subindex)])

    def upload(self, index: int, subindex: int) -> bytes:
        """Raw data for an SDO upload: checks existence and read access (0x06010001)."""
        entry = self.dictionary.entry(index, subindex)
        if not entry.readable:
            raise SdoAbort(AbortCode.READ_WRITE_ONLY, entry.name)
        hook = self._read_hooks.get(index)
        if hook is not None:
            data = hook(entry)
            if data is not None:
                return data
        return self.raw(index, subindex)

    # -- writing -------------------------------------------------------------------------
    def validate(
        self, index: int, subindex: int, data: bytes, origin: Origin, *, veto: bool | None = None
    ) -> tuple[Entry, Value]:
        """Run every check of a remote write; return the decoded value or raise SdoAbort.

        ``veto``: whether the application veto runs too (default: for a remote ``origin``);
        the replay of the saved parameters asks for it, being trusted no more than the bus.
        """
        entry = self.dictionary.entry(index, subindex)
        if not entry.writable:
            raise SdoAbort(AbortCode.WRITE_READ_ONLY, entry.name)
        value = entry.decode(bytes(data))
        code = entry.check_limits(value)
        if code is not None:
            raise SdoAbort(code, f"{entry.name} = {value!r}")
        for check in self._checks.get(index, ()):
            code = check(entry, value)
            if code is not None:
                raise SdoAbort(code, f"{entry.name} = {value!r}")
        if veto is None:
            veto = origin.remote
        if self._veto is not None and veto:
            code = self._veto(index, subindex, value)
            if code is not None:
                raise SdoAbort(code, f"{entry.name} = {value!r} vetoed by the application")
        return entry, value

    def download(self, index: int, subindex: int, data: bytes, origin: Origin) -> Value:
        """A remote write: validate, then store (or run the object's action)."""
        entry, value = self.validate(index, subindex, data, origin)
        self.commit(entry, value, origin)
        return value

    def download_many(
        self, writes: Iterable[tuple[int, int, bytes]], origin: Origin
    ) -> list[tuple[Entry, Value]]:
        """All-or-nothing remote write of several objects (an RPDO).

        While it runs, :attr:`pending` holds the decoded values of the whole write, so that a
        veto can judge one object with the values the same frame brings for the others.
        """
        writes = list(writes)
        pending: dict[tuple[int, int], Value] = {}
        for index, sub, data in writes:
            with contextlib.suppress(SdoAbort):  # validate() reports it
                pending[(index, sub)] = self.dictionary.entry(index, sub).decode(bytes(data))
        self.pending = pending
        try:
            validated = [self.validate(index, sub, data, origin) for index, sub, data in writes]
            for entry, value in validated:
                self.commit(entry, value, origin)
        finally:
            self.pending = {}
        for observer in list(self._batch_observers):
            try:
                observer([(e.index, e.subindex, v) for e, v in validated], origin)
            except Exception:
                logger.exception("Batch write observer failed")
        return validated

    def commit(self, entry: Entry, value: Value, origin: Origin) -> None:
        action = self._actions.get(entry.index)
        if action is not None and origin.remote:
            action(entry, value)
            return
        self._data[(entry.index, entry.subindex)] = entry.encode(value)
        self.generation += 1
        self._notify(entry.index, entry.subindex, value, origin)

    def set(
        self, index: int, subindex: int, value: Value, origin: Origin = Origin.APPLICATION
    ) -> None:
        """Local write (application or stack): no access, limit or veto check."""
        try:
            entry = self.dictionary.entry(index, subindex)
        except SdoAbort as exc:
            raise NodeError(f"no object 0x{index:04X}:{subindex:02X}") from exc
        data = entry.encode(value)
        key = (index, subindex)
        self._data[key] = data
        self.generation += 1
        self._notify(index, subindex, entry.decode(data), origin)

    def set_raw(self, index: int, subindex: int, data: bytes) -> None:
        """Store raw data without notification (used by reloads)."""
        entry = self.dictionary.entry(index, subindex)
        entry.decode(data)  # length check
        self._data[(index, subindex)] = bytes(data)
        self.generation += 1

    def reload(self, indices: range, saved: Mapping[tuple[int, int], bytes] | None = None) -> None:
        """Set every entry in ``indices`` to its saved value, else to its default."""
        saved = saved or {}
        self.generation += 1
        for entry in self.dictionary.entries_in(indices):
            key = (entry.index, entry.subindex)
            data = saved.get(key)
            if data is not None:
                try:
                    entry.decode(data)
                except SdoAbort:
                    logger.warning("Ignoring saved value of %s: wrong length", entry.name)
                    data = None
            self._data[key] = data if data is not None else entry.default_bytes()

    def snapshot(self, keys: Iterable[tuple[int, int]]) -> dict[tuple[int, int], bytes]:
        return {key: self.raw(*key) for key in keys if key in self._data}

    def _notify(self, index: int, subindex: int, value: Value, origin: Origin) -> None:
        for observer in list(self._observers):
            try:
                observer(index, subindex, value, origin)
            except Exception:
                self.observer_errors += 1
                logger.exception("Write observer failed for 0x%04X:%02X", index, subindex)
