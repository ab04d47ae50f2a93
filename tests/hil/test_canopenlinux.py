"""HIL on real SocketCAN with a master that is not python canopen: CANopenLinux's ``canopend``.

``canopend`` (CANopenNode on Linux) runs as node 1 with its CiA 309-3 ASCII gateway on a Unix
socket; ``cocomm`` sends it one command line at a time. Through it this test numbers an
unconfigured actuator with LSS (Fastscan, configure node-ID, store), reads its identity and
device name, writes and reads back a parameter, gets the right abort for a write to a read-only
object, reads the stroke log DOMAIN with SDO block transfer, starts the node with NMT and opens
the valve.

CANopenLinux is built outside this repository (``scripts/build_canopenlinux.sh``, which clones
it into ``~/.cache``); ``$SVA_CANOPENLINUX`` names the build folder (with ``canopend`` and
``cocomm/cocomm``). The test is marked ``socketcan`` and skips without vcan or without the
build; ``scripts/hil_vm.sh -k canopenlinux`` runs it in the vcan VM.
"""

from __future__ import annotations

import base64
import os
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from canutil import FrameLog, vcan_available
from sva.node import strokelog
from sva.node.app import ActuatorNode
from sva.node.lss import LssStore
from sva.profile import Cia301, Command, Sva
from sva.profile.lss import UNCONFIGURED
from sva.profile.objects import Obj
from sva.world import World

from .conftest import EDS, SPEED, VCAN, scaled

pytestmark = pytest.mark.socketcan

SERIAL = 0x00C0FFEE
NODE_ID = 0x31
#: Fastscan waits this long for "no answer" at each of its 128+ steps: CANopenNode's 100 ms
#: default, stretched like every other timeout (in the VM the node runs under emulation, and
#: 400 ms was once too short for its answer).
FASTSCAN_TIMEOUT_MS = round(scaled(0.1) * 1000)
HB_OPERATIONAL = 0x05


def _build() -> Path | None:
    folder = os.environ.get("SVA_CANOPENLINUX")
    if not folder:
        return None
    path = Path(folder)
    ok = (path / "canopend").is_file() and (path / "cocomm" / "cocomm").is_file()
    return path if ok else None


def _at(obj: Obj) -> str:
    """``INDEX SUB`` of ``obj`` as a gateway command takes them."""
    return f"0x{obj.index:04X} {obj.subindex}"


@dataclass
class Gateway:
    cocomm: Path
    socket: Path

    def run(self, command: str, timeout: float = 60.0) -> str:
        """One gateway command; its whole answer (``-o flat``: status and data on stdout)."""
        done = subprocess.run([str(self.cocomm), "-s", str(self.socket), "-o", "flat", command],
                              capture_output=True, text=True, timeout=scaled(timeout),
                              check=False)
        answer = done.stdout + done.stderr
        # The transcript goes to the test's captured output (hil_vm.sh runs pytest -rA).
        print(f"$ cocomm {command!r}\n{answer.rstrip()}")
        return answer

    def ok(self, command: str, timeout: float = 60.0) -> str:
        answer = self.run(command, timeout)
        assert "OK" in answer and "ERROR" not in answer, f"{command!r}: {answer!r}"
        return answer

    def value(self, command: str) -> str:
        """The data of a read: the answer's last non-empty line, without the ``[seq]``."""
        answer = self.run(command)
        assert "ERROR" not in answer, f"{command!r}: {answer!r}"
        lines = [line.strip() for line in answer.splitlines() if line.strip()]
        return lines[-1].split("]", 1)[-1].strip()


