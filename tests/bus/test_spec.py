"""Bus spec parsing, python-can configuration fallback and open_bus() for in-process buses."""

from __future__ import annotations

import socket
from pathlib import Path

import can
import pytest

from sva.bus import (
    DEFAULT_BITRATE,
    BusSpec,
    BusSpecError,
    open_bus,
    parse_bus_spec,
    resolve_bus_spec,
)

from .conftest import frame, recv_exactly

GOOD_SPECS = [
    # text, interface, channel, bitrate
    ("vcan0", "socketcan", "vcan0", None),
    ("can1", "socketcan", "can1", None),
    ("  vcan1 ", "socketcan", "vcan1", None),
    ("socketcan:vxcan0", "socketcan", "vxcan0", None),
    ("virtual", "virtual", "sva", None),
    ("VIRTUAL", "virtual", "sva", None),
    ("virtual:bench", "virtual", "bench", None),
    ("ws://127.0.0.1:54701/", "remote", "ws://127.0.0.1:54701/", DEFAULT_BITRATE),
    ("ws://127.0.0.1:1234", "remote", "ws://127.0.0.1:1234/", DEFAULT_BITRATE),
    ("hub://127.0.0.1:1234", "remote", "ws://127.0.0.1:1234/", DEFAULT_BITRATE),
    ("HUB://127.0.0.1:1234/", "remote", "ws://127.0.0.1:1234/", DEFAULT_BITRATE),
    ("hub://localhost", "remote", "ws://localhost:54701/", DEFAULT_BITRATE),
    ("hub", "remote", "ws://127.0.0.1:54701/", DEFAULT_BITRATE),
    ("ws://127.0.0.5:2000/can", "remote", "ws://127.0.0.5:2000/can", DEFAULT_BITRATE),
    ("ws://[::1]:5000/", "remote", "ws://[::1]:5000/", DEFAULT_BITRATE),
    ("wss://127.0.0.1:5000/", "remote", "wss://127.0.0.1:5000/", DEFAULT_BITRATE),
    ("remote:127.0.0.1:5000", "remote", "ws://127.0.0.1:5000/", DEFAULT_BITRATE),
    ("pcan:PCAN_USBBUS1", "pcan", "PCAN_USBBUS1", DEFAULT_BITRATE),
    ("kvaser:0", "kvaser", 0, DEFAULT_BITRATE),
    ("slcan:/dev/ttyACM0", "slcan", "/dev/ttyACM0", DEFAULT_BITRATE),
]


@pytest.mark.parametrize(("text", "interface", "channel", "bitrate"), GOOD_SPECS)
def test_parse_good_specs(text: str, interface: str, channel: object, bitrate: int | None) -> None:
    spec = parse_bus_spec(text)
    assert (spec.interface, spec.channel, spec.bitrate) == (interface, channel, bitrate)
    assert spec.source == "spec"
    assert spec.is_hub == (interface == "remote")


@pytest.mark.parametrize(("text", "interface", "channel", "_bitrate"), GOOD_SPECS)
def test_str_round_trips(text: str, interface: str, channel: object, _bitrate: object) -> None:
    spec = parse_bus_spec(text)
    assert parse_bus_spec(str(spec)) == spec


BAD_SPECS = [
    # text, words the error message must contain
    ("", "empty"),
    ("   ", "empty"),
    ("ws://192.168.1.10:54701/", "--allow-remote-host"),
    ("hub://example.com:1", "not a loopback address"),
    ("ws://0.0.0.0:54701/", "not a loopback address"),
    ("http://127.0.0.1:1/", "unsupported URL scheme 'http'"),
    ("ws://127.0.0.1:0/", "port 0"),
    ("ws://127.0.0.1:99999/", "malformed CAN hub URL"),
    ("ws://127.0.0.1:port/", "malformed CAN hub URL"),
    ("ws://:5000/", "names no host"),
    ("ws://user:pw@127.0.0.1:1/", "user name or password"),
    ("ws://127.0.0.1:1/?x=1", "query"),
    ("foo:bar", "unknown python-can interface 'foo'"),
    ("virtual:", "names no channel"),
    ("pcan", "names a python-can interface"),
    ("socketcan", "names a python-can interface"),
    ("socketcan:bad/name", "not a SocketCAN interface name"),
    ("averyveryverylongname0", "not a bus spec"),
    ("vcan 0", "not a bus spec"),
    ("0can", "not a bus spec"),
]


