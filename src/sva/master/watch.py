"""What the master watches besides the TPDOs: EMCY frames, heartbeats and the NMT state.

* :class:`EmcyWatch`: EMCY frames (COB-ID ``cob.emcy(node_id)``) are decoded, kept (the last
  :data:`EMCY_HISTORY`) and passed to callbacks; conforming (8-byte) frames are also
  forwarded to canopen's own consumer ``node.emcy``, which replaces canopen's subscription
  because that one cannot take short frames.
* :class:`HeartbeatWatch`: the last heartbeat state, counted, with a condition to wait on;
  a boot-up calls the ``on_boot`` hooks (the master re-reads the TPDO mapping then).
* :class:`NmtControl`: NMT commands, confirmed by heartbeat when asked, and
  :meth:`NmtControl.ensure_operational`.

Frames are handled on the notifier thread, which never blocks on SDO; EMCY callbacks run
there and must be quick.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping

import canopen

from sva.master.connection import Connection
from sva.master.errors import SdoError, Timeout
from sva.master.pdo import ProcessImage, TpdoReceiver
from sva.master.records import EmcyRecord
from sva.profile import EmcyCode, NmtCommand, NmtState, cob

logger = logging.getLogger(__name__)

__all__ = ["EMCY_HISTORY", "NMT_COMMANDS", "NMT_STATE_NAMES", "EmcyCallback", "EmcyWatch",
           "HeartbeatWatch", "NmtControl"]

#: EMCY frames kept by the master.
EMCY_HISTORY = 1000
#: NMT command words of :meth:`NmtControl.nmt` and their CiA 301 command specifiers.
NMT_COMMANDS: Mapping[str, int] = {
    "start": NmtCommand.START,
    "stop": NmtCommand.STOP,
    "preop": NmtCommand.ENTER_PRE_OPERATIONAL,
    "reset": NmtCommand.RESET_NODE,
    "reset-comm": NmtCommand.RESET_COMMUNICATION,
}
#: Heartbeat state each NMT command leads to (reset commands: the boot-up).
_NMT_EXPECTED: Mapping[int, NmtState] = {
    NmtCommand.START: NmtState.OPERATIONAL,
    NmtCommand.STOP: NmtState.STOPPED,
    NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL,
    NmtCommand.RESET_NODE: NmtState.INITIALISING,
    NmtCommand.RESET_COMMUNICATION: NmtState.INITIALISING,
}
_RESETS = frozenset({NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION})
NMT_STATE_NAMES: Mapping[int, str] = {
    NmtState.INITIALISING: "BOOT-UP",
    NmtState.STOPPED: "STOPPED",
    NmtState.OPERATIONAL: "OPERATIONAL",
    NmtState.PRE_OPERATIONAL: "PRE-OPERATIONAL",
}
#: Bytes of a conforming EMCY frame (canopen's consumer unpacks exactly that many).
_EMCY_LENGTH = 8

EmcyCallback = Callable[[EmcyRecord], None]


class EmcyWatch:
    """The EMCY consumer of the master."""

    def __init__(self, node_id: int) -> None:
        self._node_id = node_id
        self._records: deque[EmcyRecord] = deque(maxlen=EMCY_HISTORY)
        self._cond = threading.Condition()
        self._callbacks: list[EmcyCallback] = []
        self._node: canopen.RemoteNode | None = None

    def attach(self, network: canopen.Network, node: canopen.RemoteNode) -> None:
        can_id = cob.emcy(self._node_id)
        network.unsubscribe(can_id, node.emcy.on_emcy)
        network.subscribe(can_id, self._on_emcy)
        self._node = node

    def detach(self, network: canopen.Network) -> None:
        network.unsubscribe(cob.emcy(self._node_id), self._on_emcy)
        self._node = None

    def _on_emcy(self, can_id: int, data: bytearray, timestamp: float) -> None:
        try:
            record = EmcyRecord.decode(bytes(data), timestamp, time.monotonic())
            if record.is_reset:
                logger.info("node 0x%02X: EMCY error reset", self._node_id)
            else:
                logger.warning("node 0x%02X: %s", self._node_id, record)
            for callback in list(self._callbacks):
                try:
                    callback(record)
                except Exception:
                    logger.exception("EMCY callback failed")
            # after the callbacks: whoever waits for this record finds them done
            with self._cond:
                self._records.append(record)
                self._cond.notify_all()
            node = self._node
            if node is not None and len(data) == _EMCY_LENGTH:
                node.emcy.on_emcy(can_id, data, timestamp)
        except Exception:  # never let one frame stop the notifier's other subscribers
            logger.exception("cannot handle EMCY frame %s", bytes(data).hex())

    @property
    def history(self) -> tuple[EmcyRecord, ...]:
        with self._cond:
            return tuple(self._records)

    def add_callback(self, callback: EmcyCallback) -> None:
        self._callbacks.append(callback)

    def remove_callback(self, callback: EmcyCallback) -> None:
        if callback in self._callbacks:
            self._callbacks.remove(callback)

    def wait_for(self, code: int, timeout: float, *, after: float | None = None) -> EmcyRecord:
        """Wait for an EMCY with ``code`` received after ``after`` (monotonic time)."""
        def find() -> EmcyRecord | None:
            for rec in self._records:
                if rec.code == code and (after is None or rec.received > after):
                    return rec
            return None

        with self._cond:
            if not self._cond.wait_for(lambda: find() is not None, timeout):
                name = f" ({EmcyCode(code).name})" if code in EmcyCode.__members__.values() \
                    else ""
                raise Timeout(f"no EMCY 0x{code:04X}{name} from node 0x{self._node_id:02X} "
                              f"within {timeout:g} s")
            found = find()
        assert found is not None
        return found


class HeartbeatWatch:
    """The node's heartbeat as the master last received it."""

    def __init__(self, node_id: int, on_boot: Callable[[], None]) -> None:
        self._node_id = node_id
        self._on_boot = on_boot
        self.cond = threading.Condition()
        self.state: int | None = None
        self.seq = 0
        self.received: float | None = None
        #: The number of the last heartbeat that showed each state: a waiter woken late
        #: (after a boot-up the next heartbeat already says PRE-OPERATIONAL) still sees it.
        self._seen: dict[int, int] = {}

    def attach(self, network: canopen.Network, node: canopen.RemoteNode) -> None:
        node.nmt.add_heartbeat_callback(self.on_heartbeat)

    def on_heartbeat(self, state: int) -> None:
        with self.cond:
            self.state = state
            self.seq += 1
            self._seen[state] = self.seq
            self.received = time.monotonic()
            if state == NmtState.INITIALISING:
                self._on_boot()  # the node reloaded its communication parameters
            self.cond.notify_all()
        if state == NmtState.INITIALISING:
            logger.info("node 0x%02X booted", self._node_id)

    def wait_state(self, after: int, state: int, timeout: float) -> bool:
        """Wait for a heartbeat after heartbeat number ``after`` showing ``state``."""
        with self.cond:
            return self.cond.wait_for(lambda: self._seen.get(state, 0) > after, timeout)


