"""Heartbeat producer (0x1017) and consumer (0x1016), CiA 301.

Both are driven by the device's :meth:`process` calls with an explicit ``now`` (seconds,
monotonic), so a test can use a fake clock.

The consumer judges a producer's silence from the *receive time* of its last heartbeat (the
frame's timestamp, taken when the bus received it), not from when the receive thread got
round to handing it over; and it declares a timeout only while the receive thread keeps up
with the bus (:class:`ReceiveWatch`). On a loaded machine the receive thread can sit 30-80 ms
behind with an on-time heartbeat still queued; a timeout judged then is false (before this
guard the node raised EMCY 0x8130 and cleared it when the queued frame came in). A receive
thread that stays behind for :data:`RECEIVE_STALL_LIMIT` no longer holds a timeout back.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import can

from sva.node.errors import AbortCode
from sva.profile import cob

logger = logging.getLogger(__name__)

#: Slack on time comparisons (float sums of periods are not exact).
TIME_TOLERANCE = 1e-6
#: Seconds: a receive thread that found the bus empty, or handed over a frame received no
#: longer ago than this, within the last this many seconds, keeps up with the bus. Above the
#: Notifier's receive timeout (0.02 s: an idle receive thread reports every 20 ms).
RECEIVE_LAG = 0.03
#: Seconds past a producer's consumer time after which a timeout is declared even though the
#: receive thread is behind (a dead receive path must not hide a dead producer for ever).
RECEIVE_STALL_LIMIT = 0.5
#: Largest plausible age (s) of a frame at handover; beyond it (or negative: a bus whose
#: timestamps are not the wall clock) the frame's receive time is the handover time.
MAX_FRAME_AGE = 1.0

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


class ReceiveWatch:
    """Whether the device's receive thread keeps up with its bus.

    :meth:`wrap` gives the python-can Notifier a view of the bus whose ``recv`` reports every
    result here: an empty receive (the bus had nothing for the Notifier's timeout) or a frame
    handed over within :data:`RECEIVE_LAG` of its timestamp shows the thread current. A
    device fed frames by someone else (no Notifier) has no watch and counts as current.
    After :meth:`wait_for_catch_up`, the next receive that shows the thread current calls
    ``on_caught_up`` (on the receive thread): the held-back timeouts are judged then.

    :param clock: monotonic seconds (real time: this measures a thread, not the device clock).
    :param wall: the clock of the frames' timestamps (python-can: :func:`time.time`).
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time,
                 on_caught_up: Callable[[], None] | None = None) -> None:
        self._clock = clock
        self._wall = wall
        self._current_at = clock()
        self._on_caught_up = on_caught_up
        self._waiting = False

    def wrap(self, bus: can.BusABC) -> can.BusABC:
        """The bus as the Notifier is to read it."""
        return _WatchedBus(bus, self)  # type: ignore[return-value]

    def on_receive(self, msg: can.Message | None) -> None:
        """A receive of the Notifier thread returned ``msg`` (None: nothing came)."""
        if msg is None or 0.0 <= self._wall() - msg.timestamp <= RECEIVE_LAG:
            self._current_at = self._clock()
            if self._waiting:
                # A timeout was held back: judge it now, on this thread, not at the next
                # timer run (which may be far off for a loop that is late).
                self._waiting = False
                if self._on_caught_up is not None:
                    self._on_caught_up()

    def wait_for_catch_up(self) -> None:
        """Call ``on_caught_up`` once the receive thread is current again."""
        self._waiting = True

    def current(self) -> bool:
        return self._clock() - self._current_at <= RECEIVE_LAG


class _WatchedBus:
    """A bus whose receives report to a :class:`ReceiveWatch` (everything else delegates)."""

    def __init__(self, bus: can.BusABC, watch: ReceiveWatch) -> None:
        self._bus = bus
        self._watch = watch

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self._bus.recv(timeout)
        self._watch.on_receive(msg)
        return msg

    def __getattr__(self, name: str) -> Any:  # fileno, channel_info, ...
        return getattr(self._bus, name)


def frame_receive_time(timestamp: float, now: float, wall: float) -> float:
    """A frame's receive time on the device clock: ``now`` less the frame's age (``wall``
    less its ``timestamp``), or ``now`` where the age is implausible."""
    age = wall - timestamp
    return now - age if 0.0 <= age <= MAX_FRAME_AGE else now


