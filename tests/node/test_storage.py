"""Issue 7, items 5-7: no save without a parameter file, a parameter file is checked like the
bus, and it is written atomically without following what someone planted beside it."""

from __future__ import annotations

import json
import logging
import os
import stat
import struct
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

import sva.node.storage as storage
from sva.cli.svanode import build_parser, parameter_file
from sva.node.device import CanopenDevice
from sva.node.storage import default_parameter_file

from .conftest import EDS, NODE_ID, Rig, make_rig

SAVE, LOAD = 0x65766173, 0x64616F6C
DATA_NOT_STORED = 0x08000020


def u16(v: int) -> bytes:
    return struct.pack("<H", v)


def all_raw(device: CanopenDevice) -> dict[tuple[int, int], bytes]:
    return {(e.index, e.subindex): device._store.raw(e.index, e.subindex)
            for e in device.dictionary.entries()}


def write_document(path: Path, parameters: object, **fields: object) -> None:
    document = {"format": "sva-node-parameters", "version": 1, "parameters": parameters}
    document.update(fields)
    path.write_text(json.dumps(document, indent=2))


# -- item 5: no acknowledged save that is not stored ------------------------------------------
def test_save_without_a_parameter_file_is_refused(rig: Rig) -> None:
    assert rig.download(0x1017, 0, u16(300)) is None
    before = all_raw(rig.device)
    for sub in (1, 2, 3):
        assert rig.upload(0x1010, sub) == struct.pack("<L", 0)  # bit 0: does not save
        assert rig.write_u32(0x1010, sub, SAVE) == DATA_NOT_STORED
    assert rig.device._storage.saved == {}
    assert rig.write_u32(0x1011, 1, LOAD) is None  # defaults after reset: true without a file
    assert all_raw(rig.device) == before


def test_save_with_a_parameter_file_is_acknowledged_and_stored(saving_rig: Rig,
                                                               tmp_path: Path) -> None:
    rig = saving_rig
    assert rig.upload(0x1010, 1) == struct.pack("<L", 1)
    assert rig.download(0x1017, 0, u16(300)) is None
    assert rig.write_u32(0x1010, 2, SAVE) is None
    saved = json.loads((tmp_path / "params.json").read_text())["parameters"]
    assert saved["1017:00"] == u16(300).hex()


def test_svanode_default_parameter_file_is_per_node(monkeypatch: pytest.MonkeyPatch,
                                                    tmp_path: Path) -> None:
    monkeypatch.setenv("HOME", str(tmp_path / "home"))  # never the real home
    monkeypatch.delenv("XDG_STATE_HOME", raising=False)
    monkeypatch.setenv("SVA_STATE_DIR", str(tmp_path / "state"))
    parser = build_parser()
    assert parameter_file(parser.parse_args(["--node-id", "0x21"])) == \
        tmp_path / "state" / "node-0x21.json"
    assert parameter_file(parser.parse_args(["--params", "none"])) is None
    assert parameter_file(parser.parse_args(["--params", "NONE"])) is None
    assert parameter_file(parser.parse_args(["--params", "p.json"])) == Path("p.json")
    assert parameter_file(parser.parse_args(["--parameter-file", "q.json"])) == Path("q.json")
    env = {"XDG_STATE_HOME": str(tmp_path / "xdg")}
    assert default_parameter_file(5, env) == tmp_path / "xdg" / "sva" / "node-0x05.json"
    # XDG: a relative XDG_STATE_HOME is invalid and ignored
    home = tmp_path / "home" / ".local" / "state" / "sva" / "node-0x05.json"
    assert default_parameter_file(5, {"XDG_STATE_HOME": "rel"}) == home
    assert default_parameter_file(5, {}) == home


def test_a_save_creates_the_state_directory(bus_factory: Callable[[], can.BusABC],
                                            tmp_path: Path) -> None:
    path = tmp_path / "state" / "sva" / "node-0x05.json"
    rigs = make_rig(bus_factory, parameter_file=path)
    rig = next(rigs)
    assert not path.parent.exists()  # nothing is written before a save
    assert rig.write_u32(0x1010, 1, SAVE) is None
    assert path.is_file()
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700 & ~_umask()
    for _ in rigs:
        pass


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# -- item 6: a parameter file is checked like the bus -----------------------------------------
def _cob(value: int) -> str:
    return struct.pack("<L", value).hex()


