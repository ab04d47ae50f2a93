"""HIL: LSS (CiA 305) with python canopen's LssMaster against in-process ActuatorNodes.

Two unconfigured actuators (distinct serial numbers) on one virtual bus are found by Fastscan,
numbered and stored by ``svamaster lss scan``, commanded under their new node-IDs, and keep
those node-IDs across a restart (svanode's start-up logic: --node-id, else the LSS store).
Then the bad-input rows of LSS: frames in the wrong state, a node-ID out of range, a selective
switch with a wrong identity, frames that are not 8 bytes long.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path

import canopen
import pytest
from canopen.lss import LssError as CanopenLssError

from sva.cli import svamaster, svanode
from sva.master.lss import eds_identity
from sva.node.app import ActuatorNode
from sva.node.lss import LssConfig
from sva.profile.lss import UNCONFIGURED, LssCommand

from .conftest import EDS, TRANSPORTS, bus_spec, scaled
from .lssrig import NodesOnOneBus, nodes_on_one_bus

SERIALS = (0x10, 0x11)
FIRST = 0x30
Capture = pytest.CaptureFixture[str]


class LssBus(NodesOnOneBus):
    def node(self, serial: int, node_id: int = UNCONFIGURED) -> ActuatorNode:
        return self.start_node(serial, node_id)

    def svamaster(self, *argv: str) -> int:
        return svamaster.main(["--bus", bus_spec(self.transport, self.channel), "--timeout",
                               str(scaled(30)), *argv])

    @property
    def lss(self) -> canopen.lss.LssMaster:
        return self.network.lss


@pytest.fixture
def lss_bus(tmp_path: Path, transport: str) -> Iterator[LssBus]:
    with nodes_on_one_bus(LssBus, tmp_path, transport) as rig:
        yield rig


@pytest.mark.parametrize("transport", TRANSPORTS, indirect=True)
def test_two_unconfigured_nodes_numbered_stored_commanded_and_restarted(
        lss_bus: LssBus, capsys: Capture) -> None:
    mark = lss_bus.log.mark()
    first, second = (lss_bus.node(serial) for serial in SERIALS)
    assert lss_bus.svamaster("lss", "identify") == svamaster.EXIT_OK
    assert "2 node(s) in range, 2 unconfigured" in capsys.readouterr().out
    assert lss_bus.svamaster("lss", "identify", "--serial-low", "0x11") == svamaster.EXIT_OK
    assert "1 node(s) in range" in capsys.readouterr().out
    assert lss_bus.log.frames(since=mark) and not set(lss_bus.boot_ups(mark))  # silent nodes

    assert lss_bus.svamaster("lss", "--lss-timeout", "0.25", "scan", "--first", hex(FIRST),
                             "--store") == svamaster.EXIT_OK
    out = capsys.readouterr().out
    assert "serial 0x00000010 -> node 0x30" in out and "serial 0x00000011 -> node 0x31" in out
    assert "2 node(s) numbered and stored" in out
    assert (first.node_id, second.node_id) == (FIRST, FIRST + 1)
    assert set(lss_bus.boot_ups(mark)) == {FIRST, FIRST + 1}
    for node_id in (FIRST, FIRST + 1):
        assert lss_bus.svamaster("--node-id", hex(node_id), "open") == svamaster.EXIT_OK
        assert "open: S5_OPEN" in capsys.readouterr().out
    assert lss_bus.store(SERIALS[0]).load() == LssConfig(FIRST)

    # Restart both as svanode does without --node-id: the stored node-IDs come back.
    for node in lss_bus.nodes:
        node.stop()
    mark = lss_bus.log.mark()
    for serial in SERIALS:
        args = svanode.build_parser().parse_args(
            ["--serial", hex(serial), "--lss-store", str(lss_bus.store(serial).path)])
        node_id = svanode.start_node_id(args, svanode.lss_store(args))
        lss_bus.node(serial, node_id)
    lss_bus.log.wait_for(lambda _: set(lss_bus.boot_ups(mark)) == {FIRST, FIRST + 1})


def test_set_id_and_store_by_serial_number(lss_bus: LssBus, capsys: Capture) -> None:
    node = lss_bus.node(SERIALS[0], node_id=0x22)
    assert lss_bus.svamaster("lss", "set-id", "0x40", "--serial", "0x10") == svamaster.EXIT_OK
    assert "node 0x22 -> 0x40" in capsys.readouterr().out
    assert node.node_id == 0x40
    assert lss_bus.store(SERIALS[0]).load() is None  # not stored yet
    assert lss_bus.svamaster("lss", "store", "--serial", "0x10") == svamaster.EXIT_OK
    assert "node 0x40 stored" in capsys.readouterr().out
    assert lss_bus.store(SERIALS[0]).load() == LssConfig(0x40)
    # A wrong serial number: nobody answers the selective switch.
    assert lss_bus.svamaster("lss", "--lss-timeout", "0.2", "set-id", "0x41",
                             "--serial", "0x99") == svamaster.EXIT_ERROR
    assert "no node with" in capsys.readouterr().err
    assert node.node_id == 0x40
    assert lss_bus.svamaster("lss", "set-id", "0x41") == svamaster.EXIT_USAGE
    capsys.readouterr()
    # The only node on the bus, addressed by a global switch.
    assert lss_bus.svamaster("lss", "set-id", "0x42", "--global") == svamaster.EXIT_OK
    assert "node 0x40 -> 0x42" in capsys.readouterr().out
    assert node.node_id == 0x42


# ---- bad input -------------------------------------------------------------------------------
def _configure(lss: canopen.lss.LssMaster, node_id: int) -> str:
    try:
        lss.configure_node_id(node_id)
    except CanopenLssError as exc:
        return str(exc)
    return "ok"


@pytest.mark.parametrize(("node_id", "answer"), [
    (0, "LSS Error: 1"), (128, "LSS Error: 1"), (200, "LSS Error: 1"), (254, "LSS Error: 1"),
    (127, "ok"), (1, "ok"),
])
def test_configure_node_id_range(lss_bus: LssBus, node_id: int, answer: str) -> None:
    node = lss_bus.node(SERIALS[0])
    lss_bus.lss.send_switch_state_global(lss_bus.lss.CONFIGURATION_STATE)
    assert _configure(lss_bus.lss, node_id) == answer
    mark = lss_bus.log.mark()
    lss_bus.lss.send_switch_state_global(lss_bus.lss.WAITING_STATE)
    if answer == "ok":
        lss_bus.log.wait_count(0x700 + node_id, 1, since=mark)
        assert node.node_id == node_id
    else:  # nothing changed: still unconfigured, still answering "non-configured"
        lss_bus.lss.send_identify_non_configured_remote_slave()
        lss_bus.log.wait_data(0x7E4, lambda d: d[0] == LssCommand.IDENTIFY_NON_CONFIGURED_SLAVE,
                              since=mark)
        assert node.node_id == UNCONFIGURED and not set(lss_bus.boot_ups(mark))


def test_services_of_the_configuration_state_ignored_while_waiting(lss_bus: LssBus) -> None:
    node = lss_bus.node(SERIALS[0], node_id=0x25)
    lss = lss_bus.lss
    lss.RESPONSE_TIMEOUT = 0.3
    mark = lss_bus.log.mark()
    assert _configure(lss, 0x26) == "No LSS response received"
    for call in (lss.store_configuration, lss.inquire_node_id,
                 lambda: lss.inquire_lss_address(LssCommand.INQUIRE_SERIAL),
                 lambda: lss.configure_bit_timing(3)):
        with pytest.raises(CanopenLssError, match="No LSS response"):
            call()
    lss.activate_bit_timing(100)
    # A configured node takes no part in Fastscan.
    assert lss.fast_scan() == (False, None)
    assert lss_bus.log.frames(0x7E4, since=mark) == []
    lss.send_switch_state_global(lss.WAITING_STATE)
    lss_bus.network.send_message(0x000, bytes([0x82, 0x25]))  # reset communication
    lss_bus.log.wait_count(0x725, 1, since=mark)  # boot-up: still 0x25
    assert node.node_id == 0x25 and lss_bus.store(SERIALS[0]).load() is None


def test_selective_switch_with_a_wrong_identity(lss_bus: LssBus) -> None:
    node = lss_bus.node(SERIALS[0], node_id=0x27)
    lss = lss_bus.lss
    lss.RESPONSE_TIMEOUT = 0.3
    vendor, product, revision = eds_identity(EDS)
    for wrong in ((vendor + 1, product, revision, SERIALS[0]),
                  (vendor, product ^ 1, revision, SERIALS[0]),
                  (vendor, product, revision + 1, SERIALS[0]),
                  (vendor, product, revision, SERIALS[1])):
        with pytest.raises(CanopenLssError, match="No LSS response"):
            lss.send_switch_state_selective(*wrong)
        assert _configure(lss, 0x28) == "No LSS response received"  # still waiting
    assert lss.send_switch_state_selective(vendor, product, revision, SERIALS[0])
    assert lss.inquire_node_id() == 0x27 == node.node_id


def test_frames_of_other_lengths_are_not_lss(lss_bus: LssBus) -> None:
    lss_bus.node(SERIALS[0])
    mark = lss_bus.log.mark()
    for data in (bytes([LssCommand.IDENTIFY_NON_CONFIGURED]),
                 bytes([LssCommand.IDENTIFY_NON_CONFIGURED]) + bytes(6),
                 bytes([LssCommand.SWITCH_GLOBAL, 1]),
                 struct.pack("<BIBB", LssCommand.FASTSCAN, 0, 0x80, 0)):
        lss_bus.network.send_message(0x7E5, data)
    # The 8-byte request behind them is answered; the short ones were not.
    lss_bus.network.send_message(0x7E5, bytes([LssCommand.IDENTIFY_NON_CONFIGURED]) + bytes(7))
    answers = lss_bus.log.wait_count(0x7E4, 1, since=mark)
    assert answers[0][0] == LssCommand.IDENTIFY_NON_CONFIGURED_SLAVE
    # The switch to configuration (2 bytes) did not happen: inquire is not answered.
    lss_bus.lss.RESPONSE_TIMEOUT = 0.3
    with pytest.raises(CanopenLssError):
        lss_bus.lss.inquire_node_id()
    assert len(lss_bus.log.frames(0x7E4, since=mark)) == 1

