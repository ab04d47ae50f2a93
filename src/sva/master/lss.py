"""LSS master (CiA 305) for ``svamaster lss``: find, number, store and identify nodes.

Built on python canopen's :class:`canopen.lss.LssMaster` (switch, configure, store, inquire,
identify), on a bus the caller owns. What LssMaster leaves out is added here: counting the
answers of identify remote slave (0x4F) and identify non-configured slave (0x50), which every
matching node sends, waiting for the boot-up a node sends under its new node-ID, and a
Fastscan that copes with several nodes answering (see :meth:`LssTool.fastscan`).

A node that gets a node-ID while unconfigured (0xFF) takes it when it is switched back to
the waiting state (it performs reset communication itself); a configured node takes a new
one at the next NMT reset communication, which :meth:`LssTool.set_node_id` sends to its old
node-ID. Timing: canopen waits :attr:`LssTool.response_timeout` for each answer; Fastscan
costs one such timeout per 1 bit of the 128-bit address.
"""

from __future__ import annotations

import logging
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass
from os import PathLike
from types import TracebackType

import can
import canopen
from canopen.lss import LssError as CanopenLssError

from sva.master.errors import MasterError, Timeout
from sva.profile import Cia301, NmtCommand, cob
from sva.profile.lss import FASTSCAN_RESET, UNCONFIGURED, LssCommand, LssState

logger = logging.getLogger(__name__)

__all__ = ["LssAddress", "LssFailure", "LssTool", "eds_identity"]

#: Seconds to wait for a node's boot-up after it got its node-ID.
BOOT_TIMEOUT = 5.0


class LssFailure(MasterError):
    """An LSS service failed: no answer, or an error code from the node."""


@dataclass(frozen=True)
class LssAddress:
    """A node's LSS address: the identity object 0x1018 sub 1-4."""

    vendor: int
    product: int
    revision: int
    serial: int

    def __str__(self) -> str:
        return (f"vendor 0x{self.vendor:08X} product 0x{self.product:08X} "
                f"revision 0x{self.revision:08X} serial 0x{self.serial:08X}")


def eds_identity(eds_path: str | PathLike[str]) -> tuple[int, int, int]:
    """(vendor-ID, product code, revision) the EDS gives its devices."""
    od = canopen.import_od(str(eds_path))
    values = []
    for obj in (Cia301.VENDOR_ID, Cia301.PRODUCT_CODE, Cia301.REVISION):
        var = od.get_variable(obj.index, obj.subindex)
        values.append(int(var.default or 0) if var is not None else 0)
    return values[0], values[1], values[2]


