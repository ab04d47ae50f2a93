"""Line A dies mid-stroke: the stroke completes, the master carries on on line B.

The node is a real :class:`~sva.node.app.ActuatorNode` (loop in a thread, at ``SVA_HIL_SPEED``)
on two lines (:class:`~sva.node.lines.NodeLines`); the master is :class:`~sva.master.SvaMaster`
on :class:`~sva.master.connection.MasterLines`, producing its heartbeat on both lines as a
SIIS master does. Line A is a :class:`~sva.bus.lines.FaultyBus` that the test kills.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import canopen
import pytest
from can.interfaces import virtual

from canutil import vcan_available, wait_until
from cli.toolproc import TIMEOUT as TOOL_TIMEOUT
from cli.toolproc import run_tool, tool_env, wait_for_text
from hil.conftest import EDS, NODE_ID, SPEED, TIMEOUT_SCALE
from sva.bus import Hub, open_bus
from sva.bus.lines import FaultyBus
from sva.master import SvaMaster
from sva.master.connection import MasterLines, resend_on_other_line
from sva.node import strokelog
from sva.node.app import ActuatorNode
from sva.node.lines import NodeLines
from sva.profile import Cia301, Command, EmcyCode, Line, LineFault, State, Sva
from sva.world import World

MASTER_ID = 0x01
SDO_TIMEOUT = 0.5 * TIMEOUT_SCALE  # the master's wait before it fails over
EVALUATION_MS = 300  # 0x1F60 sub 3: the node's supervision window
_numbers = itertools.count()


@dataclass
class TwoLineRig:
    node: ActuatorNode
    node_lines: NodeLines
    line_a: FaultyBus  # the node's end of line A
    bus: MasterLines
    master: SvaMaster


@contextlib.contextmanager
def _rig(open_line: Callable[[int], can.BusABC]) -> Iterator[TwoLineRig]:
    line_a = FaultyBus(open_line(0))
    node_lines = NodeLines([line_a, open_line(1)])
    node = ActuatorNode(node_lines, NODE_ID, EDS, io=World(), speed=SPEED)
    bus = MasterLines([open_line(0), open_line(1)])
    node.start()
    master = SvaMaster(bus, NODE_ID, EDS, sdo_timeout=SDO_TIMEOUT).connect()
    try:
        bus.start_heartbeat(MASTER_ID, 0.05)
        master.sdo_write(Cia301.EVALUATION_RESET_MS.index, Cia301.EVALUATION_RESET_MS.subindex,
                         EVALUATION_MS)
        master.sdo_write(Cia301.HEARTBEAT_PRODUCER.index, 0, 50)
        master.ensure_operational(timeout=5.0 * TIMEOUT_SCALE)
        master.wait_for_process_data(timeout=5.0 * TIMEOUT_SCALE)
        yield TwoLineRig(node, node_lines, line_a, bus, master)
    finally:
        master.close()
        node.stop()
        bus.shutdown()
        node_lines.shutdown()


@pytest.fixture
def two_lines() -> Iterator[TwoLineRig]:
    n = next(_numbers)
    channels = (f"sva-hil-line-{n}-A", f"sva-hil-line-{n}-B")
    with _rig(lambda line: can.Bus(interface="virtual", channel=channels[line])) as rig:
        yield rig
    assert not set(channels) & set(virtual.channels), "a line was not shut down"


def _stroke_log(master: SvaMaster) -> list[strokelog.StrokeRecord]:
    with master.node.sdo[Sva.STROKE_LOG.index].open("rb", block_transfer=True) as stream:
        return strokelog.decode(stream.read())


def _line_dies_mid_stroke(rig: TwoLineRig) -> None:
    _stroke_survives(rig.master, rig.bus, lambda: rig.line_a.fail("drop"),
                     lambda: rig.node_lines.active == Line.B)


def _stroke_survives(master: SvaMaster, bus: MasterLines, kill_line_a: Callable[[], None],
                     node_on_b: Callable[[], bool]) -> None:
    timeout = 30.0 * TIMEOUT_SCALE
    strokes_before = len(_stroke_log(master))
    master.command(Command.OPEN)  # sent on line A, answered on line A
    master.wait_until(lambda d: d.state == State.S10_OPENING, timeout)
    kill_line_a()  # line A dies: nothing arrives, sends vanish (no Tx error)
    died = time.monotonic()
    # The node hears the master's heartbeat on B only, for a window: it switches and says so.
    wait_until(node_on_b, 4 * EVALUATION_MS / 1000 * TIMEOUT_SCALE + 2.0)
    emcy = master.wait_for_emcy(EmcyCode.COMMUNICATION, timeout)
    # SILENT, or EVALUATION when the power-on window (0x1F60 sub 2) was still open.
    assert emcy.manufacturer[0] in (LineFault.SILENT, LineFault.EVALUATION)
    assert emcy.manufacturer[1:3] == bytes([Line.A, Line.B])
    # The stroke completes, reported by the TPDOs now on line B.
    master.wait_for(State.S5_OPEN, timeout)
    # The master's next SDO goes on A, gets no answer in SDO_TIMEOUT, is re-sent on B.
    assert master.sdo_read(Sva.ACTIVE_LINE.index, Sva.ACTIVE_LINE.subindex) == Line.B
    assert bus.current == Line.B and bus.failovers == 1
    assert bus.heard(since=died)[NODE_ID] == {Line.B}  # its heartbeat, on B only now
    # Nothing lost: the stroke is in the log, complete, at the open end.
    strokes = _stroke_log(master)
    assert len(strokes) == strokes_before + 1
    assert strokes[-1].kind == "open" and strokes[-1].end_state == State.S5_OPEN
    assert strokes[-1].end_position == pytest.approx(90.0, abs=2.0)
    assert master.sdo_read(Sva.LAST_COMMAND.index, Sva.LAST_COMMAND.subindex) == Command.OPEN
    assert master.sdo_read(Sva.LINE_SWITCHES.index, Sva.LINE_SWITCHES.subindex) >= 1


def test_line_a_dies_mid_stroke_and_nothing_is_lost(two_lines: TwoLineRig) -> None:
    _line_dies_mid_stroke(two_lines)


def test_a_command_sent_on_a_dead_line_is_re_sent_on_the_other(two_lines: TwoLineRig) -> None:
    rig, master = two_lines, two_lines.master
    rig.line_a.fail("drop")  # dead before the command: the node never sees the first copy
    master.command(Command.OPEN)  # no answer on A in SDO_TIMEOUT -> re-sent on B, answered
    assert rig.bus.failovers == 1 and rig.bus.current == Line.B
    wait_until(lambda: rig.node_lines.active == Line.B, 2.0 * TIMEOUT_SCALE)  # the master's 0x07F
    master.wait_for(State.S5_OPEN, 30.0 * TIMEOUT_SCALE)
    assert master.sdo_read(Sva.LAST_COMMAND.index, Sva.LAST_COMMAND.subindex) == Command.OPEN
    # Moved by the master's indication, not by a fault of its own: no EMCY for it.
    assert EmcyCode.COMMUNICATION not in rig.node.device.active_errors


def test_only_two_lines_let_canopen_re_send_an_sdo_request() -> None:
    n = next(_numbers)
    lines = [can.Bus(interface="virtual", channel=f"sva-hil-resend-{n}-{x}") for x in "AB"]
    node = canopen.RemoteNode(NODE_ID, canopen.import_od(str(EDS), NODE_ID))
    resend_on_other_line(node, lines[0])
    assert node.sdo.MAX_RETRIES == 1  # canopen's own: one line has no other line to try
    bus = MasterLines(lines)
    try:
        resend_on_other_line(node, bus)
        assert node.sdo.MAX_RETRIES == 2  # the first try, and a re-send on the other line
    finally:
        bus.shutdown()


@pytest.mark.socketcan
@pytest.mark.skipif(not (vcan_available("vcan0") and vcan_available("vcan1")),
                    reason="needs SocketCAN vcan0 and vcan1 (run in the vcan VM)")
def test_line_failure_on_socketcan_vcan0_vcan1() -> None:
    """In the VM: ``/work/shared/tools/vcan-vm/run -t 600 .venv/bin/pytest -m socketcan
    tests/hil/test_line_failure.py`` (vcan0 and vcan1 must both exist). Line A is failed by a
    FaultyBus around the node's vcan0 socket (nothing in vcan can cut a line)."""
    def open_line(line: int) -> can.BusABC:
        return can.Bus(interface="socketcan", channel=f"vcan{line}")

    with _rig(open_line) as rig:
        _line_dies_mid_stroke(rig)


