"""Store / restore parameters (CiA 301 objects 0x1010 and 0x1011).

Writing the signature "save" (0x65766173) to 0x1010 sub N copies the present values of the
group's parameters into the saved set; writing "load" (0x64616F6C) to 0x1011 sub N drops the
group's saved values, so the EDS defaults apply again from the next reset or power-on
(CiA 301: restored defaults become valid after reset). Any other value is refused with
0x08000020. Reading a sub-index gives 1: the device saves on command only.

Groups: sub 1 all parameters, sub 2 communication (0x1000-0x1FFF), sub 3 application
(0x2000-0x9FFF). A parameter is a writable entry that is not PDO-mappable (process data and
commands are never stored) and not one of the command-like objects in :data:`NOT_STORED`.
The saved set lives in memory and, when a path is given, in a JSON file.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from os import PathLike
from pathlib import Path

from sva.node.errors import AbortCode, SdoAbort
from sva.node.objects import ObjectStore
from sva.node.od import Entry, Value
from sva.profile import Cia301, Sva
from sva.profile.enums import RESTORE_SIGNATURE, STORE_SIGNATURE
from sva.profile.objects import APPLICATION_RANGE, COMMUNICATION_RANGE

logger = logging.getLogger(__name__)

#: Writable objects that are commands, not parameters: clearing the error history, the
#: store / restore commands themselves and the fault-injection record (0x2101, all subs).
NOT_STORED = frozenset({
    Cia301.ERROR_HISTORY, Cia301.STORE_PARAMETERS, Cia301.RESTORE_DEFAULTS, Sva.TEST_MODE.index
})
FILE_FORMAT = "sva-node-parameters"

_GROUPS: dict[int, tuple[range, ...]] = {
    1: (COMMUNICATION_RANGE, APPLICATION_RANGE),
    2: (COMMUNICATION_RANGE,),
    3: (APPLICATION_RANGE,),
}

Key = tuple[int, int]


def is_parameter(entry: Entry) -> bool:
    """Whether ``entry`` belongs to the saved parameter set."""
    return entry.writable and not entry.mappable and entry.index not in NOT_STORED


class ParameterStorage:
    """The saved parameter set and the handlers of 0x1010 / 0x1011."""

    def __init__(self, store: ObjectStore, path: str | PathLike[str] | None = None) -> None:
        self._store = store
        self.path = Path(path) if path is not None else None
        self._saved: dict[Key, bytes] = self._read_file() if self.path is not None else {}
        store.add_check((Cia301.STORE_PARAMETERS, Cia301.RESTORE_DEFAULTS), self._check)
        store.set_action(Cia301.STORE_PARAMETERS, self._save)
        store.set_action(Cia301.RESTORE_DEFAULTS, self._restore)

    @property
    def saved(self) -> Mapping[Key, bytes]:
        """The saved raw values, keyed by (index, sub-index)."""
        return dict(self._saved)

    def _check(self, entry: Entry, value: Value) -> int | None:
        if entry.subindex not in _GROUPS:
            return AbortCode.NO_SUBINDEX
        expected = (
            STORE_SIGNATURE if entry.index == Cia301.STORE_PARAMETERS else RESTORE_SIGNATURE
        )
        if value != expected:
            return AbortCode.DATA_NOT_STORED
        return None

    def _keys(self, subindex: int) -> list[Key]:
        ranges = _GROUPS[subindex]
        return [
            (entry.index, entry.subindex)
            for entry in self._store.dictionary.entries()
            if is_parameter(entry) and any(entry.index in r for r in ranges)
        ]

    def _save(self, entry: Entry, value: Value) -> None:
        updated = dict(self._saved)
        updated.update(self._store.snapshot(self._keys(entry.subindex)))
        self._write_file(updated)
        self._saved = updated
        logger.info("Saved parameter group %d (%d values)", entry.subindex, len(updated))

    def _restore(self, entry: Entry, value: Value) -> None:
        ranges = _GROUPS[entry.subindex]
        updated = {
            key: data for key, data in self._saved.items() if not any(key[0] in r for r in ranges)
        }
        self._write_file(updated)
        self._saved = updated
        logger.info("Restored defaults of parameter group %d (valid after reset)", entry.subindex)

    # -- file ------------------------------------------------------------------------------
    def _read_file(self) -> dict[Key, bytes]:
        assert self.path is not None
        if not self.path.exists():
            return {}
        try:
            document = json.loads(self.path.read_text(encoding="utf-8"))
            if document.get("format") != FILE_FORMAT:
                raise ValueError("not a parameter file")
            saved: dict[Key, bytes] = {}
            for text, hexdata in document["parameters"].items():
                index_text, sub_text = text.split(":")
                key = (int(index_text, 16), int(sub_text, 16))
                if key in self._store.dictionary and is_parameter(self._store.entry(*key)):
                    data = bytes.fromhex(hexdata)
                    problem = self._check_saved(key, data)
                    if problem is None:
                        saved[key] = data
                    else:
                        logger.warning("Ignoring saved value of %s: %s", text, problem)
                else:
                    logger.warning("Ignoring saved value of unknown parameter %s", text)
            return saved
        except (OSError, ValueError, KeyError, AttributeError) as exc:
            logger.error("Cannot read parameter file %s: %s", self.path, exc)
            return {}

    def _check_saved(self, key: Key, data: bytes) -> str | None:
        """Type, length and Low/High limits of a value read back from the file (a file can be
        edited or corrupted: what it holds is checked like a write)."""
        entry = self._store.entry(*key)
        try:
            value = entry.decode(data)
        except SdoAbort as exc:
            return f"abort 0x{exc.code:08X}"
        if isinstance(value, float) and not math.isfinite(value):
            return "not a finite number"
        code = entry.check_limits(value)
        return None if code is None else f"abort 0x{code:08X}"

    def _write_file(self, saved: Mapping[Key, bytes]) -> None:
        if self.path is None:
            return
        document = {
            "format": FILE_FORMAT,
            "version": 1,
            "parameters": {
                f"{i:04X}:{s:02X}": data.hex() for (i, s), data in sorted(saved.items())
            },
        }
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
            os.replace(tmp, self.path)
        except OSError as exc:
            raise SdoAbort(AbortCode.DATA_NOT_STORED, f"cannot write {self.path}: {exc}") from exc
