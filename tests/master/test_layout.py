"""The master's code uses ``sva.profile`` for every object and code, and stays split into
parts of a readable size."""

from __future__ import annotations

import ast
import io
import tokenize
from pathlib import Path

import pytest

from sva.profile import EmcyCode

SRC = Path(__file__).resolve().parents[2] / "src" / "sva"
FILES = [*sorted((SRC / "master").glob("*.py")), SRC / "cli" / "svamaster.py"]
#: CiA 301 object indices of the communication, manufacturer and profile areas.
OD_INDICES = range(0x1000, 0xA000)
EMCY_CODES = frozenset(int(code) for code in EmcyCode if code != EmcyCode.ERROR_RESET)


def _literals(path: Path) -> list[tuple[int, str]]:
    """4-digit hex numbers used as values (docstrings and comments are not NUMBER tokens)."""
    found = []
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text()).readline):
        text = tok.string.lower()
        if tok.type == tokenize.NUMBER and text.startswith("0x") and len(text) == 6:
            value = int(text, 16)
            if value in OD_INDICES or value in EMCY_CODES:
                found.append((tok.start[0], tok.string))
    return found


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_no_index_or_emcy_literal(path: Path) -> None:
    assert _literals(path) == [], f"{path.name}: use sva.profile names"


def test_the_scan_finds_literals(tmp_path: Path) -> None:
    sample = tmp_path / "sample.py"
    sample.write_text('"""0x2000 in a docstring."""\nX = 0x6103  # 0x2001\nY = 0xFF00\n')
    assert _literals(sample) == [(2, "0x6103"), (3, "0xFF00")]


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_classes_and_functions_are_small(path: Path) -> None:
    too_long = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            limit = 400 if isinstance(node, ast.ClassDef) else 80
            length = (node.end_lineno or node.lineno) - node.lineno + 1
            if length > limit:
                too_long.append(f"{node.name}: {length} lines (at most {limit})")
    assert too_long == []