BAD_FILES = [
    pytest.param({"2301:02": 1234}, "2301:02", id="int where hex text is expected"),
    pytest.param({"2301:02": ["d2", "04"]}, "2301:02", id="list value"),
    pytest.param({"2301:02": None}, "2301:02", id="null value"),
    pytest.param({"2301:02": "zz000000"}, "2301:02", id="not hex"),
    pytest.param({"2301:02": "d2040"}, "2301:02", id="odd number of digits"),
    pytest.param({"2301:02": "d204"}, "2301:02", id="wrong length"),
    pytest.param({"2301": "d2040000"}, "2301", id="key without sub-index"),
    pytest.param({"3000:00": "01"}, "3000:00", id="no such object"),
    pytest.param({"1000:00": "bb010000"}, "1000:00", id="read-only object"),
    pytest.param({"2000:00": "01"}, "2000:00", id="a command, not a parameter"),
    pytest.param({"2300:01": "0000"}, "2300:01", id="below LowLimit"),
    pytest.param({"6103:05": struct.pack("<f", float("nan")).hex()}, "6103:05",
                 id="NaN channel limit"),
    pytest.param({"1005:00": _cob(0x7E5)}, "1005:00", id="SYNC on the LSS CAN-ID"),
    pytest.param({"1800:01": "00000000"}, "1800:01", id="TPDO1 on the NMT CAN-ID"),
    pytest.param({"1400:01": _cob(0x605)}, "1400:01", id="RPDO1 on the SDO CAN-ID"),
    pytest.param({"1800:01": _cob(0x20000185)}, "1800:01", id="29-bit TPDO"),
    pytest.param({"1800:02": "fc"}, "1800:02", id="RTR-only transmission type"),
    pytest.param({"1A00:00": "01", "1A00:01": _cob(0x10170010)}, "1A00:01",
                 id="TPDO1 maps a non-mappable object"),
    pytest.param({"1A00:00": "09"}, "1A00:00", id="mapping count above the entries"),
    pytest.param({"2500:01": f"{NODE_ID:02x}", "2500:02": "e803"}, "2500:01",
                 id="the node as its own master"),
]


@pytest.mark.parametrize(("parameters", "key"), BAD_FILES)
def test_a_bad_parameter_file_gives_one_error_and_the_defaults(
    bus_factory: Callable[[], can.BusABC], tmp_path: Path, caplog: pytest.LogCaptureFixture,
    parameters: dict[str, object], key: str,
) -> None:
    defaults = all_raw(CanopenDevice(bus_factory(), NODE_ID, EDS))
    path = tmp_path / "params.json"
    # a valid value in the same file: a bad file is ignored as a whole
    write_document(path, {"2301:02": struct.pack("<L", 1234).hex(), **parameters})
    with caplog.at_level(logging.WARNING, logger="sva.node"):
        device = CanopenDevice(bus_factory(), NODE_ID, EDS, parameter_file=path)
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1, errors
    assert f'"{key}"' in errors[0] and "(line " in errors[0] and str(path) in errors[0]
    assert all_raw(device) == defaults
    assert device._storage.saved == {}


@pytest.mark.parametrize("text", [
    pytest.param("[" * 100_000, id="deeply nested brackets"),
    pytest.param("{" * 50_000, id="deeply nested braces"),
    pytest.param('{"format": "sva-node-parameters", "version": 1, "parameters": []}',
                 id="parameters is a list"),
    pytest.param('["sva-node-parameters"]', id="a list"),
    pytest.param('{"format": "sva-node-parameters", "version": 2, "parameters": {}}',
                 id="another version"),
    pytest.param('{"format": "sva-node-parameters", "version": ' + "9" * 5000 + "}",
                 id="an integer beyond the digit limit"),
    pytest.param('{"format": "sva-node-parameters", "version": 1, "parameters": '
                 '{"2301:02": "d2040000", "2301:02": "d2040000"}}', id="a key twice"),
    pytest.param("not json", id="not JSON"),
    pytest.param(" " * (storage.MAX_FILE_BYTES + 1), id="too large"),
])
def test_a_malformed_parameter_file_gives_one_error_and_the_defaults(
    bus_factory: Callable[[], can.BusABC], tmp_path: Path, caplog: pytest.LogCaptureFixture,
    text: str,
) -> None:
    defaults = all_raw(CanopenDevice(bus_factory(), NODE_ID, EDS))
    path = tmp_path / "params.json"
    path.write_text(text)
    with caplog.at_level(logging.WARNING, logger="sva.node"):
        device = CanopenDevice(bus_factory(), NODE_ID, EDS, parameter_file=path)
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and str(path) in errors[0], errors
    assert len(errors[0]) < 300  # one line, not a dump of the file
    assert all_raw(device) == defaults


