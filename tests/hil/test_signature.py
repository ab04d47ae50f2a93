"""HIL: the valve signature (0x2601) against a running ActuatorNode (issue 9, items 3 and 6).

python canopen's block client reads the last stroke's torque against angle after a real
stroke; ``svamaster signature`` prints it, as text and JSON, and plots it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from sva.cli import svamaster
from sva.node import signature as sig
from sva.profile import Command, State, Sva

from .conftest import NODE_ID, TRANSPORTS, Hil, poll_until

pytestmark = pytest.mark.parametrize("transport", TRANSPORTS, indirect=True)

STROKE = 20.0  # simulated seconds a full stroke may take
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def read_signature(hil: Hil) -> sig.Signature | None:
    with hil.remote.sdo[Sva.VALVE_SIGNATURE.index].open("rb", block_transfer=True) as stream:
        return sig.decode(stream.read())


def open_valve(hil: Hil) -> None:
    hil.start_operational()
    hil.wait_state(State.S4_CLOSED)
    mark = hil.tpdo.mark()
    assert hil.command(Command.OPEN) is None
    hil.wait_state(State.S5_OPEN, STROKE, since=mark)
    poll_until(lambda: read_signature(hil) is not None, hil.timeout(), "signature served")


def test_the_signature_is_read_by_block_upload_after_a_stroke(hil: Hil) -> None:
    assert read_signature(hil) is None  # no stroke yet
    open_valve(hil)
    got = read_signature(hil)
    assert got is not None and got.kind == "open"
    angles = [p.angle for p in got.points]
    assert min(angles) < 2.0 and max(angles) > 88.0
    assert 100 <= len(angles) <= sig.MAX_POINTS
    assert max(abs(p.torque) for p in got.points) > 20.0  # the motor worked against the load
    assert hil.emcy() == []


def _argv(hil: Hil) -> list[str]:
    if hil.transport != "virtual":
        pytest.skip("svamaster joins the test's in-process virtual channel by name")
    channel = hil.network.bus.channel_id  # type: ignore[union-attr]
    return ["--bus", f"virtual:{channel}", "--node-id", hex(NODE_ID), "signature"]


def test_svamaster_signature_prints_the_last_stroke(
        hil: Hil, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        tmp_path: Path) -> None:
    argv = _argv(hil)
    assert svamaster.main(argv) == svamaster.EXIT_OK
    assert capsys.readouterr().out.startswith("no valve signature yet")
    assert svamaster.main([*argv, "--json"]) == svamaster.EXIT_OK
    assert json.loads(capsys.readouterr().out) == []
    with monkeypatch.context() as m:  # None in sys.modules: the import raises ImportError
        m.setitem(sys.modules, "matplotlib", None)
        assert svamaster.main([*argv, "--plot", str(tmp_path / "x.png")]) == \
            svamaster.EXIT_USAGE
    assert "needs matplotlib" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
    open_valve(hil)
    assert svamaster.main([*argv, "--every", "40"]) == svamaster.EXIT_OK
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("open stroke ended at ") and "breakaway" in out[0]
    assert out[1].split() == ["angle", "deg", "torque", "N", "m"]
    points = read_signature(hil)
    assert points is not None and len(out) == 2 + -(-len(points.points) // 40)
    assert svamaster.main([*argv, "--json"]) == svamaster.EXIT_OK
    (record,) = json.loads(capsys.readouterr().out)
    assert record["kind"] == "open" and record["points"] == [list(p) for p in points.points]
    assert record["peak_torque"] == max(abs(p.torque) for p in points.points)
    assert record["breakaway_torque"] == abs(points.points[0].torque)


def test_svamaster_signature_plots_torque_against_angle(
        hil: Hil, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    argv = _argv(hil)
    png = tmp_path / "signature.png"
    assert svamaster.main([*argv, "--plot", str(png)]) == svamaster.EXIT_OK
    assert not png.exists()  # no stroke yet: nothing to plot
    assert "not written" in capsys.readouterr().err
    open_valve(hil)
    assert svamaster.main([*argv, "--json", "--plot", str(png)]) == svamaster.EXIT_OK
    assert png.read_bytes().startswith(PNG_MAGIC)
    assert json.loads(capsys.readouterr().out)[0]["kind"] == "open"
    bad = tmp_path / "no-such-dir" / "s.png"
    assert svamaster.main([*argv, "--plot", str(bad)]) == svamaster.EXIT_ERROR
    assert "cannot write the plot" in capsys.readouterr().err