def test_the_master_sees_the_node_on_both_lines_before_the_fault(two_lines: TwoLineRig) -> None:
    bus = two_lines.bus
    two_lines.master.sdo_write(Cia301.HEARTBEAT_PRODUCER.index, 0, 50)
    wait_until(lambda: bus.heard().get(NODE_ID) == {Line.A, Line.B}, 3.0 * TIMEOUT_SCALE)
    assert bus.failovers == 0 and bus.current == Line.A
    assert two_lines.master.sdo_read(Sva.ACTIVE_LINE.index, Sva.ACTIVE_LINE.subindex) == Line.A


# -- across processes: svanode on two loopback hubs (one hub = one line) ---------------------------
def _svamaster(env: dict[str, str], urls: tuple[str, str], *args: str) -> dict[str, Any]:
    done = run_tool("svamaster", "--bus", urls[0], "--bus", urls[1], "--node-id", "0x20",
                    *args, env=env)
    assert done.returncode == 0, done.stderr
    result: dict[str, Any] = json.loads(done.stdout)
    result["_stderr"] = done.stderr
    return result


def test_line_failure_across_processes_on_two_hubs(tmp_path: Path) -> None:
    with Hub(port=0, channel="line-a") as hub_a, Hub(port=0, channel="line-b") as hub_b:
        urls = (hub_a.url, hub_b.url)
        env = tool_env(tmp_path)
        log = tmp_path / "node.log"
        with log.open("w") as out:
            node = subprocess.Popen(
                [sys.executable, "-m", "sva.cli.svanode", "--node-id", "0x20", "--bus", urls[0],
                 "--bus", urls[1], "--speed", str(SPEED), "--params", "none",
                 "--lss-store", "none"],
                env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
        try:
            assert wait_for_text(log, "svanode: node 0x20 on ", node), log.read_text()
            _across_processes(hub_a, urls, env)
        finally:
            node.terminate()
            try:
                node.wait(TOOL_TIMEOUT)
            except subprocess.TimeoutExpired:
                node.kill()
                node.wait()


def _across_processes(hub_a: Hub, urls: tuple[str, str], env: dict[str, str]) -> None:
    shown = _svamaster(env, urls, "line", "--json", "--listen", "1.5")
    (entry,) = [n for n in shown["nodes"] if n["node_id"] == NODE_ID]
    assert entry["heartbeat_lines"] == ["A", "B"] and entry["active_line"] == Line.A
    moved = _svamaster(env, urls, "line", "--use", "B", "--json", "--listen", "0.2")
    assert [n["active_line"] for n in moved["nodes"] if n["node_id"] == NODE_ID] == [Line.B]
    back = _svamaster(env, urls, "line", "--use", "A", "--json", "--listen", "0.2")
    assert [n["active_line"] for n in back["nodes"] if n["node_id"] == NODE_ID] == [Line.A]
    bus = MasterLines([open_bus(urls[0]), open_bus(urls[1])])
    try:
        master = SvaMaster(bus, NODE_ID, EDS, sdo_timeout=SDO_TIMEOUT).connect()
        try:
            bus.start_heartbeat(MASTER_ID, 0.05)
            master.sdo_write(Cia301.EVALUATION_RESET_MS.index,
                             Cia301.EVALUATION_RESET_MS.subindex, EVALUATION_MS)
            master.ensure_operational(timeout=5.0 * TIMEOUT_SCALE)
            master.wait_for_process_data(timeout=5.0 * TIMEOUT_SCALE)
            # The node's own switch shows as its 0x07F on line B.
            _stroke_survives(master, bus, lambda: hub_a.fail_line("drop"),
                             lambda: bus.indications[Line.B] > 0)
        finally:
            master.close()
    finally:
        bus.shutdown()
    # svamaster's ordinary commands on the two lines: line A still dead, it fails over.
    closed = _svamaster(env, urls, "--sdo-timeout", "0.5", "close", "--json")
    assert closed["state"] == "S4_CLOSED"
    assert "failing over to line B" in closed["_stderr"]


# -- bad input to the two-line command line ----------------------------------------------------
def test_svamaster_line_needs_two_lines(capsys: pytest.CaptureFixture[str]) -> None:
    from sva.cli import svamaster

    assert svamaster.main(["--bus", "virtual:sva-line-one", "line"]) == 2
    assert "line needs two lines" in capsys.readouterr().err


def test_a_third_bus_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    from sva.cli import svanode

    with pytest.raises(SystemExit) as exc:
        svanode.build_parser().parse_args(["--bus", "vcan0", "--bus", "vcan1", "--bus", "vcan2"])
    assert exc.value.code == 2
    assert "--bus at most twice" in capsys.readouterr().err


@pytest.mark.parametrize("listen", ["0", "-1", "61"])
def test_svamaster_line_listen_out_of_range(listen: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    from sva.cli import svamaster

    n = next(_numbers)
    code = svamaster.main(["--bus", f"virtual:sva-ll-{n}-A", "--bus", f"virtual:sva-ll-{n}-B",
                           "line", "--listen", listen])
    assert code == 2
    assert "--listen must be in (0, 60]" in capsys.readouterr().err
