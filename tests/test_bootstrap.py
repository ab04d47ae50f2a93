"""scripts/bootstrap.sh: the first install is not silent (a line per step and per pip line,
with the elapsed time), a second run says nothing, a failing pip stops it with pip's last
lines. Run on a copy of the script with a stand-in python whose pip prints what pip prints
(no network, no real install)."""

from __future__ import annotations

import os
import re
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BASH = shutil.which("bash")
pytestmark = pytest.mark.skipif(BASH is None or shutil.which("sha256sum") is None,
                                reason="needs bash and sha256sum")

# The stand-in interpreter: `-m venv DIR` makes DIR/bin/python (this same script); `-m pip`
# prints pip-like lines and exits with $FAKE_PIP_STATUS; `-c "import sva"` succeeds once pip
# has succeeded.
FAKE_PYTHON = r"""#!/usr/bin/env bash
here=$(cd "$(dirname "$0")" && pwd)
case "$1 $2" in
  "-m venv") mkdir -p "$3/bin"; cp "$0" "$3/bin/python"; exit 0 ;;
  "-m pip")
    echo "Obtaining file:///src"
    echo "Collecting numpy>=1.24"
    echo "  Downloading numpy-2.0.0-cp311-manylinux.whl (19.5 MB)"
    echo "  Building editable for sva-twin (pyproject.toml): started"
    echo "Installing collected packages: numpy, sva-twin"
    if [[ ${FAKE_PIP_STATUS:-0} != 0 ]]; then
      echo "ERROR: No matching distribution"; exit "$FAKE_PIP_STATUS"
    fi
    echo "Successfully installed numpy-2.0.0 sva-twin-0.1"
    touch "$here/../installed"; exit 0 ;;
esac
case "$*" in
  "--version") echo "Python 3.11.9" ;;
  "-c import sva") [[ -f $here/../installed ]] ;;
  *) echo "unexpected: $*" >&2; exit 9 ;;
esac
"""


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    (tmp_path / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "bootstrap.sh", tmp_path / "scripts" / "bootstrap.sh")
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    fake = tmp_path / "fake-python"
    fake.write_text(FAKE_PYTHON)
    fake.chmod(fake.stat().st_mode | stat.S_IXUSR)
    return tmp_path


def _run(tree: Path, **env: str) -> subprocess.CompletedProcess[str]:
    assert BASH is not None
    full = {**os.environ, "PYTHON": str(tree / "fake-python"), **env}
    return subprocess.run([BASH, str(tree / "scripts" / "bootstrap.sh")], cwd=tree, env=full,
                          capture_output=True, text=True, timeout=60, check=False)


STEP = re.compile(r"^\[bootstrap +\d+s\] ")


def test_first_install_shows_each_step_then_later_runs_are_quiet(tree: Path) -> None:
    first = _run(tree)
    assert first.returncode == 0, first.stderr
    lines = first.stdout.splitlines()
    assert lines and all(STEP.match(line) for line in lines), lines
    text = [STEP.sub("", line) for line in lines]
    assert text[0] == "creating .venv with Python 3.11.9"
    assert text[1].startswith("installing sva-twin with its dev tools")
    assert "  Collecting numpy>=1.24" in text and "  Installing collected packages: numpy, " \
        "sva-twin" in text
    assert "  Downloading numpy-2.0.0-cp311-manylinux.whl (19.5 MB)" in text
    assert "Obtaining file:///src" not in " ".join(text)  # only the progress lines
    assert text[-1].startswith("done:")
    assert "Obtaining" in (tree / ".venv" / "pip-install.log").read_text()  # all of it kept
    second = _run(tree)
    assert (second.returncode, second.stdout, second.stderr) == (0, "", "")


def test_quiet_shows_the_steps_only(tree: Path) -> None:
    out = _run(tree, SVA_BOOTSTRAP_QUIET="1")
    assert out.returncode == 0
    assert not any("Collecting" in line for line in out.stdout.splitlines())
    assert len(out.stdout.splitlines()) == 3  # creating, installing, done


def test_a_failing_pip_stops_with_its_last_lines(tree: Path) -> None:
    out = _run(tree, FAKE_PIP_STATUS="3")
    assert out.returncode == 3
    assert "ERROR: No matching distribution" in out.stdout  # shown as it came
    assert "pip failed (exit status 3)" in out.stdout
    assert "ERROR: No matching distribution" in out.stderr  # the log's tail
    assert not (tree / ".venv" / ".sva-installed").exists()  # retried at the next run
