"""load_object_dictionary parses an EDS once per process and copies it per node: each copy must
be exactly what a fresh canopen import gives for that node-ID, and a dictionary of its own."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import canopen
import pytest
from canopen.objectdictionary import ODVariable

from sva.node.od import load_object_dictionary
from sva.profile import Cia301

from .conftest import EDS


def _where(obj: Any) -> tuple[str, int | None]:
    return type(obj).__name__, getattr(obj, "index", None)


def _attrs(obj: Any) -> dict[str, Any]:
    """An object's attributes, its parent by kind and index (the parents differ by identity)."""
    out = dict(vars(obj))
    if "parent" in out:
        out["parent"] = _where(out["parent"])
    for key in ("indices", "names", "subindices", "device_information"):
        out.pop(key, None)
    return out


def assert_same_dictionary(got: canopen.ObjectDictionary,
                           want: canopen.ObjectDictionary) -> None:
    assert _attrs(got) == _attrs(want)
    assert vars(got.device_information) == vars(want.device_information)
    assert list(got.indices) == list(want.indices)
    assert {k: _where(v) for k, v in got.names.items()} == {
        k: _where(v) for k, v in want.names.items()}
    for index, obj in want.indices.items():
        mine = got.indices[index]
        assert mine.parent is got
        assert _attrs(mine) == _attrs(obj), f"0x{index:04X}"
        if isinstance(obj, ODVariable):
            continue
        assert list(mine.subindices) == list(obj.subindices)
        assert {k: v.subindex for k, v in mine.names.items()} == {
            k: v.subindex for k, v in obj.names.items()}
        for sub, var in obj.subindices.items():
            assert mine.subindices[sub].parent is mine
            assert _attrs(mine.subindices[sub]) == _attrs(var), f"0x{index:04X}:{sub}"


@pytest.mark.parametrize("node_id", [1, 0x20, 0x7F, None])
def test_copy_is_a_fresh_import(node_id) -> None:
    for _ in range(2):  # the first load parses, the second copies the parse
        got = load_object_dictionary(EDS, node_id).od
        assert_same_dictionary(got, canopen.import_od(str(EDS), node_id))


def test_node_id_relative_values_follow_each_node() -> None:
    cob = Cia301.TPDO_COMMUNICATION, 1
    a = load_object_dictionary(EDS, 0x21)
    b = load_object_dictionary(EDS, 0x22)
    assert a.entry(*cob).var.default == 0x180 + 0x21
    assert b.entry(*cob).var.default == 0x180 + 0x22


def test_each_load_is_a_dictionary_of_its_own() -> None:
    a = load_object_dictionary(EDS, 0x21)
    b = load_object_dictionary(EDS, 0x21)
    assert a.od is not b.od
    for entry in a.entries():
        other = b.entry(entry.index, entry.subindex).var
        assert entry.var is not other
        assert entry.var.value_descriptions is not other.value_descriptions
        assert entry.var.bit_definitions is not other.bit_definitions
    first = next(a.entries())
    first.var.value = 12345
    first.var.value_descriptions[1] = "mine"
    assert b.entry(first.index, first.subindex).var.value != 12345
    assert 1 not in b.entry(first.index, first.subindex).var.value_descriptions
    assert load_object_dictionary(EDS, 0x21).entry(first.index, first.subindex).var.value != 12345


def test_an_edited_eds_is_read_again(tmp_path: Path) -> None:
    path = tmp_path / "edited.eds"
    shutil.copy(EDS, path)
    first = load_object_dictionary(path, 0x20)
    text = path.read_text(encoding="ascii")
    assert f"[{Cia301.TPDO_COMMUNICATION:04X}sub1]" in text
    edited = text.replace("DefaultValue=$NODEID+0x180", "DefaultValue=$NODEID+0x1A0", 1)
    assert edited != text
    path.write_text(edited, encoding="ascii")
    stat = path.stat()  # a later modification time, whatever the file system's resolution
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    again = load_object_dictionary(path, 0x20)
    cob = Cia301.TPDO_COMMUNICATION, 1
    assert first.entry(*cob).var.default == 0x180 + 0x20
    assert again.entry(*cob).var.default == 0x1A0 + 0x20
    assert_same_dictionary(again.od, canopen.import_od(str(path), 0x20))


@pytest.mark.parametrize("node_id", [0x20, None])
def test_a_commissioned_node_id_is_honoured(tmp_path: Path, node_id) -> None:
    """An EDS (a DCF) with a DeviceComissioning section: canopen takes its NodeID without a
    node-ID, and sets the dictionary's node_id; the copy does the same."""
    path = tmp_path / "commissioned.eds"
    path.write_text(EDS.read_text(encoding="ascii")
                    + "\n[DeviceComissioning]\nNodeID=0x05\nBaudrate=50\n", encoding="ascii")
    for _ in range(2):
        got = load_object_dictionary(path, node_id).od
        want = canopen.import_od(str(path), node_id)
        assert want.node_id == (node_id if node_id is not None else 5)
        assert_same_dictionary(got, want)
