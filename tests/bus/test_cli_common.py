"""sva.cli.common: the shared --bus/-i/-c/-b, -v/-q and node id argument helpers."""

from __future__ import annotations

import argparse
import contextlib
import errno
import logging
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import can
import pytest

from sva.bus import DEFAULT_BITRATE, parse_bus_spec
from sva.cli import common
from sva.cli.common import (
    THIRD_PARTY_LOGGERS,
    add_bus_arguments,
    add_logging_arguments,
    bus_from_args,
    bus_spec_from_args,
    configure_logging,
    parse_node_id,
    pipe_safe,
)

from .conftest import frame, recv_exactly


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="svatest")
    add_bus_arguments(parser)
    add_logging_arguments(parser)
    parser.add_argument("--node-id", type=parse_node_id)
    return parser


@pytest.mark.parametrize(
    ("text", "value"),
    [("32", 32), ("0x20", 32), ("0X7f", 127), ("1", 1), ("127", 127), (" 0x01 ", 1), ("032", 32)],
)
def test_parse_node_id(text: str, value: int) -> None:
    assert parse_node_id(text) == value


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("0", "out of range"),
        ("128", "out of range"),
        ("0x80", "out of range"),
        ("-1", "out of range"),
        ("", "invalid node id"),
        ("0x", "invalid node id"),
        ("twenty", "invalid node id"),
        ("1.5", "invalid node id"),
        ("0b101", "invalid node id"),
    ],
)
def test_parse_node_id_rejects(text: str, words: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match=words):
        parse_node_id(text)


def test_node_id_argparse_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        make_parser().parse_args(["--node-id", "200"])
    assert info.value.code == 2
    assert "argument --node-id: node id '200' out of range: must be 1..127" in (
        capsys.readouterr().err
    )


@pytest.mark.usefixtures("isolated_can_config")
@pytest.mark.parametrize(
    ("argv", "interface", "channel", "bitrate"),
    [
        ([], "virtual", "sva", None),
        (["--bus", "vcan0"], "socketcan", "vcan0", None),
        (["--bus", "hub://127.0.0.1:5000"], "remote", "ws://127.0.0.1:5000/", DEFAULT_BITRATE),
        (["--bus", "hub", "-b", "125000"], "remote", "ws://127.0.0.1:54701/", 125_000),
        (["-i", "socketcan", "-c", "can1"], "socketcan", "can1", None),
        (["-i", "pcan", "-c", "PCAN_USBBUS1", "-b", "250000"], "pcan", "PCAN_USBBUS1", 250_000),
        (["-c", "vcan1"], "socketcan", "vcan1", None),
        (
            ["--bus", "ws://10.0.0.2:54701/", "--allow-remote-host"],
            "remote",
            "ws://10.0.0.2:54701/",
            DEFAULT_BITRATE,
        ),
    ],
)
def test_bus_spec_from_args(
    argv: list[str], interface: str, channel: object, bitrate: int | None
) -> None:
    parser = make_parser()
    spec = bus_spec_from_args(parser.parse_args(argv), parser)
    assert (spec.interface, spec.channel, spec.bitrate) == (interface, channel, bitrate)


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--bus", "ws://10.0.0.2:54701/"], "--allow-remote-host"),
        (["--bus", "vcan0", "-c", "vcan1"], "not both"),
        (["--bus", "nonsense:x"], "unknown python-can interface"),
        (["-i", "socketcan"], "needs a channel"),
        # python-can's -b takes any int; the bus spec checks it
        (["--bus", "virtual", "-b", "0"], "positive integer"),
    ],
)
def test_bad_bus_arguments_exit_2(
    argv: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = make_parser()
    with pytest.raises(SystemExit) as info:
        bus_spec_from_args(parser.parse_args(argv), parser)
    assert info.value.code == 2
    assert words in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["-i", "bogus"], "invalid choice"),
        (["-b", "fast"], "invalid int value"),
    ],
)
def test_bad_bus_options_rejected_by_argparse(
    argv: list[str], words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit):
        make_parser().parse_args(argv)
    assert words in capsys.readouterr().err


def test_bus_from_args_opens_the_bus() -> None:
    parser = make_parser()
    args = parser.parse_args(["--bus", "virtual:cli-common"])
    with bus_from_args(args, parser) as a, bus_from_args(args, receive_own_messages=True) as b:
        a.send(frame(0x701, [0]))
        assert recv_exactly(b, 1)[0].arbitration_id == 0x701


@contextlib.contextmanager
def _logging_restored(names: Sequence[str] = ()) -> Iterator[logging.Logger]:
    """The root logger without pytest's handlers (kept out of basicConfig(force=True)); its
    level and handlers, and the levels of the loggers ``names``, are restored after."""
    root = logging.getLogger()
    saved_level, saved_handlers = root.level, list(root.handlers)
    saved = {name: logging.getLogger(name).level for name in names}
    for handler in saved_handlers:
        root.removeHandler(handler)
    try:
        yield root
    finally:
        for handler in list(root.handlers):
            root.removeHandler(handler)
            handler.close()
        for handler in saved_handlers:
            root.addHandler(handler)
        root.setLevel(saved_level)
        for name, saved_level_of in saved.items():
            logging.getLogger(name).setLevel(saved_level_of)


@pytest.mark.parametrize(
    ("argv", "default", "level"),
    [
        ([], logging.WARNING, logging.WARNING),
        (["-v"], logging.WARNING, logging.INFO),
        (["-vv"], logging.WARNING, logging.DEBUG),
        (["-vvvv"], logging.WARNING, logging.DEBUG),
        (["-q"], logging.WARNING, logging.ERROR),
        (["-qqqq"], logging.WARNING, logging.CRITICAL),
        (["-q"], logging.INFO, logging.WARNING),
        (["-v", "-q"], logging.INFO, logging.INFO),
    ],
)
def test_configure_logging(argv: list[str], default: int, level: int) -> None:
    with _logging_restored() as root:
        assert configure_logging(make_parser().parse_args(argv), default_level=default) == level
        assert root.level == level
        assert len(root.handlers) == 1


