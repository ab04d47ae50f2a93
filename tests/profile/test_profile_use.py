"""Code names OD indices and EMCY codes through sva.profile, everywhere in src/ but the profile.

An object index written as a number in code (``0x1017``, ``0x1800 + n``) is a second copy of
the device interface, free to drift from the profile and the EDS; docstrings and comments may
still mention numbers.
"""

from __future__ import annotations

import io
import re
import tokenize
from pathlib import Path

import canopen
import pytest

from sva.profile import Cia301, ErrorBehaviour
from sva.profile.enums import RESTORE_SIGNATURE, STORE_SIGNATURE

ROOT = Path(__file__).resolve().parents[2]
EDS = ROOT / "eds" / "sva.eds"
#: Files allowed to hold index literals (none).
NOT_CHECKED: frozenset[str] = frozenset()
_INDEX_LITERAL = re.compile(r"0[xX][1-9][0-9A-Fa-f]{3}")


def _checked_files() -> list[Path]:
    profile = ROOT / "src" / "sva" / "profile"
    files = [p for p in sorted((ROOT / "src" / "sva").rglob("*.py"))
             if profile not in p.parents]
    return [p for p in files if p.relative_to(ROOT).as_posix() not in NOT_CHECKED]


def index_literals(source: str) -> list[tuple[int, str]]:
    """(line, text) of every number token 0x1000-0x9FFF written with four hex digits."""
    return [(tok.start[0], tok.string)
            for tok in tokenize.generate_tokens(io.StringIO(source).readline)
            if tok.type == tokenize.NUMBER and _INDEX_LITERAL.fullmatch(tok.string)]


@pytest.mark.parametrize("path", _checked_files(),
                         ids=lambda p: p.relative_to(ROOT / "src").as_posix())
def test_no_od_index_literal_in_code(path: Path) -> None:
    found = index_literals(path.read_text(encoding="utf-8"))
    assert found == [], f"{path.relative_to(ROOT)}: use sva.profile names for {found}"


def test_the_literal_check_sees_code_but_not_text() -> None:
    source = '"""0x1017 in a docstring"""\nx = 0x1800 + 1  # 0x1A00 in a comment\ny = 0xFFFF\n'
    assert index_literals(source) == [(2, "0x1800")]


def test_error_behaviour_codes_cover_the_eds_range() -> None:
    od = canopen.import_od(str(EDS), 1)
    var = od[Cia301.ERROR_BEHAVIOUR.index][Cia301.ERROR_BEHAVIOUR.subindex]
    assert [int(b) for b in ErrorBehaviour] == list(range(var.min, var.max + 1))


def test_store_and_restore_signatures_spell_save_and_load() -> None:
    assert STORE_SIGNATURE.to_bytes(4, "little") == b"save"
    assert RESTORE_SIGNATURE.to_bytes(4, "little") == b"load"
