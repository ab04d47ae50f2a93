"""Store / restore parameters (CiA 301 objects 0x1010 and 0x1011).

Writing the signature "save" (0x65766173) to 0x1010 sub N copies the present values of the
group's parameters into the saved set; writing "load" (0x64616F6C) to 0x1011 sub N drops the
group's saved values, so the EDS defaults apply again from the next reset or power-on
(CiA 301: restored defaults become valid after reset). Any other value is refused with
0x08000020. Reading a sub-index of 0x1010 gives 1 ("saves on command") when the device has a
parameter file, 0 without one.

Groups: sub 1 all parameters, sub 2 communication (0x1000-0x1FFF), sub 3 application
(0x2000-0x9FFF). A parameter is a writable entry that is not PDO-mappable (process data and
commands are never stored) and not one of the command-like objects in :data:`NOT_STORED`.

The saved set lives in a JSON file. Without one a "save" is refused with 0x08000020: the
device must never acknowledge what would be gone after a restart. The file is written
atomically: a temporary file created exclusively (``O_EXCL``, ``O_NOFOLLOW``: never an existing
file or a symlink someone planted) in the target's directory with mode 0600, flushed and
fsynced, renamed over the target, then the directory fsynced. Temporary files a crash left
behind are removed at start-up. One parameter file belongs to one node process.

A file read back is trusted no more than the bus: it must be well-formed (format, version,
keys ``"IIII:SS"``, values hex text, no key twice, at most :data:`MAX_FILE_BYTES`) and every
value must pass the checks an SDO download of it would (existence, access, length, limits,
the protocol checks of the services, state-dependent PDO rules included, and the
application's veto). The values are
replayed in the order a master configures a PDO (invalidate the COB-ID, clear and fill the
mapping, set the mapping count, then the other parameters, the COB-ID last). If anything is
wrong the whole file is ignored, with one error line naming the key (and its line), and the
node starts on its defaults: half a PDO configuration is worse than none.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import secrets
from collections.abc import Iterator, Mapping
from os import PathLike
from pathlib import Path

from sva.node.errors import AbortCode, NodeError, SdoAbort
from sva.node.objects import ObjectStore, Origin
from sva.node.od import Entry, Value
from sva.profile import Cia301, Sva
from sva.profile.cob import COB_ID_INVALID
from sva.profile.enums import RESTORE_SIGNATURE, STORE_SIGNATURE
from sva.profile.objects import (
    ALL_INDICES,
    APPLICATION_RANGE,
    COMMUNICATION_RANGE,
    PDO_COUNT,
    pdo_communication,
    pdo_mapping,
)

logger = logging.getLogger(__name__)

#: Writable objects that are commands, not parameters: clearing the error history, the
#: store / restore commands themselves, the fault-injection record (0x2101, all subs) and
#: program control (0x1F51).
NOT_STORED = frozenset({
    Cia301.ERROR_HISTORY, Cia301.STORE_PARAMETERS, Cia301.RESTORE_DEFAULTS, Sva.TEST_MODE.index,
    Cia301.PROGRAM_CONTROL_ARRAY,  # program control (0x1F51): a command, see sva.node.program
})
FILE_FORMAT = "sva-node-parameters"
FILE_VERSION = 1
#: A parameter file is a few kB; anything much larger is not one.
MAX_FILE_BYTES = 1 << 20
#: Mode of the parameter file (and of its temporary file, created with it).
FILE_MODE = 0o600
#: Mode of a state directory the device creates for its parameter file.
DIRECTORY_MODE = 0o700
#: Environment variable naming the directory of svanode's default parameter files.
STATE_DIR_ENV = "SVA_STATE_DIR"
#: Attempts at a fresh temporary name before a save gives up.
TEMP_ATTEMPTS = 8

_GROUPS: dict[int, tuple[range, ...]] = {
    1: (COMMUNICATION_RANGE, APPLICATION_RANGE),
    2: (COMMUNICATION_RANGE,),
    3: (APPLICATION_RANGE,),
}
_KEY = re.compile(r"^([0-9A-Fa-f]{4}):([0-9A-Fa-f]{2})$")
_HEX = re.compile(r"^(?:[0-9A-Fa-f]{2})*$")

Key = tuple[int, int]


class ParameterFileError(NodeError):
    """A parameter file that cannot be used (the node starts on its defaults)."""


def is_parameter(entry: Entry) -> bool:
    """Whether ``entry`` belongs to the saved parameter set."""
    return entry.writable and not entry.mappable and entry.index not in NOT_STORED


def default_parameter_file(node_id: int, environ: Mapping[str, str] | None = None) -> Path:
    """svanode's parameter file when none is given: ``node-0xNN.json`` in ``$SVA_STATE_DIR``,
    else in ``$XDG_STATE_HOME/sva``, else in ``~/.local/state/sva`` (XDG base directories)."""
    env = os.environ if environ is None else environ
    name = f"node-0x{node_id:02X}.json"
    if env.get(STATE_DIR_ENV):
        return Path(env[STATE_DIR_ENV]) / name
    xdg = env.get("XDG_STATE_HOME", "")
    base = Path(xdg) if os.path.isabs(xdg) else Path.home() / ".local" / "state"
    return base / "sva" / name


def _temp_token() -> str:
    return secrets.token_hex(8)


class ParameterStorage:
    """The saved parameter set and the handlers of 0x1010 / 0x1011.

    Call :meth:`load` once every service registered its write checks with the store and the
    application veto is set: the replay runs them all.
    """

    def __init__(self, store: ObjectStore, path: str | PathLike[str] | None = None) -> None:
        self._store = store
        self.path = Path(path) if path is not None else None
        self._saved: dict[Key, bytes] = {}
        store.add_check((Cia301.STORE_PARAMETERS, Cia301.RESTORE_DEFAULTS), self._check)
        store.set_action(Cia301.STORE_PARAMETERS, self._save)
        store.set_action(Cia301.RESTORE_DEFAULTS, self._restore)
        store.set_read_hook(Cia301.STORE_PARAMETERS, self._read_store_capability)

    @property
    def saved(self) -> Mapping[Key, bytes]:
        """The saved raw values, keyed by (index, sub-index)."""
        return dict(self._saved)

    def _check(self, entry: Entry, value: Value) -> int | None:
        if entry.subindex not in _GROUPS:
            return AbortCode.NO_SUBINDEX
        storing = entry.index == Cia301.STORE_PARAMETERS
        if value != (STORE_SIGNATURE if storing else RESTORE_SIGNATURE):
            return AbortCode.DATA_NOT_STORED
        if storing and self.path is None:
            logger.warning("Save refused: the node has no parameter file")
            return AbortCode.DATA_NOT_STORED
        return None

    def _read_store_capability(self, entry: Entry) -> bytes | None:
        if entry.subindex == 0:
            return None
        return entry.encode(0 if self.path is None else 1)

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
        if self.path is not None:
            self._write_file(updated)
        self._saved = updated
        logger.info("Restored defaults of parameter group %d (valid after reset)", entry.subindex)

    # -- reading the file --------------------------------------------------------------------
    def load(self) -> None:
        """Read the parameter file and replay it on the store; on any error: defaults."""
        if self.path is None:
            return
        self._remove_stale_temps()
        try:
            text = self._read_text()
            saved = {} if text is None else self._parse(text)
            self._replay(saved, text or "")
        except ParameterFileError as exc:
            logger.error("Parameter file %s ignored, using the defaults: %s", self.path, exc)
            self._store.reload(ALL_INDICES)  # the replay may have stored part of it
            saved = {}
        self._saved = saved
        if saved:
            logger.info("Loaded %d saved parameters from %s", len(saved), self.path)

    def _read_text(self) -> str | None:
        assert self.path is not None
        try:
            with self.path.open("rb") as fp:
                raw = fp.read(MAX_FILE_BYTES + 1)
        except FileNotFoundError:
            return None  # nothing saved yet
        except OSError as exc:
            raise ParameterFileError(f"cannot read it: {exc}") from exc
        if len(raw) > MAX_FILE_BYTES:
            raise ParameterFileError(f"larger than {MAX_FILE_BYTES} bytes")
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ParameterFileError(f"not UTF-8 text: {exc}") from exc

    def _parse(self, text: str) -> dict[Key, bytes]:
        try:
            document = json.loads(text, object_pairs_hook=_unique_keys)
        except json.JSONDecodeError as exc:
            raise ParameterFileError(f"not JSON: {exc.msg} (line {exc.lineno})") from exc
        except RecursionError as exc:
            raise ParameterFileError("not a parameter file: nested too deeply") from exc
        except _DuplicateKey as exc:
            raise ParameterFileError(_where(text, exc.key, "appears twice")) from exc
        except ValueError as exc:  # e.g. an integer beyond Python's digit limit
            raise ParameterFileError(f"not a parameter file: {exc}") from exc
        if not isinstance(document, dict) or document.get("format") != FILE_FORMAT:
            raise ParameterFileError(f'not a parameter file (no "format": "{FILE_FORMAT}")')
        if document.get("version") != FILE_VERSION:
            raise ParameterFileError(f"version {document.get('version')!r}, not {FILE_VERSION}")
        parameters = document.get("parameters")
        if not isinstance(parameters, dict):
            raise ParameterFileError('"parameters" is not an object')
        saved: dict[Key, bytes] = {}
        for text_key, hexdata in parameters.items():
            key, problem = self._parse_entry(text_key, hexdata)
            if problem is not None:
                raise ParameterFileError(_where(text, text_key, problem))
            assert key is not None and isinstance(hexdata, str)
            saved[key] = bytes.fromhex(hexdata)
        return saved

    def _parse_entry(self, text_key: str, hexdata: object) -> tuple[Key | None, str | None]:
        match = _KEY.match(text_key)
        if match is None:
            return None, 'not an "index:subindex" key'
        key = (int(match.group(1), 16), int(match.group(2), 16))
        if not isinstance(hexdata, str) or not _HEX.match(hexdata):
            return None, f"value {_short(hexdata)} is not hex text"
        if key not in self._store.dictionary:
            return None, "no such object"
        if not is_parameter(self._store.entry(*key)):
            return None, "not a stored parameter"
        return key, None

    def _replay(self, saved: Mapping[Key, bytes], text: str) -> None:
        """Write every saved value through the store's checks, as a master would."""
        for key, data in saved.items():  # lengths first: the replay order decodes values
            try:
                self._store.entry(*key).decode(data)
            except SdoAbort as exc:
                raise ParameterFileError(_where(text, _key_text(key), str(exc))) from exc
        for key, data in _replay_order(self._store, saved):
            try:
                entry, value = self._store.validate(*key, data, Origin.DEVICE, veto=True)
            except SdoAbort as exc:
                raise ParameterFileError(_where(text, _key_text(key), str(exc))) from exc
            self._store.commit(entry, value, Origin.DEVICE)

    # -- writing the file ---------------------------------------------------------------------
    def _write_file(self, saved: Mapping[Key, bytes]) -> None:
        if self.path is None:
            raise SdoAbort(AbortCode.DATA_NOT_STORED, "no parameter file")
        document = {
            "format": FILE_FORMAT,
            "version": FILE_VERSION,
            "parameters": {_key_text(key): data.hex() for key, data in sorted(saved.items())},
        }
        try:
            _write_atomically(self.path, json.dumps(document, indent=2) + "\n")
        except OSError as exc:
            raise SdoAbort(AbortCode.DATA_NOT_STORED, f"cannot write {self.path}: {exc}") from exc

    def _remove_stale_temps(self) -> None:
        assert self.path is not None
        for stale in _temp_candidates(self.path):
            try:
                stale.unlink()  # a symlink is removed, not followed
            except FileNotFoundError:
                continue
            except OSError as exc:
                logger.warning("Cannot remove stale temporary file %s: %s", stale, exc)
                continue
            logger.warning("Removed stale temporary file %s", stale)


