"""The EDS imports with canopen and carries the objects the brief and CiA 443 ask for."""

from __future__ import annotations

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable, datatypes

from sva.node.od import load_object_dictionary
from sva.profile import Command, FaultKind, State

from .conftest import EDS, NODE_ID

U8, U16 = datatypes.UNSIGNED8, datatypes.UNSIGNED16
U32, R32 = datatypes.UNSIGNED32, datatypes.REAL32


@pytest.fixture(scope="module")
def od() -> canopen.ObjectDictionary:
    return canopen.import_od(str(EDS), NODE_ID)


def var(od: canopen.ObjectDictionary, index: int, sub: int = 0) -> ODVariable:
    obj = od[index]
    if isinstance(obj, ODVariable):
        assert sub == 0
        return obj
    assert sub in obj.subindices, f"0x{index:04X} sub {sub} missing"
    return obj.subindices[sub]


@pytest.mark.parametrize(
    ("index", "sub", "data_type", "access", "default"),
    [
        (0x1000, 0, U32, "ro", 0x1BB),
        (0x1001, 0, U8, "ro", 0),
        (0x1003, 0, U8, "rw", 0),
        (0x1003, 8, U32, "ro", 0),
        (0x1005, 0, U32, "rw", 0x80),
        (0x1010, 1, U32, "rw", 1),
        (0x1010, 3, U32, "rw", 1),
        (0x1011, 2, U32, "rw", 1),
        (0x1014, 0, U32, "ro", 0x80 + NODE_ID),
        (0x1015, 0, U16, "rw", 0),
        (0x1016, 2, U32, "rw", 0),
        (0x1017, 0, U16, "rw", 1000),
        (0x1018, 4, U32, "ro", None),
        (0x1029, 1, U8, "rw", 0),
        (0x1F56, 1, U32, "ro", None),
        (0x1F57, 1, U32, "ro", 0),
        (0x6001, 1, U32, "ro", None),
        (0x1400, 1, U32, "rw", 0x200 + NODE_ID),
        (0x1401, 1, U32, "rw", 0x80000300 + NODE_ID),
        (0x1800, 1, U32, "rw", 0x180 + NODE_ID),
        (0x1803, 1, U32, "rw", 0x80000480 + NODE_ID),
        (0x1800, 3, U16, "rw", 100),
        (0x1800, 5, U16, "rw", 100),
        (0x1801, 5, U16, "rw", 1000),
        (0x1802, 5, U16, "rw", 1000),
        (0x2000, 0, U8, "rw", 0),
        (0x2001, 0, R32, "rw", 0.0),
        (0x2002, 0, U8, "ro", State.S1_OFF),
        (0x2003, 0, U8, "ro", 0),
        (0x2004, 0, U8, "ro", 0),
        (0x2010, 5, U32, "ro", 0),
        (0x2100, 2, U8, "ro", 0),
        (0x2101, 3, U8, "rw", FaultKind.NONE),
        (0x2101, 4, R32, "rw", 0.0),
        (0x2200, 8, R32, "ro", 0.0),
        (0x2200, 9, U8, "ro", 0),
        (0x2300, 1, U16, "rw", 3000),
        (0x2300, 2, R32, "rw", 0.3),
        (0x2300, 3, U16, "rw", 60),
        (0x2301, 2, U32, "rw", 5000),
        (0x2301, 3, U8, "rw", 3),
        (0x2400, 2, R32, "ro", 0.0),
    ],
)
def test_object_types(od, index, sub, data_type, access, default) -> None:
    v = var(od, index, sub)
    assert v.data_type == data_type
    assert v.access_type == access
    if default is not None:
        assert v.default == default


@pytest.mark.parametrize("index", [0x1008, 0x1009, 0x100A])
def test_strings_are_const(od, index) -> None:
    v = var(od, index)
    assert v.data_type == datatypes.VISIBLE_STRING
    assert v.access_type == "const"


def test_object_kinds(od) -> None:
    for index in (0x1003, 0x1010, 0x1011, 0x1016, 0x1029, 0x1F56, 0x1F57, 0x6001):
        assert isinstance(od[index], ODArray), hex(index)
    for index in (0x1018, 0x2010, 0x2100, 0x2101, 0x2200, 0x2300, 0x2301, 0x2400, 0x6103):
        assert isinstance(od[index], ODRecord), hex(index)
    for n in range(4):
        assert len(var(od, 0x1600 + n, 0).name) and 8 in od[0x1600 + n].subindices
        assert 8 in od[0x1A00 + n].subindices