@dataclass
class Rig:
    gateway: Gateway
    node: ActuatorNode
    log: FrameLog
    store: LssStore


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    build = _build()
    if not vcan_available(VCAN):
        pytest.skip(f"no SocketCAN interface {VCAN}")
    if build is None:
        pytest.skip("no CANopenLinux build: set SVA_CANOPENLINUX (scripts/build_canopenlinux.sh)")
    listener_bus = can.Bus(interface="socketcan", channel=VCAN)
    log = FrameLog(timeout=scaled(10))
    notifier = can.Notifier(listener_bus, [log], timeout=0.05)
    store = LssStore(tmp_path / "lss.json")
    node_bus = can.Bus(interface="socketcan", channel=VCAN)
    node = ActuatorNode(node_bus, UNCONFIGURED, EDS, io=World(), speed=SPEED,
                        serial_number=SERIAL, lss_store=store)
    sock = tmp_path / "co.sock"
    daemon = subprocess.Popen(
        [str(build / "canopend"), VCAN, "-i", "1", "-c", f"local-{sock}",
         "-s", str(tmp_path / "co-")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=tmp_path)
    try:
        node.start()
        log.wait_count(0x701, 1)  # canopend's boot-up: its gateway socket is open by then
        assert sock.exists()
        yield Rig(Gateway(build / "cocomm" / "cocomm", sock), node, log, store)
    finally:
        daemon.terminate()
        daemon.wait(timeout=10)
        node.stop()
        notifier.stop()
        node_bus.shutdown()
        listener_bus.shutdown()


def test_lss_sdo_block_and_nmt_from_canopend(rig: Rig) -> None:
    gw = rig.gateway
    mark = rig.log.mark()
    # LSS: enumerate every unconfigured node from NODE_ID on, storing the node-IDs.
    answer = gw.ok(f"lss_allnodes {FASTSCAN_TIMEOUT_MS} {NODE_ID} 1", timeout=300)
    assert f"Node-ID {NODE_ID} assigned to:" in answer and f"0x{SERIAL:08X}" in answer
    assert "Found 1 nodes" in answer
    rig.log.wait_count(0x700 + NODE_ID, 1, since=mark)  # boot-up under the new node-ID
    assert rig.node.node_id == NODE_ID
    stored = rig.store.load()
    assert stored is not None and stored.node_id == NODE_ID  # stored: survives a restart

    # SDO expedited and segmented reads, a write read back, a refused write.
    identity = Cia301.SERIAL_NUMBER
    assert int(gw.value(f"{NODE_ID} read {_at(identity)} u32"), 0) == SERIAL
    name = Cia301.DEVICE_NAME
    assert gw.value(f"{NODE_ID} read {_at(name)} vs")
    hb = Cia301.HEARTBEAT_PRODUCER
    gw.ok(f"{NODE_ID} write {_at(hb)} u16 250")
    assert int(gw.value(f"{NODE_ID} read {_at(hb)} u16"), 0) == 250
    vendor = Cia301.VENDOR_ID
    refused = gw.run(f"{NODE_ID} write {_at(vendor)} u32 1")
    assert "ERROR:0x06010002" in refused

    # SDO block upload of the stroke log DOMAIN.
    gw.ok("set sdo_block 1")
    log_obj = Sva.STROKE_LOG
    data = base64.b64decode(gw.value(f"{NODE_ID} read {_at(log_obj)} d"))
    assert strokelog.decode(data) == []  # a fresh actuator has no strokes yet
    block_frames = [m for m in rig.log.frames(0x580 + NODE_ID, since=mark)
                    if m.data and m.data[0] & 0xE0 == 0xC0]  # block upload initiate answers
    assert block_frames

    # NMT start and a valve command.
    mark = rig.log.mark()
    gw.ok(f"{NODE_ID} start")
    rig.log.wait_data(0x700 + NODE_ID, lambda d: d == bytes([HB_OPERATIONAL]), since=mark)
    cmd = Sva.COMMAND
    gw.ok(f"{NODE_ID} write {_at(cmd)} u8 {int(Command.OPEN)}")
    last = Sva.LAST_COMMAND
    assert int(gw.value(f"{NODE_ID} read {_at(last)} u8"), 0) == Command.OPEN