@pytest.mark.parametrize(("text", "words"), BAD_SPECS)
def test_parse_bad_specs(text: str, words: str) -> None:
    with pytest.raises(BusSpecError, match=None) as info:
        parse_bus_spec(text)
    assert words in str(info.value)
    assert isinstance(info.value, ValueError)


def test_remote_host_needs_explicit_permission() -> None:
    spec = parse_bus_spec("ws://192.168.1.10:54701/", allow_remote_host=True)
    assert spec.channel == "ws://192.168.1.10:54701/"
    spec = parse_bus_spec("hub://canbridge.example:9000", allow_remote_host=True)
    assert spec.channel == "ws://canbridge.example:9000/"


@pytest.mark.parametrize("bitrate", [0, -1, True, 2.5, "500"])
def test_bad_bitrate(bitrate: object) -> None:
    with pytest.raises(BusSpecError, match="bit rate"):
        parse_bus_spec("vcan0", bitrate=bitrate)  # type: ignore[arg-type]


def test_bitrate_override() -> None:
    assert parse_bus_spec("pcan:PCAN_USBBUS1", bitrate=250_000).bitrate == 250_000
    assert parse_bus_spec("hub", bitrate=125_000).bitrate == 125_000
    # Recorded for SocketCAN (python-can ignores it there; ip link sets it).
    assert parse_bus_spec("can0", bitrate=125_000).bitrate == 125_000


def test_bus_kwargs() -> None:
    spec = BusSpec("pcan", "PCAN_USBBUS1", 50_000, {"fd": False})
    assert spec.bus_kwargs() == {
        "interface": "pcan",
        "channel": "PCAN_USBBUS1",
        "bitrate": 50_000,
        "fd": False,
    }
    assert "bitrate" not in parse_bus_spec("vcan0").bus_kwargs()


# -- resolve_bus_spec: arguments and python-can configuration ---------------------------------


