"""svamaster CLI: main([...]) against an in-process node on a virtual channel."""

from __future__ import annotations

import json
import threading

import pytest

from sva.cli.svamaster import (
    EXIT_ERROR,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_TIMEOUT,
    EXIT_UNEXPECTED,
    main,
)
from sva.master import SvaMaster
from sva.node.app import ActuatorNode
from sva.profile import REFUSAL_TEXT, NmtState, Refusal, SensorFlags, State, Sva

from .conftest import (
    TIMEOUT,
    BusFactory,
    FakeClock,
    NodeDriver,
    driven,
    make_node,
    node_position,
    node_state,
    wait_until,
)

Capture = pytest.CaptureFixture[str]


def run(channel: str, *argv: str) -> int:
    return main(["--bus", f"virtual:{channel}", "--timeout", str(TIMEOUT), *argv])


def test_open_waits_for_s5_with_progress(node: ActuatorNode, channel: str,
                                         capsys: Capture) -> None:
    assert run(channel, "open") == EXIT_OK
    out, err = capsys.readouterr()
    assert "open: S5_OPEN after" in out
    assert "S10_OPENING" in err and "position" in err  # the progress display
    assert node_state(node) == State.S5_OPEN
    assert node.device.nmt_state == NmtState.OPERATIONAL  # put OPERATIONAL first
    assert node_position(node) > 89.0


def test_close_hold_and_goto(node: ActuatorNode, channel: str, capsys: Capture) -> None:
    assert run(channel, "goto", "45") == EXIT_OK
    assert "goto: S6_HOLDING" in capsys.readouterr().out
    assert abs(node_position(node) - 45.0) < 1.5
    assert run(channel, "close") == EXIT_OK
    assert "close: S4_CLOSED" in capsys.readouterr().out
    assert node_state(node) == State.S4_CLOSED


def test_status_json(node: ActuatorNode, channel: str, capsys: Capture) -> None:
    assert run(channel, "status", "--json", "--estimates") == EXIT_OK
    status = json.loads(capsys.readouterr().out)
    assert status["node_id"] == 0x20 and status["nmt_state"] == "OPERATIONAL"
    assert status["state"] == "S4_CLOSED" and status["state_code"] == 4
    assert status["position"]["source"] == "sensor"
    assert abs(status["position"]["value"]) < 1.0
    assert status["torque"]["source"] == "sensor"
    assert status["twin"]["via"] == "tpdo" and status["twin"]["position"] is not None
    assert 0.0 < status["estimates"]["eta_open"]["value"] <= 1.0
    assert status["estimates"]["coulomb_friction_nm"]["variance"] > 0.0
    assert status["error_register"] == 0 and status["active_emcy"] == []


def test_status_text(node: ActuatorNode, channel: str, capsys: Capture) -> None:
    assert run(channel, "status") == EXIT_OK
    out = capsys.readouterr().out
    assert "state S4_CLOSED" in out and "source sensor" in out and "error register" in out
    assert "eta open" not in out  # parameters the twin estimates: only with --estimates
    assert run(channel, "status", "--estimates") == EXIT_OK
    assert "eta open" in capsys.readouterr().out


def test_refusal_exits_3_with_the_reason(node: ActuatorNode, channel: str,
                                        capsys: Capture) -> None:
    assert run(channel, "esd") == EXIT_OK
    assert node_state(node) == State.S8_SAFE
    capsys.readouterr()
    assert run(channel, "open") == EXIT_REFUSED
    err = capsys.readouterr().err
    assert REFUSAL_TEXT[Refusal.ESD_LATCHED] in err and "ESD_LATCHED" in err
    assert node_state(node) == State.S8_SAFE
    assert run(channel, "preload") == EXIT_OK
    assert node_state(node) == State.S4_CLOSED


def test_timeout_exits_4(driver: NodeDriver, channel: str, capsys: Capture) -> None:
    opening = driver.hold_at(lambda n: node_state(n) == State.S10_OPENING)  # never arrives
    try:
        assert main(["--bus", f"virtual:{channel}", "--timeout", "0.1", "open"]) \
            == EXIT_TIMEOUT
    finally:
        opening.release()
    assert "timed out" in capsys.readouterr().err
    assert opening.reached  # the command was sent


def test_no_wait_returns_at_once(driver: NodeDriver, channel: str, capsys: Capture) -> None:
    opening = driver.hold_at(lambda n: node_state(n) == State.S10_OPENING)
    try:
        assert run(channel, "open", "--no-wait") == EXIT_OK
        assert "open: accepted" in capsys.readouterr().out
        assert node_state(driver.node) == State.S10_OPENING
    finally:
        opening.release()