def test_the_application_veto_judges_the_saved_values(
    bus_factory: Callable[[], can.BusABC], tmp_path: Path, caplog: pytest.LogCaptureFixture,
) -> None:
    """A value the application refuses over SDO is refused in the file too (all of it)."""
    path = tmp_path / "params.json"
    refused = 0x2301, 2, 4321
    vetoed: list[tuple[int, int, object]] = []

    def veto(index: int, subindex: int, value: object) -> int | None:
        vetoed.append((index, subindex, value))
        return 0x08000022 if (index, subindex, value) == refused else None

    write_document(path, {"2300:01": u16(1500).hex(), "2301:02": struct.pack("<L", 4321).hex()})
    with caplog.at_level(logging.WARNING, logger="sva.node"):
        device = CanopenDevice(bus_factory(), NODE_ID, EDS, parameter_file=path,
                               write_veto=veto)
    errors = [r.getMessage() for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and '"2301:02"' in errors[0] and "0x08000022" in errors[0], errors
    assert vetoed == [(0x2300, 1, 1500), refused]  # in the replay order, as SDO writes
    assert device._storage.saved == {}
    assert device.get_value(0x2300, 1) == device.entry(0x2300, 1).decode(
        device.entry(0x2300, 1).default_bytes())  # the valid value went back to its default
    # The same veto accepting it: the file loads.
    vetoed.clear()
    refused = 0, 0, 0
    device = CanopenDevice(bus_factory(), NODE_ID, EDS, parameter_file=path, write_veto=veto)
    assert device.get_value(0x2301, 2) == 4321 and device.is_saved(0x2301, 2)
    assert len(vetoed) == 2


def test_a_file_with_invalid_utf8_is_ignored(bus_factory: Callable[[], can.BusABC],
                                             tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    path.write_bytes(b'{"format": "\xff"}')
    device = CanopenDevice(bus_factory(), NODE_ID, EDS, parameter_file=path)
    assert device._storage.saved == {}


def test_a_pdo_configuration_survives_the_replay(bus_factory: Callable[[], can.BusABC],
                                                 tmp_path: Path) -> None:
    """A configuration a master wrote (state-dependent rules included) loads as it was."""
    path = tmp_path / "params.json"
    rigs = make_rig(bus_factory, parameter_file=path)
    rig = next(rigs)
    writes = [(0x1800, 1, 0x80000000 | 0x1A5), (0x1A00, 0, 0), (0x1A00, 1, 0x61030120),
              (0x1A00, 2, 0x20020008), (0x1A00, 0, 2), (0x1800, 2, 1), (0x1800, 3, 50),
              (0x1800, 1, 0x1A5), (0x1005, 0, 0x081)]
    for index, sub, value in writes:
        size = rig.device.entry(index, sub).size
        assert size is not None
        assert rig.download(index, sub, value.to_bytes(size, "little")) is None, (index, sub)
    assert rig.write_u32(0x1010, 1, SAVE) is None
    configured = all_raw(rig.device)
    for _ in rigs:
        pass
    again = CanopenDevice(bus_factory(), NODE_ID, EDS, parameter_file=path)
    restored = all_raw(again)
    keys = [(i, s) for i, s, _ in writes]
    assert {k: restored[k] for k in keys} == {k: configured[k] for k in keys}
    assert again.get_value(0x1800, 1) == 0x1A5
    assert again.is_saved(0x1A00, 1)


# -- item 7: the file is written atomically, never through a planted link ---------------------
def _saving(bus_factory: Callable[[], can.BusABC], path: Path) -> Iterator[Rig]:
    return make_rig(bus_factory, parameter_file=path)


def test_a_symlink_at_the_old_temp_name_is_not_written_through(
    bus_factory: Callable[[], can.BusABC], tmp_path: Path
) -> None:
    victim = tmp_path / "victim"
    victim.write_text("precious")
    path = tmp_path / "params.json"
    legacy = tmp_path / "params.json.tmp"
    legacy.symlink_to(victim)
    rigs = _saving(bus_factory, path)
    rig = next(rigs)
    assert not legacy.is_symlink()  # a stale temp: removed at start-up, not followed
    assert rig.write_u32(0x1010, 1, SAVE) is None
    assert victim.read_text() == "precious"
    assert path.is_file() and not path.is_symlink()
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert json.loads(path.read_text())["format"] == "sva-node-parameters"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.json", "victim"]
    for _ in rigs:
        pass


def test_a_symlink_at_the_next_temp_name_is_left_alone(
    bus_factory: Callable[[], can.BusABC], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    victim = tmp_path / "victim"
    victim.write_text("precious")
    path = tmp_path / "params.json"
    planted = tmp_path / ".params.json.guessed.tmp"
    rigs = _saving(bus_factory, path)
    rig = next(rigs)
    planted.symlink_to(victim)  # planted after start-up, at the name the save will draw
    tokens = iter(["guessed", "fresh"])
    monkeypatch.setattr(storage, "_temp_token", lambda: next(tokens))
    assert rig.write_u32(0x1010, 1, SAVE) is None
    assert victim.read_text() == "precious"
    assert planted.is_symlink()  # not followed, not removed
    assert json.loads(path.read_text())["format"] == "sva-node-parameters"
    assert not (tmp_path / ".params.json.fresh.tmp").exists()
    monkeypatch.setattr(storage, "_temp_token", lambda: "guessed")
    assert rig.write_u32(0x1010, 1, SAVE) == DATA_NOT_STORED  # every name taken: refused
    assert victim.read_text() == "precious"
    for _ in rigs:
        pass


def test_stale_temps_are_removed_at_start_up(bus_factory: Callable[[], can.BusABC],
                                             tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    stale = [tmp_path / ".params.json.0123abcd.tmp", tmp_path / "params.json.tmp"]
    for file in stale:
        file.write_text("{half a fil")
    other = tmp_path / ".other.json.0123abcd.tmp"
    other.write_text("not ours")
    CanopenDevice(bus_factory(), NODE_ID, EDS, parameter_file=path)
    assert [f.exists() for f in stale] == [False, False]
    assert other.exists()


def test_the_file_and_its_directory_are_fsynced(
    bus_factory: Callable[[], can.BusABC], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "params.json"
    rigs = _saving(bus_factory, path)
    rig = next(rigs)
    synced: list[str] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        mode = os.fstat(fd).st_mode
        synced.append("dir" if stat.S_ISDIR(mode) else f"file of {os.fstat(fd).st_size} bytes")
        real_fsync(fd)

    monkeypatch.setattr(storage.os, "fsync", fsync)
    assert rig.write_u32(0x1010, 1, SAVE) is None
    assert synced == [f"file of {path.stat().st_size} bytes", "dir"]
    for _ in rigs:
        pass


def test_a_failed_write_leaves_the_old_file_and_no_temp(
    bus_factory: Callable[[], can.BusABC], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "params.json"
    rigs = _saving(bus_factory, path)
    rig = next(rigs)
    assert rig.write_u32(0x1010, 1, SAVE) is None
    old = path.read_text()

    def full_disk(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(storage.os, "fsync", full_disk)
    assert rig.download(0x1017, 0, u16(300)) is None
    assert rig.write_u32(0x1010, 1, SAVE) == DATA_NOT_STORED
    assert path.read_text() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.json"]
    assert rig.device._storage.saved[(0x1017, 0)] == u16(1000)  # the first save's
    for _ in rigs:
        pass
