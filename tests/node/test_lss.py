"""LSS slave (CiA 305): the state machine on frames (fake clock), then the device with python
canopen's LssMaster on a virtual bus (unconfigured start, node-ID change, store, restart)."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import canopen
import pytest
from canopen.lss import LssError as CanopenLssError

from canutil import FakeClock, FrameLog
from node.conftest import EDS, wait_until
from sva.node.device import CanopenDevice
from sva.node.lss import (
    LssConfig,
    LssSlave,
    LssStore,
    default_lss_file,
    default_serial_parameter_file,
)
from sva.profile import Cia301, NmtState
from sva.profile.lss import (
    DEFAULT_BIT_TIMING,
    SUPPORTED_BIT_TIMINGS,
    UNCONFIGURED,
    LssCommand,
    LssError,
    LssState,
)

IDENTITY = (0x0000_0000, 0x5356_4101, 0x0001_0000, 0x0000_1234)
C = LssCommand


class Slave:
    """An LssSlave with a recording sender and a fake clock."""

    def __init__(self, node_id: int = UNCONFIGURED, store: LssStore | None = None,
                 identity: tuple[int, int, int, int] = IDENTITY) -> None:
        self.clock = FakeClock()
        self.sent: list[tuple[int, bytes]] = []
        self.configured_calls = 0
        self.lss = LssSlave(lambda: identity, self._send, self.clock, node_id=node_id,
                            store=store, on_configured=self._on_configured)

    def _send(self, can_id: int, data: bytes) -> None:
        self.sent.append((can_id, data))

    def _on_configured(self) -> None:
        self.configured_calls += 1

    def frame(self, cs: int, payload: bytes = b"", dlc: int = 8) -> list[bytes]:
        """Send one request; return the answers it caused."""
        before = len(self.sent)
        data = (bytes([cs]) + payload).ljust(8, b"\0")[:dlc]
        self.lss.on_request(0x7E5, data, 0.0)
        answers = self.sent[before:]
        assert all(can_id == 0x7E4 and len(d) == 8 for can_id, d in answers)
        return [d for _, d in answers]

    def u32(self, cs: int, value: int) -> list[bytes]:
        return self.frame(cs, struct.pack("<I", value))

    def configuration(self) -> None:
        assert self.frame(C.SWITCH_GLOBAL, bytes([1])) == []
        assert self.lss.state == LssState.CONFIGURATION

    def fastscan(self, id_number: int, bit: int, sub: int, following: int) -> list[bytes]:
        return self.frame(C.FASTSCAN, struct.pack("<IBBB", id_number, bit, sub, following))


def _answer(cs: int, *body: int) -> bytes:
    return bytes([cs, *body]).ljust(8, b"\0")


# ---- the state machine -----------------------------------------------------------------------
def test_switch_global_and_configure_node_id() -> None:
    s = Slave()
    assert s.frame(C.CONFIGURE_NODE_ID, bytes([5])) == []  # waiting state: ignored
    assert s.lss.pending_node_id == UNCONFIGURED
    s.configuration()
    assert s.frame(C.CONFIGURE_NODE_ID, bytes([5])) == [_answer(C.CONFIGURE_NODE_ID, 0, 0)]
    assert (s.lss.pending_node_id, s.lss.active_node_id) == (5, UNCONFIGURED)
    assert s.configured_calls == 0
    assert s.frame(C.SWITCH_GLOBAL, bytes([0])) == []
    assert s.lss.state == LssState.WAITING
    assert s.configured_calls == 1  # unconfigured node with a pending ID: reset communication
    assert s.lss.reset_communication() == 5
    assert s.lss.configured


@pytest.mark.parametrize("node_id", [0, 128, 200, 254])
def test_configure_node_id_out_of_range(node_id: int) -> None:
    s = Slave(node_id=7)
    s.configuration()
    assert s.frame(C.CONFIGURE_NODE_ID, bytes([node_id])) == [
        _answer(C.CONFIGURE_NODE_ID, LssError.NOT_SUPPORTED, 0)]
    assert s.lss.pending_node_id == 7


def test_configured_node_changes_id_at_reset_communication_only() -> None:
    s = Slave(node_id=7)
    s.configuration()
    s.frame(C.CONFIGURE_NODE_ID, bytes([UNCONFIGURED]))  # 0xFF: unconfigure
    s.frame(C.SWITCH_GLOBAL, bytes([0]))
    assert s.configured_calls == 0  # a configured node waits for NMT reset communication
    assert s.lss.active_node_id == 7
    assert s.lss.reset_communication() == UNCONFIGURED
    assert not s.lss.configured


def test_reset_node_forgets_what_was_not_stored(tmp_path: Path) -> None:
    store = LssStore(tmp_path / "lss.json")
    s = Slave(node_id=7, store=store)
    s.configuration()
    s.frame(C.CONFIGURE_NODE_ID, bytes([9]))
    s.lss.reset_node()
    assert (s.lss.pending_node_id, s.lss.state) == (7, LssState.WAITING)
    s.configuration()
    s.frame(C.CONFIGURE_NODE_ID, bytes([9]))
    s.frame(C.CONFIGURE_BIT_TIMING, bytes([0, 4]))
    assert s.frame(C.STORE_CONFIGURATION) == [_answer(C.STORE_CONFIGURATION, 0, 0)]
    assert store.load() == LssConfig(9, 4)
    s.lss.reset_node()
    assert (s.lss.pending_node_id, s.lss.pending_bit_timing) == (9, 4)


def test_store_without_store_or_when_it_fails(tmp_path: Path) -> None:
    s = Slave()
    s.configuration()
    assert s.frame(C.STORE_CONFIGURATION) == [
        _answer(C.STORE_CONFIGURATION, LssError.NOT_SUPPORTED, 0)]
    blocker = tmp_path / "file"
    blocker.write_text("x")
    s = Slave(store=LssStore(blocker / "lss.json"))  # its directory is a file
    s.configuration()
    assert s.frame(C.STORE_CONFIGURATION) == [
        _answer(C.STORE_CONFIGURATION, LssError.STORAGE_ACCESS, 0)]


def test_bit_timing_configure_and_activate() -> None:
    s = Slave(node_id=3)
    s.configuration()
    for index in range(10):
        expected = LssError.OK if index in SUPPORTED_BIT_TIMINGS else LssError.NOT_SUPPORTED
        assert s.frame(C.CONFIGURE_BIT_TIMING, bytes([0, index])) == [
            _answer(C.CONFIGURE_BIT_TIMING, expected, 0)], index
    assert s.frame(C.CONFIGURE_BIT_TIMING, bytes([1, 3])) == [  # table selector 1: none
        _answer(C.CONFIGURE_BIT_TIMING, LssError.NOT_SUPPORTED, 0)]
    assert s.lss.pending_bit_timing == 6 and s.lss.active_bit_timing == DEFAULT_BIT_TIMING
    s.frame(C.CONFIGURE_BIT_TIMING, bytes([0, 3]))
    now = s.clock()
    assert s.frame(C.ACTIVATE_BIT_TIMING, struct.pack("<H", 100)) == []
    assert s.lss.active_bit_timing == 3
    assert s.lss.muted(now + 0.199)
    assert not s.lss.muted(now + 0.2)  # silent for twice the switch delay, then free


def test_inquire_services() -> None:
    s = Slave(node_id=0x21)
    assert s.frame(C.INQUIRE_NODE_ID) == []  # waiting: ignored
    s.configuration()
    for cs, value in zip((C.INQUIRE_VENDOR, C.INQUIRE_PRODUCT, C.INQUIRE_REVISION,
                          C.INQUIRE_SERIAL), IDENTITY, strict=True):
        assert s.frame(cs) == [bytes([cs]) + struct.pack("<I", value) + bytes(3)]
    s.frame(C.CONFIGURE_NODE_ID, bytes([0x30]))
    assert s.frame(C.INQUIRE_NODE_ID) == [_answer(C.INQUIRE_NODE_ID, 0x21)]  # the active ID


def test_switch_selective() -> None:
    s = Slave(node_id=4)
    parts = (C.SWITCH_SELECTIVE_VENDOR, C.SWITCH_SELECTIVE_PRODUCT,
             C.SWITCH_SELECTIVE_REVISION, C.SWITCH_SELECTIVE_SERIAL)
    # A wrong serial number: no answer, still waiting.
    for cs, value in zip(parts, (*IDENTITY[:3], IDENTITY[3] + 1), strict=True):
        assert s.u32(cs, value) == []
    assert s.lss.state == LssState.WAITING
    # Out of order (product first): no answer.
    for cs, value in zip(parts[1:], IDENTITY[1:], strict=True):
        assert s.u32(cs, value) == []
    assert s.lss.state == LssState.WAITING
    answers = [a for cs, value in zip(parts, IDENTITY, strict=True) for a in s.u32(cs, value)]
    assert answers == [_answer(C.SWITCH_SELECTIVE_RESPONSE)]
    assert s.lss.state == LssState.CONFIGURATION
    # In the configuration state a selective switch is ignored.
    assert [a for cs, v in zip(parts, IDENTITY, strict=True) for a in s.u32(cs, v)] == []


@pytest.mark.parametrize(("bounds", "answers"), [
    ((IDENTITY[2], IDENTITY[2], IDENTITY[3], IDENTITY[3]), 1),
    ((0, 0xFFFFFFFF, 0, 0xFFFFFFFF), 1),
    ((0, 0xFFFFFFFF, IDENTITY[3] + 1, 0xFFFFFFFF), 0),
    ((IDENTITY[2] + 1, 0xFFFFFFFF, 0, 0xFFFFFFFF), 0),
])
def test_identify_remote_slave(bounds: tuple[int, int, int, int], answers: int) -> None:
    for state in (LssState.WAITING, LssState.CONFIGURATION):
        s = Slave(node_id=9)
        if state == LssState.CONFIGURATION:
            s.configuration()
        values = (IDENTITY[0], IDENTITY[1], *bounds)
        out = [a for cs, v in zip(range(C.IDENTIFY_VENDOR, C.IDENTIFY_SERIAL_HIGH + 1), values,
                                  strict=True) for a in s.u32(cs, v)]
        assert out == [_answer(C.IDENTIFY_SLAVE)] * answers


def test_identify_remote_slave_needs_the_sequence() -> None:
    s = Slave()
    values = (IDENTITY[0], IDENTITY[1], 0, 0xFFFFFFFF, 0, 0xFFFFFFFF)
    cs_values = list(zip(range(C.IDENTIFY_VENDOR, C.IDENTIFY_SERIAL_HIGH + 1), values,
                         strict=True))
    del cs_values[2]  # revision low missing
    assert [a for cs, v in cs_values for a in s.u32(cs, v)] == []


def test_identify_non_configured() -> None:
    s = Slave()
    assert s.frame(C.IDENTIFY_NON_CONFIGURED) == [_answer(C.IDENTIFY_NON_CONFIGURED_SLAVE)]
    s.configuration()
    s.frame(C.CONFIGURE_NODE_ID, bytes([5]))
    assert s.frame(C.IDENTIFY_NON_CONFIGURED) == []  # a pending node-ID: configured
    assert Slave(node_id=5).frame(C.IDENTIFY_NON_CONFIGURED) == []


def _fastscan(slaves: list[Slave]) -> list[int] | None:
    """The master's Fastscan algorithm (as canopen's LssMaster.fast_scan): a bit is 1 where no
    slave answers with it cleared."""
    def ask(id_number: int, bit: int, sub: int, following: int) -> bool:
        answers = [s.fastscan(id_number, bit, sub, following) for s in slaves]  # all hear it
        return any(answers)

    if not ask(0, 0x80, 0, 0):
        return None
    found = [0, 0, 0, 0]
    for sub in range(4):
        for bit in range(31, -1, -1):
            if not ask(found[sub], bit, sub, sub):
                found[sub] |= 1 << bit
        if not ask(found[sub], 0, sub, (sub + 1) & 3):
            return None
    return found


def test_fastscan_finds_the_lowest_of_two() -> None:
    low = Slave(identity=(*IDENTITY[:3], 0x20))
    high = Slave(identity=(*IDENTITY[:3], 0x1_0000))
    assert _fastscan([high, low]) == [*IDENTITY[:3], 0x20]
    assert low.lss.state == LssState.CONFIGURATION
    assert high.lss.state == LssState.WAITING


def test_fastscan_only_unconfigured_and_waiting() -> None:
    assert _fastscan([Slave(node_id=5)]) is None
    s = Slave()
    s.configuration()
    assert s.fastscan(0, 0x80, 0, 0) == []
    s = Slave()
    for bad in ((0, 32, 0, 0), (0, 0x81, 0, 0), (0, 5, 4, 0), (0, 5, 0, 4)):
        assert s.fastscan(*bad) == [], bad
    assert s.fastscan(0, 31, 1, 1) == []  # LSSSub 1 before sub 0 matched: silent


def test_frames_that_are_not_lss_are_ignored() -> None:
    s = Slave()
    for dlc in (0, 3, 7):
        assert s.frame(C.IDENTIFY_NON_CONFIGURED, dlc=dlc) == []
    assert s.frame(C.SWITCH_GLOBAL, bytes([2])) == []  # no such state
    assert s.lss.state == LssState.WAITING
    s.configuration()
    assert s.frame(0x99) == []
    assert s.lss.ignored == 5


# ---- the store -------------------------------------------------------------------------------
@pytest.mark.parametrize("text", [
    "", "[]", "{not json", json.dumps({"format": "x", "version": 1, "node_id": 5,
                                       "bit_timing": 6}),
    json.dumps({"format": "sva-lss-configuration", "version": 1, "node_id": 0,
                "bit_timing": 6}),
    json.dumps({"format": "sva-lss-configuration", "version": 1, "node_id": 5,
                "bit_timing": 5}),
    json.dumps({"format": "sva-lss-configuration", "version": 1, "node_id": True,
                "bit_timing": 6}),
])
def test_bad_store_file_is_ignored(tmp_path: Path, text: str) -> None:
    path = tmp_path / "lss.json"
    path.write_text(text)
    assert LssStore(path).load() is None


def test_store_round_trip_and_default_paths(tmp_path: Path) -> None:
    store = LssStore(tmp_path / "sub" / "lss.json")
    assert store.load() is None
    store.save(LssConfig(0x42, 3))
    assert store.load() == LssConfig(0x42, 3)
    env = {"SVA_STATE_DIR": str(tmp_path)}
    assert default_lss_file(0xAB, env) == tmp_path / "lss-sn-000000AB.json"
    assert default_serial_parameter_file(0xAB, env) == tmp_path / "node-sn-000000AB.json"


# ---- the device with canopen's LssMaster -----------------------------------------------------
class LssRig:
    def __init__(self, bus_factory: Callable[[], can.BusABC], store: LssStore | None) -> None:
        self.bus_factory = bus_factory
        self.store = store
        self.clock = FakeClock()
        self.log = FrameLog()
        self.network = canopen.Network(bus_factory())
        self.network.listeners.append(self.log)
        self.network.NOTIFIER_CYCLE = 0.02
        self.network.connect()
        self.devices: list[CanopenDevice] = []

    @property
    def lss(self) -> canopen.lss.LssMaster:
        return self.network.lss

    def device(self, node_id: int = UNCONFIGURED, serial: int = 0x1234) -> CanopenDevice:
        device = CanopenDevice(self.bus_factory(), node_id, EDS, clock=self.clock,
                               serial_number=serial, lss_store=self.store)
        self.devices.append(device)
        device.start()
        return device

    def sdo_node(self, node_id: int) -> canopen.RemoteNode:
        node = canopen.RemoteNode(node_id, canopen.import_od(str(EDS), node_id))
        node.sdo.RESPONSE_TIMEOUT = 1.0
        self.network.add_node(node)
        return node

    def close(self) -> None:
        for device in self.devices:
            device.stop()
        self.network.disconnect()


@pytest.fixture
def lss_rig(bus_factory: Callable[[], can.BusABC], tmp_path: Path) -> Iterator[LssRig]:
    rig = LssRig(bus_factory, LssStore(tmp_path / "lss.json"))
    try:
        yield rig
    finally:
        rig.close()


def test_unconfigured_device_answers_lss_only(lss_rig: LssRig) -> None:
    device = lss_rig.device()
    assert device.nmt_state == NmtState.INITIALISING
    lss_rig.lss.send_switch_state_global(lss_rig.lss.CONFIGURATION_STATE)
    assert lss_rig.lss.inquire_node_id() == UNCONFIGURED
    assert lss_rig.lss.inquire_lss_address(C.INQUIRE_SERIAL) == 0x1234
    lss_rig.lss.send_switch_state_global(lss_rig.lss.WAITING_STATE)
    # NMT start all, SDO requests on the COB-IDs of 0xFF and 0x7F and the timers: the node
    # sends nothing.
    mark = lss_rig.log.mark()
    lss_rig.network.send_message(0x000, bytes([0x01, 0]))
    for sdo_rx in (0x6FF, 0x67F):
        lss_rig.network.send_message(sdo_rx, bytes([0x40, 0x00, 0x10, 0, 0, 0, 0, 0]))
    device.process(lss_rig.clock.advance(5.0))
    lss_rig.lss.send_switch_state_global(lss_rig.lss.CONFIGURATION_STATE)
    assert lss_rig.lss.inquire_node_id() == UNCONFIGURED  # ...and still answers LSS
    assert [m.arbitration_id for m in lss_rig.log.frames(since=mark)] == [0x7E4]
    assert device.nmt_state == NmtState.INITIALISING


def test_configure_store_and_boot_with_the_new_id(lss_rig: LssRig) -> None:
    device = lss_rig.device()
    lss = lss_rig.lss
    lss.send_switch_state_global(lss.CONFIGURATION_STATE)
    with pytest.raises(CanopenLssError, match="LSS Error: 1"):
        lss.configure_node_id(0)
    lss.configure_node_id(0x31)
    lss.configure_bit_timing(4)
    lss.store_configuration()
    mark = lss_rig.log.mark()
    lss.send_switch_state_global(lss.WAITING_STATE)
    lss_rig.log.wait_count(0x700 + 0x31, 1, since=mark)
    assert lss_rig.log.data(0x731, since=mark) == [b"\x00"]
    assert device.node_id == 0x31 and device.nmt_state == NmtState.PRE_OPERATIONAL
    node = lss_rig.sdo_node(0x31)
    assert node.sdo.upload(Cia301.SERIAL_NUMBER.index, 4) == struct.pack("<I", 0x1234)
    assert device.get_value(Cia301.EMCY_COB_ID.index) == 0x80 + 0x31  # $NODEID default
    assert lss_rig.store is not None and lss_rig.store.load() == LssConfig(0x31, 4)
    # A restart (a new device on the same store) comes up with the stored node-ID.
    device.stop()
    restarted = CanopenDevice(lss_rig.bus_factory(), lss_rig.store.load().node_id, EDS,
                              clock=lss_rig.clock, serial_number=0x1234,
                              lss_store=lss_rig.store)
    lss_rig.devices.append(restarted)
    assert restarted._lss.active_bit_timing == 4  # the stored bit timing
    mark = lss_rig.log.mark()
    restarted.start()
    lss_rig.log.wait_count(0x731, 1, since=mark)


def test_configured_node_renumbered_by_nmt_reset(lss_rig: LssRig) -> None:
    device = lss_rig.device(node_id=0x22, serial=0x77)
    lss = lss_rig.lss
    assert lss.send_switch_state_selective(*IDENTITY[:3], 0x77)
    assert lss.inquire_node_id() == 0x22
    lss.configure_node_id(0x23)
    lss.send_switch_state_global(lss.WAITING_STATE)
    assert device.node_id == 0x22
    mark = lss_rig.log.mark()
    lss_rig.network.send_message(0x000, bytes([0x82, 0x22]))  # NMT reset communication
    lss_rig.log.wait_count(0x723, 1, since=mark)
    assert device.node_id == 0x23
    old, new = lss_rig.sdo_node(0x22), lss_rig.sdo_node(0x23)
    assert new.sdo.upload(Cia301.SERIAL_NUMBER.index, 4) == struct.pack("<I", 0x77)
    old.sdo.RESPONSE_TIMEOUT = 0.2
    with pytest.raises(canopen.SdoCommunicationError):
        old.sdo.upload(Cia301.SERIAL_NUMBER.index, 4)
    # Unconfigure it: after the next reset communication it is silent and answers LSS only.
    assert lss.send_switch_state_selective(*IDENTITY[:3], 0x77)
    lss.configure_node_id(UNCONFIGURED)
    lss.send_switch_state_global(lss.WAITING_STATE)
    lss_rig.network.send_message(0x000, bytes([0x82, 0x23]))
    wait_until(lambda: device.node_id == UNCONFIGURED)
    assert device.nmt_state == NmtState.INITIALISING
    lss.send_identify_non_configured_remote_slave()
    lss_rig.log.wait_for(lambda frames: any(
        m.arbitration_id == 0x7E4 and m.data[0] == C.IDENTIFY_NON_CONFIGURED_SLAVE
        for m in frames))


def test_fastscan_with_two_unconfigured_devices(lss_rig: LssRig) -> None:
    lss_rig.lss.RESPONSE_TIMEOUT = 0.25  # each 1 bit of an address costs one timeout
    first, second = lss_rig.device(serial=0x11), lss_rig.device(serial=0x10)
    found, address = lss_rig.lss.fast_scan()
    assert found and address == [*IDENTITY[:3], 0x10]
    lss_rig.lss.configure_node_id(0x40)
    lss_rig.lss.send_switch_state_global(lss_rig.lss.WAITING_STATE)
    wait_until(lambda: second.node_id == 0x40)
    found, address = lss_rig.lss.fast_scan()
    assert found and address == [*IDENTITY[:3], 0x11]
    lss_rig.lss.configure_node_id(0x41)
    lss_rig.lss.send_switch_state_global(lss_rig.lss.WAITING_STATE)
    wait_until(lambda: first.node_id == 0x41)
    assert lss_rig.lss.fast_scan() == (False, None)


def test_activate_bit_timing_silences_the_node(lss_rig: LssRig) -> None:
    device = lss_rig.device(node_id=0x25)
    lss = lss_rig.lss
    lss.send_switch_state_global(lss.CONFIGURATION_STATE)
    lss.configure_bit_timing(3)
    lss.activate_bit_timing(500)
    wait_until(lambda: device._lss.active_bit_timing == 3)
    # Inside the two switch delays (fake clock) the node does not answer.
    lss.RESPONSE_TIMEOUT = 0.2
    with pytest.raises(CanopenLssError):
        lss.inquire_node_id()
    lss_rig.clock.advance(1.0)
    lss.RESPONSE_TIMEOUT = 1.0
    assert lss.inquire_node_id() == 0x25


# ---- svanode's start-up and the EDS ----------------------------------------------------------
def test_svanode_node_id_store_and_parameter_file(monkeypatch: pytest.MonkeyPatch,
                                                  tmp_path: Path) -> None:
    from sva.cli.svanode import build_parser, lss_store, parameter_file, start_node_id

    monkeypatch.setenv("SVA_STATE_DIR", str(tmp_path))
    parser = build_parser()
    args = parser.parse_args(["--serial", "0x1234"])
    store = lss_store(args)
    assert store is not None and store.path == tmp_path / "lss-sn-00001234.json"
    assert parameter_file(args) == tmp_path / "node-sn-00001234.json"
    assert start_node_id(args, store) == UNCONFIGURED  # nothing stored: unconfigured
    store.save(LssConfig(0x33))
    assert start_node_id(args, store) == 0x33  # the stored node-ID
    explicit = parser.parse_args(["--serial", "0x1234", "--node-id", "0x21"])
    assert start_node_id(explicit, lss_store(explicit)) == 0x21  # --node-id wins
    assert parameter_file(explicit) == tmp_path / "node-0x21.json"
    assert lss_store(parser.parse_args(["--lss-store", "none"])) is None
    for bad in ("-1", "0x100000000", "ten"):
        with pytest.raises(SystemExit):
            parser.parse_args(["--serial", bad])


def test_eds_declares_lss_and_the_bit_rates_the_slave_accepts() -> None:
    from configparser import RawConfigParser

    from sva.cli.svanode import EDS_SERIAL_NUMBER
    from sva.profile.lss import BIT_TIMING_KBITS

    eds = RawConfigParser()
    eds.read(EDS)
    info = eds["DeviceInfo"]
    assert info["LSS_Supported"] == "1"
    declared = {index for index, kbits in BIT_TIMING_KBITS.items()
                if info.get(f"BaudRate_{kbits}") == "1"}
    assert declared == SUPPORTED_BIT_TIMINGS
    assert int(eds["1018sub4"]["DefaultValue"], 0) == EDS_SERIAL_NUMBER
    assert BIT_TIMING_KBITS[DEFAULT_BIT_TIMING] == 50  # SIIS Level 2