def test_esd_while_opening_fails_the_open_wait(driver: NodeDriver, channel: str,
                                               capsys: Capture) -> None:
    # The node stands at 5 deg until the ESD is in, so that it lands mid-stroke however
    # long the second CLI run takes to connect.
    mid = driver.hold_at(lambda n: node_position(n) > 5.0)
    # and then in S7 until the open has ended: its wait cannot skip S7 for S8
    esd = driver.hold_at(lambda n: node_state(n) == State.S7_ESD)
    codes: list[int] = []
    opener = threading.Thread(target=lambda: codes.append(run(channel, "open")))
    opener.start()
    try:
        mid.wait_reached()
        # --no-start: the frozen node sends no TPDO that the start could wait for (and it
        # is OPERATIONAL already)
        assert run(channel, "esd", "--no-start", "--no-wait") == EXIT_OK
    finally:
        mid.release()
        opener.join(TIMEOUT * 3)
        esd.release()
    assert codes == [EXIT_UNEXPECTED]
    assert "went to S7_ESD" in capsys.readouterr().err


def test_fault_inject_and_clear(node: ActuatorNode, channel: str, capsys: Capture) -> None:
    assert run(channel, "fault", "inject", "--sensor", "position", "--kind", "zero_volt") \
        == EXIT_OK
    assert "ZERO_VOLT" in capsys.readouterr().out
    substituted = SensorFlags.FAULTY | SensorFlags.SUBSTITUTED
    wait_until(lambda: substituted in SensorFlags(int(node.device.get_value(
        *Sva.POSITION_FLAGS.key))))
    assert run(channel, "status", "--json") == EXIT_OK
    status = json.loads(capsys.readouterr().out)
    assert status["position"]["source"] == "twin"
    assert "FAULTY" in status["position"]["flags"]["names"]
    assert run(channel, "fault", "clear", "--sensor", "position") == EXIT_OK
    assert "cleared" in capsys.readouterr().out
    wait_until(lambda: SensorFlags.INJECTED not in SensorFlags(int(node.device.get_value(
        *Sva.POSITION_FLAGS.key))))


def test_fault_inject_without_test_mode_is_refused(buses: BusFactory, clock: FakeClock,
                                                  channel: str, capsys: Capture) -> None:
    node = make_node(buses, clock, test_mode=False)
    with driven(node, clock):
        assert run(channel, "fault", "inject", "--sensor", "torque", "--kind", "STUCK",
                   "--value", "100") == EXIT_REFUSED
        assert "--test-mode" in capsys.readouterr().err
        assert int(node.device.get_value(*Sva.TORQUE_FLAGS.key)) == 0


def test_nmt_commands(node: ActuatorNode, channel: str, capsys: Capture) -> None:
    assert run(channel, "nmt", "start") == EXIT_OK
    assert node.device.nmt_state == NmtState.OPERATIONAL
    assert "OPERATIONAL" in capsys.readouterr().out
    assert run(channel, "nmt", "stop") == EXIT_OK
    assert node.device.nmt_state == NmtState.STOPPED
    assert run(channel, "nmt", "preop", "--no-wait") == EXIT_OK
    wait_until(lambda: node.device.nmt_state == NmtState.PRE_OPERATIONAL)
    assert run(channel, "nmt", "reset") == EXIT_OK
    # boot-up received: PRE-OPERATIONAL again
    assert node.device.nmt_state == NmtState.PRE_OPERATIONAL


def test_monitor_prints_live_lines(node: ActuatorNode, channel: str, capsys: Capture) -> None:
    # the node runs free: frames come all the time, one line per 0.1 s of wall clock
    assert run(channel, "monitor", "--duration", "1.0", "--interval", "0.1") == EXIT_OK
    lines = capsys.readouterr().out.splitlines()
    data = [line for line in lines[1:] if "S4_CLOSED" in line]
    assert len(data) >= 3, lines
    assert "sensor" in data[-1]


def test_no_node_is_an_error(channel: str, buses: BusFactory, capsys: Capture) -> None:
    buses()  # the channel exists, nobody answers
    assert main(["--bus", f"virtual:{channel}", "--sdo-timeout", "0.1", "status"]) \
        == EXIT_ERROR
    assert "No SDO response" in capsys.readouterr().err