@pytest.mark.usefixtures("isolated_can_config")
class TestResolve:
    def test_default_without_any_configuration(self) -> None:
        spec = resolve_bus_spec()
        assert (spec.interface, spec.channel, spec.source) == ("virtual", "sva", "default")

    def test_spec_wins(self) -> None:
        spec = resolve_bus_spec("vcan1", bitrate=125_000)
        assert (spec.interface, spec.channel, spec.bitrate) == ("socketcan", "vcan1", 125_000)

    def test_spec_and_interface_conflict(self) -> None:
        with pytest.raises(BusSpecError, match="not both"):
            resolve_bus_spec("vcan0", interface="socketcan")
        with pytest.raises(BusSpecError, match="not both"):
            resolve_bus_spec("vcan0", channel="vcan1")

    def test_busspec_passes_through(self) -> None:
        spec = parse_bus_spec("pcan:PCAN_USBBUS1")
        assert resolve_bus_spec(spec) is spec
        assert resolve_bus_spec(spec, bitrate=500_000).bitrate == 500_000

    def test_interface_and_channel(self) -> None:
        spec = resolve_bus_spec(interface="socketcan", channel="vcan0")
        assert (spec.interface, spec.channel, spec.source) == ("socketcan", "vcan0", "arguments")
        spec = resolve_bus_spec(interface="remote", channel="127.0.0.1:6000")
        assert (spec.interface, spec.channel) == ("remote", "ws://127.0.0.1:6000/")
        spec = resolve_bus_spec(interface="virtual")
        assert (spec.interface, spec.channel) == ("virtual", "sva")
        spec = resolve_bus_spec(interface="pcan")
        assert (spec.interface, spec.channel, spec.bitrate) == ("pcan", None, DEFAULT_BITRATE)

    def test_interface_errors(self) -> None:
        with pytest.raises(BusSpecError, match="unknown python-can interface 'bogus'"):
            resolve_bus_spec(interface="bogus", channel="x")
        with pytest.raises(BusSpecError, match="needs a channel"):
            resolve_bus_spec(interface="socketcan")
        with pytest.raises(BusSpecError, match="not a loopback"):
            resolve_bus_spec(interface="remote", channel="ws://10.1.2.3:5/")

    def test_channel_alone_is_a_spec(self) -> None:
        spec = resolve_bus_spec(channel="vcan0")
        assert (spec.interface, spec.channel, spec.source) == ("socketcan", "vcan0", "arguments")
        assert resolve_bus_spec(channel="hub://127.0.0.1:7").channel == "ws://127.0.0.1:7/"

    def test_environment(self, monkeypatch: pytest.MonkeyPatch) -> None:
        monkeypatch.setenv("CAN_INTERFACE", "socketcan")
        monkeypatch.setenv("CAN_CHANNEL", "vcan1")
        spec = resolve_bus_spec()
        assert (spec.interface, spec.channel, spec.source) == ("socketcan", "vcan1", "config")
        # -c keeps the configured interface (python-can's convention).
        assert resolve_bus_spec(channel="vcan7").channel == "vcan7"

    def test_environment_bitrate(self, monkeypatch: pytest.MonkeyPatch) -> None:
        monkeypatch.setenv("CAN_INTERFACE", "pcan")
        monkeypatch.setenv("CAN_CHANNEL", "PCAN_USBBUS1")
        assert resolve_bus_spec().bitrate == DEFAULT_BITRATE
        monkeypatch.setenv("CAN_BITRATE", "250000")
        assert resolve_bus_spec().bitrate == 250_000
        assert resolve_bus_spec(bitrate=125_000).bitrate == 125_000

    def test_environment_context(self, monkeypatch: pytest.MonkeyPatch) -> None:
        monkeypatch.setenv("CAN_INTERFACE_BENCH", "virtual")
        monkeypatch.setenv("CAN_CHANNEL_BENCH", "bench")
        assert resolve_bus_spec().source == "default"
        spec = resolve_bus_spec(config_context="BENCH")
        assert (spec.interface, spec.channel) == ("virtual", "bench")

    def test_bad_configured_interface(self, monkeypatch: pytest.MonkeyPatch) -> None:
        monkeypatch.setenv("CAN_INTERFACE", "nonsense")
        with pytest.raises(BusSpecError, match="nonsense"):
            resolve_bus_spec()

    def test_configured_hub_must_be_loopback(self, monkeypatch: pytest.MonkeyPatch) -> None:
        monkeypatch.setenv("CAN_CONFIG", '{"interface": "remote", "channel": "ws://10.0.0.1:1/"}')
        with pytest.raises(BusSpecError, match="not a loopback"):
            resolve_bus_spec()
        assert resolve_bus_spec(allow_remote_host=True).channel == "ws://10.0.0.1:1/"

    def test_config_file(self, isolated_can_config: Path) -> None:
        isolated_can_config.write_text(
            "[default]\ninterface = virtual\nchannel = from-file\nreceive_own_messages = True\n"
            "[bench]\ninterface = socketcan\nchannel = vcan1\n"
        )
        spec = resolve_bus_spec()
        assert (spec.interface, spec.channel, spec.source) == ("virtual", "from-file", "config")
        assert spec.options == {"receive_own_messages": True}
        spec = resolve_bus_spec(config_context="bench")
        assert (spec.interface, spec.channel) == ("socketcan", "vcan1")


# -- open_bus ----------------------------------------------------------------------------------


@pytest.mark.usefixtures("isolated_can_config")
def test_open_default_bus_is_virtual_sva() -> None:
    with open_bus() as a, open_bus("virtual:sva") as b:
        assert a.channel_info == "Virtual bus channel sva"
        a.send(frame(0x181, [1, 2]))
        (got,) = recv_exactly(b, 1)
        assert (got.arbitration_id, bytes(got.data)) == (0x181, b"\x01\x02")


def test_open_virtual_with_options() -> None:
    with open_bus("virtual:spec-test", receive_own_messages=True) as a:
        a.send(frame(0x100))
        assert recv_exactly(a, 1)[0].arbitration_id == 0x100
    with (
        open_bus(
            interface="virtual",
            channel="spec-test-2",
            can_filters=[{"can_id": 1, "can_mask": 0x7FF}],
        ) as a,
        open_bus("virtual:spec-test-2") as b,
    ):
        b.send(frame(2))
        b.send(frame(1))
        assert recv_exactly(a, 1)[0].arbitration_id == 1


def _closed_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_open_hub_nobody_listening() -> None:
    url = f"ws://127.0.0.1:{_closed_port()}/"
    with pytest.raises(can.CanInitializationError, match="cannot connect to CAN hub ws://127"):
        open_bus(url)


def test_open_bad_spec_raises_before_opening() -> None:
    with pytest.raises(BusSpecError):
        open_bus("ws://8.8.8.8:1/")