@dataclass
class _Monitor:
    node_id: int
    timeout: float
    #: Armed from the configuration (power-on) instead of from the producer's first heartbeat.
    armed: bool = False
    last: float | None = None
    state: int | None = None
    timed_out: bool = False
    #: A boot-up came from the active producer; in error until its next heartbeat.
    remote_reset: bool = False


def split_consumer_entry(value: int) -> tuple[int, int]:
    """0x1016 sub N -> (node-ID bits 16-23, time in ms bits 0-15)."""
    return (value >> 16) & 0xFF, value & 0xFFFF


class HeartbeatConsumer:
    """Watches the heartbeats listed in 0x1016, and optionally one armed producer (the master).

    Monitoring of a 0x1016 producer starts with its first heartbeat, not its boot-up (CiA
    301, as CANopenNode does); an *armed* producer is monitored from the moment it is
    configured, so that one never heard counts as lost after its time too. A timeout calls
    ``on_timeout`` once and monitoring restarts with the next heartbeat, which calls
    ``on_recovered``. A boot-up from an active producer (it reset) calls ``on_remote_reset``;
    the producer is then unknown (an armed one stays armed from the boot-up) and its next
    heartbeat calls ``on_recovered``.
    """

    def __init__(
        self, on_timeout: Callable[[int], None], on_recovered: Callable[[int], None],
        on_remote_reset: Callable[[int], None] | None = None,
    ) -> None:
        self._on_timeout = on_timeout
        self._on_recovered = on_recovered
        self._on_remote_reset = on_remote_reset
        self._monitors: dict[int, _Monitor] = {}
        #: Timeouts held back because the receive thread was behind (see the module doc).
        self.deferred = 0

    @property
    def cob_ids(self) -> set[int]:
        return {cob.heartbeat(node_id) for node_id in self._monitors}

    @property
    def any_timed_out(self) -> bool:
        return any(m.timed_out for m in self._monitors.values())

    @property
    def any_in_error(self) -> bool:
        """A producer timed out, or reset and has not sent a heartbeat since."""
        return any(m.timed_out or m.remote_reset for m in self._monitors.values())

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

    def on_heartbeat(self, can_id: int, data: bytes, received_at: float) -> None:
        """A frame on a monitored COB-ID, received (by the bus) at ``received_at``."""
        monitor = self._monitors.get(can_id - cob.HEARTBEAT_BASE)
        if monitor is None or len(data) != 1:
            return
        state = data[0] & 0x7F
        if state == 0:  # boot-up
            self._boot_up(monitor, received_at)
            return
        monitor.last = received_at
        monitor.state = state
        if monitor.timed_out or monitor.remote_reset:
            monitor.timed_out = monitor.remote_reset = False
            logger.info("Heartbeat of node %d is back", monitor.node_id)
            self._on_recovered(monitor.node_id)

    def _boot_up(self, monitor: _Monitor, received_at: float) -> None:
        active = monitor.state not in (None, 0) and not monitor.timed_out
        monitor.state = 0
        # Unknown until the next heartbeat; an armed producer is watched from its boot-up.
        monitor.last = received_at if monitor.armed and not monitor.timed_out else None
        if active and not monitor.remote_reset:
            monitor.remote_reset = True
            logger.warning("Node %d sent a boot-up: it reset", monitor.node_id)
            if self._on_remote_reset is not None:
                self._on_remote_reset(monitor.node_id)

    def process(self, now: float, *, receive_current: bool = True) -> None:
        """Declare the timeouts due at ``now``; while the receive thread is behind
        (``receive_current`` False) only those overdue by :data:`RECEIVE_STALL_LIMIT`."""
        for monitor in self._monitors.values():
            if monitor.last is None or monitor.timed_out:
                continue
            silent = now - monitor.last
            if silent <= monitor.timeout:
                continue
            if not receive_current and silent <= monitor.timeout + RECEIVE_STALL_LIMIT:
                self.deferred += 1  # its heartbeat may be queued behind the receive thread
                continue
            monitor.timed_out = True
            monitor.last = None
            logger.warning("Heartbeat of node %d timed out%s", monitor.node_id,
                           "" if monitor.state is not None else " (never heard)")
            self._on_timeout(monitor.node_id)