def test_bad_usage(capsys: Capture) -> None:
    for argv in (["--node-id", "200", "status"], ["fault", "inject", "--sensor", "position",
                                                  "--kind", "MELTED"], ["nmt", "explode"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
    assert "MELTED" in capsys.readouterr().err


def test_reset_after_a_fault(node: ActuatorNode, channel: str, buses: BusFactory,
                             capsys: Capture) -> None:
    with SvaMaster(buses(), node.node_id) as master:
        # stroke timeout 5 s (simulated): a stroke takes ~10
        master.sdo_write(*Sva.STROKE_TIMEOUT_S.key, 5)
    assert run(channel, "open") == EXIT_UNEXPECTED
    assert "went to S11_FAULT" in capsys.readouterr().err
    assert run(channel, "open") == EXIT_REFUSED
    assert REFUSAL_TEXT[Refusal.FAULT_ACTIVE] in capsys.readouterr().err
    assert run(channel, "reset") == EXIT_OK
    assert "reset: S8_SAFE" in capsys.readouterr().out
    assert node_state(node) == State.S8_SAFE


# -- where the options go ------------------------------------------------------------------
@pytest.mark.parametrize(
    "argv",
    [
        ["--bus", "ws://127.0.0.1:5000/", "--node-id", "0x21", "status"],
        ["status", "--bus", "ws://127.0.0.1:5000/", "--node-id", "0x21"],
        ["--node-id", "0x21", "fault", "inject", "--sensor", "position", "--kind", "STUCK",
         "--bus", "ws://127.0.0.1:5000/"],
        ["nmt", "start", "-i", "remote", "-c", "127.0.0.1:5000", "--node-id", "33"],
    ],
)
def test_bus_and_node_before_or_after_the_sub_command(argv: list[str]) -> None:
    from sva.cli.common import bus_spec_from_args
    from sva.cli.svamaster import build_parser

    parser = build_parser()
    args = parser.parse_args(argv)
    assert args.node_id == 0x21
    assert str(bus_spec_from_args(args, parser)) == "ws://127.0.0.1:5000/"


def test_an_option_after_the_sub_command_wins() -> None:
    from sva.cli.svamaster import build_parser

    args = build_parser().parse_args(["--timeout", "60", "--bus", "vcan0", "close",
                                      "--timeout", "30", "--bus", "vcan1"])
    assert (args.timeout, args.bus) == (30.0, "vcan1")
    args = build_parser().parse_args(["--timeout", "7", "close"])  # demo.sh's form
    assert (args.timeout, args.no_wait, args.no_start) == (7.0, False, False)


@pytest.mark.parametrize(
    "argv",
    [
        ["status", "--no-wait"],  # status waits for nothing it could skip
        ["monitor", "--no-wait"],
        ["fault", "inject", "--sensor", "position", "--kind", "STUCK", "--timeout", "3"],
        ["fault", "clear", "--sensor", "position", "--no-wait"],
        ["nmt", "start", "--no-start"],
    ],
)
def test_options_a_command_would_ignore_are_refused(argv: list[str], capsys: Capture) -> None:
    from sva.cli.svamaster import build_parser

    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(argv)
    assert info.value.code == 2
    assert "unrecognized arguments" in capsys.readouterr().err


def test_no_start_no_wait_timeout_where_they_act() -> None:
    from sva.cli.svamaster import build_parser

    parser = build_parser()
    assert parser.parse_args(["open", "--no-start", "--no-wait", "--timeout", "5"]).no_wait
    assert parser.parse_args(["status", "--no-start", "--timeout", "5"]).no_start
    assert parser.parse_args(["nmt", "reset", "--no-wait", "--timeout", "5"]).timeout == 5.0


def test_refusal_not_allowed_in_state_names_the_state(node: ActuatorNode, channel: str,
                                                      capsys: Capture) -> None:
    assert node_state(node) == State.S4_CLOSED
    assert run(channel, "hold") == EXIT_REFUSED  # HOLD while closed
    err = capsys.readouterr().err
    assert "hold refused by node 0x20: command not allowed in the present state: S4_CLOSED " \
           "(NOT_ALLOWED_IN_STATE)" in err
    assert node_state(node) == State.S4_CLOSED


def test_no_answer_names_the_bus(channel: str, buses: BusFactory, capsys: Capture) -> None:
    buses()
    assert main(["--bus", f"virtual:{channel}", "--sdo-timeout", "0.1", "--node-id", "5",
                 "status"]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert f"no answer from node 0x05 on virtual:{channel}: is svanode running? " \
           "right --node-id? node STOPPED?" in err