def _replay_order(store: ObjectStore, saved: Mapping[Key, bytes]) -> Iterator[tuple[Key, bytes]]:
    """The saved values in an order that passes the state-dependent PDO checks when (and only
    when) the configuration they describe is one a master could have written."""
    pdos = [
        (pdo_communication(kind, n), pdo_mapping(kind, n))
        for kind in ("rpdo", "tpdo")
        for n in range(1, PDO_COUNT + 1)
    ]
    pdo_indices = {index for pair in pdos for index in pair}
    for key in sorted(saved):
        if key[0] not in pdo_indices:
            yield key, saved[key]
    for comm, mapping in pdos:
        keys = sorted(key for key in saved if key[0] in (comm, mapping))
        if not keys:
            continue
        cob_key, count_key = (comm, 1), (mapping, 0)
        cob_entry = store.entry(*cob_key)
        cob = saved.get(cob_key, store.raw(*cob_key))
        yield cob_key, cob_entry.encode(int(cob_entry.decode(cob)) | COB_ID_INVALID)
        map_keys = [key for key in keys if key[0] == mapping and key != count_key]
        if map_keys or count_key in saved:
            yield count_key, store.entry(*count_key).encode(0)
            yield from ((key, saved[key]) for key in map_keys)
            yield count_key, saved.get(count_key, store.raw(*count_key))
        yield from ((key, saved[key]) for key in keys if key[0] == comm and key != cob_key)
        yield cob_key, cob


