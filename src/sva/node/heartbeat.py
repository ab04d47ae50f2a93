"""Heartbeat producer (0x1017) and consumer (0x1016), CiA 301.

Both are driven by the device's :meth:`process` calls with an explicit ``now`` (seconds,
monotonic), so a test can use a fake clock.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from sva.node.errors import AbortCode
from sva.profile import cob

logger = logging.getLogger(__name__)

#: Slack on time comparisons (float sums of periods are not exact).
TIME_TOLERANCE = 1e-6

Send = Callable[[int, bytes], None]


class HeartbeatProducer:
    """Sends the NMT state every 0x1017 milliseconds (0 disables)."""

    def __init__(self, node_id: int, send: Send) -> None:
        self.cob_id = cob.heartbeat(node_id)
        self._send = send
        self._period = 0.0
        self._next: float | None = None

    @property
    def period_ms(self) -> int:
        return round(self._period * 1000)

    def configure(self, period_ms: int, now: float) -> None:
        """A new producer time, effective at once: the next heartbeat is one period away."""
        self._period = max(0, int(period_ms)) / 1000.0
        self._next = now + self._period if self._period > 0 else None
        logger.debug("Heartbeat producer period %d ms", self.period_ms)

    def restart(self, now: float) -> None:
        """After a boot-up message: the first heartbeat is one period later."""
        self._next = now + self._period if self._period > 0 else None

    def stop(self) -> None:
        self._next = None

    def process(self, now: float, state: int) -> None:
        if self._next is None or now < self._next - TIME_TOLERANCE:
            return
        self._send(self.cob_id, bytes([state & 0x7F]))
        self._next += self._period
        if self._next <= now + TIME_TOLERANCE:
            # Late by more than a period (the loop stalled): do not send a burst.
            self._next = now + self._period


@dataclass
class _Monitor:
    node_id: int
    timeout: float
    #: Armed from the configuration (power-on) instead of from the producer's first heartbeat.
    armed: bool = False
    last: float | None = None
    state: int | None = None
    timed_out: bool = False


def split_consumer_entry(value: int) -> tuple[int, int]:
    """0x1016 sub N -> (node-ID bits 16-23, time in ms bits 0-15)."""
    return (value >> 16) & 0xFF, value & 0xFFFF


class HeartbeatConsumer:
    """Watches the heartbeats listed in 0x1016, and optionally one armed producer (the master).

    Monitoring of a 0x1016 producer starts with its first heartbeat (CiA 301); an *armed*
    producer is monitored from the moment it is configured, so that one never heard counts as
    lost after its time too. A timeout calls ``on_timeout`` once and monitoring restarts with
    the next heartbeat, which calls ``on_recovered``.
    """

    def __init__(
        self, on_timeout: Callable[[int], None], on_recovered: Callable[[int], None]
    ) -> None:
        self._on_timeout = on_timeout
        self._on_recovered = on_recovered
        self._monitors: dict[int, _Monitor] = {}

    @property
    def cob_ids(self) -> set[int]:
        return {cob.heartbeat(node_id) for node_id in self._monitors}

    @property
    def any_timed_out(self) -> bool:
        return any(m.timed_out for m in self._monitors.values())

    def remote_state(self, node_id: int) -> int | None:
        """The last heartbeat state of ``node_id`` (None: not monitored or none seen yet)."""
        monitor = self._monitors.get(node_id)
        return monitor.state if monitor else None

    def last_heard(self, node_id: int) -> float | None:
        """When the running monitoring of ``node_id`` last heard it (or was armed)."""
        monitor = self._monitors.get(node_id)
        return monitor.last if monitor else None

    def monitored(self, node_id: int) -> bool:
        return node_id in self._monitors

    def timed_out(self, node_id: int) -> bool:
        monitor = self._monitors.get(node_id)
        return monitor is not None and monitor.timed_out

    def configure(
        self, entries: Iterable[int], *, armed: tuple[int, int] | None = None, now: float = 0.0
    ) -> None:
        """Monitor the 0x1016 ``entries`` and the ``armed`` producer ``(node-ID, time ms)``,
        armed at ``now``; the armed producer replaces a 0x1016 entry of the same node-ID.

        A producer whose node-ID, time and kind are unchanged keeps its monitoring state: a
        write to one entry must not make another forget that it had timed out.
        """
        wanted: dict[int, tuple[float, bool]] = {}
        for value in entries:
            node_id, time_ms = split_consumer_entry(value)
            if 1 <= node_id <= 127 and time_ms > 0:
                wanted[node_id] = (time_ms / 1000.0, False)
        if armed is not None and 1 <= armed[0] <= 127 and armed[1] > 0:
            if armed[0] in wanted:
                logger.info("Node %d: armed monitoring replaces its 0x1016 entry", armed[0])
            wanted[armed[0]] = (armed[1] / 1000.0, True)
        monitors: dict[int, _Monitor] = {}
        for node_id, (timeout, arm) in wanted.items():
            old = self._monitors.get(node_id)
            if old is not None and old.timeout == timeout and old.armed == arm:
                monitors[node_id] = old
            else:
                monitors[node_id] = _Monitor(node_id, timeout, arm, last=now if arm else None)
        self._monitors = monitors

    @staticmethod
    def check_entry(value: int, subindex: int, others: dict[int, int]) -> int | None:
        """Validate a write of 0x1016 sub ``subindex``; ``others`` = the other entries."""
        node_id, time_ms = split_consumer_entry(value)
        if value >> 24:
            return AbortCode.INVALID_VALUE
        if time_ms == 0 or node_id == 0:
            return None
        if node_id > 127:
            return AbortCode.INVALID_VALUE
        for sub, other in others.items():
            other_id, other_time = split_consumer_entry(other)
            if sub != subindex and other_id == node_id and other_time > 0:
                # CiA 301: one node-ID may be monitored only once.
                return AbortCode.PARAMETER_INCOMPATIBLE
        return None

    def on_heartbeat(self, can_id: int, data: bytes, now: float) -> None:
        monitor = self._monitors.get(can_id - cob.HEARTBEAT_BASE)
        if monitor is None or len(data) != 1:
            return
        monitor.last = now
        monitor.state = data[0] & 0x7F
        if monitor.timed_out:
            monitor.timed_out = False
            logger.info("Heartbeat of node %d is back", monitor.node_id)
            self._on_recovered(monitor.node_id)

    def process(self, now: float) -> None:
        for monitor in self._monitors.values():
            if monitor.last is None or monitor.timed_out:
                continue
            if now - monitor.last > monitor.timeout:
                monitor.timed_out = True
                monitor.last = None
                logger.warning("Heartbeat of node %d timed out%s", monitor.node_id,
                               "" if monitor.state is not None else " (never heard)")
                self._on_timeout(monitor.node_id)
