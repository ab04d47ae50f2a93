"""NMT slave (CiA 301 network management, node side).

Commands arrive on COB-ID 0x000 as two bytes: command specifier, node-ID (0 = all nodes).
Reset node and reset communication are carried out by the callbacks the device gives; both
end, as CiA 301 requires, with the boot-up message (0x700 + node-ID, one byte 0x00) and the
node in PRE-OPERATIONAL (see :meth:`NmtSlave.boot`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from sva.profile import NmtCommand, NmtState, cob

logger = logging.getLogger(__name__)


#: ``(old, new)`` state listener.
StateListener = Callable[[NmtState, NmtState], None]
#: Sends one CAN frame: ``(can_id, data)``.
Send = Callable[[int, bytes], None]


class NmtSlave:
    """The NMT state machine of one node."""

    def __init__(
        self,
        node_id: int,
        send: Send,
        *,
        reset_node: Callable[[], None],
        reset_communication: Callable[[], None],
    ) -> None:
        self.node_id = node_id
        self._send = send
        self._reset_node = reset_node
        self._reset_communication = reset_communication
        self._state = NmtState.INITIALISING
        self._listeners: list[StateListener] = []
        #: Frames on 0x000 that were not a valid command for this node.
        self.ignored = 0

    @property
    def state(self) -> NmtState:
        return self._state

    def add_listener(self, listener: StateListener) -> None:
        self._listeners.append(listener)

    def boot(self) -> None:
        """INITIALISING -> boot-up message -> PRE-OPERATIONAL."""
        self._set_state(NmtState.INITIALISING)
        logger.info("Node %d: sending boot-up message", self.node_id)
        self._send(cob.heartbeat(self.node_id), bytes([NmtState.INITIALISING]))
        self._set_state(NmtState.PRE_OPERATIONAL)

    def halt(self) -> None:
        """Back to INITIALISING without any frame (the device is stopped)."""
        self._set_state(NmtState.INITIALISING)

    def on_command(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) != 2:
            self.ignored += 1
            logger.debug("Ignoring NMT frame with DLC %d", len(data))
            return
        specifier, target = data[0], data[1]
        if target not in (0, self.node_id):
            return
        try:
            command = NmtCommand(specifier)
        except ValueError:
            self.ignored += 1
            logger.debug("Ignoring unknown NMT command 0x%02X", specifier)
            return
        self.execute(command)

    def execute(self, command: NmtCommand) -> None:
        """Carry out an NMT command addressed to this node."""
        if self._state == NmtState.INITIALISING:
            logger.debug("NMT command %s ignored while initialising", command.name)
            return
        logger.info("Node %d: NMT %s", self.node_id, command.name)
        if command == NmtCommand.START:
            self._set_state(NmtState.OPERATIONAL)
        elif command == NmtCommand.STOP:
            self._set_state(NmtState.STOPPED)
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self._set_state(NmtState.PRE_OPERATIONAL)
        elif command == NmtCommand.RESET_NODE:
            self._set_state(NmtState.INITIALISING)
            self._reset_node()
        elif command == NmtCommand.RESET_COMMUNICATION:
            self._set_state(NmtState.INITIALISING)
            self._reset_communication()

    def set_state(self, state: NmtState) -> None:
        """Local state change (e.g. the error behaviour of 0x1029)."""
        self._set_state(state)

    def _set_state(self, state: NmtState) -> None:
        old = self._state
        if old == state:
            return
        self._state = state
        logger.debug("Node %d: %s -> %s", self.node_id, old.name, state.name)
        for listener in list(self._listeners):
            try:
                listener(old, state)
            except Exception:
                logger.exception("NMT state listener failed")