class _DuplicateKey(ValueError):
    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.key = key


def _unique_keys(pairs: list[tuple[str, object]]) -> dict[str, object]:
    document: dict[str, object] = {}
    for key, value in pairs:
        if key in document:
            raise _DuplicateKey(key)
        document[key] = value
    return document


def _key_text(key: Key) -> str:
    return f"{key[0]:04X}:{key[1]:02X}"


def _short(value: object) -> str:
    text = json.dumps(value) if not isinstance(value, str) else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _where(text: str, key: str, problem: str) -> str:
    """``"key" (line n): problem``, the line of the key's first mention if found."""
    needle = json.dumps(key)
    position = text.find(needle)
    if position < 0:
        position = text.lower().find(needle.lower())  # the file may spell hex in lower case
    line = f" (line {text.count(chr(10), 0, position) + 1})" if position >= 0 else ""
    return f"{needle}{line}: {problem}"


def _temp_candidates(path: Path) -> list[Path]:
    """Temporary files of ``path``: ours (``.name.<token>.tmp``) and the old fixed name."""
    prefix, legacy = f".{path.name}.", f"{path.name}.tmp"
    try:
        names = os.listdir(path.parent)
    except OSError:
        return []
    return [
        path.parent / name
        for name in names
        if name == legacy or (name.startswith(prefix) and name.endswith(".tmp"))
    ]


def _write_atomically(path: Path, text: str) -> None:
    """Replace ``path`` with ``text``: exclusive temporary file beside it, fsync, rename,
    fsync of the directory. Raises OSError (nothing replaced if the rename did not happen)."""
    directory = path.parent
    directory.mkdir(parents=True, exist_ok=True, mode=DIRECTORY_MODE)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    flags |= getattr(os, "O_CLOEXEC", 0)
    for _attempt in range(TEMP_ATTEMPTS):
        tmp = directory / f".{path.name}.{_temp_token()}.tmp"
        try:
            fd = os.open(tmp, flags, FILE_MODE)
        except FileExistsError:
            logger.warning("Temporary name %s exists: not touching it, trying another", tmp)
            continue
        break
    else:
        raise FileExistsError(f"no free temporary name beside {path}")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fp:
            fp.write(text)
            fp.flush()
            os.fsync(fp.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    directory_fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(directory_fd)  # the rename itself survives a power cut
    finally:
        os.close(directory_fd)