class _Answers:
    """The LSS answers (0x7E4) of a command specifier, counted as they arrive."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._counts: dict[int, int] = {}
        self._boots: set[int] = set()

    def on_answer(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) == 8:
            with self._cond:
                self._counts[data[0]] = self._counts.get(data[0], 0) + 1
                self._cond.notify_all()

    def on_boot(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if bytes(data) == b"\x00":
            with self._cond:
                self._boots.add(can_id - cob.HEARTBEAT_BASE)
                self._cond.notify_all()

    def reset(self, cs: int) -> None:
        with self._cond:
            self._counts.pop(cs, None)

    def count(self, cs: int, window: float, expected: int | None = None) -> int:
        """The answers with ``cs`` after ``window`` seconds, or as soon as ``expected`` came
        (every node in range answers: without ``expected`` there is no last one)."""
        with self._cond:
            self._cond.wait_for(
                lambda: expected is not None and self._counts.get(cs, 0) >= expected, window)
            return self._counts.get(cs, 0)

    def forget_boot(self, node_id: int) -> None:
        with self._cond:
            self._boots.discard(node_id)

    def wait_boot(self, node_id: int, timeout: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: node_id in self._boots, timeout)


class LssTool:
    """LSS services for a whole bus. Use as a context manager (it starts a notifier on the
    bus, which it does not shut down)."""

    def __init__(self, bus: can.BusABC, *, response_timeout: float = 0.5,
                 boot_timeout: float = BOOT_TIMEOUT, notifier_cycle: float = 0.05) -> None:
        self.bus = bus
        self.response_timeout = response_timeout
        self.boot_timeout = boot_timeout
        self._network = canopen.Network(bus)
        self._network.NOTIFIER_CYCLE = notifier_cycle
        self._network.lss.RESPONSE_TIMEOUT = response_timeout
        self._answers = _Answers()
        self._network.subscribe(cob.LSS_SLAVE, self._answers.on_answer)
        self._boot_subscriptions: set[int] = set()

    def __enter__(self) -> LssTool:
        self._network.connect()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        notifier = self._network.notifier
        if notifier is not None:
            notifier.stop(1.0)
            self._network.notifier = None
        self._network.bus = None  # the caller's bus: not shut down here

    @property
    def lss(self) -> canopen.lss.LssMaster:
        return self._network.lss

    # -- services ------------------------------------------------------------------------
    def select(self, address: LssAddress | None) -> None:
        """Switch one node (by address) or every node (None) to the configuration state."""
        if address is None:
            self.lss.send_switch_state_global(LssState.CONFIGURATION)
            return
        try:
            found = self._call(self.lss.send_switch_state_selective, address.vendor,
                               address.product, address.revision, address.serial)
        except LssFailure:
            found = 0  # canopen raises when nobody answers
        if not found:
            raise LssFailure(f"no node with {address}")

    def release(self) -> None:
        """Every node back to the waiting state (unconfigured ones with a node-ID boot)."""
        self.lss.send_switch_state_global(LssState.WAITING)

    def inquire(self) -> tuple[LssAddress, int]:
        """The address and the active node-ID of the one node in the configuration state."""
        lss = self.lss
        parts = [self._call(lss.inquire_lss_address, cs) for cs in (
            LssCommand.INQUIRE_VENDOR, LssCommand.INQUIRE_PRODUCT,
            LssCommand.INQUIRE_REVISION, LssCommand.INQUIRE_SERIAL)]
        return LssAddress(*parts), int(self._call(lss.inquire_node_id))

    def scan(self, first: int, *, count: int | None = None, store: bool = False,
             on_found: Callable[[LssAddress, int], None] | None = None,
             ) -> list[tuple[LssAddress, int]]:
        """Fastscan for unconfigured nodes, giving each the next node-ID from ``first``
        (stored if ``store``), until none is left (or ``count`` were found)."""
        found: list[tuple[LssAddress, int]] = []
        node_id = first
        while count is None or len(found) < count:
            if node_id > 127:
                raise LssFailure("out of node-IDs (127 reached)")
            lss_address = self.fastscan()
            if lss_address is None:
                break
            self._assign(node_id, store=store, old=UNCONFIGURED)
            found.append((lss_address, node_id))
            if on_found is not None:
                on_found(lss_address, node_id)
            node_id += 1
        return found

    def fastscan(self) -> LssAddress | None:
        """Fastscan: the lowest address of the unconfigured nodes, which is then in the
        configuration state; None if there is no unconfigured node.

        canopen's :meth:`LssMaster.fast_scan` takes the first answer of each step and drops
        the others before its next frame; with several nodes, another node's answer arriving
        after that (a loaded host) is taken for the answer to the next step, and the scan
        fails. Here each step waits until every node still in the race has answered (their
        number is known from the previous step), or for the response timeout.
        """
        candidates = self._fastscan_step(0, FASTSCAN_RESET, 0, 0, None)
        if candidates == 0:
            return None
        found = [0, 0, 0, 0]
        for sub in range(4):
            for bit in range(31, -1, -1):
                answers = self._fastscan_step(found[sub], bit, sub, sub, candidates)
                if answers:
                    candidates = answers
                else:
                    found[sub] |= 1 << bit
            if not self._fastscan_step(found[sub], 0, sub, (sub + 1) & 3, candidates):
                raise LssFailure(f"Fastscan: no node confirmed {found[sub]:#010x} (sub {sub})")
        return LssAddress(*found)

    def _fastscan_step(self, id_number: int, bit: int, sub: int, following: int,
                       candidates: int | None) -> int:
        cs = LssCommand.FASTSCAN
        self._answers.reset(LssCommand.IDENTIFY_SLAVE)
        self._network.send_message(cob.LSS_MASTER, struct.pack(
            "<BIBBB", cs, id_number, bit, sub, following))
        return self._answers.count(LssCommand.IDENTIFY_SLAVE, self.response_timeout, candidates)

    def set_node_id(self, address: LssAddress | None, node_id: int, *,
                    store: bool = False) -> int:
        """Give the node at ``address`` (None: the only one on the bus) ``node_id``; returns
        its node-ID before (0xFF: it was unconfigured)."""
        self.select(address)
        _, old = self.inquire()
        self._assign(node_id, store=store, old=old)
        return old

    def store(self, address: LssAddress | None) -> int:
        """Store the node's configuration (its pending node-ID and bit timing); returns its
        active node-ID."""
        self.select(address)
        try:
            _, node_id = self.inquire()
            self._call(self.lss.store_configuration)
        finally:
            self.release()
        return node_id

    def identify(self, vendor: int, product: int, revision: tuple[int, int],
                 serial: tuple[int, int]) -> int:
        """How many nodes answer identify remote slave for the ranges (bounds inclusive)."""
        self._answers.reset(LssCommand.IDENTIFY_SLAVE)
        self.lss.send_identify_remote_slave(vendor, product, *revision, *serial)
        return self._answers.count(LssCommand.IDENTIFY_SLAVE, self.response_timeout)

    def identify_non_configured(self) -> int:
        """How many nodes answer identify non-configured remote slave."""
        self._answers.reset(LssCommand.IDENTIFY_NON_CONFIGURED_SLAVE)
        self.lss.send_identify_non_configured_remote_slave()
        return self._answers.count(LssCommand.IDENTIFY_NON_CONFIGURED_SLAVE,
                                   self.response_timeout)

    # -- helpers -------------------------------------------------------------------------
    def _assign(self, node_id: int, *, store: bool, old: int) -> None:
        """Configure the selected node's node-ID, store it if asked, release it and wait for
        its boot-up under the new node-ID (for a configured node after an NMT reset
        communication to its old one)."""
        if not 1 <= node_id <= 127:
            raise ValueError(f"node-ID must be 1..127, not {node_id}")
        try:
            self._call(self.lss.configure_node_id, node_id)
            if store:
                self._call(self.lss.store_configuration)
        except LssFailure:
            self.release()
            raise
        self._watch_boot(node_id)
        self.release()
        if old not in (UNCONFIGURED, node_id):
            self._network.send_message(cob.NMT, bytes([NmtCommand.RESET_COMMUNICATION, old]))
        if not self._answers.wait_boot(node_id, self.boot_timeout):
            raise Timeout(f"no boot-up of node 0x{node_id:02X} within {self.boot_timeout:g} s")

    def _watch_boot(self, node_id: int) -> None:
        self._answers.forget_boot(node_id)
        if node_id not in self._boot_subscriptions:
            self._network.subscribe(cob.heartbeat(node_id), self._answers.on_boot)
            self._boot_subscriptions.add(node_id)

    @staticmethod
    def _call(service: Callable[..., object], *args: int) -> int:
        try:
            result = service(*args)
        except CanopenLssError as exc:
            raise LssFailure(f"{getattr(service, '__name__', 'LSS')}: {exc}") from exc
        return int(result) if isinstance(result, (int, bool)) else 0