@pytest.mark.parametrize(
    ("index", "channels"), [(0x6100, 4), (0x6101, 1), (0x6103, 3), (0x6105, 3)]
)
def test_cia443_channels(od, index, channels) -> None:
    record = od[index]
    assert var(od, index, 0).default == 8 * channels
    for n in range(channels):
        base = 8 * n
        types = [R32, U32, U8, R32, R32, R32, R32, R32]
        access = ["ro", "rw", "ro", "rw", "rw", "rw", "rw", "rw"]
        for k in range(8):
            v = record.subindices[base + k + 1]
            assert (v.data_type, v.access_type) == (types[k], access[k]), v.name
        assert record.subindices[base + 1].pdo_mappable
        assert record.subindices[base + 3].pdo_mappable
    assert max(record.subindices) == 8 * channels


def test_limits_include_reals() -> None:
    dictionary = load_object_dictionary(EDS, NODE_ID)
    assert (dictionary.entry(0x2000).low, dictionary.entry(0x2000).high) == (0, max(Command))
    assert (dictionary.entry(0x2001).low, dictionary.entry(0x2001).high) == (0.0, 90.0)
    assert (dictionary.entry(0x2300, 2).low, dictionary.entry(0x2300, 2).high) == (0.05, 5.0)
    assert (dictionary.entry(0x2301, 2).low, dictionary.entry(0x2301, 2).high) == (100, 600000)
    assert dictionary.entry(0x2101, 3).high == max(FaultKind)


def test_default_pdo_mapping(od) -> None:
    def mapping(index: int) -> list[int]:
        count = var(od, index, 0).default
        return [var(od, index, k).default for k in range(1, count + 1)]

    assert mapping(0x1600) == [0x20000008, 0x20010020]
    assert mapping(0x1A00) == [0x61030120, 0x61050120]
    assert mapping(0x1A01) == [
        0x20020008, 0x20030008, 0x61030308, 0x61050308, 0x21000108, 0x21000208
    ]  # fmt: skip
    assert mapping(0x1A02) == [0x61031120, 0x61051120]
    assert mapping(0x1A03) == [0x22000120, 0x22000320]
    for index in (0x1800, 0x1801, 0x1802, 0x1803, 0x1400):
        assert var(od, index, 2).default == 255


def test_object_lists_match_sections() -> None:
    from configparser import RawConfigParser

    eds = RawConfigParser()
    eds.optionxform = str  # type: ignore[assignment,method-assign]
    eds.read(EDS)
    assert eds.get("FileInfo", "EDSVersion") == "4.0"
    listed: list[int] = []
    for section in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects"):
        count = int(eds.get(section, "SupportedObjects"))
        items = [int(eds.get(section, str(k)), 0) for k in range(1, count + 1)]
        if section == "MandatoryObjects":
            assert items == [0x1000, 0x1001, 0x1018]
        elif section == "ManufacturerObjects":
            assert all(0x2000 <= i <= 0x5FFF for i in items)
        else:
            assert not any(0x2000 <= i <= 0x5FFF for i in items)
        listed += items
    objects = sorted(int(s, 16) for s in eds.sections() if len(s) == 4)
    assert sorted(listed) == objects
    for section in eds.sections():
        if len(section) == 4 and eds.has_option(section, "SubNumber"):
            subs = [s for s in eds.sections() if s.startswith(section + "sub")]
            assert int(eds.get(section, "SubNumber"), 0) == len(subs), section


def test_names_are_unique(od) -> None:
    for index in od.indices:
        obj = od.indices[index]
        if isinstance(obj, (ODRecord, ODArray)):
            names = [v.name for v in obj.subindices.values()]
            assert len(names) == len(set(names)), hex(index)
    names = [obj.name for obj in od.indices.values()]
    assert len(names) == len(set(names))


def test_generated_table_is_up_to_date() -> None:
    import importlib.util

    script = EDS.parents[1] / "scripts" / "gen_od_table.py"
    spec = importlib.util.spec_from_file_location("gen_od_table", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--check"]) == 0
    text = module.render(EDS)
    assert "| 0x6103 | | **Rotational positions** |  | RECORD |" in text
    assert "| 1 | Reported position value | `Sva.POSITION.value` | REAL32 | ro | y | 0 |  |" in text
    assert "| Producer heartbeat time | `Cia301.HEARTBEAT_PRODUCER` | UNSIGNED16 |" in text
    assert '| **TPDO 2 mapping parameter** | `pdo_mapping("tpdo", 2)` | RECORD |' in text
