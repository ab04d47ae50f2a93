"""Code shape: no function over 80 lines and no class over 400 lines anywhere in src/sva.

Lengths are measured with :mod:`ast`: ``end_lineno - lineno + 1`` of the ``def`` / ``class``
statement (decorators not counted), nested definitions included in their parent's length and
measured on their own as well. One test per file, so that a failure names the file and every
offender in it.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "src" / "sva"
MAX_FUNCTION_LINES = 80
MAX_CLASS_LINES = 400

#: Files over the limits that are being split in the architecture issue.
PENDING: frozenset[str] = frozenset()
#: Over the limits when this check was written and not (yet) part of the architecture issue's
#: split: reported to their owners. Strict: the test fails as soon as the file is fixed, so
#: that it leaves this list.
REPORTED: frozenset[str] = frozenset()


def offenders(path: Path) -> list[str]:
    """``"name (kind, N lines, line L)"`` for every function or class over its limit."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            kind, limit = "function", MAX_FUNCTION_LINES
        elif isinstance(node, ast.ClassDef):
            kind, limit = "class", MAX_CLASS_LINES
        else:
            continue
        assert node.end_lineno is not None
        length = node.end_lineno - node.lineno + 1
        if length > limit:
            found.append(f"{node.name} ({kind}, {length} lines > {limit}, line {node.lineno})")
    return found


def _files() -> list[Any]:
    params: list[Any] = []
    for path in sorted(SOURCE.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        marks = []
        if rel in PENDING:
            marks.append(pytest.mark.xfail(reason="being split in the architecture issue",
                                           strict=False))
        elif rel in REPORTED:
            marks.append(pytest.mark.xfail(reason="over the limits, reported", strict=True))
        params.append(pytest.param(path, id=rel, marks=marks))
    return params


@pytest.mark.parametrize("path", _files())
def test_no_function_or_class_over_the_size_limits(path: Path) -> None:
    found = offenders(path)
    assert not found, f"{path.relative_to(ROOT).as_posix()}: " + "; ".join(found)


def test_the_allow_lists_name_existing_files() -> None:
    missing = sorted(rel for rel in PENDING | REPORTED if not (ROOT / rel).is_file())
    assert missing == []


def test_the_checker_finds_an_oversized_function(tmp_path: Path) -> None:
    body = "\n".join(f"        x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    source = tmp_path / "big.py"
    source.write_text(f"class Small:\n    def big(self):\n{body}\n", encoding="utf-8")
    assert offenders(source) == [
        f"big (function, {MAX_FUNCTION_LINES + 1} lines > {MAX_FUNCTION_LINES}, line 2)"]
