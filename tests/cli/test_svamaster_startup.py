"""What a ``svamaster`` process pays for before and after its command (issue 8: status under
0.3 s as a process): the imports it needs and no more, and no garbage collection at exit.
The times themselves are measured by scripts/bench_status.py, not asserted here."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

import sva.bus
from cli.toolproc import TIMEOUT, tool_env

#: The hub's server side, which a client of the hub does not use. (``sva.bus.wire``, the
#: protocol's messages, is both sides': the client checks its ``set_filters`` with it.)
SERVER_MODULES = ("sva.bus.hub", "sva.bus.wiretime")


def _python(code: str, home: Path) -> str:
    out = subprocess.run([sys.executable, "-c", code], env=tool_env(home), text=True,
                         capture_output=True, timeout=TIMEOUT, stdin=subprocess.DEVNULL)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_svamaster_imports_no_hub_server(tmp_path: Path) -> None:
    code = ("import sys\nimport sva.cli.svamaster\n"
            f"print([m for m in {SERVER_MODULES!r} if m in sys.modules])\n"
            "print('sva.bus.spec' in sys.modules)")
    assert _python(code, tmp_path).splitlines() == ["[]", "True"]


def test_a_bus_other_than_a_hub_imports_no_hub_client(tmp_path: Path) -> None:
    # sva.bus.remote brings python-can-remote, whose package imports its server side too
    code = ("import sys\nfrom sva.bus import open_bus\n"
            "open_bus('virtual:sva-test-no-hub-client').shutdown()\n"
            "print([m for m in ('sva.bus.remote', 'can_remote', 'http.server') "
            "if m in sys.modules])")
    assert _python(code, tmp_path) == "[]"


@pytest.mark.parametrize("name", sva.bus.__all__)
def test_every_name_of_sva_bus_is_there_on_first_use(name: str) -> None:
    # each exported name is the one its submodule defines (the lazy table has no typo)
    source = importlib.import_module(f"sva.bus.{sva.bus._SOURCES[name]}")
    assert getattr(sva.bus, name) is getattr(source, name)
    assert name in dir(sva.bus)


def test_an_unknown_name_of_sva_bus_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match="no attribute 'NoSuchBus'"):
        sva.bus.NoSuchBus  # noqa: B018  (the access is the test)


def test_main_leaves_the_exit_without_a_collection(tmp_path: Path) -> None:
    # atexit runs its calls last-in first-out: this one, registered before main(), runs after
    # the gc.freeze main() registered (twice called, once registered), and sees it done
    code = ("import atexit, gc\n"
            "atexit.register(lambda: print('frozen', gc.get_freeze_count() > 0))\n"
            "from sva.cli import svamaster\n"
            "for _ in range(2):\n"
            "    try:\n"
            "        svamaster.main(['--no-such-option'])\n"
            "    except SystemExit:\n"
            "        pass\n"
            "print('collected before exit', gc.get_freeze_count() == 0)\n")
    assert _python(code, tmp_path).splitlines() == ["collected before exit True", "frozen True"]
