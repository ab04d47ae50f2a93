#!/usr/bin/env python3
"""Generate the object dictionary table (Markdown) from the EDS.

    python scripts/gen_od_table.py            # write docs/object-dictionary.md
    python scripts/gen_od_table.py --stdout   # print it instead
    python scripts/gen_od_table.py --check    # exit 1 if the document or the README is stale

It also refreshes the application-object summary in README.md, between the markers
``<!-- od-table:start -->`` and ``<!-- od-table:end -->``.

The EDS (eds/sva.eds) is the single source of truth; it is read with canopen.import_od
(through sva.node.od, which also recovers the REAL32 limits canopen drops). The "Profile"
column gives the name code uses for each entry in sva.profile (tests/profile checks that
the profile and the EDS agree).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from canopen.objectdictionary import ODArray, ODRecord, ODVariable, datatypes  # noqa: E402

from sva.node.od import Entry, load_object_dictionary  # noqa: E402
from sva.profile import CHANNELS, Channel, Cia301, Obj, Sva  # noqa: E402
from sva.profile.objects import (  # noqa: E402
    APPLICATION_RANGE,
    CHANNEL_FIELDS,
    COMMUNICATION_RANGE,
    PDO_COUNT,
    pdo_communication,
    pdo_mapping,
)

DEFAULT_EDS = ROOT / "eds" / "sva.eds"
DEFAULT_DOC = ROOT / "docs" / "object-dictionary.md"
README = ROOT / "README.md"
README_START = "<!-- od-table:start -->"
README_END = "<!-- od-table:end -->"

TYPE_NAMES = {
    datatypes.BOOLEAN: "BOOLEAN",
    datatypes.INTEGER8: "INTEGER8",
    datatypes.INTEGER16: "INTEGER16",
    datatypes.INTEGER32: "INTEGER32",
    datatypes.UNSIGNED8: "UNSIGNED8",
    datatypes.UNSIGNED16: "UNSIGNED16",
    datatypes.UNSIGNED32: "UNSIGNED32",
    datatypes.REAL32: "REAL32",
    datatypes.VISIBLE_STRING: "VISIBLE_STRING",
    datatypes.OCTET_STRING: "OCTET_STRING",
    datatypes.DOMAIN: "DOMAIN",
}

SECTIONS = [
    ("Communication profile (CiA 301)", COMMUNICATION_RANGE),
    ("Manufacturer-specific objects", range(APPLICATION_RANGE.start, 0x6000)),
    ("Device profile (CiA 443, SIIS Level 2)", range(0x6000, APPLICATION_RANGE.stop)),
]


def _profile_names() -> tuple[dict[tuple[int, int], str], dict[int, str]]:
    """The sva.profile name of each entry, by (index, sub-index), and of each object that
    the profile names as a whole (arrays, records, PDO parameters), by index."""
    entries: dict[tuple[int, int], str] = {}
    objects: dict[int, str] = {}
    for cls in (Cia301, Sva):
        for attr, value in vars(cls).items():
            if attr.startswith("_"):
                continue
            name = f"{cls.__name__}.{attr}"
            if isinstance(value, Obj):
                entries[value.key] = name
            elif isinstance(value, Channel):
                for field in CHANNEL_FIELDS:
                    entries[value.field(field).key] = f"{name}.{field}"
            elif isinstance(value, int):
                objects[value] = name
    for kind in ("rpdo", "tpdo"):  # more precise than the base index alone
        for n in range(1, PDO_COUNT + 1):
            objects[pdo_communication(kind, n)] = f'pdo_communication("{kind}", {n})'
            objects[pdo_mapping(kind, n)] = f'pdo_mapping("{kind}", {n})'
    return entries, objects


PROFILE_ENTRIES, PROFILE_OBJECTS = _profile_names()
CHANNEL_INDICES = frozenset(ch.index for ch in CHANNELS)


def _profile(index: int, sub: int | None = None) -> str:
    """The profile name of an entry (``sub`` given) or of a whole object, as code."""
    name = PROFILE_OBJECTS.get(index) if sub is None else PROFILE_ENTRIES.get((index, sub))
    return f"`{name}`" if name else ""


def _number(value: float, entry: Entry) -> str:
    if entry.is_float:
        return f"{float(value):g}"
    if entry.data_type == datatypes.UNSIGNED32:
        return f"0x{int(value):08X}"
    return str(int(value))


def _default(entry: Entry) -> str:
    var = entry.var
    raw = getattr(var, "default_raw", None)
    if raw is not None and "$NODEID" in str(raw).upper():
        return str(raw).replace(" ", "")
    if var.default is None:
        return ""
    if isinstance(var.default, str):
        return f'"{var.default}"'
    if isinstance(var.default, (bytes, bytearray)):
        return var.default.hex()
    return _number(var.default, entry)


def _limits(entry: Entry) -> str:
    if entry.low is None and entry.high is None:
        return ""
    low = _number(entry.low, entry) if entry.low is not None else ""
    high = _number(entry.high, entry) if entry.high is not None else ""
    return f"{low}..{high}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render(eds_path: Path) -> str:
    dictionary = load_object_dictionary(eds_path)
    od = dictionary.od
    try:
        # absolute(), not resolve(): eds/sva.eds is a symlink to the package's copy, and the
        # docs name the path people look for.
        shown = eds_path.absolute().relative_to(ROOT)
    except ValueError:
        shown = eds_path
    lines = [
        "# Object dictionary",
        "",
        f"Generated by `scripts/gen_od_table.py` from `{shown.as_posix()}`: do not edit by hand,",
        "edit the EDS and run the script (`--check` tells whether this file is stale).",
        "",
        "`$NODEID` is the node-ID of the device. Access: ro read-only, rw read/write,",
        "const constant. PDO: y = may be mapped into a PDO. Profile: the entry's name in",
        "`sva.profile` (code uses the name, never the index).",
        "",
    ]
    for title, indices in SECTIONS:
        objects = [i for i in sorted(od.indices) if i in indices]
        if not objects:
            continue
        lines += [
            f"## {title}",
            "",
            "| Index | Sub | Name | Profile | Type | Access | PDO | Default | Limits |",
        ]
        lines += ["|---|---|---|---|---|---|---|---|---|"]
        for index in objects:
            obj = od.indices[index]
            if isinstance(obj, ODVariable):
                lines.append(_row(dictionary.entry(index, 0), name=obj.name, sub=""))
                continue
            kind = "RECORD" if isinstance(obj, ODRecord) else "ARRAY"
            assert isinstance(obj, (ODRecord, ODArray))
            lines.append(f"| 0x{index:04X} | | **{_cell(obj.name)}** | {_profile(index)} "
                         f"| {kind} | | | | |")
            for sub in sorted(obj.subindices):
                lines.append(_row(dictionary.entry(index, sub), name=obj[sub].name, sub=str(sub)))
        lines.append("")
    if od.comments:
        lines += ["## Notes (from the EDS comments)", ""]
        lines += [f"    {line}".rstrip() for line in od.comments.splitlines()]
        lines.append("")
    return "\n".join(lines)


def render_summary(eds: Path) -> str:
    """The application objects (0x2000-0x6FFF) for the README: CiA 443 channels by value and
    status sub-indices only (the limits and SI units are in docs/object-dictionary.md)."""
    dictionary = load_object_dictionary(eds, node_id=1)
    od = dictionary.od
    lines = ["| Index | Sub | Name | Profile | Type | Access | PDO | Limits |",
             "|---|---|---|---|---|---|---|---|"]
    for index in sorted(i for i in od.indices if APPLICATION_RANGE.start <= i < 0x7000):
        obj = od.indices[index]
        if isinstance(obj, ODVariable):
            e = dictionary.entry(index, 0)
            lines.append(_summary_row(e, f"0x{index:04X}", "", obj.name))
            continue
        assert isinstance(obj, (ODRecord, ODArray))
        lines.append(f"| 0x{index:04X} | | **{_cell(obj.name)}** | {_profile(index)} | | | | |")
        channels = index in CHANNEL_INDICES
        for sub in sorted(obj.subindices):
            if sub == 0 or (channels and (sub - 1) % 8 not in (0, 2)):
                continue
            lines.append(_summary_row(dictionary.entry(index, sub), "", str(sub), obj[sub].name))
    return "\n".join(lines) + "\n"


def _summary_row(entry: Entry, index: str, sub: str, name: str) -> str:
    cells = [index, sub, _cell(name), _profile(entry.index, entry.subindex),
             TYPE_NAMES.get(entry.data_type, "?"),
             entry.var.access_type, "y" if entry.mappable else "", _limits(entry)]
    return "| " + " | ".join(cells) + " |"


def readme_with_table(readme: str, table: str) -> str:
    if README_START not in readme or README_END not in readme:
        raise SystemExit(f"README.md lacks the {README_START} / {README_END} markers")
    head, rest = readme.split(README_START, 1)
    _, tail = rest.split(README_END, 1)
    return f"{head}{README_START}\n{table}{README_END}{tail}"


def _row(entry: Entry, *, name: str, sub: str) -> str:
    index = f"0x{entry.index:04X}" if sub == "" else ""
    cells = [
        index,
        sub,
        _cell(name),
        _profile(entry.index, entry.subindex),
        TYPE_NAMES.get(entry.data_type, f"0x{entry.data_type:04X}"),
        entry.var.access_type,
        "y" if entry.mappable else "",
        _cell(_default(entry)),
        _limits(entry),
    ]
    return "| " + " | ".join(cells) + " |"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--eds", type=Path, default=DEFAULT_EDS, help="EDS to read")
    parser.add_argument("--output", type=Path, default=DEFAULT_DOC, help="Markdown file")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--stdout", action="store_true", help="print instead of writing")
    group.add_argument("--check", action="store_true", help="exit 1 if the file is stale")
    args = parser.parse_args(argv)
    text = render(args.eds)
    if args.stdout:
        sys.stdout.write(text)
        return 0
    current = args.output.read_text(encoding="utf-8") if args.output.exists() else None
    readme = README.read_text(encoding="utf-8") if README.exists() else None
    new_readme = readme_with_table(readme, render_summary(args.eds)) if readme else None
    if args.check:
        stale = [str(p) for p, a, b in ((args.output, current, text),
                                        (README, readme, new_readme)) if a != b]
        if stale:
            print(f"{', '.join(stale)} stale: run scripts/gen_od_table.py", file=sys.stderr)
            return 1
        return 0
    if current != text:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text, encoding="utf-8")
        print(f"wrote {args.output}")
    if new_readme is not None and new_readme != readme:
        README.write_text(new_readme, encoding="utf-8")
        print(f"wrote {README}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