class NmtControl:
    """NMT commands to the node and its NMT state as the master sees it."""

    def __init__(self, connection: Connection, heartbeat: HeartbeatWatch,
                 receiver: TpdoReceiver, image: ProcessImage) -> None:
        self._connection = connection
        self._heartbeat = heartbeat
        self._receiver = receiver
        self._image = image

    @property
    def state(self) -> str:
        """From the heartbeat (``UNKNOWN`` before the first); a TPDO newer than the last
        heartbeat means OPERATIONAL."""
        hb = self._heartbeat
        with hb.cond:
            state, received = hb.state, hb.received
        pdo = self._image.received
        if pdo is not None and (received is None or pdo > received):
            return "OPERATIONAL"
        if state is None:
            return "UNKNOWN"
        if state == NmtState.INITIALISING:
            return "PRE-OPERATIONAL"  # a boot-up is followed by PRE-OPERATIONAL at once
        return NMT_STATE_NAMES.get(state, f"0x{state:02X}")

    def nmt(self, command: str | int, *, wait: bool = False, timeout: float = 5.0) -> None:
        """Send an NMT command; see :meth:`SvaMaster.nmt <sva.master.client.SvaMaster.nmt>`."""
        code = NMT_COMMANDS.get(command) if isinstance(command, str) else command
        if code is None or code not in _NMT_EXPECTED:
            raise ValueError(f"unknown NMT command {command!r} "
                             f"(one of {', '.join(NMT_COMMANDS)})")
        node_id = self._connection.node_id
        with self._heartbeat.cond:
            mark = self._heartbeat.seq
        logger.info("NMT 0x%02X to node 0x%02X", code, node_id)
        self._connection.node.nmt.send_command(code)
        if code in _RESETS:
            self._receiver.mark_stale()
        if not wait:
            return
        expected = _NMT_EXPECTED[code]
        if not self._heartbeat.wait_state(mark, expected, timeout):
            what = "boot-up" if expected == NmtState.INITIALISING \
                else f"heartbeat {NMT_STATE_NAMES[expected]}"
            raise Timeout(f"no {what} from node 0x{node_id:02X} within {timeout:g} s")

    def ensure_operational(self, timeout: float = 5.0) -> None:
        """Read the PDO configuration if needed, start the node, wait until OPERATIONAL."""
        if self._receiver.stale:
            try:
                self._receiver.refresh()
            except SdoError as exc:
                if exc.code is not None:
                    raise
                logger.info("no SDO answer (node STOPPED?): starting it first")
                self.nmt("start")
                self._receiver.refresh()
        image, hb = self._image, self._heartbeat
        with image.cond:
            mark = image.seq
        with hb.cond:
            hb_mark = hb.seq
        self.nmt("start")
        if self._receiver.layouts():
            with image.cond:
                ok = image.cond.wait_for(lambda: image.seq > mark, timeout)
            what = "no TPDO"
        else:
            ok = hb.wait_state(hb_mark, NmtState.OPERATIONAL, timeout)
            what = "no TPDO enabled and no OPERATIONAL heartbeat"
        if not ok:
            raise Timeout(f"node 0x{self._connection.node_id:02X} not OPERATIONAL: {what} "
                          f"within {timeout:g} s")