# -- which bus: --bus/-i/-c > $SVA_BUS > python-can configuration > default -----------------
@pytest.mark.parametrize(
    ("argv", "env", "canrc", "expected", "source"),
    [
        ([], {}, None, "virtual:sva", "default"),
        ([], {}, "[default]\ninterface = virtual\nchannel = from-file\n",
         "virtual:from-file", "config"),
        ([], {"CAN_INTERFACE": "virtual", "CAN_CHANNEL": "from-env"}, None,
         "virtual:from-env", "config"),
        ([], {"SVA_BUS": "virtual:sva-bus", "CAN_INTERFACE": "virtual"},
         "[default]\ninterface = virtual\nchannel = from-file\n", "virtual:sva-bus", "SVA_BUS"),
        (["--bus", "vcan3"], {"SVA_BUS": "virtual:sva-bus"}, None, "vcan3", "spec"),
        (["-i", "virtual", "-c", "x"], {"SVA_BUS": "vcan1"}, None, "virtual:x", "arguments"),
        (["-c", "vcan2"], {"SVA_BUS": "vcan1"}, None, "vcan2", "arguments"),
        ([], {"SVA_BUS": "  "}, None, "virtual:sva", "default"),  # blank: not set
    ],
)
def test_bus_precedence(
    argv: list[str],
    env: dict[str, str],
    canrc: str | None,
    expected: str,
    source: str,
    isolated_can_config: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv("SVA_BUS", raising=False)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    if canrc is not None:
        isolated_can_config.write_text(canrc)
    parser = make_parser()
    spec = bus_spec_from_args(parser.parse_args(argv), parser)
    assert (str(spec), spec.source) == (expected, source)


def test_bad_sva_bus_names_the_variable(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("SVA_BUS", "nonsense:x")
    parser = make_parser()
    with pytest.raises(SystemExit) as info:
        bus_spec_from_args(parser.parse_args([]), parser)
    assert info.value.code == 2
    assert "$SVA_BUS='nonsense:x'" in capsys.readouterr().err


def test_python_can_bus_options_reach_the_bus() -> None:
    # python-can's own CLI options (can.cli) go to the interface as python-can's tools pass
    # them: --bus-kwargs values cast as can.cli casts them
    parser = make_parser()
    args = parser.parse_args(
        ["--bus", "virtual:cli-kw", "--bus-kwargs", "preserve_timestamps=True"]
    )
    with bus_from_args(args) as bus:
        assert bus.preserve_timestamps is True  # type: ignore[attr-defined]


def test_options_absent_leave_no_attribute() -> None:
    # SUPPRESS defaults: a sub-command parser may repeat them without overwriting the
    # main parser's values
    args = make_parser().parse_args([])
    for name in ("bus", "interface", "channel", "bitrate", "allow_remote_host"):
        assert name not in args


def test_third_party_loggers_stay_at_warning_unless_verbose() -> None:
    with _logging_restored(THIRD_PARTY_LOGGERS):
        configure_logging(make_parser().parse_args([]), default_level=logging.INFO)
        assert not logging.getLogger("canopen.sdo.server").isEnabledFor(logging.INFO)
        assert logging.getLogger("sva.node.app").isEnabledFor(logging.INFO)
        configure_logging(make_parser().parse_args(["-v"]), default_level=logging.INFO)
        assert logging.getLogger("canopen.sdo.server").isEnabledFor(logging.DEBUG)
        configure_logging(make_parser().parse_args(["-qq"]), default_level=logging.INFO)
        assert not logging.getLogger("canopen").isEnabledFor(logging.WARNING)


def test_pipe_safe_turns_a_closed_stdout_into_status_0(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[str] = []
    # not the test process's own stdout: record that it would be pointed at /dev/null
    monkeypatch.setattr(common, "_silence_stdout", lambda: calls.append("silenced"))

    @pipe_safe
    def tool(argv: Sequence[str] | None = None) -> int:
        calls.append("ran")
        raise BrokenPipeError(32, "Broken pipe")

    @pipe_safe
    def failing(argv: Sequence[str] | None = None) -> int:
        raise OSError(5, "I/O error")  # any other OSError is the tool's business

    assert tool([]) == 0 and calls == ["ran", "silenced"]
    with pytest.raises(OSError, match="I/O error"):
        failing([])


@pytest.mark.parametrize(
    ("code", "words"),
    [
        (errno.EAFNOSUPPORT, "this kernel has no SocketCAN"),  # this machine: no vcan module
        (errno.ENODEV, "no network interface vcan7"),  # module there, interface not made
    ],
)
def test_socketcan_open_failure_says_what_to_do(
    code: int, words: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    def refuse(**_: object) -> can.BusABC:
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(can, "Bus", refuse)
    with pytest.raises(can.CanInitializationError) as info:
        parse_bus_spec("vcan7").open()
    text = str(info.value)
    assert words in text and "scripts/setup-vcan.sh" in text and "--bus hub" in text


def test_other_open_failures_get_no_vcan_hint(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(**_: object) -> can.BusABC:
        raise OSError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(can, "Bus", refuse)
    with pytest.raises(can.CanInitializationError) as info:
        parse_bus_spec("vcan7").open()
    assert str(info.value) == "cannot open CAN bus vcan7: [Errno 13] Permission denied"
