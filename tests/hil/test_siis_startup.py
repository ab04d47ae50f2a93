"""HIL: the SIIS start-up, with python canopen's master classes against in-process ActuatorNodes.

Two unconfigured actuators powered up in bootloader mode (autostart off, distinct serial
numbers) on one virtual bus are found by Fastscan (``LssMaster.fast_scan``), numbered and
stored, started from bootloader mode through 0x1F51 (``RemoteNode``'s NMT and SDO) and
commanded; a restart (new node objects on the same LSS store files) keeps their node-IDs, and
``svamaster boot`` starts them again. Then ``svamaster boot --stop / --reset`` with --json.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import canopen
import pytest

from sva.cli import svamaster, svanode
from sva.node.app import ActuatorNode
from sva.node.program import software_identification
from sva.profile import Command, State
from sva.profile.lss import UNCONFIGURED
from sva.profile.program import ProgramStatus

from .conftest import (
    EDS,
    SPEED,
    TRANSPORTS,
    bus_spec,
    master_dictionary,
    poll_until,
    scaled,
)
from .lssrig import NodesOnOneBus, nodes_on_one_bus

SERIALS = (0x21, 0x22)
FIRST = 0x38
Capture = pytest.CaptureFixture[str]


class SiisBus(NodesOnOneBus):
    def power_up(self, serial: int, node_id: int = UNCONFIGURED) -> ActuatorNode:
        """A node powered up the SIIS way: bootloader mode."""
        return self.start_node(serial, node_id, autostart=False)

    def remote(self, node_id: int) -> canopen.RemoteNode:
        if node_id in self.network.nodes:
            return self.network.nodes[node_id]
        remote = canopen.RemoteNode(node_id, master_dictionary())
        remote.sdo.RESPONSE_TIMEOUT = scaled(3.0)
        self.network.add_node(remote)
        return remote

    def svamaster(self, *argv: str) -> int:
        return svamaster.main(["--bus", bus_spec(self.transport, self.channel), *argv])

    def heartbeats(self, node_id: int, since: int) -> list[bytes]:
        return [d for d in self.log.data(0x700 + node_id, since) if d != b"\x00"]


@pytest.fixture
def siis(tmp_path: Path, transport: str) -> Iterator[SiisBus]:
    with nodes_on_one_bus(SiisBus, tmp_path, transport) as rig:
        yield rig


def start_application(siis: SiisBus, node_id: int) -> None:
    """What a SIIS master does with canopen's RemoteNode: NMT pre-operational, 0x1F51 = 1,
    wait for the boot-up (listened for from before the write), read 0x1F56."""
    remote = siis.remote(node_id)
    booted = threading.Event()
    remote.nmt.add_heartbeat_callback(lambda state: booted.set() if state == 0 else None)
    remote.nmt.state = "PRE-OPERATIONAL"
    assert remote.sdo[0x1F51][1].raw == ProgramStatus.STOPPED
    remote.sdo[0x1F51][1].raw = 1
    assert booted.wait(scaled(5)), f"no boot-up from node 0x{node_id:02X} after the start"
    assert remote.sdo[0x1F51][1].raw == ProgramStatus.STARTED
    assert remote.sdo[0x1F56][1].raw == software_identification(EDS)


def open_valve(siis: SiisBus, node_id: int) -> None:
    remote = siis.remote(node_id)
    remote.nmt.state = "OPERATIONAL"
    remote.sdo[0x2000].raw = int(Command.OPEN)
    poll_until(lambda: remote.sdo[0x2002].raw == State.S5_OPEN, scaled(10) + 30.0 / SPEED * 4,
               f"node 0x{node_id:02X} open")


@pytest.mark.parametrize("transport", TRANSPORTS, indirect=True)
def test_two_unconfigured_nodes_found_numbered_stored_started_and_commanded(
        siis: SiisBus, capsys: Capture) -> None:
    mark = siis.log.mark()
    nodes = [siis.power_up(serial) for serial in SERIALS]
    lss = siis.network.lss
    lss.RESPONSE_TIMEOUT = 0.25
    found: dict[int, int] = {}
    for node_id in (FIRST, FIRST + 1):
        ok, address = lss.fast_scan()
        assert ok and address is not None
        lss.configure_node_id(node_id)
        lss.store_configuration()
        lss.send_switch_state_global(lss.WAITING_STATE)  # the node takes its node-ID
        found[address[3]] = node_id
        siis.log.wait_count(0x700 + node_id, 1, since=mark)  # the bootloader's boot-up
    assert lss.fast_scan() == (False, None)  # nobody left unconfigured
    assert sorted(found) == list(SERIALS)
    assert sorted(n.node_id for n in nodes) == [FIRST, FIRST + 1]
    for serial, node_id in found.items():
        assert siis.store(serial).load() is not None and siis.store(serial).load().node_id \
            == node_id
    # Bootloader mode: the valve is not driven, no heartbeat although 0x1017 is 1000 ms.
    for node in nodes:
        assert not node.device.program.started and node.firmware.state == State.S4_CLOSED
    for node_id in (FIRST, FIRST + 1):
        assert siis.remote(node_id).sdo[0x1F51][1].raw == ProgramStatus.STOPPED
        assert siis.heartbeats(node_id, mark) == []
    for node_id in (FIRST, FIRST + 1):
        start_application(siis, node_id)
        open_valve(siis, node_id)
    assert sorted(siis.boot_ups(mark)) == [FIRST, FIRST, FIRST + 1, FIRST + 1]

    # A restart: new node objects on the same LSS store files, as svanode starts them.
    for node in siis.nodes:
        node.stop()
    mark = siis.log.mark()
    for serial in SERIALS:
        args = svanode.build_parser().parse_args(
            ["--serial", hex(serial), "--lss-store", str(siis.store(serial).path), "--siis"])
        assert args.autostart is False
        siis.power_up(serial, svanode.start_node_id(args, svanode.lss_store(args)))
    siis.log.wait_for(lambda _: sorted(siis.boot_ups(mark)) == [FIRST, FIRST + 1])
    for node_id in (FIRST, FIRST + 1):  # bootloader mode again: svamaster boot starts it
        assert siis.svamaster("--node-id", hex(node_id), "boot", "--json") == svamaster.EXIT_OK
        report = json.loads(capsys.readouterr().out)
        assert report["before"] == "stopped" and report["status"] == "started"
        assert report["booted"] is True and report["flash_error"] == "OK"
        assert report["software_id"] == f"0x{software_identification(EDS):08X}"
        assert siis.svamaster("--node-id", hex(node_id), "--timeout", str(scaled(30)),
                              "open") == svamaster.EXIT_OK
        assert "open: S5_OPEN" in capsys.readouterr().out


def test_svamaster_boot_stop_and_reset(siis: SiisBus, capsys: Capture) -> None:
    node_id = 0x3A
    node = siis.power_up(SERIALS[0], node_id)
    siis.log.wait_count(0x700 + node_id, 1)
    assert siis.svamaster("--node-id", hex(node_id), "boot", "--reset") == svamaster.EXIT_REFUSED
    assert "0x08000022" in capsys.readouterr().err  # nothing running to reset
    assert siis.svamaster("--node-id", hex(node_id), "boot") == svamaster.EXIT_OK
    out = capsys.readouterr().out
    assert "program stopped -> started, boot-up seen" in out
    mark = siis.log.mark()
    assert siis.svamaster("--node-id", hex(node_id), "boot", "--reset",
                          "--json") == svamaster.EXIT_OK
    report = json.loads(capsys.readouterr().out)
    assert (report["before"], report["status"], report["booted"]) == ("started", "started", True)
    assert siis.boot_ups(mark) == [node_id]
    assert siis.svamaster("--node-id", hex(node_id), "boot", "--stop") == svamaster.EXIT_OK
    assert "started -> stopped" in capsys.readouterr().out
    assert not node.device.program.started
    mark = siis.log.mark()
    # An observation window longer than the heartbeat period (1000 ms), not a synchronisation:
    # the loop keeps stepping meanwhile, and no heartbeat may come.
    steps = node.stats.steps
    threading.Event().wait(1.2)
    assert node.stats.steps > steps
    assert siis.remote(node_id).sdo[0x1F51][1].raw == ProgramStatus.STOPPED
    assert siis.heartbeats(node_id, mark) == []
